"""HESR generator and discriminator (PyTorch; needs the ``train`` extra).

Generator (paper section 3, SRResNet layout made small for CPU):

    x (N,1,H,W) in [0,1]
    f0 = act(head(x))                       head: conv kxk 1->width (plain, k = 3 by default)
    f  = f0 + body(f0)                      body: `blocks` x ResBlock, optional SN conv3x3 after
    ResBlock(f) = f + SN(conv3x3)(ReLU(SN(conv3x3)(f)))
    y  = PixelShuffle(2)(conv3x3 width->4 (+ B(x) when residual=True))
    B = fixed 5x5 conv 1->4 on the edge-padded input, so that PixelShuffle(B(x)) is exactly
        bicubic x2 of x (see ``bicubic_x2_kernel``)

``tail="srgan"`` instead uses SRGAN's tail (conv width->4*width, PixelShuffle(2), ReLU,
conv 9x9 width->1), which is what a pretrained SRGAN generator needs (see ``srgan_init``).

Discriminator: conv3x3 1->ch (stride 2), then 2 SN residual down-sampling blocks (BigGAN style,
average pooling), ReLU, global average pooling, SN linear -> logit; ``prob`` = sigmoid(logit).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.utils.parametrizations import spectral_norm

from hawkstereo.errors import HawkStereoError


@dataclass
class GeneratorConfig:
    width: int = 24
    blocks: int = 4
    head_kernel: int = 3
    body_conv: bool = False  # SRResNet's conv after the residual blocks (SN), before the long skip
    tail: str = "shuffle"  # "shuffle" (conv width->4, PixelShuffle) or "srgan"
    residual: bool = True  # add bicubic x2 of the input to the output
    out_act: str = "none"  # "none" or "tanh01" ((tanh+1)/2, as SRGAN)
    sn: bool = True  # spectral normalisation in the residual blocks

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> GeneratorConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


def _sn(module: nn.Module, enabled: bool = True) -> nn.Module:
    return spectral_norm(module) if enabled else module


class ResBlock(nn.Module):
    def __init__(self, ch: int, sn: bool = True):
        super().__init__()
        self.conv1 = _sn(nn.Conv2d(ch, ch, 3, padding=1), sn)
        self.conv2 = _sn(nn.Conv2d(ch, ch, 3, padding=1), sn)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.conv2(F.relu(self.conv1(x)))


def _cubic(t: float, a: float = -0.75) -> float:
    t = abs(t)
    if t <= 1:
        return (a + 2) * t**3 - (a + 3) * t**2 + 1
    if t < 2:
        return a * t**3 - 5 * a * t**2 + 8 * a * t - 4 * a
    return 0.0


def bicubic_x2_kernel() -> torch.Tensor:
    """(4, 1, 5, 5) kernel: conv on the edge-padded input + PixelShuffle(2) = bicubic x2.

    Same as ``F.interpolate(scale_factor=2, mode="bicubic", align_corners=False)`` (a = -0.75,
    half-pixel centres, edge clamping), but a few times cheaper than ONNX ``Resize`` cubic.
    Output pixel 2i samples LR coordinate i - 0.25 (taps i-2..i+1), 2i+1 samples i + 0.25
    (taps i-1..i+2).
    """
    even = [_cubic(1.75), _cubic(0.75), _cubic(0.25), _cubic(1.25), 0.0]
    odd = [0.0, _cubic(1.25), _cubic(0.25), _cubic(0.75), _cubic(1.75)]
    taps = [torch.tensor(even), torch.tensor(odd)]
    k = torch.zeros(4, 1, 5, 5)
    for py in range(2):
        for px in range(2):
            k[2 * py + px, 0] = torch.outer(taps[py], taps[px])
    return k


class Generator(nn.Module):
    scale = 2

    def __init__(self, config: GeneratorConfig | None = None, **kwargs):
        super().__init__()
        cfg = config or GeneratorConfig(**kwargs)
        self.config = cfg
        w = cfg.width
        self.head = nn.Conv2d(1, w, cfg.head_kernel, padding=cfg.head_kernel // 2)
        self.body = nn.Sequential(*[ResBlock(w, cfg.sn) for _ in range(cfg.blocks)])
        self.body_conv = _sn(nn.Conv2d(w, w, 3, padding=1), cfg.sn) if cfg.body_conv else None
        if cfg.tail == "shuffle":
            self.up = nn.Conv2d(w, 4, 3, padding=1)
            self.last = None
        elif cfg.tail == "srgan":
            self.up = nn.Conv2d(w, 4 * w, 3, padding=1)
            self.last = nn.Conv2d(w, 1, 9, padding=4)
        else:
            raise ValueError(f"unknown tail {cfg.tail!r}")
        self.shuffle = nn.PixelShuffle(2)
        self.register_buffer("bicubic_kernel", bicubic_x2_kernel(), persistent=False)
        if cfg.tail == "shuffle":
            # start as plain bicubic: the learned residual begins at zero
            nn.init.zeros_(self.up.weight)
            nn.init.zeros_(self.up.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        cfg = self.config
        f0 = F.relu(self.head(x))
        f = self.body(f0)
        if self.body_conv is not None:
            f = self.body_conv(f)
        f = f0 + f if cfg.blocks > 0 or self.body_conv is not None else f0
        y = self.up(f)
        if self.last is None:
            if cfg.out_act == "tanh01":
                y = (torch.tanh(self.shuffle(y)) + 1.0) * 0.5
                return y + self.bicubic(x) if cfg.residual else y
            if cfg.residual:  # bicubic residual folded in before the shuffle (one fewer pass)
                y = y + F.conv2d(F.pad(x, (2, 2, 2, 2), mode="replicate"), self.bicubic_kernel)
            return self.shuffle(y)
        y = self.last(F.relu(self.shuffle(y)))
        if cfg.out_act == "tanh01":
            y = (torch.tanh(y) + 1.0) * 0.5
        return y + self.bicubic(x) if cfg.residual else y

    def bicubic(self, x: torch.Tensor) -> torch.Tensor:
        """Bicubic x2 of ``x`` (N,1,H,W), as a fixed convolution + PixelShuffle."""
        return self.shuffle(F.conv2d(F.pad(x, (2, 2, 2, 2), mode="replicate"), self.bicubic_kernel))


def _gauss(m: nn.Module, std: float = 0.02) -> nn.Module:
    """Gaussian random initialisation, applied before spectral_norm so that its power-iteration
    vectors are initialised (15 iterations) on the final weights."""
    nn.init.normal_(m.weight, 0.0, std)
    nn.init.zeros_(m.bias)
    return m


class DownBlock(nn.Module):
    """SN residual block that halves the resolution (BigGAN discriminator block)."""

    def __init__(self, cin: int, cout: int, preact: bool = True):
        super().__init__()
        self.preact = preact
        self.conv1 = spectral_norm(_gauss(nn.Conv2d(cin, cout, 3, padding=1)))
        self.conv2 = spectral_norm(_gauss(nn.Conv2d(cout, cout, 3, padding=1)))
        self.skip = spectral_norm(_gauss(nn.Conv2d(cin, cout, 1)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = F.relu(x) if self.preact else x
        h = self.conv2(F.relu(self.conv1(h)))
        return F.avg_pool2d(h, 2) + F.avg_pool2d(self.skip(x), 2)


class Discriminator(nn.Module):
    def __init__(self, width: int = 16, stride: int = 2):
        super().__init__()
        # the first convolution is strided (2 by default) to keep CPU training affordable
        self.conv = _gauss(nn.Conv2d(1, width, 3, stride=stride, padding=1))
        self.block1 = DownBlock(width, 2 * width)
        self.block2 = DownBlock(2 * width, 4 * width)
        self.linear = spectral_norm(_gauss(nn.Linear(4 * width, 1)))

    def logits(self, x: torch.Tensor) -> torch.Tensor:
        h = self.block2(self.block1(self.conv(x)))
        h = F.relu(h).mean(dim=(2, 3))
        return self.linear(h).squeeze(1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Probability that ``x`` is a real high-resolution image, shape (N,)."""
        return torch.sigmoid(self.logits(x))


