"""Face model learning from multi-frame data, FML (thesis ch. 6): an identity model learned
from scratch, on a deformation graph, with multi-frame consistency.

    g = g_bar + Theta_s alpha                                        (eq. 6.1, graph nodes)
    v = v_bar + S OCL(Theta_s) alpha + B delta                       (eq. 6.3)
    OCL(Theta) = Theta - B_G (B_G^T B_G)^-1 B_G^T Theta               (eq. 6.4-6.5)
    r = r_bar + Theta_a beta                                         (eq. 6.6)

The graph is the template decimated to `nodes` vertices (the mesh autoencoders' quadric
decimation), S the linear-blend skinning of the mesh to it (each vertex to its 4 nearest
nodes, Sumner et al. 2007's weights), B the model's fixed expression basis and B_G its
least-squares graph-domain counterpart, orthonormalised, so that the learned identity can
never express an expression. Theta_s, Theta_a and r_bar are learned; the network regresses
alpha and beta once per person from all its frames (average pooling of the frames' feature
maps, so any number of frames works) and pose, light and expression per frame (Siamese
towers: one backbone for every frame).

    net = FMLNet(model, graph, encoder)
    code = net(images, frames=M)                     # FMLCode: P people x M frames
    loss = FMLDecoder(model, camera)(code, images, landmarks, confidence)   # (P * M,)

The decoder renders every frame through `dr.wrap` with the Dr.Jit point integrator and
evaluates `losses.fml_energy` (eq. 6.8-6.12). Notes and the experiment:
docs/model_learning.md, "Face model learning, FML (ch. 6)".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from ..backend import dr, mi
from ..camera import Camera
from ..energy import LaneSampler
from ..integrators.point import PointIntegrator
from ..losses import FMLWeights, fml_energy
from .decoder import CameraVisibility, draw_lanes, lane_weights
from .encoders import Encoder, ResidualBlock

SKINNING_NODES = 4  # nodes per vertex (Sumner et al. 2007 use k = 4)
# Initial RMS size of a learned mode: 1 mm of node displacement, 0.05 of reflectance.
INITIAL_SCALE = {"identity": 1.0, "appearance": 0.05}
# What the identity and appearance heads read: "branch", the thesis' identity branch on the
# towers' mid-level features; "towers", the towers' own pooled features (those their code
# head reads), averaged over the frames (docs/notes/model-learning-log.md, "An identity read
# from the towers").
IDENTITY_FEATURES = ("branch", "towers")
# Learning-rate multipliers over the run's `lr` (config `fml_lr`).
FML_LR = {"identity_branch": 1.0, "identity": 1.0, "appearance": 1.0}


@dataclass(frozen=True)
class DeformationGraph:
    """The template's deformation graph: `nodes` (G,) template vertex ids, `weights` (N, G)
    sparse skinning S (rows sum to 1), `edges` (E, 2) node pairs that skin a common vertex
    (the neighbourhoods of eq. 6.10)."""

    nodes: np.ndarray
    weights: object  # scipy.sparse.csr_matrix
    edges: np.ndarray


def deformation_graph(model, nodes: int = 521) -> DeformationGraph:
    """The graph of `model`'s mean shape with `nodes` nodes (thesis: 521), cached
    (`model.cache`: the decimation takes about 20 s)."""
    import scipy.sparse as sp

    from ..errors import ConfigError
    from ..model.cache import cached_arrays

    # the graph decimates the mesh: at most a quarter of its vertices stay nodes
    if not 4 <= nodes <= model.n_vertices // 4:
        raise ConfigError(f"graph_nodes must be between 4 and {model.n_vertices // 4} for "
                          f"{model.name} ({model.n_vertices} vertices), got {nodes}")
    key = b"".join(np.ascontiguousarray(a).tobytes() for a in (
        model.mean_shape, model.triangles, np.array([nodes, SKINNING_NODES])))
    out = cached_arrays("deformation_graph", key, lambda: _graph(model, nodes))
    N, G = model.n_vertices, len(out["nodes"])
    rows = np.repeat(np.arange(N), SKINNING_NODES)
    S = sp.csr_matrix((out["weights"].ravel(), (rows, out["neighbours"].ravel())),
                      shape=(N, G))
    return DeformationGraph(out["nodes"], S, out["edges"])


def _graph(model, n_nodes: int) -> dict:
    from scipy.spatial import cKDTree

    from .mesh.sampling import decimate

    V = model.mean_shape.astype(np.float64)
    kept, _ = decimate(V, model.triangles, n_nodes)
    # Sumner et al. 2007: w_j = (1 - |v - g_j| / d_max)^2 over the k nearest nodes, d_max the
    # distance to the (k + 1)-th, normalised to sum 1.
    dist, idx = cKDTree(V[kept]).query(V, SKINNING_NODES + 1)
    w = np.maximum(1.0 - dist[:, :SKINNING_NODES] / np.maximum(dist[:, -1:], 1e-9), 0.0) ** 2
    w[w.sum(1) == 0, 0] = 1.0  # a vertex on a node
    w /= w.sum(1, keepdims=True)
    nb = idx[:, :SKINNING_NODES]
    pairs = np.stack(np.broadcast_arrays(nb[:, :, None], nb[:, None, :]), -1).reshape(-1, 2)
    pairs = pairs[pairs[:, 0] < pairs[:, 1]]
    return {"nodes": kept.astype(np.int64), "weights": w.astype(np.float32),
            "neighbours": nb.astype(np.int64), "edges": np.unique(pairs, axis=0)}


def expression_complement(model, graph: DeformationGraph) -> np.ndarray:
    """(3G, b) orthonormal columns spanning B_G, the graph-domain expression basis: S B_G = B
    solved in the least-squares sense per mode and axis (eq. 6.4), then orthonormalised (QR);
    OCL removes this span from the identity basis. Rows are node-major (3 node + axis)."""
    S = graph.weights
    G = S.shape[1]
    StS = (S.T @ S).toarray()  # positive definite: every node skins its own vertex
    B = model.exp_basis.astype(np.float64)  # (b, N, 3)
    BG = np.stack([np.linalg.solve(StS, S.T @ B[:, :, c].T) for c in range(3)], 1)  # (G, 3, b)
    Q, _ = np.linalg.qr(BG.reshape(3 * G, -1))
    return Q


def ocl(theta: torch.Tensor, Q: torch.Tensor) -> torch.Tensor:
    """Eq. 6.4-6.5 with B_G's orthonormal columns Q (3G, b): theta (3G, g) minus its
    projection onto span(B_G), so that B_G^T OCL(theta) = 0."""
    return theta - Q @ (Q.T @ theta)


@dataclass
class FMLCode:
    """The network's output for P people x M frames (frame f of person p is row p M + f):
    per-frame codes (P M, size) of the model without identity and albedo modes, identity
    alpha (P, g) and appearance beta (P, a), and what they decode to: the graph node
    displacements (P, G, 3) mm, per-frame vertex offsets S OCL(Theta_s) alpha (P M, N * 3)
    and albedos r_bar + Theta_a beta (P M, N * 3)."""

    frames: torch.Tensor
    alpha: torch.Tensor
    beta: torch.Tensor
    node_displacement: torch.Tensor
    vertex_offset: torch.Tensor
    albedo: torch.Tensor


class FMLNet(nn.Module):
    """Siamese per-frame towers (one backbone) for pose, light and expression; a multi-frame
    identity branch on the towers' mid-level features, averaged over a person's frames (or,
    with `identity_features="towers"`, the frames' average of the towers' own pooled
    features, read by the identity and appearance heads directly); the learned identity and
    appearance models."""

    def __init__(self, model, graph: DeformationGraph, encoder: Encoder, identity: int = 64,
                 appearance: int = 64, identity_features: str = "branch"):
        super().__init__()
        if identity_features not in IDENTITY_FEATURES:
            from ..errors import ConfigError

            raise ConfigError(f"identity_features must be one of {IDENTITY_FEATURES}, got "
                              f"{identity_features!r}")
        self.identity_features = identity_features
        from ..model.albedo import manifold_harmonics

        self.model_vertices = model.n_vertices
        self.frame_model = frame_model(model)
        layout = self.frame_model.layout()
        self.encoder = encoder  # its backbone is the towers; its head the per-frame code
        bb = encoder.backbone
        if not hasattr(bb, "layers"):
            from ..errors import ConfigError

            raise ConfigError("FML needs the resnet18 encoder (its identity branch reads the "
                              "towers' mid-level features)")
        if identity_features == "branch":
            mid = bb.layers[3].c2.out_channels  # after the second stage
            self.identity_branch = nn.Sequential(ResidualBlock(mid, 2 * mid, 2),
                                                 ResidualBlock(2 * mid, 4 * mid, 2))
            self.identity_pool = nn.Sequential(ResidualBlock(4 * mid, 8 * mid, 2),
                                               nn.AdaptiveAvgPool2d(1), nn.Flatten())
            features = 8 * mid
        else:  # the towers' own pooled features, the ones their code head reads
            features = bb.out_features
        self.heads = nn.ModuleDict({"alpha": nn.Linear(features, identity),
                                    "beta": nn.Linear(features, appearance)})
        for lin in self.heads.values():
            nn.init.zeros_(lin.weight)
            nn.init.zeros_(lin.bias)
        N, G = model.n_vertices, len(graph.nodes)
        # S and B_G follow from the model and the graph: rebuilt, not stored in checkpoints.
        S = graph.weights.tocoo()
        self.register_buffer("skinning", torch.sparse_coo_tensor(
            np.stack([S.row, S.col]), S.data.astype(np.float32), (N, G),
            check_invariants=True).coalesce(), persistent=False)
        self.register_buffer("complement", torch.from_numpy(
            expression_complement(model, graph).astype(np.float32)), persistent=False)
        # Smooth starting modes (the face area's manifold harmonics, one axis or channel each):
        # with zero bases and zero-initialised heads no gradient would reach either.
        face, fields = manifold_harmonics(model, max(1, -(-max(identity, appearance) // 3)))
        at = np.full(N, -1)
        at[face] = np.arange(len(face))
        node_rows = at[graph.nodes]
        theta_s = np.zeros((G, 3, identity), np.float32)
        for k in range(identity):
            ok = node_rows >= 0
            theta_s[ok, k % 3, k] = INITIAL_SCALE["identity"] * fields[node_rows[ok], k // 3]
        theta_a = np.zeros((appearance, N, 3), np.float32)
        for k in range(appearance):
            theta_a[k, face, k % 3] = INITIAL_SCALE["appearance"] * fields[:, k // 3]
        self.identity_basis = nn.Parameter(torch.from_numpy(theta_s.reshape(3 * G, identity)))
        self.appearance_basis = nn.Parameter(torch.from_numpy(theta_a))
        tone = model.albedo_mean[model.face_mask].mean(0)  # a constant skin tone (ch. 6.2.2)
        self.appearance_mean = nn.Parameter(torch.from_numpy(
            np.broadcast_to(tone, (N, 3)).astype(np.float32).copy()))
        self.layout = layout

    def param_groups(self, lr: float, part_lr: dict | None = None,
                     model_lr: dict | None = None) -> list[dict]:
        """The towers' groups (`Encoder.param_groups`), the identity branch with its heads,
        the learned identity basis and the learned appearance (mean and basis), the last three
        at `lr` times their `model_lr` multipliers (`FML_LR`). Adam's steps are in the
        parameters' own units, so the face model's rate is a step in mm (identity, per unit
        coefficient) and in albedo (appearance), not a network weight's; the thesis trains
        with AdaDelta, whose steps scale with the parameter, and gives no rate for FML."""
        rates = {**FML_LR, **(model_lr or {})}
        groups = self.encoder.param_groups(lr, part_lr)
        identity = [p for name, p in self.named_parameters()  # the branch only if it has one
                    if name.startswith(("identity_branch.", "identity_pool.", "heads."))]
        groups.append({"params": identity,
                       "lr": lr * rates["identity_branch"], "name": "identity_branch"})
        groups.append({"params": [self.identity_basis], "lr": lr * rates["identity"],
                       "name": "identity_basis"})
        groups.append({"params": [self.appearance_basis, self.appearance_mean],
                       "lr": lr * rates["appearance"], "name": "appearance"})
        return groups

    def forward(self, images: torch.Tensor, frames: int) -> FMLCode:
        """images (P * M, 3, H, W) linear RGB, frame f of person p at row p * M + f."""
        bb = self.encoder.backbone
        s = self.encoder.input_size
        if s and max(images.shape[-2:]) > s:
            images = nn.functional.interpolate(images, size=(s, s), mode="area")
        low = bb.layers[:4](bb.stem(images))  # the towers' mid-level features
        towers = bb.pool(bb.layers[4:](low))
        per_frame = self.encoder.head(towers)
        P = images.shape[0] // frames
        if self.identity_features == "branch":
            ident = self.identity_branch(low)
            pooled = ident.reshape(P, frames, *ident.shape[1:]).mean(1)  # any number of frames
            f = self.identity_pool(pooled)
        else:
            f = towers.reshape(P, frames, -1).mean(1)
        alpha, beta = self.heads["alpha"](f), self.heads["beta"](f)
        G = self.complement.shape[0] // 3
        t = (ocl(self.identity_basis, self.complement) @ alpha.T).T.reshape(P, G, 3)
        offset = torch.sparse.mm(self.skinning, t.permute(1, 0, 2).reshape(G, -1))
        offset = offset.reshape(-1, P, 3).permute(1, 0, 2).reshape(P, -1)
        albedo = self.appearance_mean.reshape(1, -1) + beta @ self.appearance_basis.reshape(
            beta.shape[1], -1)
        each = lambda x: x.repeat_interleave(frames, 0)  # noqa: E731
        return FMLCode(per_frame, alpha, beta, t, each(offset), each(albedo))


def frame_model(model):
    """The model a frame's code belongs to: no identity and no albedo modes (FML learns
    both), the fixed expression basis."""
    return model.truncated(n_id=0, n_alb=0)


class FMLDecoder(torch.nn.Module):
    """Every frame rendered in Dr.Jit and the FML energy, as a torch module (dr.wrap)."""

    def __init__(self, model, graph: DeformationGraph, camera: Camera,
                 weights: FMLWeights | None = None, samples: int | None = None, seed=0,
                 visibility: bool = False, foreshortening: bool = False):
        super().__init__()
        self.model = frame_model(model)
        self.visibility = CameraVisibility(self.model) if visibility else None
        self.foreshortening = foreshortening
        self.camera = camera
        self.w = weights or FMLWeights()
        self.integ = PointIntegrator(self.model)
        self.layout = self.model.layout()
        self.sampler = LaneSampler(model.face_vertices, samples, seed)
        self.graph_edges = graph.edges
        self.n_nodes = len(graph.nodes)
        from ..geometry import edges as mesh_edges

        self.mesh_edges = mesh_edges(model.triangles)

    def forward(self, code: FMLCode, images: torch.Tensor, frames: int,
                landmarks_uv: torch.Tensor | None = None,
                landmarks_conf: torch.Tensor | None = None) -> torch.Tensor:
        """(P * M,) energies of the frames; images (P * M, H, W, 3) linear RGB, optional
        landmarks (P * M, 68, 2) px and confidences (P * M, 68)."""
        B = code.frames.shape[0]
        lanes = draw_lanes(self, B, landmarks_uv, landmarks_conf)
        N = self.model.n_vertices
        # The appearance sparsity runs over the mesh edges between the sampled lanes: the
        # lanes of vertex ids, then the edges both of whose ends were drawn.
        ids = lanes.vertex_ids
        S = ids.shape[1]
        lane_of = np.full((B, N), -1, np.int64)
        lane_of[np.arange(B)[:, None], ids] = np.arange(S)[None] + np.arange(B)[:, None] * S
        a, b = lane_of[:, self.mesh_edges[:, 0]], lane_of[:, self.mesh_edges[:, 1]]
        both = (a >= 0) & (b >= 0)
        lane_edges = tuple(mi.UInt32(e[both].astype(np.uint32)) for e in (a, b))
        P = B // frames
        ge = self.graph_edges
        off = (np.arange(P) * self.n_nodes)[:, None]
        graph_edges = tuple(mi.UInt32((ge[:, k][None] + off).ravel().astype(np.uint32))
                            for k in (0, 1))
        base_albedo = torch.from_numpy(np.array(self.model.albedo_mean.reshape(1, -1)))
        occlusion = None if self.visibility is None else self.visibility(
            self.integ, self.camera, code.frames, ids, code.vertex_offset)

        @dr.wrap(source="torch", target="drjit")
        def wrapped(x, offset, albedo_offset, t, img):
            r = self.integ.render(x, self.camera, ids, vertex_offset=offset.array,
                                  albedo_offset=albedo_offset.array, occlusion=occlusion)
            return fml_energy(r, img, self.w, code=(x, self.layout),
                              landmark_targets=lanes.landmark_targets,
                              nodes=dr.unravel(mi.Vector3f, t.array), n_nodes=self.n_nodes,
                              graph_edges=graph_edges, lane_edges=lane_edges, frames=frames,
                              lane_weights=lane_weights(self, r))

        return wrapped(code.frames.float().contiguous(),
                       code.vertex_offset.float().contiguous(),
                       (code.albedo - base_albedo).float().contiguous(),
                       code.node_displacement.float().contiguous(),
                       images.float().contiguous())
