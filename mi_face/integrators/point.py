"""The point integrator: MoFA's model-based decoder (thesis eq. 4.2-4.5) in Dr.Jit.

For a batch of codes x (B, size) and vertex ids per image, it computes per vertex

    V   = A_s + E_id alpha + E_exp delta                     (eq. 4.2, one GEMM per batch)
    n   = area-weighted one-ring normal of V
    v_c = M (R V) + t,   M = diag(1, -1, -1)                 (model -> OpenCV camera)
    u   = (fx x_c / z_c + cx, fy y_c / z_c + cy)             (pinhole projection)
    c   = r * sum_b gamma_b Y_b(R n)                          (eq. 4.4, SH in the view frame)
    visible = front-facing (n_c . v_c < 0) and inside the image

with r = A_r + E_r beta. Everything is one flat Dr.Jit array of B x S lanes (S vertices per
image); per-image parameters are gathered by lane // S. The result is differentiable with
respect to every code part and, with `DeviceModel(requires_grad=True)`, the model bases;
visibility is not differentiated (thesis ch. 2.2.3).

Per-image parameters (rotation, translation, gamma) are gathered straight from the flat code
array, never from a tensor slice such as ``x[:, 3:6].array``: with more than one Dr.Jit thread
(drjit 1.5.0, LLVM) the adjoint of gathers out of such a slice was lost as a whole in about two
backward passes of three (an exact zero for the translation), while gathers from the flat
array are exact and deterministic (tests/integrators/test_point.py repeats the check).

Stochastic vertex sampling (thesis eq. 4.13-4.14): `sample_vertices` draws a fresh subset per
image. The basis products still cover every vertex (one BLAS pass over the bases, the
memory-bandwidth floor); the per-vertex work (normals, projection, shading, loss and their
adjoints) scales with the sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..backend import device_array, dr, mi
from ..camera import Camera
from ..code import CodeLayout
from ..lighting import sh_basis
from .device_model import NO_FACE, DeviceModel, basis_product


@dataclass
class PointRender:
    """Per-lane outputs; lane l belongs to image l // per_image and vertex `vertex_ids[l]`."""

    uv: mi.Point2f  # continuous pixel coordinates
    color: mi.Color3f  # shaded linear radiance
    visible: mi.Bool  # front-facing and inside the image
    front: mi.Bool  # front-facing, in front of the camera, not hidden (may be outside the image)
    depth: mi.Float  # z in the camera frame (mm)
    position: mi.Point3f  # camera-frame positions (mm)
    normal: mi.Normal3f  # camera-frame unit normals
    albedo: mi.Color3f
    shading: mi.Color3f  # sum_b gamma_b Y_b(n) per channel, so that color = albedo * shading
    vertex_ids: np.ndarray  # (B * per_image,) model vertex index of each lane
    batch: int
    per_image: int


def code_tensor(layout: CodeLayout, codes, requires_grad: bool = False) -> mi.TensorXf:
    """(B, size) Dr.Jit tensor from a Code, a list of Codes or numpy vector(s)."""
    if isinstance(codes, (list, tuple)) and codes and not np.isscalar(codes[0]):
        codes = np.stack([layout.join(c) if not isinstance(c, np.ndarray) else c
                          for c in codes])
    x = np.asarray(layout.join(codes) if not isinstance(codes, np.ndarray) else codes,
                   dtype=np.float32)
    x = np.atleast_2d(x)
    if x.shape[-1] != layout.size:
        from ..errors import CodeError

        raise CodeError(f"code vectors have {x.shape[-1]} values, the model needs {layout.size}")
    t = device_array(mi.TensorXf, x)
    if requires_grad:
        dr.enable_grad(t)
    return t


def sample_vertices(candidates: np.ndarray, batch: int, count: int,
                    rng: np.random.Generator) -> np.ndarray:
    """(batch, count) vertex ids: a fresh random subset (without replacement) per image."""
    candidates = np.asarray(candidates, dtype=np.int64)
    count = min(count, len(candidates))
    keys = rng.random((batch, len(candidates)))
    return candidates[np.argpartition(keys, count - 1, axis=1)[:, :count]]