def plain_copy(gen: Generator) -> Generator:
    """A copy with spectral-norm parametrisations baked into plain weights (for export)."""
    cfg = GeneratorConfig.from_dict(gen.config.to_dict())
    cfg.sn = False
    g = Generator(cfg)
    was_training = gen.training
    gen.eval()  # no power iteration: the effective weights are the ones eval() uses
    with torch.no_grad():
        state = {
            k.replace(".parametrizations.weight.original", ".weight"): v
            for k, v in gen.state_dict().items()
            if ".parametrizations.weight.original" not in k
            and "._u" not in k
            and "._v" not in k
            and not k.endswith(("_u", "_v"))
        }
        for name, m in gen.named_modules():
            if hasattr(m, "parametrizations") and "weight" in m.parametrizations:
                state[f"{name}.weight"] = m.weight.detach().clone()
    g.load_state_dict(state)
    gen.train(was_training)
    return g.eval()


def effective_weights(module: nn.Module) -> list[tuple[str, torch.Tensor]]:
    """(name, effective weight) of every spectral-normalised layer of ``module``."""
    out = []
    for name, m in module.named_modules():
        if hasattr(m, "parametrizations") and "weight" in m.parametrizations:
            out.append((name, m.weight))
    return out


def load_state_file(path: str | Path, what: str, weights_only: bool = True) -> dict:
    """A torch state_dict from a local file, with a one-line error naming it.

    ``weights_only=True`` (torch's restricted unpickler: tensors, numbers, strings, containers) for every
    file of the project's own format and the SRGAN state_dicts; a file that pickles code or a whole module
    is then refused, not run. ``weights_only=False`` only for a trusted file that pickles a module (its
    state_dict is taken); no caller in the project needs it since issue 20."""
    path = Path(path)
    if not path.is_file():
        raise HawkStereoError(f"{what} not found: {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=weights_only)
    except Exception as exc:  # noqa: BLE001 - torch raises many types for a bad file
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise HawkStereoError(f"cannot load {what} {path}: {first}") from None
    return state.state_dict() if isinstance(state, nn.Module) else state
