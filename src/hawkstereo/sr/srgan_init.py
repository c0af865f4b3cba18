"""Initialise a HESR generator from a pretrained SRGAN generator state_dict (RGB -> grey).

Supported layout: leftthomas/SRGAN ``netG`` (x2): block1 = conv9x9(3->64)+PReLU, block2..6 =
residual [conv-BN-PReLU-conv-BN], block7 = conv3x3(+PReLU or BN), long skip, block8 =
[conv3x3(64->256), PixelShuffle(2), PReLU], conv9x9(64->3), output (tanh+1)/2.

The HESR generator built for it: width 64, 5 blocks, head 9x9, body conv, ``tail="srgan"``,
``out_act="tanh01"``, no bicubic residual. Adaptation:
- first conv: grey input = (g, g, g), so the grey kernel is the **sum** of the three RGB kernels;
- last conv: grey output = ITU-R 601 luma of the RGB outputs, so the grey kernel (and bias) is
  0.299 R + 0.587 G + 0.114 B of the three output kernels (applied before the tanh, an
  approximation since tanh is not linear);
- batch norms are folded into the preceding convolutions (eval statistics);
- PReLU slopes are dropped (HESR uses ReLU) and the PReLU after block7 is dropped;
- spectral normalisation then divides each block conv by its largest singular value, so the
  loaded network is a starting point for fine-tuning, not a copy of SRGAN's function.
"""

from __future__ import annotations

from pathlib import Path

import torch

from hawkstereo.errors import HawkStereoError

LUMA = (0.299, 0.587, 0.114)


def _fold_bn(state: dict, conv: str, bn: str | None):
    w, b = state[f"{conv}.weight"].clone(), state[f"{conv}.bias"].clone()
    if bn and f"{bn}.running_mean" in state:
        scale = state[f"{bn}.weight"] / torch.sqrt(state[f"{bn}.running_var"] + 1e-5)
        w = w * scale.view(-1, 1, 1, 1)
        b = (b - state[f"{bn}.running_mean"]) * scale + state[f"{bn}.bias"]
    return w, b


def _set(conv, w: torch.Tensor, b: torch.Tensor) -> None:
    with torch.no_grad():
        if hasattr(conv, "parametrizations") and "weight" in conv.parametrizations:
            conv.parametrizations.weight.original.copy_(w)
        else:
            conv.weight.copy_(w)
        conv.bias.copy_(b)


def generator_from_srgan(path: str | Path, sn: bool = True):
    from hawkstereo.sr.model import Generator, GeneratorConfig, load_state_file

    # leftthomas' netG_*.pth are plain state_dicts (an OrderedDict of tensors): weights_only loads them
    # (both files of ../shared/data/sr_models/pytorch), and a file that pickles code is refused (issue 20)
    state = load_state_file(path, "pretrained SRGAN generator")
    blocks = sorted({int(k.split(".")[0][5:]) for k in state if k.startswith("block") and ".conv1." in k})
    if "block1.0.weight" not in state or not blocks:
        raise HawkStereoError(f"{path} is not a leftthomas SRGAN generator state_dict")
    width = state["block1.0.weight"].shape[0]
    last = max(int(k.split(".")[0][5:]) for k in state if k.startswith("block"))
    up_key = f"block{last}.0.conv.weight"
    if up_key not in state or state[up_key].shape[0] != 4 * width:
        raise HawkStereoError(f"{path}: only x2 SRGAN generators (one PixelShuffle stage) are supported")
    cfg = GeneratorConfig(
        width=width,
        blocks=len(blocks),
        head_kernel=state["block1.0.weight"].shape[-1],
        body_conv=True,
        tail="srgan",
        residual=False,
        out_act="tanh01",
        sn=sn,
    )
    gen = Generator(cfg)
    w, b = state["block1.0.weight"], state["block1.0.bias"]
    _set(gen.head, w.sum(dim=1, keepdim=True), b)
    for block, n in zip(gen.body, blocks):
        _set(block.conv1, *_fold_bn(state, f"block{n}.conv1", f"block{n}.bn1"))
        _set(block.conv2, *_fold_bn(state, f"block{n}.conv2", f"block{n}.bn2"))
    body = f"block{last - 1}"
    _set(gen.body_conv, *_fold_bn(state, f"{body}.0", f"{body}.1"))
    _set(gen.up, state[f"block{last}.0.conv.weight"], state[f"block{last}.0.conv.bias"])
    luma = torch.tensor(LUMA)
    w, b = state[f"block{last}.1.weight"], state[f"block{last}.1.bias"]
    _set(gen.last, (w * luma.view(3, 1, 1, 1)).sum(dim=0, keepdim=True), (b * luma).sum().view(1))
    return gen