def _rotation(x: mi.Float, start: int, stride: int, batch: int, lane_b: mi.UInt32):
    """Rows of R = Rz(roll) Ry(yaw) Rx(pitch) per lane, read from the flat code array x
    (B rows of `stride` values, angles at `start`).

    R is built once per image (B lanes) and its nine entries are gathered per vertex lane.
    """
    img = dr.arange(mi.UInt32, batch)
    pitch, yaw, roll = (dr.gather(mi.Float, x, img * stride + start + k) for k in range(3))
    sx, cx = dr.sincos(pitch)
    sy, cy = dr.sincos(yaw)
    sz, cz = dr.sincos(roll)
    entries = [cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx,
               sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx,
               -sy, cy * sx, cy * cx]
    e = [_per_image(m, 0, 1, lane_b) for m in entries]
    return mi.Vector3f(e[0], e[1], e[2]), mi.Vector3f(e[3], e[4], e[5]), \
        mi.Vector3f(e[6], e[7], e[8])


def _per_image(values: mi.Float, k: int, stride: int, lane_b: mi.UInt32) -> mi.Float:
    """Parameter k of each image (values holds B blocks of `stride`), for every vertex lane.

    All lanes of an image read one address, so the adjoint scatter pre-reduces per thread.
    """
    return dr.gather(mi.Float, values, lane_b * stride + k, mode=dr.ReduceMode.Local)


def _apply(rows, v: mi.Vector3f) -> mi.Vector3f:
    return mi.Vector3f(dr.dot(rows[0], v), dr.dot(rows[1], v), dr.dot(rows[2], v))


class PointIntegrator:
    """Renders codes of one model as projected, shaded points (see the module docstring)."""

    def __init__(self, model, device_model: DeviceModel | None = None):
        self.dm = device_model or DeviceModel(model)
        self.model = model
        self.layout = self.dm.layout
        self._all = np.arange(model.n_vertices)

    def render(self, x: mi.TensorXf, camera: Camera, vertex_ids: np.ndarray | None = None,
               vertices: mi.Float | None = None, occlusion=None,
               vertex_offset: mi.Float | None = None,
               albedo_offset: mi.Float | None = None) -> PointRender:
        """Render the batch of codes x (B, size) at `vertex_ids` (B, S); default all vertices.

        `occlusion` (a `transfer.Occlusion` of the B images) adds camera visibility and the
        face's own shadows (held constant).

        `vertices` (flat B * N * 3, or N * 3 shared) replaces the linear shape A_s + E alpha:
        any differentiable shape model (a mesh-AE decoder) renders through the same decoder;
        the code's alpha and delta are then unused.

        `vertex_offset` and `albedo_offset` (flat B * N * 3 each, differentiable) are added to
        the shape and the albedo of every image: the learned correctives of the multi-level
        model (thesis eq. 5.1-5.2, `nets.multilevel`)."""
        B = x.shape[0]
        n_id_exp = self.dm.n_id + self.dm.n_exp
        s = self.layout.slices()
        ids = (np.broadcast_to(self._all, (B, self.model.n_vertices)) if vertex_ids is None
               else np.asarray(vertex_ids, dtype=np.int64).reshape(B, -1))
        S = ids.shape[1]
        N, D = self.model.n_vertices, self.dm.max_valence

        # Geometry and albedo of every vertex: one GEMM each for the whole batch (a model
        # without modes has one shared row). Sampling only thins the per-vertex work below:
        # the GEMM streams the bases once, and that is the memory-bandwidth floor anyway.
        if vertices is not None:
            if dr.width(vertices) not in (N * 3, B * N * 3):
                raise ValueError(f"vertices must hold {N} or {B} x {N} positions")
            V = vertices
        else:
            V = basis_product(x, s["alpha"].start, self.dm.shape_basis, self.dm.shape_mean) \
                if n_id_exp else self.dm.shape_mean
        R_alb = basis_product(x, s["beta"].start, self.dm.albedo_basis, self.dm.albedo_mean) \
            if self.dm.n_alb else self.dm.albedo_mean
        # stride between the images' rows of V
        row_v = (N * 3 if dr.width(vertices) > N * 3 else 0) if vertices is not None else \
            (N * 3 if n_id_exp else 0)
        row_r = N * 3 if self.dm.n_alb else 0
        vid = device_array(mi.UInt32, ids)
        V = V.array if isinstance(V, mi.TensorXf) else V
        R_alb = R_alb.array if isinstance(R_alb, mi.TensorXf) else R_alb
        V, row_v = _add_offset(V, row_v, vertex_offset, B, N, "vertex_offset")
        R_alb, row_r = _add_offset(R_alb, row_r, albedo_offset, B, N, "albedo_offset")
        out = shade_points(V, R_alb, x.array, vid, self.dm.incidence, self.dm.corners,
                           self.dm.triangles, camera, self.layout, B, S, D, row_v, row_r,
                           occlusion=None if occlusion is None else
                           (*occlusion.device_arrays(), N))
        return PointRender(**out, vertex_ids=ids.ravel(), batch=B, per_image=S)


