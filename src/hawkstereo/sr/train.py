"""HESR training: phase 1 pixel-loss pretraining (= the paper's "SR" / SRResNet baseline),
phase 2 adversarial fine-tuning (content loss + ``adv_weight`` x adversarial loss).

CPU, seeded and deterministic: batch ``k`` depends only on (seed, k), torch runs with
deterministic algorithms, and a checkpoint holds every state (models, optimisers, power-iteration
vectors), so an interrupted run resumed from ``RUN_DIR/latest.pt`` gives the same weights.

Files in RUN_DIR: ``config.json``, ``latest.pt`` (every ``--checkpoint-every`` seconds),
``pretrain.pt`` (end of phase 1), ``final.pt``, ``log.jsonl`` (losses, validation PSNR).
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import click
import numpy as np

from hawkstereo.errors import HawkStereoError
from hawkstereo.imageio import atomic_write_text
from hawkstereo.params import check, click_options, positive


def _f(default, help: str | None = None, **cli):
    """A field with its command-line help (and any `params.click_options` metadata)."""
    meta = {"help": help, **cli}
    if isinstance(default, list):
        return field(default_factory=lambda: list(default), metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class TrainConfig:
    """One training run; the CLI's options are made from these fields (`params.click_options`)."""

    images: list[str] = _f(
        [],
        "training image folders (searched recursively; evaluation images are refused). "
        "Repeat the option or pass several after one --images.",
        required=True,
        path=True,
    )
    out: str = _f("runs/hesr", "run folder (checkpoints, logs)", required=True, path=True)
    skimage: bool = _f(True, "also train on scikit-image's bundled images (never its Motorcycle pair)")
    pairs: list[str] = _f([], "real x2 pair LR_PATH:HR_PATH (repeatable)", flags=["--pair"])
    pair_fraction: float = _f(0.25, "share of crops from real pairs")
    steps: int = _f(37_500, "total steps (both phases)")
    pretrain_steps: int = _f(30_000, "phase 1 (pixel loss) steps")
    batch: int = _f(16, "crops per step")
    crop: int = _f(96, "HR crop size (even)")
    learning_rate: float = _f(
        1e-4, "Adam learning rate (phase 2; phase 1 too unless --pretrain-learning-rate)", aliases=["--lr"]
    )
    pretrain_learning_rate: float | None = _f(
        None, "phase 1 learning rate (default: --learning-rate)", aliases=["--pretrain-lr"]
    )
    decay_start: int = _f(
        10_000, "step from which the learning rate decays exponentially to --decay-final x the rate at the last step"
    )
    decay_final: float = _f(0.1, "learning-rate factor reached at the last step")
    adv_weight: float = _f(1e-3, "weight of the adversarial loss in phase 2")
    pixel_loss: Literal["l1", "mse"] = _f("l1", "phase 1 pixel loss")
    content: str | None = _f(
        None, "phase 2 content loss: vgg19:PATH (local VGG19 state_dict), l1 or mse (default: the pixel loss)"
    )
    d_width: int = _f(16, "discriminator base channels")
    degrade: Literal["mix", "aa", "cubic", "area"] = _f("mix", "how LR crops are made from HR (docs/hesr.md)")
    seed: int = _f(0, "seed of the batches, the validation crops and the initial weights")
    threads: int = _f(1, "torch CPU threads")
    checkpoint_every_s: float = _f(180.0, "seconds between checkpoints", aliases=["--checkpoint-every"])
    log_every: int = _f(100, "steps between log lines")
    val_crops: int = _f(64, "validation crops (fixed, from the training images)")
    init: str | None = _f(
        None, "initialise from a pretrained SRGAN generator state_dict (64 ch, 5 blocks; RGB->grey)", path=True
    )
    width: int = _f(24, "generator channels")
    blocks: int = _f(4, "generator residual blocks")
    head_kernel: int = _f(3, "generator head convolution kernel (odd)")
    sn: bool = _f(True, "spectral normalisation of the generator")
    residual: bool = _f(True, "generator adds its output to the bicubic upscale")

    def __post_init__(self) -> None:
        check(self, "sr train", _RANGES)
        if self.pretrain_steps > self.steps:
            raise HawkStereoError(f"--pretrain-steps {self.pretrain_steps} exceeds --steps {self.steps}")

    def gen_config(self):
        from hawkstereo.sr.model import GeneratorConfig

        return GeneratorConfig(
            width=self.width, blocks=self.blocks, head_kernel=self.head_kernel, sn=self.sn, residual=self.residual
        )

    def learning_rate_at(self, step: int) -> float:
        base = (
            self.pretrain_learning_rate
            if (self.pretrain_learning_rate and step < self.pretrain_steps)
            else self.learning_rate
        )
        if step >= self.decay_start and self.steps > self.decay_start:
            frac = (step - self.decay_start) / (self.steps - self.decay_start)
            base *= self.decay_final**frac
        return base


