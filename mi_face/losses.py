"""The terms of the MoFA energy (thesis eq. 4.7-4.11) and of Refine (eq. 4.19-4.22) on
point-integrator outputs, in Dr.Jit, and `energy`: the one weighted sum that every caller
(Opt, Adam, Refine, the dr.wrap decoder, the mesh-AE fit) evaluates.

    E = w_photo E_photo + w_reg E_reg + w_land E_land (+ w_grad E_grad + w_lap E_lap)

- E_photo (eq. 4.8, 4.13): mean over visible (sampled) vertices of the robust l2,1 residual
  ||I(u_i) - c_i||_2 with bilinear sampling of the target image at the projected position;
  the norm is smoothed as sqrt(r^2 + eps^2) so it is differentiable at 0. Each image of a
  batch is averaged over its own visible vertices; an image with none contributes 0 (no NaN).
- E_photo^img (`photometric_image`): the same l2,1 residual over the pixels of a rendered
  image (the path-traced stage), summed with the prior and the landmark term by
  `image_energy`.
- E_land (eq. 4.9): sum_j c_j ||u_kj - s_j||^2 with confidences c_j; positions are measured
  in units of the image width so the thesis weights apply at any resolution (of images
  framed as the training corpora are; a fit of a photo turns the confidences into units of
  the face's frame instead, `fitting.problem.landmark_lanes_args`).
- E_reg (eq. 4.10): sum alpha^2 + w_beta sum beta^2 + w_delta sum delta^2.
- E_grad, E_lap (eq. 4.21-4.22): Refine's gradient alignment over mesh edges and the
  Laplacian of its per-vertex displacements.
- The multi-level model (eq. 5.6-5.15, `multilevel_energy`): both levels' photometric terms
  and the correctives' smoothness, stabilisation, local reflectance sparsity and global skin
  reflectance constancy (`CorrectiveWeights`).
- `irls_weights` (eq. 4.11): 1 / ||r_i(x_old)||, turning E_photo into a sum of squares for
  Gauss-Newton (whose residual rows, `fitting.gauss_newton`, are this energy's square root).

A new term is a function here, a weight in `LossWeights` and one line in `energy`.
Images are (B, H, W, 3) linear RGB tensors; pixel (i, j) has its centre at (j + .5, i + .5).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .backend import device_array, dr, mi
from .code import CodeLayout
from .integrators.point import PointRender


@dataclass(frozen=True)
class LossWeights:
    """The weight of every term of `energy`. Defaults: MoFA training (thesis ch. 4.5: w_photo
    1.92, w_reg 2.9e-5, w_beta 1.7e-3, w_delta 0.8); Opt's are `fitting.OPT_WEIGHTS`, Refine's
    `fitting.refine.REFINE_WEIGHTS`. Refine's two terms are off (0) unless asked for."""

    photo: float = 1.92
    land: float = 1.0
    reg: float = 2.9e-5
    beta: float = 1.7e-3
    delta: float = 0.8
    eps: float = 1e-4  # smoothing of the l2 norm at zero
    grad: float = 0.0  # Refine's gradient alignment (eq. 4.21)
    lap: float = 0.0  # Refine's displacement Laplacian, per mm^2 (eq. 4.22)