def _add_offset(values: mi.Float, row: int, offset: mi.Float | None, B: int, N: int,
                name: str) -> tuple[mi.Float, int]:
    """values + offset with the images' row stride: a shared row (stride 0) is broadcast to
    the B rows of the offset first."""
    if offset is None:
        return values, row
    offset = offset.array if isinstance(offset, mi.TensorXf) else offset
    if dr.width(offset) != B * N * 3:
        raise ValueError(f"{name} must hold {B} x {N} x 3 values, not {dr.width(offset)}")
    if row == 0:
        values = dr.gather(mi.Float, values, dr.arange(mi.UInt32, B * N * 3) % (N * 3))
    return values + offset, N * 3


def camera_frame(v: mi.Vector3f, x: mi.Float, layout: CodeLayout, B: int, lane_b: mi.UInt32,
                 n: mi.Vector3f | None = None):
    """The pose: model-frame points v of image lane_b -> the OpenCV camera frame,
    p = F R v + t with R the code's rotation (view frame) and F = diag(1, -1, -1), from the
    flat codes x (B rows); with normals n also their view-frame rotation R n."""
    s = layout.slices()
    rot = _rotation(x, s["rotation"].start, layout.size, B, lane_b)
    tx, ty, tz = (_per_image(x, s["translation"].start + k, layout.size, lane_b)
                  for k in range(3))
    v_view = _apply(rot, v)
    p = mi.Point3f(v_view.x + tx, -v_view.y + ty, -v_view.z + tz)
    return p if n is None else (p, _apply(rot, n))


def shade_points(V: mi.Float, R_alb: mi.Float, x: mi.Float, vid: mi.UInt32,
                 incidence: mi.UInt32, corners: mi.UInt32, triangles: mi.UInt32,
                 camera: Camera, layout: CodeLayout, B: int, S: int, D: int, row_v: int,
                 row_r: int, occlusion: tuple | None = None) -> dict:
    """The per-vertex part of the decoder for lanes l = b * S + k at vertex vid[l]: normals,
    pose, projection, shading, visibility, from the flat vertex positions V and albedos R_alb
    (B rows of row_v / row_r values; a stride of 0 shares one row) and the flat codes x:
    `vertex_geometry`, then `shade_vertices` at the normalised one-ring normals.

    Every array is an argument (no captured state), so the function can be frozen
    (`dr.freeze`); B, S, D, the strides, camera and layout are the static configuration.
    `occlusion`: see `shade_vertices`."""
    b = dr.arange(mi.UInt32, B * S) // S
    v, m = vertex_geometry(V, vid, b, incidence, corners, triangles, B, S, D, row_v)
    n = dr.normalize(m)
    # Evaluate here: without it, every later kernel (and every adjoint kernel of the backward
    # pass) re-derives the normals from the one-ring gathers.
    dr.eval(v, n)
    return shade_vertices(v, n, R_alb, x, vid, b, camera, layout, B, S, row_r, occlusion)


