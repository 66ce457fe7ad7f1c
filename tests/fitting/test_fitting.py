"""Fitting: landmark initialisation, the Gauss-Newton Jacobian, Opt, Adam, Refine, multi-image,
and the synthetic case generator, on small raster-rendered cases."""

import dataclasses

import numpy as np
import pytest

from mi_face.camera import Camera
from mi_face.data.synthetic import make_case
from mi_face.errors import ConfigError, LandmarkError
from mi_face.fitting import (
    FitSettings,
    GaussNewton,
    Observation,
    OptSettings,
    RefineSettings,
    fit,
    refine,
)
from mi_face.fitting.adam import adam
from mi_face.fitting.landmark_init import fit_landmarks
from mi_face.fitting.problem import opt_parts, part_names
from mi_face.integrators.point import code_tensor
from mi_face.losses import image_tensor
from mi_face.metrics import geometric_error

CAM = Camera.from_fov(96, 96, 25)


@pytest.fixture(scope="module")
def case(small):
    return make_case(small, CAM, np.random.default_rng(3), kind="raster")


def test_synthetic_case_is_consistent(small, case):
    assert case.image.shape == (96, 96, 3) and 0.1 < case.mask.mean() < 0.8
    assert np.all(np.isfinite(case.image))
    vis = case.confidence > 0
    assert vis.sum() > 40
    inside = (case.landmarks[vis] >= 0).all(1) & (case.landmarks[vis] < 96).all(1)
    assert inside.all()
    assert (case.noisy_landmarks - case.landmarks).std() == pytest.approx(2.0, rel=0.3)


def test_landmark_initialisation_recovers_pose_and_reduces_shape_error(small, case):
    f = fit_landmarks(small, CAM, case.landmarks, case.confidence)
    assert f.rms_px < 1.0
    assert np.abs(np.degrees(f.code.rotation - case.code.rotation)).max() < 6
    base = geometric_error(small, small.mean_shape, case.vertices)
    V = small.shape(f.code.alpha, f.code.delta)
    assert geometric_error(small, V, case.vertices) < 0.8 * base


def test_warm_landmark_fit_starts_from_the_given_code(small, case):
    """From a start near the truth (an encoder's prediction) the solve fits as well as the
    cold start from the mean face."""
    import copy

    cold = fit_landmarks(small, CAM, case.landmarks, case.confidence)
    start = copy.deepcopy(case.code)
    start.rotation = start.rotation + np.radians([3.0, -4.0, 2.0])
    start.alpha = 0.7 * start.alpha
    warm = fit_landmarks(small, CAM, case.landmarks, case.confidence, code=start, warm=True)
    assert warm.rms_px < max(1.0, 1.1 * cold.rms_px)
    V = small.shape(warm.code.alpha, warm.code.delta)
    assert geometric_error(small, V, case.vertices) < \
        1.1 * geometric_error(small, small.shape(cold.code.alpha, cold.code.delta), case.vertices)
    with pytest.raises(ValueError, match="warm start needs"):
        fit_landmarks(small, CAM, case.landmarks, case.confidence, warm=True)


def test_warm_landmark_fit_skips_the_pose_search(small, case, monkeypatch):
    import copy

    from mi_face.fitting import landmark_init

    def no_search(*a, **k):
        raise AssertionError("the warm start searched the pose")

    monkeypatch.setattr(landmark_init, "_pose_search", no_search)
    fit_landmarks(small, CAM, case.landmarks, case.confidence, code=copy.deepcopy(case.code),
                  warm=True)
    with pytest.raises(AssertionError, match="searched"):
        fit_landmarks(small, CAM, case.landmarks, case.confidence)


