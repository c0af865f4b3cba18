"""Export a trained HESR generator to ONNX (needs the ``train`` extra).

The ONNX model: input ``lr`` float32 (N, 1, H, W) grey in [0, 1], output ``hr`` float32
(N, 1, 2H, 2W) (clip to [0, 1]); N, H, W dynamic. Spectral-norm parametrisations are baked into
plain convolution weights. Metadata: ``hawkstereo.scale`` = 2, ``hawkstereo.generator`` (config
JSON), ``hawkstereo.source`` (checkpoint, step).
"""

from __future__ import annotations

import json
from pathlib import Path

import click
import numpy as np

from hawkstereo.errors import HawkStereoError


def load_generator(checkpoint: str | Path):
    from hawkstereo.sr.model import Generator, GeneratorConfig, load_state_file

    checkpoint = Path(checkpoint)
    # the project's own checkpoint (tensors, numbers, strings, dicts): no pickled code can run (issue 20)
    ck = load_state_file(checkpoint, "checkpoint")
    missing = [k for k in ("gen_config", "gen", "step") if not (isinstance(ck, dict) and k in ck)]
    if missing:
        raise HawkStereoError(
            f"checkpoint {checkpoint} is not a HESR training checkpoint (lacks {missing}); "
            "pass a runs/*/latest.pt or best.pt written by `hawkstereo sr train`"
        )
    try:
        gen = Generator(GeneratorConfig.from_dict(ck["gen_config"]))
        gen.load_state_dict(ck["gen"])
    except (TypeError, ValueError, KeyError, RuntimeError, AttributeError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise HawkStereoError(f"checkpoint {checkpoint} does not fit the HESR generator: {first}") from None
    return gen.eval(), ck


def export_onnx(gen, path: str | Path, metadata: dict | None = None, opset: int = 18) -> Path:
    import onnx
    import torch

    from hawkstereo.sr.model import plain_copy

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    g = plain_copy(gen)
    dims = {0: torch.export.Dim("n", min=1), 2: torch.export.Dim("h", min=4), 3: torch.export.Dim("w", min=4)}
    tmp = path.with_name(f".{path.stem}.tmp.onnx")
    with torch.no_grad():
        torch.onnx.export(
            g,
            (torch.zeros(1, 1, 32, 48),),
            str(tmp),
            input_names=["lr"],
            output_names=["hr"],
            dynamic_shapes={"x": dims},
            dynamo=True,
            external_data=False,
            opset_version=opset,
            verbose=False,
        )
    model = onnx.load(str(tmp))
    meta = {
        "hawkstereo.scale": "2",
        "hawkstereo.generator": json.dumps(g.config.to_dict()),
        **{f"hawkstereo.{k}": str(v) for k, v in (metadata or {}).items()},
    }
    for k, v in meta.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = k, v
    onnx.save(model, str(path))
    tmp.unlink(missing_ok=True)
    return path


def check_export(gen, path: str | Path, size=(37, 53), seed: int = 0) -> float:
    """Max |torch - onnxruntime| on a random input."""
    import onnxruntime as ort
    import torch

    x = np.random.default_rng(seed).random((2, 1, *size), dtype=np.float32)
    with torch.no_grad():
        ref = gen.eval()(torch.from_numpy(x)).numpy()
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    got = sess.run(None, {sess.get_inputs()[0].name: x})[0]
    return float(np.abs(ref - got).max())


@click.command("export")
@click.option("--checkpoint", required=True, type=click.Path(), help="training checkpoint (.pt)")
@click.option("--out", "out", required=True, type=click.Path(), help="ONNX file to write")
def sr_export_command(checkpoint, out):
    """Export a HESR checkpoint to ONNX and check it against torch."""
    gen, ck = load_generator(checkpoint)
    path = export_onnx(gen, out, {"source": f"{Path(checkpoint).name} step {ck['step']}"})
    err = check_export(gen, path)
    click.echo(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB), step {ck['step']}, max |torch - onnx| = {err:.2e}")


if __name__ == "__main__":
    sr_export_command()
