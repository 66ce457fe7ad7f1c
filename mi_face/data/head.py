"""The whole head around a face-area model, for synthetic images that show eyes and a mouth.

A face-area model (ICT-FaceKit's full face area, 9409 vertices) ends at the eyelids and the
lips: rendered alone, its eyes and an open mouth are holes onto whatever lies behind, which no
photo shows and which a landmark detector reads poorly. `Head` is the mesh the face area was
cut from, with the parts a photo shows and the fit does not model: eyeballs (sclera, iris,
pupil), the eye sockets, the mouth socket, gums and tongue, teeth, the back of the head and the
neck. Its first vertices are the face model's and it has the same identity and
expression modes, so a code of the face model poses the whole head; the scored shape stays the
face area's. ICT-FaceKit's helper meshes for real-time rendering (lacrimal fluid, eye blend,
eye occlusion: thin transparent layers over the eye) and its eyelashes (poly strips made for
alpha-blended hair) are left out: as opaque surfaces they would cover the eye or draw a thick
black band along the lids.

Albedo: the face area's from the code (the model's albedo, or a detailed one); the back of the
head, the neck and the eye sockets take the albedo rows (mean and modes) of the nearest face
vertex, so they follow the code's skin; the other parts have fixed colours, the iris drawn per
image from a few eye colours. The eyes look along the model's forward axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError

# ICT-FaceKit's geometry parts (vertex ranges of its 26719-vertex head, from its README).
ICT_PARTS = {"face": (0, 9409), "head and neck": (9409, 11248),
             "mouth socket": (11248, 13294), "eye sockets": (13294, 14062),
             "gums and tongue": (14062, 17039), "teeth": (17039, 21451),
             "eyeballs": (21451, 24591), "lacrimal fluid": (24591, 24999),
             "eye blend": (24999, 25047), "eye occlusion": (25047, 25351),
             "eyelashes": (25351, 26719)}
EYEBALLS = ((21451, 23021), (23021, 24591))
LEFT_OUT = ("lacrimal fluid", "eye blend", "eye occlusion", "eyelashes")
SKIN_LIKE = ("head and neck", "eye sockets")
# Linear-RGB albedo of the parts that are not skin (typical reflectances: a sclera a little
# darker than white, a dark red mouth interior, ivory teeth).
PART_ALBEDO = {"mouth socket": (0.25, 0.07, 0.06), "gums and tongue": (0.35, 0.09, 0.08),
               "teeth": (0.55, 0.50, 0.40)}
SCLERA = (0.55, 0.50, 0.46)
PUPIL = (0.01, 0.01, 0.01)
IRIS_COLOURS = ((0.10, 0.05, 0.02), (0.14, 0.10, 0.04), (0.10, 0.13, 0.16),
                (0.06, 0.04, 0.03))  # brown, hazel, blue-grey, dark brown
IRIS_DEGREES = 27.0  # the iris' angular radius seen from the eyeball's centre (11.5 mm / 12 mm)
PUPIL_DEGREES = 9.0


@dataclass(frozen=True)
class Head:
    """`model`: the whole head (a FaceModel whose first `n_face` vertices are the face
    model's); per vertex (N,) `part_of` its part (an index into `parts`), `eyeball` which eye
    it belongs to (0, 1; -1 elsewhere), `skin_from` the face vertex whose albedo rows a
    skin-like vertex takes (-1 elsewhere) and `eye_zone` (0 sclera, 1 iris, 2 pupil; -1 off
    the eyes): what the albedo of every image needs, computed once."""

    model: object
    n_face: int
    parts: tuple
    part_of: np.ndarray
    eyeball: np.ndarray
    skin_from: np.ndarray
    eye_zone: np.ndarray

    def around(self, face, rng: np.random.Generator):
        """The whole head with `face`'s albedo (mean and modes, e.g. a detailed one) on the
        face area and the parts' own elsewhere (see the module docstring)."""
        m = self.model
        if face.n_vertices != self.n_face or face.albedo_basis.shape[0] != \
                m.albedo_basis.shape[0]:
            raise ConfigError(f"{face.name} is not the face area of {m.name}")
        mean = np.array(m.albedo_mean, dtype=np.float64)
        basis = np.zeros_like(m.albedo_basis, dtype=np.float64)
        mean[:self.n_face], basis[:, :self.n_face] = face.albedo_mean, face.albedo_basis
        skin = self.skin_from >= 0
        near = self.skin_from[skin]
        mean[skin], basis[:, skin] = mean[near], basis[:, near]
        for name, colour in PART_ALBEDO.items():
            mean[self.part_of == self.parts.index(name)] = colour
        iris = IRIS_COLOURS[rng.integers(len(IRIS_COLOURS))]
        for zone, colour in enumerate((SCLERA, iris, PUPIL)):
            mean[self.eye_zone == zone] = colour
        return m.with_albedo(mean.astype(np.float32), basis.astype(np.float32),
                             m.albedo_sigma, f"{face.albedo_source}, head parts")


def whole_head(spec: str, model) -> Head:
    """The Head of the model `load_model(spec)` gave, for the models whose whole head mi_face
    knows (ICT-FaceKit's full face area: `spec` "ict"); else one ConfigError."""
    if spec not in ("ict", "ict-face"):
        raise ConfigError(f"the whole head is known for the ict model only, not {spec!r} (the "
                          "built-in model's mesh is its whole face, eyes included)")
    from ..model.importers import load_model

    return ict_head(model, load_model("ict-full"))


def ict_head(face_model, full_model) -> Head:
    """The Head of ICT-FaceKit's face-area model `face_model` from the whole ICT head
    `full_model` (`load_model("ict-full")`), the helper meshes left out."""
    n = face_model.n_vertices
    if full_model.n_vertices != ICT_PARTS["eyelashes"][1] or \
            not np.array_equal(full_model.mean_shape[:n], face_model.mean_shape):
        raise ConfigError(f"{full_model.name} is not the whole head of {face_model.name}")
    parts = tuple(p for p in ICT_PARTS if p not in LEFT_OUT)
    part_of = np.full(full_model.n_vertices, -1)
    eyeball = np.full(full_model.n_vertices, -1)
    for name, (a, b) in ICT_PARTS.items():
        if name not in LEFT_OUT:
            part_of[a:b] = parts.index(name)
    part_of[n:ICT_PARTS["face"][1]] = parts.index("head and neck")  # a narrower face area
    for k, (a, b) in enumerate(EYEBALLS):
        eyeball[a:b] = k
    kept = np.flatnonzero(part_of >= 0)
    model = full_model.restricted(kept, name=f"{full_model.name} (head)")
    part_of, eyeball = part_of[kept], eyeball[kept]
    V = model.mean_shape
    skin = np.isin(part_of, [parts.index(p) for p in SKIN_LIKE])
    skin_from = np.full(len(V), -1)
    from scipy.spatial import cKDTree

    skin_from[skin] = cKDTree(V[:n]).query(V[skin])[1]
    return Head(model, n, parts, part_of, eyeball, skin_from, _eye_zones(V, eyeball))


def _eye_zones(V: np.ndarray, eyeball: np.ndarray) -> np.ndarray:
    """(N,) sclera 0, iris 1, pupil 2 (-1 off the eyes) by each eyeball vertex's angle from
    its eyeball's front pole (the vertex farthest forward, +z), seen from the eyeball's
    centre (the mean of its vertices)."""
    zone = np.full(len(V), -1)
    for k in (0, 1):
        on = eyeball == k
        E = V[on]
        c = E.mean(0)
        pole = E[np.argmax(E[:, 2])] - c
        d = E - c
        cos = d @ pole / np.maximum(np.linalg.norm(d, axis=1) * np.linalg.norm(pole), 1e-9)
        angle = np.degrees(np.arccos(np.clip(cos, -1, 1)))
        zone[on] = np.where(angle < PUPIL_DEGREES, 2, np.where(angle < IRIS_DEGREES, 1, 0))
    return zone
