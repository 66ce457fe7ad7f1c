"""MoFA encoders in plain PyTorch: image (B, 3, H, W) -> code vector (B, size).

Two backbones (no torchvision): an AlexNet-like CNN (thesis ch. 4.7 uses AlexNet) and a
ResNet-18-like one. Both end in a `grid` x `grid` average pool whose cells are flattened, not
in a global average: the code must say where the face is, and a global average throws away
where the features are (`benchmarks/mofa_signal.py` measures how much faster the grid learns
pose). The encoder shrinks larger inputs to `input_size` (area average) first, so callers pass
full images; at 120 px from a 240 px corpus a step costs about half.

The code head is one zero-initialised linear layer per code part, added to the mean code, so
that the first prediction is the mean face in the middle of the image, lit by the ambient SH
term (thesis: "all weights in the last fully connected layer are initialized
to zero ... the ambient coefficients have an offset"). Each part's layer is its own parameter
group, so its learning rate can be scaled (thesis: Z translation 0.0005 vs 0.1 for the rest).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

# Learning-rate multipliers per head part (relative to the base rate), after the thesis.
PART_LR = {"alpha": 1.0, "delta": 1.0, "beta": 1.0, "rotation": 1.0, "translation_xy": 1.0,
           "translation_z": 0.005, "gamma": 1.0}
# Output units per head part: the code moves by `scale` per unit of the linear layer, which
# puts millimetres and radians on the scale of the prior units.
PART_SCALE = {"alpha": 1.0, "delta": 1.0, "beta": 1.0, "rotation": 0.1, "translation_xy": 10.0,
              "translation_z": 100.0, "gamma": 0.3}


def _head_slices(layout) -> dict[str, slice]:
    s = layout.slices()
    t = s["translation"]
    out = {k: s[k] for k in ("alpha", "delta", "beta", "rotation", "gamma")}
    out["translation_xy"] = slice(t.start, t.start + 2)
    out["translation_z"] = slice(t.start + 2, t.stop)
    return {k: v for k, v in out.items() if v.stop > v.start}


class InwardClamp(torch.autograd.Function):
    """clamp(x, 0, 1) whose gradient also passes outside [0, 1] where it points back inside.

    A plain clamp's gradient is zero outside the range, and the blendshape weights start at 0,
    its edge: a weight pushed below 0 once is dead for that image and never comes back
    (measured on a 10000-step run: 97.5 % of the held-out weights sat below 0). Here a descent
    step that would move x towards [0, 1] is let through, one that would move it further out
    is stopped, so a weight the loss wants switched on revives."""

    @staticmethod
    def forward(ctx, x):
        ctx.save_for_backward(x)
        return x.clamp(0.0, 1.0)

    @staticmethod
    def backward(ctx, g):
        (x,) = ctx.saved_tensors
        # Descent moves x by -g: inward below 0 when g < 0, above 1 when g > 0.
        keep = ((x >= 0) & (x <= 1)) | ((x < 0) & (g < 0)) | ((x > 1) & (g > 0))
        return g * keep


class CodeHead(nn.Module):
    """Features (B, F) -> code (B, size) = mean code + per-part scaled linear maps."""

    def __init__(self, features: int, layout, mean_code: np.ndarray,
                 blendshapes: bool = False):
        super().__init__()
        self.size = layout.size
        # Blendshape weights live in [0, 1]: clamped (see InwardClamp for the gradient).
        self.delta = layout.slices()["delta"] if blendshapes else None
        self.slices = _head_slices(layout)
        self.parts = nn.ModuleDict({k: nn.Linear(features, v.stop - v.start)
                                    for k, v in self.slices.items()})
        for lin in self.parts.values():
            nn.init.zeros_(lin.weight)
            nn.init.zeros_(lin.bias)
        self.register_buffer("mean", torch.as_tensor(mean_code, dtype=torch.float32))

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        order = sorted(self.slices.items(), key=lambda kv: kv[1].start)
        pieces = [PART_SCALE[k] * self.parts[k](f) for k, _ in order]
        x = self.mean + torch.cat(pieces, dim=1)
        if self.delta is not None and self.delta.stop > self.delta.start:
            d = self.delta
            x = torch.cat([x[:, :d.start], InwardClamp.apply(x[:, d]), x[:, d.stop:]], 1)
        return x


class AlexNetLike(nn.Module):
    def __init__(self, width: int = 64, grid: int = 3):
        super().__init__()
        w = width
        self.features = nn.Sequential(
            nn.Conv2d(3, w, 11, 4, 2), nn.ReLU(inplace=True), nn.MaxPool2d(3, 2),
            nn.Conv2d(w, 3 * w, 5, padding=2), nn.ReLU(inplace=True), nn.MaxPool2d(3, 2),
            nn.Conv2d(3 * w, 6 * w, 3, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(6 * w, 4 * w, 3, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(4 * w, 4 * w, 3, padding=1), nn.ReLU(inplace=True),
            nn.AdaptiveAvgPool2d(grid))
        self.fc = nn.Sequential(nn.Flatten(), nn.Linear(4 * w * grid * grid, 16 * w),
                                nn.ReLU(inplace=True))
        self.out_features = 16 * w

    def forward(self, x):
        return self.fc(self.features(x))


class ResidualBlock(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int):
        super().__init__()
        self.c1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.b1 = nn.BatchNorm2d(cout)
        self.c2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.b2 = nn.BatchNorm2d(cout)
        self.skip = nn.Sequential() if stride == 1 and cin == cout else nn.Sequential(
            nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x):
        y = torch.relu(self.b1(self.c1(x)))
        return torch.relu(self.b2(self.c2(y)) + self.skip(x))


class ResNet18Like(nn.Module):
    def __init__(self, width: int = 64, grid: int = 4):
        super().__init__()
        w = width
        self.stem = nn.Sequential(nn.Conv2d(3, w, 7, 2, 3, bias=False), nn.BatchNorm2d(w),
                                  nn.ReLU(inplace=True), nn.MaxPool2d(3, 2, 1))
        layers, cin = [], w
        for i, cout in enumerate((w, 2 * w, 4 * w, 8 * w)):
            layers += [ResidualBlock(cin, cout, 1 if i == 0 else 2), ResidualBlock(cout, cout, 1)]
            cin = cout
        self.layers = nn.Sequential(*layers)
        self.pool = nn.Sequential(nn.AdaptiveAvgPool2d(grid), nn.Flatten())
        self.out_features = cin * grid * grid

    def forward(self, x):
        return self.pool(self.layers(self.stem(x)))


BACKBONES = {"alexnet": AlexNetLike, "resnet18": ResNet18Like}


class Encoder(nn.Module):
    """A backbone and the code head; `param_groups(lr)` applies the per-part rates."""

    def __init__(self, layout, mean_code: np.ndarray, backbone: str = "resnet18",
                 width: int = 64, blendshapes: bool = False, grid: int = 4,
                 input_size: int = 0):
        super().__init__()
        if backbone not in BACKBONES:
            from ..errors import ConfigError

            raise ConfigError(f"unknown encoder {backbone!r}; choose {', '.join(BACKBONES)}")
        self.backbone = BACKBONES[backbone](width, grid)
        self.input_size = input_size
        self.head = CodeHead(self.backbone.out_features, layout, mean_code, blendshapes)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """images (B, 3, H, W) linear RGB in [0, 1] -> codes (B, size)."""
        return self.head(self.features(images))

    def features(self, images: torch.Tensor) -> torch.Tensor:
        """images (B, 3, H, W) -> the backbone's features (B, out_features), which the code
        head (and the multi-level model's heads, `nets.multilevel`) read."""
        s = self.input_size
        if s and max(images.shape[-2:]) > s:
            images = nn.functional.interpolate(images, size=(s, s), mode="area")
        return self.backbone(images)

    def param_groups(self, lr: float, part_lr: dict | None = None) -> list[dict]:
        """The backbone at `lr`, each head part at `lr` times its multiplier: PART_LR's,
        or `part_lr`'s where it names the part."""
        scale = {**PART_LR, **(part_lr or {})}
        groups = [{"params": list(self.backbone.parameters()), "lr": lr, "name": "backbone"}]
        for k, lin in self.head.parts.items():
            groups.append({"params": list(lin.parameters()), "lr": lr * scale[k], "name": k})
        return groups