def test_a_warm_start_in_the_wrong_basin_falls_back_to_the_cold_fit(small, case, monkeypatch):
    import copy

    from mi_face.fitting import landmark_init

    searched = []
    real = landmark_init._pose_search
    monkeypatch.setattr(landmark_init, "_pose_search",
                        lambda *a, **k: searched.append(1) or real(*a, **k))
    cold = fit_landmarks(small, CAM, case.landmarks, case.confidence)
    bad = copy.deepcopy(case.code)
    bad.rotation = np.array([0.0, 0.0, np.pi])  # the face upside down
    f = fit_landmarks(small, CAM, case.landmarks, case.confidence, code=bad, warm=True)
    assert len(searched) == 2  # the cold fit, then the fallback of the warm one
    assert f.rms_px == pytest.approx(cold.rms_px, rel=1e-6)


@pytest.mark.parametrize("visibility,robust,foreshortening", [
    ("off", False, False), ("bounce", True, False), ("camera", True, True)])
def test_jacobian_is_consistent_with_the_energy_gradient(small, case, visibility, robust,
                                                         foreshortening):
    """2 J^T F of the IRLS sum of squares equals the AD gradient of the l2,1 energy at x
    (with the occlusion and the robust and foreshortening weights of x held constant in
    both)."""
    gn = GaussNewton(small, CAM, samples=None, visibility=visibility, robust=robust,
                     foreshortening=foreshortening)
    f = fit_landmarks(small, CAM, case.landmarks, case.confidence)
    obs = Observation(case.image, case.landmarks, case.confidence, f.vertices)
    lay = small.layout()
    x = lay.join(f.code)
    x[lay.slices()["gamma"]] = lay.join(case.code)[lay.slices()["gamma"]]
    target = image_tensor(case.image)
    lanes = gn.lanes(obs, x)
    occ = gn.occlusion(x, lanes)
    assert (occ is None) == (visibility == "off")
    lw = gn.lane_weights(x, target, lanes, occ)
    assert (lw is None) == (not robust)
    if robust and not foreshortening:
        assert 0 < lw.min() and lw.max() <= 1 and lw.min() < 0.9
    if foreshortening:  # the robust weights times the view cosine over its mean
        gn.foreshortening = False
        robust_only = gn.lane_weights(x, target, lanes, occ)
        gn.foreshortening = True
        r = gn.integ.render(code_tensor(lay, x), CAM, lanes.vertex_ids, occlusion=occ)
        P, n, vis = np.array(r.position).T, np.array(r.normal).T, np.array(r.visible)
        cos = np.maximum(-(P * n).sum(1) / np.linalg.norm(P, axis=1), 0)
        assert np.allclose(lw[0][vis], (robust_only[0] * cos / cos[vis].mean())[vis],
                           rtol=1e-4)
    F, J = gn.linearise(x, target, lanes, np.arange(lay.size), occlusion=occ,
                        lane_weights=lw)
    e, g = gn.energy.value_and_grad(x[None], target, lanes.vertex_ids, lanes.landmark_targets,
                                    occ, lw)
    assert np.allclose(2 * J.T @ F, g[0], rtol=1e-3, atol=1e-4 * np.abs(g).max())


@pytest.mark.parametrize("visibility", ["off", "shadows", "bounce"])
def test_jacobian_matches_finite_differences(small, case, visibility):
    """Columns of J against central differences of F with the IRLS weights (and the
    occlusion of x) held fixed."""
    gn = GaussNewton(small, CAM, samples=300, seed=1, visibility=visibility)
    obs = Observation(case.image)
    lay = small.layout()
    x = lay.join(case.code)
    target = image_tensor(case.image)
    lanes = gn.lanes(obs, x)
    occ = gn.occlusion(x, lanes)
    if occ is not None:  # the test must see shadows to check them
        assert (occ.correction[0][lanes.vertex_ids[0], 0, 0] < -0.01).sum() > 5
    s = lay.slices()
    free = np.array([s["alpha"].start, s["delta"].start, s["beta"].start, s["rotation"].start + 1,
                     s["translation"].start, s["gamma"].start + 2])
    F0, J = gn.linearise(x, target, lanes, free, occlusion=occ)
    scale = gn.last_scale  # the IRLS weights of x, held fixed at x +- h
    for j, k in enumerate(free):
        h = 1e-3 if s["rotation"].start <= k < s["rotation"].stop else 1e-2
        xp, xm = x.copy(), x.copy()
        xp[k] += h
        xm[k] -= h
        Fp, _ = gn.linearise(xp, target, lanes, free, irls_scale=scale, occlusion=occ)
        Fm, _ = gn.linearise(xm, target, lanes, free, irls_scale=scale, occlusion=occ)
        fd = (Fp - Fm) / (2 * h)
        cos = fd @ J[:, j] / (np.linalg.norm(fd) * np.linalg.norm(J[:, j]) + 1e-30)
        assert cos > 0.99, (k, cos)
        assert np.linalg.norm(fd) == pytest.approx(np.linalg.norm(J[:, j]), rel=0.05)


