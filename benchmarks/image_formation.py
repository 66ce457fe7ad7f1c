"""Benchmark of the image formation: decoder + loss, raster and path tracing.

    python benchmarks/image_formation.py [--quick] [-o benchmarks/results/image_formation.json]

Models of about 9.4k (ICT face area), 27k (ICT head) and 53k (BFM) vertices with random
bases of MoFA's sizes (80 identity, 64 expression, 80 albedo modes) on a grid mesh. For each,
batch 1 and 8, all vertices and 2000 sampled per image, it times in the same run:

- mi_face: the Dr.Jit point integrator + MoFA loss (photometric l2,1 with bilinear sampling of
  a 240x240 target + regulariser), forward and forward + backward (gradient w.r.t. the code),
  through composable AD (render + loss + dr.backward) and through the fused
  `mi_face.energy.Energy` that fitting and training use;
- torch: the same decoder + loss written in plain PyTorch (autograd);
- floor: the bases' matrix products alone in BLAS (float32, the faster of numpy's OpenBLAS and
  torch): forward one pass over the bases, forward + backward two; memory bandwidth bounds
  any decoder from below;

then the raster reference (240^2, 512^2) and Mitsuba's path tracer (256^2 at 64 spp).
Medians of repeated runs; the table prints ratios, which are stable on noisy machines.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from mi_face.backend import dr, mi
from mi_face.camera import Camera
from mi_face.energy import Energy
from mi_face.fileio import atomic_write_text
from mi_face.integrators.device_model import DeviceModel
from mi_face.integrators.point import PointIntegrator, code_tensor, sample_vertices
from mi_face.losses import LossWeights, image_tensor, total
from mi_face.model.face_model import FaceModel
from mi_face.nets.threads import configure as configure_torch_threads
from mi_face.nets.torch_decoder import TorchDecoder

SIZES = {"9.4k": (97, 97), "27k": (163, 164), "53k": (231, 231)}
MODES = (80, 64, 80)
CAMERA = Camera.from_fov(240, 240, 25)


def grid_model(rows: int, cols: int, seed: int = 0) -> FaceModel:
    """A curved face-sized grid (150 mm wide, facing +z) with random smooth-ish bases."""
    rng = np.random.default_rng(seed)
    th, ph = np.linspace(-1.1, 1.1, cols), np.linspace(-1.0, 1.0, rows)
    T, P = np.meshgrid(th, ph)
    r = 80.0
    V = np.stack([r * np.sin(T) * np.cos(P), r * np.sin(P) * 1.2,
                  r * np.cos(T) * np.cos(P)], -1)[::-1].reshape(-1, 3)
    idx = np.arange(rows * cols).reshape(rows, cols)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    F = np.concatenate([np.stack([a, d, c], -1).reshape(-1, 3),
                        np.stack([a, c, b], -1).reshape(-1, 3)])
    n = len(V)
    k_id, k_exp, k_alb = MODES

    def basis(k, scale):
        return (rng.normal(size=(k, n, 3)) * scale / np.sqrt(n)).astype(np.float32)

    return FaceModel(
        name=f"grid {n}", mean_shape=V, id_basis=basis(k_id, 300.0),
        exp_basis=basis(k_exp, 200.0), albedo_mean=np.full((n, 3), 0.5),
        albedo_basis=basis(k_alb, 10.0), triangles=F, landmarks=np.full(68, -1),
        id_sigma=np.ones(k_id), exp_sigma=np.ones(k_exp), albedo_sigma=np.ones(k_alb))


def median_ms(fn, repeat: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


# -- mi_face (Dr.Jit) ---------------------------------------------------------------------------
def drjit_case(model, integ, B, samples, target, rng):
    layout = model.layout()
    X = np.stack([layout.join(layout.default()) for _ in range(B)]).astype(np.float32)
    X[:, : sum(MODES[:2])] = rng.normal(size=(B, sum(MODES[:2]))) * 0.5
    X[:, layout.slices()["gamma"].start] = 3.0

    def ids():
        return None if samples is None else sample_vertices(
            np.arange(model.n_vertices), B, samples, rng)

    def forward():
        x = code_tensor(layout, X)
        e = total(integ.render(x, CAMERA, ids()), x, layout, target, LossWeights())
        dr.eval(e)
        dr.sync_thread()

    def backward():
        x = code_tensor(layout, X, requires_grad=True)
        e = total(integ.render(x, CAMERA, ids()), x, layout, target, LossWeights())
        dr.backward(e)
        g = dr.grad(x)
        dr.eval(g)
        dr.sync_thread()

    return forward, backward


def fused_case(model, energy, B, samples, target, rng):
    layout = model.layout()
    X = np.stack([layout.join(layout.default()) for _ in range(B)]).astype(np.float32)
    X[:, : sum(MODES[:2])] = rng.normal(size=(B, sum(MODES[:2]))) * 0.5
    X[:, layout.slices()["gamma"].start] = 3.0

    def backward():
        ids = None if samples is None else sample_vertices(
            np.arange(model.n_vertices), B, samples, rng)
        energy.value_and_grad(X, target, ids)

    return backward


def torch_case(model, dec, B, samples, target_np, rng):
    import torch

    layout = model.layout()
    X = np.stack([layout.join(layout.default()) for _ in range(B)]).astype(np.float32)
    X[:, : sum(MODES[:2])] = rng.normal(size=(B, sum(MODES[:2]))) * 0.5
    X[:, layout.slices()["gamma"].start] = 3.0
    target = torch.from_numpy(np.ascontiguousarray(target_np.transpose(0, 3, 1, 2)))

    def ids():
        return None if samples is None else sample_vertices(
            np.arange(model.n_vertices), B, samples, rng)

    def forward():
        with torch.no_grad():
            dec.loss(torch.from_numpy(X), target, ids())

    def backward():
        x = torch.from_numpy(X).requires_grad_(True)
        dec.loss(x, target, ids()).backward()

    return forward, backward


def floor_case(model, B, lib: str):
    """BLAS alone: X E (+ X_r E_r) forward, plus G E^T (+ G_r E_r^T) backward."""
    import torch

    n = model.n_vertices
    E = np.ascontiguousarray(np.concatenate([model.id_basis, model.exp_basis]).reshape(-1, 3 * n))
    Er = np.ascontiguousarray(model.albedo_basis.reshape(-1, 3 * n))
    X = np.ones((B, E.shape[0]), np.float32)
    Xr = np.ones((B, Er.shape[0]), np.float32)
    G = np.ones((B, 3 * n), np.float32)
    if lib == "torch":
        E, Er, X, Xr, G = (torch.from_numpy(a.copy()) for a in (E, Er, X, Xr, G))

    def forward():
        X @ E
        Xr @ Er

    def backward():
        forward()
        G @ E.T
        G @ Er.T

    return forward, backward


def raster_case(model, size):
    from mi_face.integrators.raster import RasterIntegrator

    integ = RasterIntegrator(model)
    cam = Camera.from_fov(size, size, 25)
    layout = model.layout()
    x0 = layout.join(layout.default())
    x0[layout.slices()["gamma"].start] = 3.0

    def forward():
        out = integ.render(code_tensor(layout, x0), cam)
        dr.eval(out.image)
        dr.sync_thread()

    def backward():
        x = code_tensor(layout, x0, requires_grad=True)
        out = integ.render(x, cam)
        dr.backward(dr.sum(out.image.array))
        dr.eval(dr.grad(x))
        dr.sync_thread()

    return forward, backward


def path_case(model, spp):
    from mi_face.integrators import path

    code = model.layout().default()
    code.gamma[:, 0] = 3.0
    scene = mi.load_dict(path.face_scene(model, code, Camera.from_fov(256, 256, 25), spp=spp))

    def forward():
        img = mi.render(scene, spp=spp)
        dr.eval(img)
        dr.sync_thread()

    return forward


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="only the 9.4k model, few repeats")
    ap.add_argument("-o", "--output", type=Path,
                    default=Path("benchmarks/results/image_formation.json"))
    args = ap.parse_args()
    threads = configure_torch_threads()
    repeat = 5 if args.quick else 20
    sizes = {"9.4k": SIZES["9.4k"]} if args.quick else SIZES
    rng = np.random.default_rng(0)
    target_np = rng.uniform(0, 1, (8, 240, 240, 3)).astype(np.float32)
    rows, render_rows = [], []
    for label, (r_, c_) in sizes.items():
        model = grid_model(r_, c_)
        integ = PointIntegrator(model, DeviceModel(model))
        energy = Energy(model, CAMERA, device_model=integ.dm)
        dec = TorchDecoder(model, CAMERA)
        for B in (1, 8):
            target = image_tensor(target_np[:B])
            floors = [[median_ms(f, repeat) for f in floor_case(model, B, lib)]
                      for lib in ("numpy", "torch")]
            floor_f, floor_b = min(f[0] for f in floors), min(f[1] for f in floors)
            for samples in (None, 2000):
                dj = [median_ms(f, repeat) for f in drjit_case(model, integ, B, samples,
                                                              target, rng)]
                fused = median_ms(fused_case(model, energy, B, samples, target, rng), repeat)
                th = [median_ms(f, repeat) for f in torch_case(model, dec, B, samples,
                                                              target_np[:B], rng)]
                row = {"model": label, "vertices": model.n_vertices, "batch": B,
                       "samples": samples or "all", "mi_face_fwd_ms": dj[0],
                       "mi_face_ad_fwd_bwd_ms": dj[1], "mi_face_fused_fwd_bwd_ms": fused,
                       "torch_fwd_ms": th[0], "torch_fwd_bwd_ms": th[1],
                       "floor_fwd_ms": floor_f, "floor_fwd_bwd_ms": floor_b}
                row["per_image_fwd_bwd_ms"] = fused / B
                row["vs_floor_fwd_bwd"] = fused / floor_b
                row["torch_over_mi_face_fwd_bwd"] = th[1] / fused
                rows.append(row)
                print(_row_line(row), flush=True)
        for size in (240, 512):
            f, b = (median_ms(fn, max(3, repeat // 4)) for fn in raster_case(model, size))
            render_rows.append({"model": label, "kind": f"raster {size}^2", "fwd_ms": f,
                                "fwd_bwd_ms": b})
            print(f"  raster {size}^2 {label}: {f:.1f} ms forward, {b:.1f} ms fwd+bwd",
                  flush=True)
        t = median_ms(path_case(model, 64), 3, warmup=1)
        render_rows.append({"model": label, "kind": "path 256^2 64 spp", "fwd_ms": t,
                            "fwd_bwd_ms": None})
        print(f"  path 256^2 64 spp {label}: {t:.0f} ms", flush=True)

    result = {"machine": {"platform": platform.platform(), "processor": platform.processor(),
                          "drjit_threads": dr.thread_count(), "torch_threads": threads,
                          "variant": mi.variant()},
              "camera": "240x240", "modes": MODES, "repeat": repeat, "decoder": rows,
              "renderers": render_rows}
    args.output.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.output, json.dumps(result, indent=1))
    print("\n" + table(result))
    print(f"\nwrote {args.output}")
    return 0


def _row_line(r: dict) -> str:
    return (f"  {r['model']:>5} B={r['batch']} samples={r['samples']!s:>4}: mi_face "
            f"{r['mi_face_fwd_ms']:.2f}/{r['mi_face_ad_fwd_bwd_ms']:.2f}/"
            f"{r['mi_face_fused_fwd_bwd_ms']:.2f} ms, torch "
            f"{r['torch_fwd_ms']:.2f}/{r['torch_fwd_bwd_ms']:.2f} ms, floor "
            f"{r['floor_fwd_ms']:.2f}/{r['floor_fwd_bwd_ms']:.2f} ms")


def table(result: dict) -> str:
    lines = ["| model | B | vertices/image | mi_face fwd | fwd+bwd (AD) | fwd+bwd (fused) | "
             "per image | BLAS floor fwd+bwd | fused / floor | torch fwd+bwd | torch / fused |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in result["decoder"]:
        lines.append(f"| {r['model']} | {r['batch']} | {r['samples']} | "
                     f"{r['mi_face_fwd_ms']:.2f} ms | {r['mi_face_ad_fwd_bwd_ms']:.2f} ms | "
                     f"{r['mi_face_fused_fwd_bwd_ms']:.2f} ms | "
                     f"{r['per_image_fwd_bwd_ms']:.2f} ms | {r['floor_fwd_bwd_ms']:.2f} ms | "
                     f"{r['vs_floor_fwd_bwd']:.2f}x | {r['torch_fwd_bwd_ms']:.2f} ms | "
                     f"{r['torch_over_mi_face_fwd_bwd']:.1f}x |")
    lines += ["", "| model | renderer | forward | forward + backward |", "|---|---|---|---|"]
    for r in result["renderers"]:
        b = "-" if r["fwd_bwd_ms"] is None else f"{r['fwd_bwd_ms']:.1f} ms"
        lines.append(f"| {r['model']} | {r['kind']} | {r['fwd_ms']:.1f} ms | {b} |")
    return "\n".join(lines)


if __name__ == "__main__":
    from mi_face.cli import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, Path(__file__).name))