def vertex_geometry(V: mi.Float, vid: mi.UInt32, b: mi.UInt32, incidence: mi.UInt32,
                    corners: mi.UInt32, triangles: mi.UInt32, B: int, S: int, D: int,
                    row_v: int):
    """(v, m) per lane (B * S of them, lane l of image b[l] at vertex vid[l]): the position
    and the area-weighted one-ring normal, unnormalised (the sum of the incident faces'
    cross products), from the flat positions V (B rows of row_v values, 0 shares one row)."""
    # Positions come straight out of V: the lane's vertex, and the corners of its incident
    # faces (padded incidence and corner tables, NO_FACE marks unused slots). V is a leaf or a
    # custom-op output (not a Dr.Jit GEMM), so its many gather edges accumulate into one
    # adjoint; an intermediate (lanes x slots) buffer cost a 17 MB memset and scatter per step.
    def position(vertex: mi.UInt32, img: mi.UInt32, active=True) -> mi.Vector3f:
        i = img * row_v + 3 * vertex
        return mi.Vector3f(*(dr.gather(mi.Float, V, i + k, active) for k in range(3)))

    def face_normal(face: mi.UInt32, img: mi.UInt32, active=True) -> mi.Vector3f:
        c0, c1, c2 = (position(dr.gather(mi.UInt32, triangles, face * 3 + k, active), img)
                      for k in range(3))
        return dr.cross(c1 - c0, c2 - c0)

    v = position(vid, b)
    m = dr.zeros(mi.Vector3f, B * S)
    n_faces = dr.width(triangles) // 3
    if S * 3 >= n_faces:
        # Dense lanes (e.g. the whole mesh): each face normal once, then D gathers per lane;
        # about a third of the position gathers (and adjoint scatters) of the per-lane form.
        fl = dr.arange(mi.UInt32, B * n_faces)
        fn = dr.ravel(face_normal(fl % n_faces, fl // n_faces))
        dr.eval(fn)
        for j in range(D):
            face = dr.gather(mi.UInt32, incidence, vid * D + j)
            valid = face != NO_FACE
            m += dr.gather(mi.Vector3f, fn, b * n_faces + face, valid)
    else:
        # Sparse lanes: the corner table gives each incident face as (v, a, b), so its normal
        # is (a - v) x (b - v) from two gathered positions (v is the lane's own).
        for j in range(D):
            a = dr.gather(mi.UInt32, corners, (vid * D + j) * 2)
            c = dr.gather(mi.UInt32, corners, (vid * D + j) * 2 + 1)
            valid = a != NO_FACE
            pa, pc = position(a, b, valid), position(c, b, valid)
            m += dr.select(valid, dr.cross(pa - v, pc - v), 0.0)
    return v, m


def shade_vertices(v: mi.Vector3f, n: mi.Vector3f, R_alb: mi.Float, x: mi.Float,
                   vid: mi.UInt32, b: mi.UInt32, camera: Camera, layout: CodeLayout, B: int,
                   S: int, row_r: int, occlusion: tuple | None = None) -> dict:
    """Pose, projection, shading and visibility of lanes at model-frame positions v with unit
    normals n (B * S lanes; lane l of image b[l] at vertex vid[l]), albedos from R_alb (B
    rows of row_r values, 0 shares one row) and the flat codes x.

    `occlusion` (camera_visible, correction, stride) are `transfer.Occlusion.device_arrays()`
    of the B images' vertices (stride N; 0 shares one image's among all B): the lanes the
    camera cannot see are neither visible nor front, and channel c's shading gains
    sum_b gamma_cb correction_cb (the face's own shadows and light it reflects onto itself;
    none when the correction is None), both held constant (detached)."""
    s = layout.slices()
    lane = dr.arange(mi.UInt32, B * S)
    flat, size = x, layout.size
    p, n_view = camera_frame(v, x, layout, B, b, n)
    n_cam = mi.Normal3f(n_view.x, -n_view.y, -n_view.z)

    # Pinhole projection (OpenCV pixel convention). The intrinsics enter the kernel as opaque
    # values: as literals every new camera (another photo's EXIF focal length, a fitted one)
    # compiled the whole fit's kernels anew, 2 s on ICT.
    fx, fy, cx, cy, width, height = (dr.opaque(mi.Float, float(a)) for a in (
        camera.fx, camera.fy, camera.cx, camera.cy, camera.width, camera.height))
    z = dr.maximum(p.z, 1e-3)
    uv = mi.Point2f(fx * p.x / z + cx, fy * p.y / z + cy)

    # SH-Lambertian shading with MoFA's gamma in the view frame (channel-major).
    Y = sh_basis(n_view.x, n_view.y, n_view.z)
    g0 = s["gamma"].start
    transfer = [Y] * 3  # per channel
    if occlusion is not None:
        camera_visible, correction, stride = occlusion
        at = b * stride + vid
        if correction is not None:
            transfer = [[Y[i] + dr.gather(mi.Float, correction, (at * 3 + c) * 9 + i)
                         for i in range(9)] for c in range(3)]
    shade = [sum(_per_image(flat, g0 + c * 9 + i, size, b) * transfer[c][i] for i in range(9))
             for c in range(3)]
    # Albedo per lane, again through a single gather out of the GEMM result.
    r3 = dr.arange(mi.UInt32, B * S * 3)
    Rg = dr.gather(mi.Float, R_alb,
                   (r3 // (3 * S)) * row_r + 3 * dr.gather(mi.UInt32, vid, r3 // 3) + r3 % 3)
    albedo = mi.Color3f(*(dr.gather(mi.Float, Rg, 3 * lane + k) for k in range(3)))
    color = mi.Color3f(albedo.x * shade[0], albedo.y * shade[1], albedo.z * shade[2])

    # Visibility: backface culling plus the image rectangle (not differentiated).
    front = dr.detach(dr.dot(n_cam, mi.Vector3f(p))) < 0
    uvd = dr.detach(uv)
    inside = (dr.detach(p.z) > 1e-3) & (uvd.x >= 0) & (uvd.x < width) & \
        (uvd.y >= 0) & (uvd.y < height)
    front = front & (dr.detach(p.z) > 1e-3)
    if occlusion is not None:  # a lane hidden behind the face is neither
        front &= dr.gather(mi.Bool, camera_visible, at)
    visible = front & inside
    shading = mi.Color3f(*shade)
    dr.eval(uv, color, visible, front, p, n_cam, albedo, shading)
    return {"uv": uv, "color": color, "visible": visible, "front": front, "depth": p.z,
            "position": p, "normal": n_cam, "albedo": albedo, "shading": shading}


def splat(render: PointRender, camera: Camera, radius: int = 1) -> np.ndarray:
    """A preview image (B, H, W, 3) for humans: visible points drawn nearest-first.

    Each visible point paints a (2 radius + 1)^2 square; of several points per pixel the
    nearest wins (a per-pixel depth test done in numpy). Not differentiable, not for losses.
    """
    B, S = render.batch, render.per_image
    H, W = camera.height, camera.width
    uv = np.array(dr.detach(render.uv)).T.reshape(B, S, 2)
    col = np.array(dr.detach(render.color)).T.reshape(B, S, 3)
    z = np.array(dr.detach(render.depth)).reshape(B, S)
    vis = np.array(render.visible).reshape(B, S)
    out = np.zeros((B, H, W, 3), dtype=np.float32)
    for bi in range(B):
        keep = np.flatnonzero(vis[bi])
        order = keep[np.argsort(-z[bi, keep])]  # far to near: near points overwrite
        px = np.floor(uv[bi, order]).astype(np.int64)
        for dy in range(-radius, radius + 1):
            for dx in range(-radius, radius + 1):
                x_, y_ = px[:, 0] + dx, px[:, 1] + dy
                ok = (x_ >= 0) & (x_ < W) & (y_ >= 0) & (y_ < H)
                out[bi, y_[ok], x_[ok]] = col[bi, order[ok]]
    return out