def test_the_smoothed_gradient_changes_only_the_image_gradient_in_the_geometric_columns(
        small, case):
    """With `gradient_target` the residuals are the image's and the light and albedo
    columns unchanged; the geometric columns equal the exact ones of the smoothed image
    (same IRLS scaling), and differ from the plain image's."""
    from mi_face.data.images import gaussian_blur

    gn = GaussNewton(small, CAM, samples=300, seed=1)
    lay, s = small.layout(), small.layout().slices()
    x = lay.join(case.code)
    target = image_tensor(case.image)
    smooth = image_tensor(gaussian_blur(case.image, 1.0))
    lanes = gn.lanes(Observation(case.image), x)
    free = np.arange(lay.size)
    F, J = gn.linearise(x, target, lanes, free)
    scale = gn.last_scale
    F_s, J_s = gn.linearise(x, target, lanes, free, gradient_target=smooth)
    _, J_exact_smooth = gn.linearise(x, smooth, lanes, free, irls_scale=scale)
    assert np.array_equal(F, F_s)
    linear = np.r_[s["beta"], s["gamma"]]
    assert np.array_equal(J[:, linear], J_s[:, linear])
    geo = np.r_[s["alpha"], s["rotation"], s["translation"]]
    assert np.allclose(J_s[:, geo], J_exact_smooth[:, geo], rtol=1e-5, atol=1e-7)
    assert not np.allclose(J_s[:, geo], J[:, geo], rtol=1e-2)


def test_the_gradient_image_is_smoothed_over_the_face_and_made_once(small, case, monkeypatch):
    from mi_face.data.images import gaussian_blur
    from mi_face.fitting import gauss_newton

    gn = GaussNewton(small, CAM, samples=300, gradient_sigma=1.0)
    x = small.layout().join(case.code)
    image = case.image.copy()
    image[:4, :4] = 5.0  # a corner far from the face: left as it is
    g = gn.gradient_image(image, x)
    out = np.array(g)[0]
    full = gaussian_blur(image, 1.0)
    assert np.allclose(out[case.mask], full[case.mask], atol=1e-6)
    assert np.array_equal(out[:2, :2], image[:2, :2])
    blurs = []  # the pose and the full stage share it: one blur per image object
    monkeypatch.setattr(gauss_newton, "gaussian_blur",
                        lambda *a: blurs.append(1) or gaussian_blur(*a))
    obs = Observation(image, case.landmarks, case.confidence.copy())
    gn.run(x, obs, 1, "pose")
    gn.run(x, obs, 1, "all")
    assert blurs == [1]
    gn.run(x, Observation(image.copy(), case.landmarks, case.confidence.copy()), 1, "pose")
    assert blurs == [1, 1]
    exact = GaussNewton(small, CAM, samples=300, gradient_sigma=0.0)
    assert np.array_equal(np.array(exact.gradient_image(image, x))[0], image)