def _at_least(n):
    return lambda v: v >= n


_RANGES = (
    ("pair_fraction", lambda v: 0 <= v <= 1, "a fraction in [0, 1]"),
    ("steps", _at_least(1), "at least 1"),
    ("pretrain_steps", _at_least(0), "at least 0"),
    ("batch", _at_least(1), "at least 1"),
    ("crop", lambda v: v >= 2 and v % 2 == 0, "an even size of at least 2 px"),
    ("learning_rate", positive, "positive"),
    ("pretrain_learning_rate", lambda v: v is None or positive(v), "None or positive"),
    ("decay_start", _at_least(0), "at least 0"),
    ("decay_final", lambda v: 0 < v <= 1, "a factor in (0, 1]"),
    ("adv_weight", lambda v: v >= 0, "at least 0"),
    ("d_width", _at_least(1), "at least 1"),
    ("threads", _at_least(1), "at least 1"),
    ("checkpoint_every_s", lambda v: v >= 0, "at least 0 s"),
    ("log_every", _at_least(1), "at least 1"),
    ("val_crops", _at_least(1), "at least 1"),
    ("width", _at_least(1), "at least 1"),
    ("blocks", _at_least(0), "at least 0"),
    ("head_kernel", lambda v: v >= 1 and v % 2 == 1, "an odd size of at least 1"),
)


def _psnr(a, b) -> float:
    """PSNR (dB) of two arrays in [0, 1]; a perfect match is held at 120 dB so logs stay finite."""
    from skimage.metrics import peak_signal_noise_ratio

    if np.array_equal(a, b):
        return 120.0
    return float(peak_signal_noise_ratio(np.asarray(b, np.float64), np.asarray(a, np.float64), data_range=1.0))


