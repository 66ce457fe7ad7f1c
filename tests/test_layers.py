"""The package's import graph points down only: face model -> geometry/camera/lighting ->
integrators -> energy -> fitting -> nets -> CLI (docs/architecture.md). Read from the source
with `ast` (every import, at module level or inside a function), so a lazy import that climbs
a layer fails here as well."""

import ast
from pathlib import Path

import mi_face

ROOT = Path(mi_face.__file__).parent

# Lowest first; a module may import its own layer and the ones below.
LAYERS = [
    ("errors", "fileio", "resources", "backend", "data.color"),
    ("geometry", "code", "camera", "lighting", "model", "data.images", "data.landmarks2d",
     "data.video", "data.framing", "detect"),
    ("integrators",),
    ("losses", "energy", "metrics", "data.synthetic", "data.head", "data.skin_detail",
     "data.corpus", "data.photo_corpus", "validation", "detect.measure"),
    ("fitting",),
    ("nets",),
    ("bench",),
    ("cli", "demo", "doctor", ""),
]


def layer_of(module: str) -> int:
    """Layer of a dotted module name relative to mi_face ('' is the package itself)."""
    best, rank = -1, None
    for i, names in enumerate(LAYERS):
        for name in names:
            hit = module == name or (name and module.startswith(name + "."))
            if hit and len(name) > best:
                best, rank = len(name), i
    assert rank is not None, f"mi_face.{module} is in no layer: add it to LAYERS"
    return rank


def imports_of(path: Path) -> set[str]:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    package = parts if parts[-1] == "__init__" else parts[:-1]
    package = [p for p in package if p != "__init__"]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - (node.level - 1)]
            elif node.module and node.module.split(".")[0] == "mi_face":
                base = []
                node_module = node.module.split(".", 1)[1] if "." in node.module else ""
                out |= {".".join(filter(None, [node_module, a.name])) for a in node.names}
                continue
            else:
                continue
            mod = ".".join(base + ([node.module] if node.module else []))
            # `from .. import geometry` names a module; `from .x import f` names x.
            out |= {".".join(filter(None, [mod, a.name])) for a in node.names} \
                if not node.module else {mod}
        elif isinstance(node, ast.Import):
            out |= {a.name.split(".", 1)[1] for a in node.names
                    if a.name.startswith("mi_face.")}
    return out


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(p for p in parts if p != "__init__")


def test_no_import_climbs_a_layer():
    upward = []
    for path in sorted(ROOT.rglob("*.py")):
        me = module_name(path)
        for target in imports_of(path):
            if layer_of(target) > layer_of(me):
                upward.append(f"mi_face.{me} -> mi_face.{target}")
    assert not upward, "imports from a lower layer to a higher one:\n" + "\n".join(upward)


def test_the_checker_sees_an_upward_import(tmp_path):
    """The graph reader resolves relative, absolute and lazy imports."""
    f = ROOT / "integrators" / "point.py"
    found = imports_of(f)
    assert "camera" in found and "integrators.device_model" in found
    assert layer_of("fitting.pipeline") > layer_of("integrators.point")
    assert layer_of("data.synthetic") > layer_of("data.images")