def test_the_image_blur_is_a_normalised_gaussian():
    from mi_face.data.images import gaussian_blur

    img = np.zeros((21, 21, 3), np.float32)
    img[10, 10] = 1.0
    b = gaussian_blur(img, 1.5)
    assert b.sum() == pytest.approx(3.0, rel=1e-5)  # the weights sum to one
    assert np.allclose(b[..., 0], b[..., 0].T) and b[10, 10, 0] == b.max()
    r = np.arange(21) - 10
    var = (b[..., 0].sum(0) * r ** 2).sum()
    assert var == pytest.approx(1.5 ** 2, rel=0.02)
    flat = np.full((8, 9, 3), 0.25, np.float32)  # the edges are extended, not darkened
    assert np.allclose(gaussian_blur(flat, 2.0), 0.25)
    assert np.array_equal(gaussian_blur(img, 0), img)
    with pytest.raises(ConfigError, match="gradient"):
        OptSettings(gradient_sigma_px=-1)


def test_opt_reduces_the_energy_and_keeps_the_geometry(small, case):
    settings = FitSettings(stages=("landmarks", "opt")).with_opt(samples=800)
    r = fit(small, CAM, [Observation(case.image, case.landmarks, case.confidence.copy())],
            settings, progress=lambda m: None)
    energies = r.log[1]["energies"]
    assert energies[-1] < 0.5 * energies[0]
    lm = r.snapshots["landmarks"][1][0]
    assert geometric_error(small, r.vertices[0], case.vertices) < \
        1.25 * geometric_error(small, lm, case.vertices)


def test_adam_variant_reduces_the_energy(small, case):
    f = fit_landmarks(small, CAM, case.landmarks, case.confidence)
    obs = Observation(case.image, case.landmarks, case.confidence, f.vertices)
    r = adam(small, CAM, small.layout().join(f.code), obs, iterations=60, samples=800)
    assert np.mean(r.energies[-5:]) < 0.5 * np.mean(r.energies[:3])


def test_refine_lowers_its_energy_with_small_displacements(small, case):
    x = small.layout().join(case.code)
    r = refine(small, CAM, x, case.image, RefineSettings(iterations=30))
    assert r.energies[-1] < r.energies[0]
    assert 0 < np.abs(r.displacement).max() < 5.0
    face = small.regions["face"]
    assert np.all(r.displacement[~face] == 0)


def test_multi_image_fit_shares_identity_and_albedo(small, two_image_fit):
    settings = FitSettings(stages=("landmarks", "opt")).with_opt(iterations=2, samples=500)
    r = two_image_fit(CAM, settings, kind="raster")
    s = small.layout().slices()
    assert np.allclose(r.x[0, s["alpha"]], r.x[1, s["alpha"]])
    assert np.allclose(r.x[0, s["beta"]], r.x[1, s["beta"]])
    assert not np.allclose(r.x[0, s["rotation"]], r.x[1, s["rotation"]])


def test_bad_settings_and_landmarks_are_refused(small, case):
    with pytest.raises(ConfigError, match="unknown stage"):
        FitSettings(stages=("landmarks", "optt"))
    with pytest.raises(ConfigError, match="visibility must be one of"):
        OptSettings(visibility="shadow")
    with pytest.raises(LandmarkError, match="needs landmarks"):
        fit(small, CAM, [Observation(case.image)], FitSettings(), progress=lambda m: None)
    far = case.landmarks + 5000.0
    with pytest.raises(LandmarkError, match="lie far outside the 96x96 image"):
        fit(small, CAM, [Observation(case.image, far, case.confidence.copy())],
            dataclasses.replace(FitSettings(), stages=("landmarks", "opt")),
            progress=lambda m: None)


def _spy(monkeypatch, name, factor=1.0):
    """Wrap the term mi_face.losses.<name>: count its calls and scale its value."""
    from mi_face import losses

    calls = []
    original = getattr(losses, name)

    def wrapped(*args, **kwargs):
        calls.append(1)
        return factor * original(*args, **kwargs)

    monkeypatch.setattr(losses, name, wrapped)
    return calls