def _save(obj, path: Path) -> None:
    import torch

    tmp = path.with_name(f".{path.name}.tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def build_generator(cfg: TrainConfig):
    from hawkstereo.sr.model import Generator

    if cfg.init:
        from hawkstereo.sr.srgan_init import generator_from_srgan

        return generator_from_srgan(cfg.init, sn=cfg.sn)
    return Generator(cfg.gen_config())


# ---------------------------------------------------------------- the steps of a run


@dataclass
class _Data:
    images: object  # sr.data.ImageSet
    sampler: object  # sr.data.CropSampler: batch k of (low_res, high_res) crops depends only on (seed, k)
    val_low_res: object  # torch tensor, fixed validation crops
    val_high_res: np.ndarray
    val_psnr_bicubic: float


def _data(cfg: TrainConfig) -> _Data:
    import torch
    import torch.nn.functional as F

    from hawkstereo.sr.data import CropSampler, load_images, load_pairs

    images = load_images(cfg.images, use_skimage=cfg.skimage)
    pairs = load_pairs(cfg.pairs) if cfg.pairs else []
    sampler = CropSampler(
        images, crop=cfg.crop, degrade=cfg.degrade, seed=cfg.seed, pairs=pairs, pair_fraction=cfg.pair_fraction
    )
    val_low_res, val_high_res = CropSampler(
        images, crop=cfg.crop, degrade=cfg.degrade, seed=cfg.seed + 1_000_003
    ).batch(0, cfg.val_crops)
    val_low_res = torch.from_numpy(val_low_res)
    bicubic = F.interpolate(val_low_res, scale_factor=2, mode="bicubic", align_corners=False).clamp(0, 1)
    return _Data(images, sampler, val_low_res, val_high_res, _psnr(bicubic.numpy(), val_high_res))


@dataclass
class _Models:
    gen: object
    disc: object
    opt_g: object
    opt_d: object
    pix: object  # phase 1 loss
    content: object  # phase 2 content loss

    def state(self, cfg: TrainConfig, step: int, elapsed_s: float) -> dict:
        import torch

        return {
            "step": step,
            "elapsed_s": elapsed_s,
            "gen": self.gen.state_dict(),
            "disc": self.disc.state_dict(),
            "opt_g": self.opt_g.state_dict(),
            "opt_d": self.opt_d.state_dict(),
            "torch_rng": torch.get_rng_state(),
            "gen_config": self.gen.config.to_dict(),
            "train_config": dataclasses.asdict(cfg),
        }

    def load(self, ck: dict) -> tuple[int, float]:
        import torch

        for name in ("gen", "disc", "opt_g", "opt_d"):
            getattr(self, name).load_state_dict(ck[name])
        torch.set_rng_state(ck["torch_rng"])
        return ck["step"], ck["elapsed_s"]

    def validate(self, data: _Data) -> float:
        import torch

        self.gen.eval()
        with torch.no_grad():
            v = _psnr(self.gen(data.val_low_res).clamp(0, 1).numpy(), data.val_high_res)
        self.gen.train()
        return v


def _models(cfg: TrainConfig) -> _Models:
    import torch

    from hawkstereo.sr.losses import content_loss, pixel_loss
    from hawkstereo.sr.model import Discriminator

    gen = build_generator(cfg)
    disc = Discriminator(cfg.d_width)
    opt_g = torch.optim.Adam(gen.parameters(), lr=cfg.learning_rate, betas=(0.9, 0.999))
    opt_d = torch.optim.Adam(disc.parameters(), lr=cfg.learning_rate, betas=(0.9, 0.999))
    return _Models(gen, disc, opt_g, opt_d, pixel_loss(cfg.pixel_loss), content_loss(cfg.content, cfg.pixel_loss))


def _train_step(cfg: TrainConfig, m: _Models, low_res, high_res, phase: int) -> dict[str, float]:
    """One optimiser step: phase 1 the pixel loss, phase 2 the discriminator then the generator."""
    import torch
    import torch.nn.functional as F

    sr = m.gen(low_res)
    if phase == 1:
        loss = m.pix(sr, high_res)
        m.opt_g.zero_grad(set_to_none=True)
        loss.backward()
        m.opt_g.step()
        return {"pix": float(loss.detach())}
    real = m.disc.logits(high_res)
    fake = m.disc.logits(sr.detach())
    d_loss = F.binary_cross_entropy_with_logits(real, torch.ones_like(real)) + F.binary_cross_entropy_with_logits(
        fake, torch.zeros_like(fake)
    )
    m.opt_d.zero_grad(set_to_none=True)
    d_loss.backward()
    m.opt_d.step()
    adv_logit = m.disc.logits(sr)
    adv = F.binary_cross_entropy_with_logits(adv_logit, torch.ones_like(adv_logit))
    c = m.content(sr, high_res)
    g_loss = c + cfg.adv_weight * adv
    m.opt_g.zero_grad(set_to_none=True)
    g_loss.backward()
    m.opt_g.step()
    return {
        "content": float(c.detach()),
        "adv": float(adv.detach()),
        "d": float(d_loss.detach()),
        "pix": float(m.pix(sr.detach(), high_res)),
    }


class _Bar:
    """The rich progress bar, or nothing."""

    def __init__(self, enabled: bool, total: int, completed: int):
        self.bar = None
        if enabled:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

            self.bar = Progress(
                TextColumn("[bold]{task.fields[phase]}"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeRemainingColumn(),
                TextColumn("{task.fields[losses]}"),
            )
            self.bar.start()
            self.task = self.bar.add_task("train", total=total, completed=completed, phase="", losses="")

    def update(self, step: int, phase: int, losses: dict) -> None:
        if self.bar is not None:
            self.bar.update(
                self.task,
                completed=step,
                phase=f"phase {phase}",
                losses=" ".join(f"{k}={v:.4f}" for k, v in losses.items()),
            )

    def stop(self) -> None:
        if self.bar is not None:
            self.bar.stop()


def _setup(cfg: TrainConfig) -> Path:
    import torch

    torch.set_num_threads(max(1, cfg.threads))
    torch.use_deterministic_algorithms(True)
    torch.manual_seed(cfg.seed)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    return out


def _write_config(out: Path, cfg: TrainConfig, m: _Models, data: _Data) -> None:
    config_d = dataclasses.asdict(cfg)
    config_d["generator"] = m.gen.config.to_dict()
    config_d["images_per_group"] = data.images.summary()
    atomic_write_text(out / "config.json", json.dumps(config_d, indent=2))


def train(cfg: TrainConfig, progress: bool = True, resume: bool = True, echo=print) -> dict:
    """Run (or resume) training; returns a summary dict (also in RUN_DIR/summary.json)."""
    import torch

    from hawkstereo.sr.model import load_state_file

    out = _setup(cfg)
    data = _data(cfg)
    m = _models(cfg)
    step, elapsed = 0, 0.0
    latest = out / "latest.pt"
    if resume and latest.is_file():
        # our own format (state_dicts, the RNG's ByteTensor, numbers and str configs): weights_only suffices
        step, elapsed = m.load(load_state_file(latest, "training checkpoint"))
        echo(f"resumed {latest} at step {step}")
    _write_config(out, cfg, m, data)

    def checkpoint(path: Path, s: int) -> None:
        _save(m.state(cfg, s, elapsed + (time.perf_counter() - t_start)), path)

    log = open(out / "log.jsonl", "a", encoding="utf-8")
    t_start = last_ck = time.perf_counter()
    acc: dict[str, list[float]] = {}
    bar = _Bar(progress, cfg.steps, step)
    m.gen.train()
    m.disc.train()
    try:
        while step < cfg.steps:
            phase = 1 if step < cfg.pretrain_steps else 2
            rate = cfg.learning_rate_at(step)
            for opt in (m.opt_g, m.opt_d):
                for group in opt.param_groups:
                    group["lr"] = rate
            low_res, high_res = (torch.from_numpy(a) for a in data.sampler.batch(step, cfg.batch))
            losses = _train_step(cfg, m, low_res, high_res, phase)
            for k, v in losses.items():
                acc.setdefault(k, []).append(v)
            step += 1
            bar.update(step, phase, losses)
            now = time.perf_counter()
            end_of_phase1 = step == cfg.pretrain_steps
            if step % cfg.log_every == 0 or step == cfg.steps or end_of_phase1:
                rec = {
                    "step": step,
                    "phase": phase,
                    "learning_rate": rate,
                    "elapsed_s": round(elapsed + now - t_start, 1),
                    **{k: float(np.mean(v)) for k, v in acc.items()},
                }
                acc = {}
                if now - last_ck >= cfg.checkpoint_every_s or step == cfg.steps or end_of_phase1:
                    rec["val_psnr"] = round(m.validate(data), 3)
                    rec["val_psnr_bicubic"] = round(data.val_psnr_bicubic, 3)
                    checkpoint(latest, step)
                    last_ck = now
                    if end_of_phase1:
                        checkpoint(out / "pretrain.pt", step)
                log.write(json.dumps(rec) + "\n")
                log.flush()
                if bar.bar is None:
                    echo(json.dumps(rec))
        checkpoint(latest, step)
        checkpoint(out / "final.pt", step)
        if cfg.pretrain_steps == cfg.steps and not (out / "pretrain.pt").is_file():
            checkpoint(out / "pretrain.pt", step)
    finally:
        bar.stop()
        log.close()
    return _write_summary(out, step, elapsed + time.perf_counter() - t_start, m, data)


def _write_summary(out: Path, step: int, train_time_s: float, m: _Models, data: _Data) -> dict:
    summary = {
        "steps": step,
        "train_time_s": round(train_time_s, 1),
        "val_psnr": round(m.validate(data), 3),
        "val_psnr_bicubic": round(data.val_psnr_bicubic, 3),
        "images_per_group": data.images.summary(),
    }
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2))
    return summary


@click.command("train")
@click.argument("more_images", nargs=-1, type=click.Path())
@click_options(TrainConfig)
@click.option("--resume/--no-resume", default=True, show_default=True, help="continue from RUN_DIR/latest.pt")
@click.option("--progress/--no-progress", default=True, show_default=True, help="rich progress bar")
def sr_train_command(more_images, resume, progress, **fields):
    """Train the HESR generator (phase 1 pixel loss, phase 2 SRGAN adversarial fine-tuning)."""
    try:
        import torch  # noqa: F401
    except ImportError:
        raise HawkStereoError("training needs torch: install the 'train' extra (see README)") from None
    fields["images"] = list(fields["images"]) + list(more_images)
    fields["pairs"] = list(fields["pairs"])
    summary = train(TrainConfig(**fields), progress=progress, resume=resume, echo=click.echo)
    click.echo(json.dumps(summary))


if __name__ == "__main__":
    sr_train_command()