@dataclass(frozen=True)
class LandmarkTargets:
    """Where the landmark term looks: `lanes` (B * J,) are the render's lanes that hold the
    landmark vertices, `uv` their target positions (px) and `confidence` their weights
    (0 drops one); J = `per_image` landmarks per image. Built by `energy.LaneSampler`."""

    lanes: mi.UInt32
    uv: mi.Point2f
    confidence: mi.Float
    per_image: int

    @classmethod
    def from_arrays(cls, uv: np.ndarray, confidence: np.ndarray,
                    lanes: np.ndarray) -> LandmarkTargets:
        """From numpy uv (B, J, 2) px, confidence (B, J) and lanes (B, J)."""
        lanes = np.asarray(lanes)
        uv = np.asarray(uv, np.float32).reshape(-1, 2)
        return cls(device_array(mi.UInt32, lanes), mi.Point2f(
            device_array(mi.Float, uv[:, 0]), device_array(mi.Float, uv[:, 1])),
            device_array(mi.Float, confidence), lanes.shape[-1])

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(uv (B, J, 2), confidence (B, J), lanes (B, J)) as numpy."""
        J = self.per_image
        return (np.array(self.uv).T.reshape(-1, J, 2), np.array(self.confidence).reshape(-1, J),
                np.array(self.lanes).astype(np.int64).reshape(-1, J))


@dataclass(frozen=True)
class SurfaceTerms:
    """Refine's unknowns for its two terms: per-vertex displacements (N,) and the mesh edges
    (i, j) of the face area that the gradient alignment and the Laplacian run over."""

    displacement: mi.Vector3f
    edges: tuple[mi.UInt32, mi.UInt32]


def image_tensor(images: np.ndarray) -> mi.TensorXf:
    """(B, H, W, 3) or (H, W, 3) float image(s) -> Dr.Jit tensor (B, H, W, 3)."""
    img = np.asarray(images, dtype=np.float32)
    if img.ndim == 3:
        img = img[None]
    if img.ndim != 4 or img.shape[-1] != 3:
        from .errors import ImageError

        raise ImageError(f"target images must be (B, H, W, 3), got {img.shape}")
    return device_array(mi.TensorXf, img)


def bilinear(image: mi.TensorXf, uv: mi.Point2f, b: mi.UInt32) -> mi.Color3f:
    """Bilinear lookup in image b at continuous pixel coordinates uv (clamped at the border).

    Differentiable with respect to uv (through the interpolation weights) and the image.
    """
    _, H, W, _ = image.shape
    # The size enters the kernel as opaque values: as literals every photo of another size
    # compiled the fit's kernels anew (1.1 s on ICT).
    Hf, Wf = (dr.opaque(mi.Float, float(n)) for n in (H, W))
    Hi, Wi = (dr.opaque(mi.UInt32, n) for n in (H, W))
    x = dr.clip(uv.x - 0.5, 0.0, Wf - 1.0)
    y = dr.clip(uv.y - 0.5, 0.0, Hf - 1.0)
    x0 = mi.UInt32(dr.minimum(dr.floor(dr.detach(x)), Wf - 2.0)) if W > 1 else mi.UInt32(0)
    y0 = mi.UInt32(dr.minimum(dr.floor(dr.detach(y)), Hf - 2.0)) if H > 1 else mi.UInt32(0)
    fx, fy = x - mi.Float(x0), y - mi.Float(y0)
    dx, dy = (1 if W > 1 else 0), (1 if H > 1 else 0)
    data = image.array
    out = []
    for c in range(3):
        def at(xx, yy, c=c):
            return dr.gather(mi.Float, data, ((b * Hi + yy) * Wi + xx) * 3 + c)
        top = dr.lerp(at(x0, y0), at(x0 + dx, y0), fx)
        bottom = dr.lerp(at(x0, y0 + dy), at(x0 + dx, y0 + dy), fx)
        out.append(dr.lerp(top, bottom, fy))
    return mi.Color3f(*out)


def _lane_image(render: PointRender) -> mi.UInt32:
    return dr.arange(mi.UInt32, render.batch * render.per_image) // render.per_image


def color_residuals(target: mi.TensorXf, uv: mi.Point2f, color: mi.Color3f,
                    image: mi.UInt32) -> mi.Color3f:
    """I(u_i) - c_i: the photometric term's residual of lanes at pixels `uv` with colours
    `color` in target images `image` (eq. 4.8). The one definition: the energy reads it
    through `photometric_residuals`, Gauss-Newton differentiates it for its rows."""
    return bilinear(target, uv, image) - color


def photometric_residuals(render: PointRender, target: mi.TensorXf,
                          off_frame: bool = False) -> mi.Color3f:
    """`color_residuals` per lane, zero where not visible; with `off_frame`, front-facing
    lanes outside the image count too, against the clamped border colour."""
    if target.shape[0] != render.batch:
        from .errors import ImageError

        raise ImageError(f"{target.shape[0]} target images for a batch of {render.batch}")
    mask = render.front if off_frame else render.visible
    return dr.select(mask, color_residuals(target, render.uv, render.color,
                                           _lane_image(render)), 0.0)


def per_image_mean(values: mi.Float, render: PointRender, mask: mi.Bool) -> mi.Float:
    """(B,) mean of `values` over the masked lanes of each image; 0 for an empty image."""
    S = render.per_image
    total = dr.block_sum(dr.select(mask, values, 0.0), S)
    count = dr.block_sum(dr.select(mask, mi.Float(1.0), 0.0), S)
    return total / dr.maximum(count, 1.0)


def foreshortening(render: PointRender, off_frame: bool = False) -> mi.Float:
    """(B * S,) lane weights cos(theta_i) / its image's mean over the scored lanes, detached:
    theta_i between lane i's normal and its view ray, so that the point-sampled photometric
    term weighs each vertex by the share of the image it covers (its projected area, on a mesh
    of even density) rather than equally; the weights' mean is 1, so the term keeps its scale.

    Unweighted, a lane at a grazing angle counts as much as a frontal one although it covers
    almost no pixels, and its bilinear sample straddles the face's outline: moving it along
    its normal slides the sample across the outline, which lowers the point term while the
    image of the face gets worse there. Learned correctives did exactly that
    (docs/notes/model-learning-log.md, "Correctives that fit the point samples"). Detached and held,
    as the camera visibility is: a weight that followed the shape would pay the network to
    turn the surface away from the camera."""
    p, n = dr.detach(render.position), dr.detach(render.normal)
    cos = dr.maximum(-dr.dot(n, dr.normalize(p)), 0.0)
    mean = per_image_mean(cos, render, render.front if off_frame else render.visible)
    return cos / dr.maximum(dr.gather(mi.Float, mean, _lane_image(render)), 1e-6)


def photometric(render: PointRender, target: mi.TensorXf, eps: float = 1e-4,
                weights: mi.Float | None = None, off_frame: bool = False,
                lane_weights: mi.Float | None = None, power: float = 1.0) -> mi.Float:
    """(B,) robust l2,1 photometric term (eq. 4.8/4.13), or its IRLS form with `weights`;
    `lane_weights` (B * S,) weigh each lane's term (robust data weights). `power` 2 makes it
    the mean squared residual instead (FML's eq. 6.8 photometric consistency).

    `off_frame=True` (used for training) also scores front-facing vertices that project
    outside the image, against the clamped border: otherwise moving the face out of the
    frame empties the visible set and drives the loss to zero, a degenerate optimum that an
    encoder trained without landmarks found within a few hundred steps."""
    r = photometric_residuals(render, target, off_frame)
    sq = dr.squared_norm(r)
    per_vertex = sq * weights if weights is not None else \
        dr.sqrt(sq + eps * eps) if power == 1 else dr.power(sq + eps * eps, 0.5 * power)
    if lane_weights is not None:
        per_vertex = per_vertex * lane_weights
    return per_image_mean(per_vertex, render, render.front if off_frame else render.visible)


def irls_weights(render: PointRender, target: mi.TensorXf, eps: float = 1e-4) -> mi.Float:
    """1 / ||r_i(x_old)||, detached (eq. 4.11): sum w r^2 equals the l2,1 term at x_old."""
    r = dr.detach(photometric_residuals(render, target))
    return dr.rcp(dr.sqrt(dr.squared_norm(r) + eps * eps))


def irls_row_scale(residuals: np.ndarray, visible: np.ndarray, w_photo: float, eps: float,
                   lane_weights: np.ndarray | None = None) -> np.ndarray:
    """(S,) the Gauss-Newton row scale of one image's photometric term at the residuals
    (S, 3) of x_old: sqrt(w_photo l_i / |V| / (2 C_i)) on the visible lanes (0 elsewhere),
    C_i = sqrt(||r_i||^2 + eps^2), l_i the lane weights. The square of the scaled residuals
    majorises w_photo E_photo (||r|| <= ||r||^2 / (2 C) + C / 2) and touches it at x_old with
    the same gradient: `irls_weights` with the factor 2 that keeps the term's weight beside
    the squared landmark and prior terms (thesis eq. 4.11 has 1 / C_i)."""
    C = np.sqrt((residuals ** 2).sum(1) + eps ** 2)
    n_vis = max(int(visible.sum()), 1)
    w = np.full(len(C), w_photo) if lane_weights is None else w_photo * lane_weights
    return np.where(visible, np.sqrt(w / n_vis / (2 * C)), 0.0)


def photometric_image(image: mi.TensorXf, target: mi.TensorXf, pixel_weights: mi.Float,
                      eps: float = 1e-4) -> mi.Float:
    """(1,) the l2,1 photometric term of eq. 4.8 over the pixels of a rendered image (H, W, 3)
    instead of the vertices: the mean over the pixels with weight > 0 of
    w_p sqrt(||I_p - R_p||^2 + eps^2), `pixel_weights` (H * W,) the mask times the robust
    data weights, held constant (as `photometric`'s lane weights are)."""
    H, W = target.shape[-3], target.shape[-2]
    p = dr.arange(mi.UInt32, H * W)
    sq = mi.Float(0.0)
    for c in range(3):
        r = dr.gather(mi.Float, image.array, p * 3 + c) - \
            dr.gather(mi.Float, target.array, p * 3 + c)
        sq = sq + r * r
    used = pixel_weights > 0
    total = dr.sum(dr.select(used, pixel_weights * dr.sqrt(sq + eps * eps), 0.0))
    return total / dr.maximum(dr.sum(dr.select(used, mi.Float(1.0), 0.0)), 1.0)


def landmark_residuals(uv: mi.Point2f, targets_uv: mi.Point2f, confidence: mi.Float,
                       width: float) -> mi.Point2f:
    """sqrt(c_j) (u_kj - s_j) / W: the landmark term's residual rows in image-width units
    (eq. 4.9 is their squared norm). The one definition: the energy sums their squares,
    Gauss-Newton differentiates them for its rows."""
    w = dr.opaque(mi.Float, float(width))  # not a literal: another image size, same kernel
    return dr.sqrt(confidence) * (uv - targets_uv) / w


def landmarks(render: PointRender, targets: LandmarkTargets, width: float) -> mi.Float:
    """(B,) sum_j c_j ||u_kj - s_j||^2 in image-width units (eq. 4.9)."""
    u = dr.gather(mi.Point2f, render.uv, targets.lanes)
    r = landmark_residuals(u, targets.uv, targets.confidence, width)
    return dr.block_sum(dr.squared_norm(r), targets.per_image)


def gradient_alignment(render: PointRender, target: mi.TensorXf,
                       edges: tuple[mi.UInt32, mi.UInt32]) -> mi.Float:
    """(1,) eq. 4.21 over the edges with both ends visible, per visible vertex:
    ||(c_i - c_j) - (I(u_i) - I(u_j))||^2 (one image)."""
    ei, ej = edges
    g = render.color - bilinear(target, render.uv, dr.zeros(mi.UInt32, dr.width(render.uv)))
    both = dr.gather(mi.Bool, render.visible, ei) & dr.gather(mi.Bool, render.visible, ej)
    diff = dr.gather(mi.Color3f, dr.ravel(g), ei) - dr.gather(mi.Color3f, dr.ravel(g), ej)
    n_vis = dr.maximum(dr.sum(dr.select(render.visible, 1.0, 0.0)), 1.0)
    return dr.sum(dr.select(both, dr.squared_norm(diff), 0.0)) / n_vis


def laplacian(displacement: mi.Vector3f, edges: tuple[mi.UInt32, mi.UInt32],
              per_image: int | None = None, inverse_degree: mi.Float | None = None) -> mi.Float:
    """(B,) 1/N sum_i ||sum_j (d_i - d_j)||^2 over the one-rings given by `edges`: Refine's
    eq. 4.22 (uniform weights, one image); with `inverse_degree` (1 / |N_i| per vertex) the
    one-ring mean instead of the sum, the corrective smoothness of eq. 5.12.

    `displacement` holds B images of `per_image` vertices (default: one image); `edges` index
    the flat array, so a batch's edges carry their image's offset b * N."""
    ei, ej = edges
    width = dr.width(displacement)
    N = per_image or width
    di = dr.gather(mi.Vector3f, dr.ravel(displacement), ei)
    dj = dr.gather(mi.Vector3f, dr.ravel(displacement), ej)
    lap = dr.zeros(mi.Vector3f, width)
    dr.scatter_add(lap, di - dj, ei)
    dr.scatter_add(lap, dj - di, ej)
    if inverse_degree is not None:
        lap = lap * inverse_degree
    return dr.block_sum(dr.squared_norm(lap), N) / N


@dataclass(frozen=True)
class CorrectiveWeights:
    """The multi-level model's regulariser weights (thesis eq. 5.12-5.15 and their fine-tuning
    values of ch. 5.5.3), each inside `LossWeights.reg` as in eq. 5.8; displacements in mm,
    reflectance in [0, 1] linear RGB. `falloff` (alpha) and `power` (p) shape the local
    reflectance sparsity (eq. 5.13); `constancy_pairs` is |G_i| of eq. 5.14."""

    smooth: float = 3.2e4
    sparsity: float = 13.0
    constancy: float = 80.0
    stabilisation: float = 0.08
    falloff: float = 50.0
    power: float = 0.9
    constancy_pairs: int = 6
    eps: float = 1e-4  # smoothing of ||.||^p at zero


@dataclass(frozen=True)
class CorrectiveTerms:
    """What the multi-level regularisers run over, for a batch of B images (`nets.multilevel`
    builds it):

    - `geometry` (B * N vertices): the geometry correctives F_g (mm), N = `n_vertices`;
    - `mesh_edges`, `inverse_degree`: the mesh's edges (batched, offsets b * N) and 1 / |N_i|;
    - `lane_edges`: the mesh edges between the final render's lanes (batched, offsets b * S);
    - `skin_pairs`: lane pairs (i in the skin mask M, j one of G_i's random mask vertices),
      batched, `skin_lanes` = |M| per image."""

    geometry: mi.Vector3f
    n_vertices: int
    mesh_edges: tuple[mi.UInt32, mi.UInt32]
    inverse_degree: mi.Float
    lane_edges: tuple[mi.UInt32, mi.UInt32]
    skin_pairs: tuple[mi.UInt32, mi.UInt32]
    skin_lanes: int


def stabilisation(displacement: mi.Vector3f, per_image: int) -> mi.Float:
    """(B,) eq. 5.15 without its weight: 1/N sum_i ||F_g(x)_i||^2 per image."""
    return dr.block_sum(dr.squared_norm(displacement), per_image) / per_image


def chromaticity(c: mi.Color3f) -> mi.Color3f:
    """c / (r + g + b): the colour with its brightness (and so its shading) divided out."""
    return c / dr.maximum(c.x + c.y + c.z, 1e-6)


def reflectance_sparsity(render: PointRender, target: mi.TensorXf,
                         edges: tuple[mi.UInt32, mi.UInt32], falloff: float = 50.0,
                         power: float = 0.9, eps: float = 1e-4,
                         reference: mi.Color3f | None = None) -> mi.Float:
    """(B,) eq. 5.13 without its weight: 1/N sum_i sum_{j in N_i} w_ij ||r_i - r_j||^p over the
    render's lanes, edges between lanes (each undirected edge stands for both of its ordered
    pairs). w_ij = exp(-falloff ||chr(I(u_i)) - chr(I(u_j))||) are constants read from the
    image at the (detached) projections: neighbours of one chromaticity in the image are
    likely to share one reflectance. The thesis reads them at the previous iteration's
    parameters; here the current ones, detached, which differ by one step. A pair with an end
    facing away has no image evidence and weight 1. FML (eq. 6.11) reads the chromaticity of
    the rendered colours instead: `reference` (per lane, detached)."""
    ei, ej = edges
    lanes = _lane_image(render)
    observed = chromaticity(bilinear(target, dr.detach(render.uv), lanes)
                            if reference is None else reference)
    oi = dr.gather(mi.Color3f, dr.ravel(observed), ei)
    oj = dr.gather(mi.Color3f, dr.ravel(observed), ej)
    both = dr.gather(mi.Bool, render.front, ei) & dr.gather(mi.Bool, render.front, ej)
    w = dr.select(both, dr.exp(-falloff * dr.norm(oi - oj)), 1.0)
    ri = dr.gather(mi.Color3f, dr.ravel(render.albedo), ei)
    rj = dr.gather(mi.Color3f, dr.ravel(render.albedo), ej)
    per_edge = 2.0 * w * dr.power(dr.squared_norm(ri - rj) + eps * eps, 0.5 * power)
    return _per_image_sum(per_edge, ei, render) / render.per_image


def reflectance_constancy(render: PointRender, pairs: tuple[mi.UInt32, mi.UInt32],
                          skin_lanes: int) -> mi.Float:
    """(B,) eq. 5.14 without its weight: 1/|M| sum_{i in M} sum_{j in G_i} ||r_i - r_j||^2,
    the pairs (i, j) between lanes of the skin mask M."""
    ei, ej = pairs
    ri = dr.gather(mi.Color3f, dr.ravel(render.albedo), ei)
    rj = dr.gather(mi.Color3f, dr.ravel(render.albedo), ej)
    return _per_image_sum(dr.squared_norm(ri - rj), ei, render) / skin_lanes


def _per_image_sum(values: mi.Float, lanes: mi.UInt32, render: PointRender) -> mi.Float:
    """(B,) sums of per-pair values by the image of their first lane."""
    out = dr.zeros(mi.Float, render.batch)
    dr.scatter_add(out, values, lanes // render.per_image)
    return out


def prior_factors(w: LossWeights) -> dict[str, float]:
    """The prior's weight per code part inside w_reg (eq. 4.10): E_reg = sum_part factor
    ||part||^2. The one definition: `regulariser` sums them, Gauss-Newton's prior rows are
    sqrt(w_reg factor) times the entries."""
    return {"alpha": 1.0, "beta": w.beta, "delta": w.delta}


def regulariser(x: mi.TensorXf, layout: CodeLayout, w: LossWeights = LossWeights()) -> mi.Float:
    """(B,) statistical prior (eq. 4.10) on the code batch x (B, size)."""
    s = layout.slices()
    B = x.shape[0]

    def sumsq(part: slice) -> mi.Float:
        k = part.stop - part.start
        if k == 0:
            return dr.zeros(mi.Float, B)
        # Gathered from the flat array, not a tensor slice (see integrators/point.py).
        i = dr.arange(mi.UInt32, B * k)
        v = dr.gather(mi.Float, x.array, (i // k) * layout.size + part.start + i % k)
        return dr.block_sum(v * v, k)

    return sum((f * sumsq(s[part]) for part, f in prior_factors(w).items()),
               dr.zeros(mi.Float, B))


def energy(render: PointRender, target: mi.TensorXf, w: LossWeights = LossWeights(), *,
           code: tuple[mi.TensorXf, CodeLayout] | None = None,
           landmark_targets: LandmarkTargets | None = None,
           surface: SurfaceTerms | None = None, off_frame: bool = False,
           lane_weights: mi.Float | None = None) -> mi.Float:
    """(B,) the energy of the rendered batch: the one weighted sum of the terms above.

    `code` (x (B, size), layout) adds the prior, `landmark_targets` the landmark term,
    `surface` Refine's two terms; `off_frame` is `photometric`'s (training);
    `lane_weights` (B * S,) the photometric term's data weights (`fitting.robust`)."""
    e = w.photo * photometric(render, target, w.eps, off_frame=off_frame,
                              lane_weights=lane_weights)
    if code is not None:
        e = e + w.reg * regulariser(code[0], code[1], w)
    if landmark_targets is not None and w.land:
        e = e + w.land * landmarks(render, landmark_targets, target.shape[2])
    if surface is not None:
        e = e + w.grad * gradient_alignment(render, target, surface.edges) + \
            w.lap * laplacian(surface.displacement, surface.edges)
    return e


def image_energy(photo: mi.Float, render: PointRender, w: LossWeights, *,
                 code: tuple[mi.TensorXf, CodeLayout],
                 landmark_targets: LandmarkTargets | None, width: float) -> mi.Float:
    """(1,) the energy of a batch whose photometric term was measured in rendered images
    (`photometric_image`, summed over the B images in `photo`): the same weighted sum as
    `energy`, with the prior and the landmark term on the point render of the same codes
    (the path-traced stage, `fitting.path_stage`)."""
    e = w.photo * photo + w.reg * dr.sum(regulariser(code[0], code[1], w))
    if landmark_targets is not None and w.land:
        e = e + w.land * dr.sum(landmarks(render, landmark_targets, width))
    return e


@dataclass(frozen=True)
class FMLWeights:
    """The weights of FML's loss (thesis eq. 6.8-6.12, ch. 6.2.5): lambda_pho 1.6 / |V|
    (`photo` times the mean squared residual over the visible vertices), lambda_lan 4.7
    (landmarks in image-width units, as `landmarks`), lambda_smo 1e-3 (graph node
    displacements in mm), lambda_spa 1e-7 with eta 80 and p 0.9, lambda_ble 1e-8 (the
    expression's sigma-scaled coefficients)."""

    photo: float = 1.6
    land: float = 4.7
    smooth: float = 1e-3
    sparsity: float = 1e-7
    expression: float = 1e-8
    falloff: float = 80.0
    power: float = 0.9
    eps: float = 1e-4


def graph_smoothness(nodes: mi.Vector3f, edges: tuple[mi.UInt32, mi.UInt32],
                     per_person: int) -> mi.Float:
    """(P,) eq. 6.10: sum_i sum_{j in N_i} ||t_i - t_j||^2 over the graph's node displacements
    t (P people of `per_person` nodes; `edges` batched with offsets p * G, each undirected
    edge standing for both ordered pairs)."""
    ei, ej = edges
    ti = dr.gather(mi.Vector3f, dr.ravel(nodes), ei)
    tj = dr.gather(mi.Vector3f, dr.ravel(nodes), ej)
    out = dr.zeros(mi.Float, dr.width(nodes) // per_person)
    dr.scatter_add(out, 2.0 * dr.squared_norm(ti - tj), ei // per_person)
    return out


def fml_energy(render: PointRender, target: mi.TensorXf, w: FMLWeights, *,
               code: tuple[mi.TensorXf, CodeLayout], nodes: mi.Vector3f, n_nodes: int,
               graph_edges: tuple[mi.UInt32, mi.UInt32],
               lane_edges: tuple[mi.UInt32, mi.UInt32], frames: int,
               landmark_targets: LandmarkTargets | None = None,
               lane_weights: mi.Float | None = None) -> mi.Float:
    """(P * M,) FML's energy per frame (eq. 6.8-6.12): the frame's photometric consistency,
    landmarks and expression prior; the person's graph smoothness and appearance sparsity
    (on the frame's render, weighed by its rendered chromaticity) shared out over its M
    frames, so that the frames of a person sum to eq. 6.8's value for it. `lane_weights`:
    the photometric term's (`foreshortening`)."""
    e = w.photo * photometric(render, target, w.eps, off_frame=True, power=2.0,
                              lane_weights=lane_weights)
    if landmark_targets is not None and w.land:
        e = e + w.land * landmarks(render, landmark_targets, target.shape[2])
    e = e + w.expression * regulariser(code[0], code[1], LossWeights(beta=0.0, delta=1.0))
    person = dr.arange(mi.UInt32, render.batch) // frames
    smooth = dr.gather(mi.Float, graph_smoothness(nodes, graph_edges, n_nodes), person)
    sparse = render.per_image * reflectance_sparsity(
        render, target, lane_edges, w.falloff, w.power, w.eps,
        reference=dr.detach(render.color))
    return e + (w.smooth * smooth + w.sparsity * sparse) / frames


def multilevel_energy(base: PointRender, final: PointRender, target: mi.TensorXf,
                      w: LossWeights, cw: CorrectiveWeights, terms: CorrectiveTerms, *,
                      code: tuple[mi.TensorXf, CodeLayout],
                      landmark_targets: LandmarkTargets | None = None,
                      off_frame: bool = False,
                      lane_weights: tuple[mi.Float | None, mi.Float | None] = (None, None)
                      ) -> mi.Float:
    """(B,) the multi-level model's energy (thesis eq. 5.6-5.15): `energy` of the base level
    (photometric, prior, landmarks: eq. 5.10 reads the base level), the final level's
    photometric term (eq. 5.9 sums both levels), and the correctives' regularisers inside
    w_reg (eq. 5.8). `lane_weights`: the two levels' photometric weights (`foreshortening`)."""
    base_weights, final_weights = lane_weights
    e = energy(base, target, w, code=code, landmark_targets=landmark_targets,
               off_frame=off_frame, lane_weights=base_weights)
    e = e + w.photo * photometric(final, target, w.eps, off_frame=off_frame,
                                  lane_weights=final_weights)
    N = terms.n_vertices
    reg = cw.smooth * laplacian(terms.geometry, terms.mesh_edges, N, terms.inverse_degree) + \
        cw.stabilisation * stabilisation(terms.geometry, N) + \
        cw.sparsity * reflectance_sparsity(final, target, terms.lane_edges, cw.falloff,
                                           cw.power, cw.eps) + \
        cw.constancy * reflectance_constancy(final, terms.skin_pairs, terms.skin_lanes)
    return e + w.reg * reg


def total(render: PointRender, x: mi.TensorXf, layout: CodeLayout, target: mi.TensorXf,
          w: LossWeights = LossWeights(),
          landmark_targets: LandmarkTargets | None = None) -> mi.Float:
    """Scalar MoFA energy (eq. 4.7) of the code batch x, summed over the batch."""
    return dr.sum(energy(render, target, w, code=(x, layout), landmark_targets=landmark_targets))