def test_one_energy_definition_reaches_every_caller(small, case, monkeypatch):
    """A change to one term of `losses` (here: the photometric term, doubled) is seen by Opt,
    Adam, Refine and the dr.wrap decoder: they all evaluate `losses.energy`."""
    import torch

    from mi_face.nets.decoder import MoFADecoder

    lay = small.layout()
    f = fit_landmarks(small, CAM, case.landmarks, case.confidence)
    obs = Observation(case.image, case.landmarks, case.confidence, f.vertices)
    x = lay.join(f.code)
    x[lay.slices()["gamma"]] = lay.join(case.code)[lay.slices()["gamma"]]
    target = image_tensor(case.image)
    codes = torch.tensor(x[None], dtype=torch.float32)
    images = torch.tensor(case.image[None], dtype=torch.float32)

    def energies():
        gn = GaussNewton(small, CAM, samples=None)
        return {"opt": gn.energy_of(x, target, gn.lanes(obs, x)),
                "adam": adam(small, CAM, x, obs, iterations=1, samples=None).energies[0],
                "refine": refine(small, CAM, x, case.image,
                                 RefineSettings(iterations=1)).energies[0],
                "decoder": float(MoFADecoder(small, CAM)(codes, images)[0])}

    before = energies()
    calls = _spy(monkeypatch, "photometric", factor=2.0)
    after = energies()
    assert len(calls) >= 4
    for name in before:
        assert after[name] > before[name] * 1.05, name


@pytest.mark.parametrize("term", ["color_residuals", "landmark_residuals"])
def test_gauss_newton_steps_where_the_terms_definition_says(small, case, monkeypatch, term):
    """Gauss-Newton reads each term's rows from its one definition in `losses`: a change to
    that definition (here the residual doubled) changes the direction of Opt's step, not only
    the energy its acceptance test evaluates (issue 43)."""
    lay = small.layout()
    f = fit_landmarks(small, CAM, case.landmarks, case.confidence)
    obs = Observation(case.image, case.landmarks, case.confidence, f.vertices)
    x = lay.join(f.code)
    target = image_tensor(case.image)
    free = np.arange(lay.size)

    def step():
        gn = GaussNewton(small, CAM, samples=300, seed=2)
        lanes = gn.lanes(obs, x)
        F, J = gn.linearise(x, target, lanes, free)
        A = J.T @ J
        return -np.linalg.solve(A + 1e-3 * np.diag(np.diag(A) + 1e-12), J.T @ F)

    before = step()
    calls = _spy(monkeypatch, term, factor=2.0)
    after = step()
    assert calls
    cos = before @ after / (np.linalg.norm(before) * np.linalg.norm(after))
    assert cos < 0.999, cos


def test_opt_without_the_landmark_stage_uses_the_landmarks(small, case, monkeypatch):
    """`fit --stages opt` (e.g. from an encoder's start) keeps the landmark term: the model's
    landmark vertices with the contour slid at the start pose; the caller's observation is
    not modified."""
    calls = _spy(monkeypatch, "landmarks")
    lay = small.layout()
    start = lay.join(case.code)
    start[lay.slices()["rotation"]] += np.radians([4.0, -6.0, 3.0])
    start[lay.slices()["alpha"]] = 0.0
    obs = Observation(case.image, case.landmarks, case.confidence.copy())
    settings = FitSettings(stages=("opt",)).with_opt(iterations=3, samples=800)
    r = fit(small, CAM, [obs], settings, init=start[None], progress=lambda m: None)
    assert calls, "Opt evaluated no landmark term"
    assert obs.landmark_vertices is None
    lv = r.landmark_vertices[0]
    assert lv is not None and np.all(lv[case.confidence > 0] >= 0)
    # the landmarks pull the start's pose error out, as they do after the landmark stage
    from mi_face.metrics import landmark_error

    x, V = r.x[0], r.vertices[0]
    V0 = small.shape(np.zeros(small.n_id), lay.split(start).delta)
    e0 = landmark_error(small, CAM, start, V0, case.landmarks, case.confidence)
    assert landmark_error(small, CAM, x, V, case.landmarks, case.confidence) < 0.7 * e0


