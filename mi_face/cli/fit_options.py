"""The fitting options `mi-face fit` and `mi-face bench fit` share, read from the settings.

Each option sets one field of `fitting.FitSettings` (or of its `opt`, `path` or `refine`
settings); its default is that field's and is not repeated here. `settings_from_args` builds
the settings from the options given; `settings_tag` names a benchmark run by them.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

from ..errors import ConfigError


def _names(text: str) -> tuple:
    return tuple(s.strip() for s in text.split(",") if s.strip())


def _on_off(text: str) -> bool:
    return text == "on"


@dataclass(frozen=True)
class FitOption:
    flag: str
    field: tuple  # ("opt", "iterations"): FitSettings().opt.iterations
    help: str
    parse: Callable = str  # the argparse value -> the field's
    kind: dict = dataclasses.field(default_factory=dict)  # type / choices / metavar
    tag: str = ""  # a benchmark run's name part, "{}" the option's text
    show: Callable | None = None  # the default as the user writes it, where not the field's


def _part_names(parts: tuple) -> str:
    from ..fitting.problem import part_names

    return ",".join(part_names(parts))


def _samples(text: str):
    n = int(text)
    return None if n == 0 else n


def _options() -> list[FitOption]:
    # No choices from the settings modules here: building the parser must not start Dr.Jit
    # (`mi-face doctor` reports a broken backend); the settings refuse a bad value instead.
    on_off = {"choices": ["on", "off"]}
    return [
        FitOption("--opt-parts", ("opt", "parts"), "what Opt may change, comma-separated from "
                  "identity, expression, albedo, pose, light (albedo,pose,light keeps the "
                  "landmark stage's shape; identity,expression,albedo,pose,light lets Opt "
                  "change the shape too)", _names, {"metavar": "PARTS"}, tag="opt-{}",
                  show=_part_names),
        FitOption("--visibility", ("opt", "visibility"), "what Opt's shading knows of "
                  "occlusion: off (backface culling), camera (+ ray-cast camera visibility), "
                  "shadows (+ the face's own shadows), bounce (+ the light it reflects onto "
                  "itself)", kind={"metavar": "off|camera|shadows|bounce"}, tag="vis-{}"),
        FitOption("--robust", ("opt", "robust"), "Cauchy weights on Opt's photometric "
                  "residuals, so that what the model cannot explain (eyes, hair, highlights, "
                  "the background at the silhouette) does not pull the shape", _on_off,
                  on_off, tag="robust-{}"),
        FitOption("--foreshortening", ("opt", "foreshortening"), "weigh Opt's photometric "
                  "residuals by each vertex's view cosine, so that grazing vertices at the "
                  "outline count by the pixels they cover", _on_off, on_off,
                  tag="foreshortening-{}"),
        FitOption("--albedo-detail", ("opt", "albedo_detail"), "smooth skin-colour detail "
                  "Opt may add to the albedo (K manifold harmonics as melanin and blood "
                  "changes), so that blotches and redness do not pull the shape; 0: the "
                  "albedo modes only", int, {"metavar": "K"}, tag="albedo-detail-{}"),
        FitOption("--gradient-sigma", ("opt", "gradient_sigma_px"), "the scale of the image "
                  "gradient in Opt's Jacobian: a Gaussian of PX pixels keeps the pixel noise "
                  "out of the shape's steps; 0: the exact Jacobian", float,
                  {"metavar": "PX"}, tag="grad-sigma-{}"),
        FitOption("--iterations", ("opt", "iterations"), "Opt's Gauss-Newton steps on all "
                  "its parts, after its pose-only steps", int, {"metavar": "N"},
                  tag="iterations-{}"),
        FitOption("--samples", ("opt", "samples"), "Opt's face-area vertices per step (0: "
                  "all; more: slower steps, less sampling noise)", _samples,
                  {"metavar": "N"}, tag="samples-{}"),
        FitOption("--stages", ("stages",), "comma-separated subset of landmarks,opt,path,"
                  "refine, run in that order (path: Mitsuba's differentiable path tracing "
                  "after Opt; refine: per-vertex detail from shading; docs/fitting.md says "
                  "when each helps)", _names, {"metavar": "A,B"}, tag="stages-{}"),
        FitOption("--path-seconds", ("path", "seconds"), "the path stage's time budget per "
                  "fit, after its first iteration (which compiles the kernels)", float,
                  {"metavar": "S"}, tag="path-{}s"),
        FitOption("--optimizer", ("opt", "optimizer"), "Opt's optimizer: Gauss-Newton, or "
                  "Adam on the same energy (for comparison; Adam shades without visibility "
                  "and robust weights)", kind={"metavar": "gn|adam"}, tag="optimizer-{}"),
        FitOption("--landmark-noise", ("sigma_px",), "the landmarks' detection noise, which "
                  "weighs them against the model's prior in the landmark stage and against "
                  "the photo in Opt and the path stage: about 2 for exact or sub-pixel "
                  "landmarks, 4 for detections a few pixels off", float, {"metavar": "PX"},
                  tag="landmark-noise-{}"),
        FitOption("--path-spp", ("path", "spp"), "the path stage's samples per pixel and "
                  "iteration", int, {"metavar": "N"}, tag="path-spp-{}"),
        FitOption("--path-integrator", ("path", "integrator"), "the path stage's integrator: "
                  "direct_projective (direct light and shadows) or prb_projective (+ "
                  "interreflection)", kind={"metavar": "NAME"}, tag="path-{}"),
        FitOption("--refine-iterations", ("refine", "iterations"), "Refine's Adam steps",
                  int, {"metavar": "N"}, tag="refine-{}"),
    ]


def _default(field: tuple):
    from ..fitting import FitSettings

    value = FitSettings()
    for name in field:
        value = getattr(value, name)
    return value


def _shown(value) -> str:
    if isinstance(value, tuple):
        return ",".join(map(str, value))
    if isinstance(value, bool):
        return "on" if value else "off"
    return "0 (all)" if value is None else str(value)


class _LazyDefaultHelp(argparse.Action):
    """A store action whose help names its settings field's default, read only when help is
    shown: the settings modules load Dr.Jit, which parsing must not."""

    def __init__(self, *args, field: tuple = (), show=None, **kwargs):
        self._field, self._show = field, show or _shown
        super().__init__(*args, **kwargs)

    @property
    def help(self):
        shown = self._show(_default(self._field))
        return f"{self._help} (default {shown})"

    @help.setter
    def help(self, text):
        self._help = text

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, values)


def add_fit_options(parser, skip: tuple = ()) -> None:
    """Add the shared fitting options to an argparse parser (all but the flags in `skip`);
    each one's default, shown in its help, is its settings field's."""
    for o in _options():
        if o.flag not in skip:
            parser.add_argument(o.flag, default=None, help=o.help, action=_LazyDefaultHelp,
                                field=o.field, show=o.show, **o.kind)


def settings_from_args(args, **fields):
    """The `FitSettings` of the options given (the others keep their defaults), with
    `fields` (e.g. fit_focal=True) set as well."""
    from ..fitting import FitSettings

    nested: dict = {"opt": {}, "path": {}, "refine": {}}
    for o in _options():
        text = getattr(args, o.flag[2:].replace("-", "_"), None)
        if text is None:
            continue
        try:
            value = o.parse(text)
        except ValueError:
            raise ConfigError(f"{o.flag}: {text!r} is not a valid value") from None
        if len(o.field) == 1:
            fields[o.field[0]] = value
        else:
            nested[o.field[0]][o.field[1]] = value
    base = FitSettings()
    for part, changes in nested.items():
        if changes:
            fields[part] = dataclasses.replace(getattr(base, part), **changes)
    return FitSettings(**fields)


def settings_tag(args) -> str:
    """The name part of a benchmark run by the options given: `_vis-off_iterations-2`."""
    tag = ""
    for o in _options():
        text = getattr(args, o.flag[2:].replace("-", "_"), None)
        if text is not None:
            shown = "+".join(_names(text)) if o.parse is _names else \
                f"{float(text):g}" if o.parse is float else text
            tag += "_" + o.tag.format(shown)
    return tag
