"""Content-loss feature networks (pluggable).

``vgg19:PATH``: VGG19 ``features`` from a local torchvision-layout state_dict (keys
``features.N.weight`` or ``N.weight``), conv5_4 after ReLU (SRGAN's "VGG54"), grey replicated to
RGB and ImageNet-normalised; loss = MSE of the feature maps (scaled by 1/12.75**2 as in SRGAN's
rescaling of VGG features).  ``l1`` / ``mse``: pixel losses, the documented fallback when no VGG19
weights file is available (none can be downloaded here).
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from hawkstereo.errors import HawkStereoError

_VGG19_CFG = [64, 64, "M", 128, 128, "M", 256, 256, 256, 256, "M", 512, 512, 512, 512, "M", 512, 512, 512, 512, "M"]


def vgg19_features(upto: int = 36) -> nn.Sequential:
    layers: list[nn.Module] = []
    cin = 3
    for v in _VGG19_CFG:
        if v == "M":
            layers.append(nn.MaxPool2d(2, 2))
        else:
            layers += [nn.Conv2d(cin, v, 3, padding=1), nn.ReLU(inplace=False)]
            cin = v
    return nn.Sequential(*layers[:upto])


class VGGContent(nn.Module):
    def __init__(self, path: str | Path, upto: int = 36):
        super().__init__()
        from hawkstereo.sr.model import load_state_file

        state = load_state_file(path, "VGG19 weights file")
        feats = {k[len("features.") :]: v for k, v in state.items() if k.startswith("features.")}
        if not feats:
            feats = dict(state)
        self.net = vgg19_features(upto)
        missing = self.net.load_state_dict(
            {k: v for k, v in feats.items() if k in self.net.state_dict()}, strict=False
        ).missing_keys
        if missing:
            raise HawkStereoError(f"{path} is not a VGG19 state_dict (missing {missing[:3]} ...)")
        for p in self.net.parameters():
            p.requires_grad_(False)
        self.net.eval()
        self.register_buffer("mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1))

    def forward(self, sr: torch.Tensor, hr: torch.Tensor) -> torch.Tensor:
        def f(x):
            return self.net((x.repeat(1, 3, 1, 1) - self.mean) / self.std)

        return F.mse_loss(f(sr), f(hr)) / (12.75**2)


def pixel_loss(kind: str):
    if kind == "l1":
        return F.l1_loss
    if kind == "mse":
        return F.mse_loss
    raise HawkStereoError(f"unknown pixel loss {kind!r}: use l1 or mse")


def content_loss(spec: str | None, pixel: str = "l1"):
    """``None``/``l1``/``mse`` -> pixel loss; ``vgg19:PATH`` -> VGG19 conv5_4 feature MSE."""
    if not spec or spec in ("l1", "mse"):
        return pixel_loss(spec or pixel)
    if spec.startswith("vgg19:"):
        return VGGContent(spec.split(":", 1)[1])
    path = Path(spec)
    if path.suffix in (".pth", ".pt"):
        return VGGContent(path)
    raise HawkStereoError(f"unknown content loss {spec!r}: use l1, mse or vgg19:PATH")