def test_robust_weights_take_the_pull_of_an_outlier_away():
    """A lane far beyond the residuals' scale keeps a small weight, typical lanes nearly 1."""
    from mi_face.fitting.robust import GAMMA3_MEDIAN, residual_scale, robust_lane_weights

    rng = np.random.default_rng(0)
    r = rng.laplace(0, 0.01, (2000, 3))
    r[0] = 1.0  # an eye, a highlight
    vis = np.ones(2000, bool)
    w = robust_lane_weights(r, vis)
    assert w[0] < 0.05 and np.median(w[1:]) > 0.85
    b = residual_scale(r, vis)
    assert b == pytest.approx(np.median(np.linalg.norm(r, axis=1)) / GAMMA3_MEDIAN)
    assert np.all(robust_lane_weights(r[:5], vis[:5]) == 1)  # too few lanes: unweighted


def test_opt_with_visibility_and_robust_weights_keeps_the_geometry(small, case):
    """The default Opt (shadows, robust weights) lowers its energy from the landmark fit."""
    r = fit(small, CAM, [Observation(case.image, case.landmarks, case.confidence.copy())],
            FitSettings(stages=("landmarks", "opt")).with_opt(visibility="shadows",
                                                             robust=True),
            progress=lambda m: None)
    energies = r.log[1]["energies"]
    assert energies[-1] < energies[0]
    lm, opt = r.snapshots["landmarks"][1][0], r.snapshots["opt"][1][0]
    assert geometric_error(small, opt, case.vertices) < \
        1.2 * geometric_error(small, lm, case.vertices)


def test_opt_parts_choose_what_opt_changes(small, case):
    """`opt_parts` without identity and expression keeps the landmark stage's shape exactly
    and still fits pose, light and albedo; unknown names are refused."""
    lay = small.layout()
    s = lay.slices()
    obs = [Observation(case.image, case.landmarks, case.confidence.copy())]
    keep = FitSettings(stages=("landmarks", "opt")).with_opt(
        samples=500, iterations=2, parts=("albedo", "pose", "light"))
    assert keep.opt.parts == ("beta", "rotation", "translation", "gamma")
    r = fit(small, CAM, obs, keep, progress=lambda m: None)
    lm, opt = r.snapshots["landmarks"][0][0], r.snapshots["opt"][0][0]
    for part in ("alpha", "delta"):
        assert np.array_equal(lm[s[part]], opt[s[part]]), part
    assert not np.allclose(lm[s["beta"]], opt[s["beta"]])
    # the default keeps the landmark stage's shape (measured on real faces, docs/fitting.md)
    assert OptSettings().parts == keep.opt.parts
    assert part_names(OptSettings().parts) == ("albedo", "pose", "light")
    assert part_names(opt_parts(("identity", "expression"))) == ("identity", "expression")
    with pytest.raises(ConfigError, match="unknown Opt part"):
        OptSettings(parts=("nose",))
    with pytest.raises(ConfigError, match="at least one part"):
        OptSettings(parts=())


def test_albedo_detail_explains_colour_the_albedo_modes_cannot(small):
    """With skin-colour detail harmonics Opt fits an image with blotchy skin closer in colour
    (the harmonics take up what the albedo modes cannot), the code keeps the model's layout
    while the fit's albedo keeps the detail, and a bad count is refused."""
    from mi_face.fitting import Fitter

    case = make_case(small, CAM, np.random.default_rng(5), kind="raster", appearance="detailed",
                     detail_kinds=("blotches", "redness"))
    obs = [Observation(case.image, case.landmarks, case.confidence.copy())]
    fitter = Fitter(small, CAM)
    assert fitter.opt_model(12).n_alb == small.n_alb + 24
    residual = {}
    for k in (0, 12):
        settings = FitSettings(stages=("landmarks", "opt")).with_opt(albedo_detail=k)
        r = fitter.fit(obs, settings, progress=lambda m: None)
        assert r.x.shape == (1, small.layout().size)
        # The fit's albedo (what its meshes and renders show) is the code's plus the detail.
        code_albedo = small.albedo(small.layout().split(r.x[0]).beta)
        assert np.allclose(r.albedo[0], code_albedo) == (k == 0)
        assert r.snapshots["opt"][2][0] is r.albedo[0]
        energies = r.log[1]["energies"]
        assert energies[-1] < energies[0]
        residual[k] = energies[-1]
    assert residual[12] < residual[0]
    with pytest.raises(ConfigError, match="albedo detail"):
        OptSettings(albedo_detail=-1)


