"""HESR: model, spectral normalisation, training, ONNX export and the shipped upscalers."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hawkstereo.errors import HawkStereoError

DATA = Path(__file__).parents[2] / "shared" / "data"
REPO = Path(__file__).parents[1]


def _tiny_cfg(tmp_path, **kw):
    from hawkstereo.sr.train import TrainConfig

    base = dict(
        images=[],
        out=str(tmp_path / "run"),
        skimage=True,
        steps=4,
        pretrain_steps=2,
        batch=2,
        crop=32,
        width=8,
        blocks=1,
        d_width=4,
        val_crops=4,
        log_every=1,
        checkpoint_every_s=0.0,
        seed=3,
        pretrain_learning_rate=1e-3,
    )
    base.update(kw)
    return TrainConfig(**base)


# ---------------------------------------------------------------- model


def test_generator_and_discriminator_shapes():
    torch = pytest.importorskip("torch")
    from hawkstereo.sr.model import Discriminator, Generator, GeneratorConfig

    g = Generator(GeneratorConfig(width=8, blocks=2))
    y = g(torch.rand(3, 1, 13, 21))
    assert y.shape == (3, 1, 26, 42)
    d = Discriminator(4)
    p = d(torch.rand(3, 1, 32, 32))
    assert p.shape == (3,) and bool(((p > 0) & (p < 1)).all())


def test_bicubic_residual_equals_torch_bicubic():
    torch = pytest.importorskip("torch")
    import torch.nn.functional as F

    from hawkstereo.sr.model import Generator

    g = Generator(width=4, blocks=1).eval()
    x = torch.rand(2, 1, 11, 17)
    ref = F.interpolate(x, scale_factor=2, mode="bicubic", align_corners=False)
    assert float((g.bicubic(x) - ref).abs().max()) < 1e-5
    with torch.no_grad():  # zero-initialised tail: a fresh generator is exactly bicubic
        assert float((g(x) - ref).abs().max()) < 1e-5


def test_spectral_norm_bounds_largest_singular_value():
    torch = pytest.importorskip("torch")
    from hawkstereo.sr.model import Discriminator, Generator, effective_weights

    torch.manual_seed(0)
    g, d = Generator(width=8, blocks=2), Discriminator(4)
    opt = torch.optim.Adam(list(g.parameters()) + list(d.parameters()), lr=1e-4)  # the training rate
    for _ in range(5):  # weights move; one power iteration per training forward keeps up
        loss = d.logits(g(torch.rand(2, 1, 16, 16))).mean() + g(torch.rand(2, 1, 8, 8)).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    # one power iteration per training-mode forward: the estimate of sigma can only lag behind
    # (from below) right after a weight change; a few more iterations settle it
    with torch.no_grad():
        for _ in range(30):
            g(torch.rand(1, 1, 8, 8))
            d(torch.rand(1, 1, 16, 16))
    g.eval()
    d.eval()
    layers = effective_weights(g) + effective_weights(d)
    assert len(layers) == 2 * 2 + 2 * 3 + 1
    for name, w in layers:
        sigma = float(torch.linalg.svdvals(w.detach().reshape(w.shape[0], -1))[0])
        assert sigma <= 1.0 + 1e-2, (name, sigma)


def test_srgan_init_loads():
    pytest.importorskip("torch")
    path = DATA / "sr_models" / "pytorch" / "srgan_leftthomas_netG_epoch_2_100.pth"
    if not path.is_file():
        pytest.skip(f"shared data absent: {path}")
    import torch

    from hawkstereo.sr.srgan_init import generator_from_srgan

    g = generator_from_srgan(path).eval()
    with torch.no_grad():
        y = g(torch.rand(1, 1, 12, 16))
    assert y.shape == (1, 1, 24, 32) and bool(((y >= 0) & (y <= 1)).all())


# ---------------------------------------------------------------- training


def test_training_is_deterministic_and_resumes_exactly(tmp_path):
    torch = pytest.importorskip("torch")
    from hawkstereo.sr.train import train

    a = _tiny_cfg(tmp_path / "a")
    train(a, progress=False)
    b = _tiny_cfg(tmp_path / "b")
    train(b, progress=False)
    c = _tiny_cfg(tmp_path / "c", steps=3)  # interrupted after 3 steps, then resumed to 4
    train(c, progress=False)
    c = dataclasses.replace(c, steps=4)
    train(c, progress=False, resume=True)
    sa = torch.load(Path(a.out) / "final.pt", weights_only=False)["gen"]
    sb = torch.load(Path(b.out) / "final.pt", weights_only=False)["gen"]
    sc = torch.load(Path(c.out) / "final.pt", weights_only=False)["gen"]
    for k in sa:
        assert torch.equal(sa[k], sb[k]), k
        assert torch.equal(sa[k], sc[k]), k
    assert (Path(a.out) / "pretrain.pt").is_file()
    log = [json.loads(x) for x in (Path(a.out) / "log.jsonl").read_text().splitlines()]
    assert {r["phase"] for r in log} == {1, 2} and "adv" in log[-1]


def test_short_training_lowers_the_loss(tmp_path):
    pytest.importorskip("torch")
    from hawkstereo.sr.train import train

    longer = {"steps": 300, "pretrain_steps": 300, "batch": 8, "crop": 48, "val_crops": 16, "log_every": 100}
    cfg = _tiny_cfg(tmp_path, **longer, pretrain_learning_rate=3e-3, checkpoint_every_s=1e9)
    summary = train(cfg, progress=False)
    # a fresh generator is exactly bicubic (zero-initialised tail), so the validation loss starts
    # at bicubic's: training (seeded, deterministic) must lower it
    assert summary["val_psnr"] > summary["val_psnr_bicubic"] + 0.01, summary
    log = [json.loads(x) for x in (Path(cfg.out) / "log.jsonl").read_text().splitlines()]
    assert log[-1]["pix"] < log[0]["pix"]


def test_reserved_evaluation_images_are_refused(tmp_path):
    from hawkstereo.sr.data import find_images, is_reserved

    assert is_reserved(Path("x/middeval3_trainingQ/Motorcycle/im0.png"))
    assert is_reserved(Path("x/middeval3_trainingQ/PlaytableP/im1.png"))
    assert is_reserved(Path("x/sr_eval_set5/bird_GT.bmp"))
    assert is_reserved(Path("skimage/data/motorcycle_left.png"))
    assert not is_reserved(Path("x/middeval3_trainingQ/Piano/im0.png"))
    with pytest.raises(HawkStereoError, match="not found"):
        find_images(tmp_path / "missing")


# ---------------------------------------------------------------- ONNX


@pytest.fixture(scope="module")
def tiny_onnx(tmp_path_factory):
    torch = pytest.importorskip("torch")
    pytest.importorskip("onnx")
    from hawkstereo.sr.export import export_onnx
    from hawkstereo.sr.model import Generator

    torch.manual_seed(1)
    g = Generator(width=8, blocks=2)
    with torch.no_grad():  # a non-trivial tail so the comparison means something
        g.up.weight.normal_(0, 0.05)
    g.eval()
    path = export_onnx(g, tmp_path_factory.mktemp("onnx") / "tiny.onnx")
    return g, path


def test_onnx_and_torch_agree(tiny_onnx):
    from hawkstereo.sr.export import check_export

    g, path = tiny_onnx
    assert check_export(g, path, size=(23, 41)) < 1e-4
    assert check_export(g, path, size=(64, 48)) < 1e-4


def test_tiling_matches_untiled(tiny_onnx):
    from hawkstereo.sr.infer import _session, run_views

    _, path = tiny_onnx
    sess = _session(str(path))
    rng = np.random.default_rng(0)
    img = (rng.random((70, 90)) * 255).astype(np.uint8)
    whole = run_views(sess, [img], tile=1024)[0]
    tiled = run_views(sess, [img], tile=24, overlap=16)[0]
    assert whole.shape == (140, 180)
    assert int(np.abs(whole.astype(int) - tiled.astype(int)).max()) <= 1


def test_onnx_upscaler_contract(tiny_onnx):
    from hawkstereo.sr.infer import make_onnx_upscaler

    _, path = tiny_onnx
    up = make_onnx_upscaler(str(path))
    rng = np.random.default_rng(2)
    left = (rng.random((30, 40)) * 255).astype(np.uint8)
    right = (rng.random((30, 40)) * 255).astype(np.uint8)
    l0, r0 = left.copy(), right.copy()
    l2, r2, eta = up(left, right)
    assert eta == 2.0 and l2.shape == r2.shape == (60, 80) and l2.dtype == r2.dtype == np.uint8
    assert np.array_equal(left, l0) and np.array_equal(right, r0)
    with pytest.raises(HawkStereoError):
        up(left.astype(np.float32), right)


def test_make_onnx_upscaler_bad_path(tmp_path):
    from hawkstereo.sr.infer import make_onnx_upscaler

    missing = tmp_path / "nope.onnx"
    with pytest.raises(HawkStereoError, match="nope.onnx"):
        make_onnx_upscaler(str(missing))
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model")
    with pytest.raises(HawkStereoError, match="junk.onnx") as info:
        make_onnx_upscaler(str(junk))
    assert "\n" not in str(info.value)


# ---------------------------------------------------------------- shipped weights


def test_shipped_models_and_card_present():
    from hawkstereo.sr.infer import HESR_ONNX, SRRESNET_ONNX

    for p in (HESR_ONNX, SRRESNET_ONNX):
        assert p.is_file(), p
        assert p.stat().st_size <= 2_000_000
    assert (HESR_ONNX.parent / "MODEL_CARD.md").is_file()


def test_shipped_upscalers_work_without_torch():
    code = (
        "import sys; sys.modules['torch'] = None\n"
        "import numpy as np\n"
        "from hawkstereo.sr.infer import upscale_hesr, upscale_srresnet\n"
        "l = np.tile(np.arange(48, dtype=np.uint8) * 5, (32, 1)); r = l[:, ::-1].copy()\n"
        "for f in (upscale_hesr, upscale_srresnet):\n"
        "    a, b, eta = f(l, r)\n"
        "    assert a.shape == (64, 96) and b.shape == (64, 96) and a.dtype == np.uint8 and eta == 2.0\n"
        "print('ok')\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=60)
    assert res.returncode == 0 and "ok" in res.stdout, res.stderr[-2000:]


def test_shipped_models_beat_bicubic_on_motorcycle_pair():
    lr_p = DATA / "middeval3_trainingQ" / "Motorcycle" / "im0.png"
    hr_p = DATA / "middeval3_H" / "Motorcycle" / "im0.png"
    if not (lr_p.is_file() and hr_p.is_file()):
        pytest.skip(f"shared data absent ({DATA}): need the MiddEval3 Motorcycle Q/H pair")
    import cv2

    from hawkstereo.bench.sr import psnr, y_channel
    from hawkstereo.sr.infer import HESR_ONNX, SRRESNET_ONNX, upscale_image

    q = y_channel(cv2.imread(str(lr_p)))
    h = y_channel(cv2.imread(str(hr_p)))
    hh, ww = min(2 * q.shape[0], h.shape[0]), min(2 * q.shape[1], h.shape[1])
    ref = h[:hh, :ww]
    bic = cv2.resize(q, (2 * q.shape[1], 2 * q.shape[0]), interpolation=cv2.INTER_CUBIC)[:hh, :ww]
    base = psnr(bic, ref)
    for model in (HESR_ONNX, SRRESNET_ONNX):
        got = psnr(upscale_image(q, model)[:hh, :ww], ref)
        assert got > base + 0.3, (model.name, got, base)


def test_bench_missing_data_is_a_clear_error(tmp_path):
    from hawkstereo.bench.sr import run_benchmark

    with pytest.raises(HawkStereoError, match="not found"):
        run_benchmark(tmp_path / "nodata", tmp_path / "out")
