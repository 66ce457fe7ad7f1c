"""The fused, frozen energy + gradient against the composable render + loss + AD path."""

import numpy as np
import pytest

from mi_face.backend import dr
from mi_face.camera import Camera
from mi_face.energy import Energy
from mi_face.integrators.point import PointIntegrator, code_tensor, sample_vertices
from mi_face.losses import LandmarkTargets, LossWeights, image_tensor, total

from .integrators.test_point import random_codes

CAM = Camera.from_fov(64, 64, 25)


def composable(model, X, target, ids, lm, w):
    layout = model.layout()
    x = code_tensor(layout, X, requires_grad=True)
    r = PointIntegrator(model).render(x, CAM, ids)
    e = total(r, x, layout, image_tensor(target), w, landmark_targets=lm)
    dr.backward(e)
    return float(e[0]), np.array(dr.grad(x))


@pytest.mark.parametrize("sampled", [False, True])
def test_matches_the_composable_path(small, sampled):
    rng = np.random.default_rng(0)
    X = random_codes(small, 2, seed=7)
    target = rng.uniform(0, 1, (2, 64, 64, 3)).astype(np.float32)
    ids = sample_vertices(np.arange(small.n_vertices), 2, 700, rng) if sampled else None
    S = 700 if sampled else small.n_vertices
    lanes = np.stack([b * S + rng.choice(S, 5, replace=False) for b in range(2)])
    uv = rng.uniform(10, 50, (2, 5, 2))
    conf = rng.uniform(0.5, 1, (2, 5))
    w = LossWeights(land=0.3)
    energy = Energy(small, CAM, w)
    lm = LandmarkTargets.from_arrays(uv, conf, lanes)
    for _ in range(3):  # the first call records, later calls replay the frozen kernels
        e, g = energy.value_and_grad(X, target, ids, lm)
    e_ref, g_ref = composable(small, X, target, ids, lm, w)
    assert e.sum() == pytest.approx(e_ref, rel=1e-5)
    assert np.allclose(g, g_ref, rtol=1e-3, atol=1e-4 * np.abs(g_ref).max())
    # The value alone (a solver's step test) is the same energy, per image.
    assert np.allclose(energy.value(X, target, ids, lm), e, rtol=1e-6)


def test_replays_follow_new_inputs(small):
    """A frozen replay must see new codes, images and sample sizes, not the recorded ones."""
    rng = np.random.default_rng(1)
    energy = Energy(small, CAM)
    target = rng.uniform(0, 1, (1, 64, 64, 3)).astype(np.float32)
    X1, X2 = random_codes(small, 1, seed=1), random_codes(small, 1, seed=2)
    e1, g1 = energy.value_and_grad(X1, target)
    e2, g2 = energy.value_and_grad(X2, target)
    e1b, g1b = energy.value_and_grad(X1, target)
    assert e1 != pytest.approx(e2) and e1b == pytest.approx(e1) and np.allclose(g1b, g1)
    e3, _ = energy.value_and_grad(X1, target * 0.5)
    assert e3 != pytest.approx(e1)
    ids = sample_vertices(np.arange(small.n_vertices), 1, 300, rng)
    e4, _ = energy.value_and_grad(X1, target, ids)
    assert composable(small, X1, target, ids, None, LossWeights())[0] == pytest.approx(
        float(e4[0]), rel=1e-5)


def test_another_image_size_runs_the_same_kernels(small):
    """The image's size and the camera enter the kernels as opaque values: a batch of
    photos of many sizes compiles the energy (and its gradient) once."""
    rng = np.random.default_rng(0)
    X = random_codes(small, 1, seed=3)
    lanes = rng.choice(small.n_vertices, 5, replace=False)[None]

    def kernels(width: int, height: int) -> set:
        cam = Camera.from_fov(width, height, 25)
        target = rng.uniform(0, 1, (1, height, width, 3)).astype(np.float32)
        lm = LandmarkTargets.from_arrays(rng.uniform(10, 50, (1, 5, 2)), np.ones((1, 5)), lanes)
        dr.kernel_history()  # clear
        Energy(small, cam, LossWeights(land=0.3), freeze=False).value_and_grad(
            X, target, None, lm)
        return {k["hash"] for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT}

    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        a, b = kernels(64, 64), kernels(80, 56)
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert a and a == b