def test_least_squares_in_box_reaches_the_constrained_minimum():
    """The landmark stage's bounded Levenberg-Marquardt against scipy on a linear problem
    with active bounds (lsq_linear) and on a nonlinear one without bounds."""
    from scipy.optimize import least_squares, lsq_linear

    from mi_face.fitting.landmark_init import least_squares_in_box

    rng = np.random.default_rng(0)
    A, b = rng.standard_normal((40, 12)), rng.standard_normal(40) * 3
    lo, hi = np.full(12, -0.2), np.full(12, 0.3)
    p = least_squares_in_box(lambda q: A @ q - b, lambda q: A, np.zeros(12), lo, hi,
                             iterations=200)
    ref = lsq_linear(A, b, bounds=(lo, hi)).x
    assert ((ref <= lo + 1e-9) | (ref >= hi - 1e-9)).sum() >= 3  # the bounds are active
    assert np.allclose(p, ref, atol=1e-5)
    assert np.all(p >= lo) and np.all(p <= hi)
    # every variable pressed against its bound
    p = least_squares_in_box(lambda q: q - 10.0, lambda q: np.eye(12), np.zeros(12), lo, hi)
    assert np.allclose(p, hi)

    t = np.linspace(0, 3, 30)
    y = 2.0 * np.exp(-1.3 * t) + 0.5

    def fun(q):
        return q[0] * np.exp(-q[1] * t) + q[2] - y

    def jac(q):
        e = np.exp(-q[1] * t)
        return np.stack([e, -q[0] * t * e, np.ones_like(t)], 1)

    inf = np.full(3, np.inf)
    p = least_squares_in_box(fun, jac, np.array([1.0, 0.5, 0.0]), -inf, inf)
    assert np.allclose(p, least_squares(fun, [1.0, 0.5, 0.0], jac=jac).x, atol=1e-6)
    assert np.allclose(p, [2.0, 1.3, 0.5], atol=1e-6)


def test_opt_weighs_the_68_by_the_noise_the_landmark_stage_assumed(small, case, monkeypatch):
    """A landmark of noise sigma enters Opt's landmark term with confidence (2 / sigma)^2,
    and the pipeline hands Opt the noise of FitSettings.sigma_px (`--landmark-noise`)."""
    from mi_face.fitting import gauss_newton
    from mi_face.fitting.problem import OPT_WEIGHTS, landmark_lanes_args

    obs = Observation(case.image, case.landmarks, case.confidence)
    x = small.layout().join(case.code)
    _, _, c2 = landmark_lanes_args(small, obs, OPT_WEIGHTS, CAM, x)
    _, _, c4 = landmark_lanes_args(small, dataclasses.replace(obs, sigma_px=4.0), OPT_WEIGHTS,
                                   CAM, x)
    assert np.allclose(c4, c2 / 4) and c2.max() > 0
    seen = []
    real = gauss_newton.landmark_lanes_args
    monkeypatch.setattr(gauss_newton, "landmark_lanes_args",
                        lambda m, o, *a: seen.append(o.sigma_px) or real(m, o, *a))
    fit(small, CAM, [obs], FitSettings(sigma_px=3.0).with_opt(pose_iterations=1, iterations=1,
                                                      samples=300), progress=lambda m: None)
    assert seen and set(seen) == {3.0}
    assert obs.sigma_px == 2.0  # the caller's observation is left as it was


def test_a_photo_framed_wider_gives_the_same_energy(small, case):
    """The same face in a photo twice as wide (the same focal length, the image padded
    around it): Opt's energy and its Jacobian are the same, so is the landmark term's unit
    (the face's frame, `landmark_frame_px`), and it scales with the face's size in pixels."""
    from mi_face.fitting.problem import landmark_frame_px

    lay = small.layout()
    f = fit_landmarks(small, CAM, case.landmarks, case.confidence)
    x = lay.join(f.code)
    wide = Camera(2 * CAM.width, 2 * CAM.height, CAM.fx, CAM.fy, CAM.cx + CAM.width / 2,
                  CAM.cy + CAM.height / 2)
    image = np.zeros((wide.height, wide.width, 3), np.float32)
    h, w = CAM.height // 2, CAM.width // 2
    image[h:h + CAM.height, w:w + CAM.width] = case.image
    shift = np.array([w, h], np.float64)
    out = []
    for cam, img, pts in ((CAM, case.image, case.landmarks),
                          (wide, image, case.landmarks + shift)):
        gn = GaussNewton(small, cam, samples=300, seed=2)
        obs = Observation(img, pts, case.confidence, f.vertices)
        lanes = gn.lanes(obs, x)
        F, J = gn.linearise(x, image_tensor(img), lanes, np.arange(lay.size))
        out.append((gn.energy_of(x, image_tensor(img), lanes), F, J,
                    landmark_frame_px(small, cam, x, f.vertices)))
    (e1, F1, J1, u1), (e2, F2, J2, u2) = out
    assert e2 == pytest.approx(e1, rel=1e-5) and e1 > 0
    # float32 pixel positions 48 px further out round differently (measured: 1.3e-5 of the
    # largest entry)
    assert np.allclose(F2, F1, rtol=1e-4, atol=1e-4 * np.abs(F1).max())
    assert np.allclose(J2, J1, rtol=1e-3, atol=1e-4 * np.abs(J1).max())
    assert u1 == u2 > 0
    # a face twice as large in pixels (twice the focal length) has a frame twice as wide
    near = Camera(CAM.width, CAM.height, 2 * CAM.fx, 2 * CAM.fy, CAM.cx, CAM.cy)
    assert landmark_frame_px(small, near, x, f.vertices) == pytest.approx(2 * u1)


_IMPORTS_OF_A_FIT = """
import sys
import numpy as np
from mi_face.camera import Camera
from mi_face.data.synthetic import make_case
from mi_face.fitting import FitSettings, Observation, fit
from mi_face.model.importers import load_model
small = load_model("builtin").truncated(8, 6, 4)
cam = Camera.from_fov(64, 64, 25)
case = make_case(small, cam, np.random.default_rng(0), kind="raster")
fit(small, cam, [Observation(case.image, case.landmarks, case.confidence)],
    FitSettings().with_opt(pose_iterations=1, iterations=1, samples=200), progress=lambda m: None)
print("IMPORTED:" + ",".join(m for m in ("torch", "trimesh", "scipy.optimize", "scipy.linalg")
                             if m in sys.modules))
"""


def test_a_fit_imports_only_what_it_needs():
    """The landmark stage and Opt run without torch, trimesh or scipy's optimiser and dense
    linear algebra: their imports cost a cold `mi-face fit` about 5 s
    (docs/notes/fitting-log.md)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    r = subprocess.run([sys.executable, "-c", _IMPORTS_OF_A_FIT], capture_output=True,
                       text=True, cwd=root, timeout=300,
                       env={**os.environ, "PYTHONPATH": str(root)})
    assert r.returncode == 0, r.stderr[-2000:]
    imported = [line for line in r.stdout.splitlines() if line.startswith("IMPORTED:")]
    assert imported == ["IMPORTED:"], r.stdout
