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
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import click
import numpy as np

from hawkstereo.errors import HawkStereoError
from hawkstereo.imageio import atomic_write_text


@dataclass
class TrainConfig:
    images: list[str] = field(default_factory=list)
    out: str = "runs/hesr"
    skimage: bool = True
    pairs: list[str] = field(default_factory=list)
    pair_fraction: float = 0.25
    steps: int = 37_500
    pretrain_steps: int = 30_000
    batch: int = 16
    crop: int = 96
    lr: float = 1e-4
    pretrain_lr: float | None = None
    decay_start: int = 10_000
    decay_final: float = 0.1
    adv_weight: float = 1e-3
    pixel_loss: str = "l1"
    content: str | None = None
    d_width: int = 16
    degrade: str = "mix"
    seed: int = 0
    threads: int = 1
    checkpoint_every_s: float = 180.0
    log_every: int = 100
    val_crops: int = 64
    init: str | None = None
    width: int = 24
    blocks: int = 4
    head_kernel: int = 3
    sn: bool = True
    residual: bool = True

    def gen_config(self):
        from hawkstereo.sr.model import GeneratorConfig

        return GeneratorConfig(width=self.width, blocks=self.blocks, head_kernel=self.head_kernel,
                               sn=self.sn, residual=self.residual)

    def lr_at(self, step: int) -> float:
        base = self.pretrain_lr if (self.pretrain_lr and step < self.pretrain_steps) else self.lr
        if step >= self.decay_start and self.steps > self.decay_start:
            frac = (step - self.decay_start) / (self.steps - self.decay_start)
            base *= self.decay_final ** frac
        return base


def _psnr(a, b) -> float:
    mse = float(((a - b) ** 2).mean())
    return 10.0 * math.log10(1.0 / max(mse, 1e-12))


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


def train(cfg: TrainConfig, progress: bool = True, resume: bool = True, echo=print) -> dict:
    """Run (or resume) training; returns a summary dict (also in RUN_DIR/summary.json)."""
    import torch
    import torch.nn.functional as F

    from hawkstereo.sr.data import CropSampler, load_images, load_pairs
    from hawkstereo.sr.losses import content_loss, pixel_loss
    from hawkstereo.sr.model import Discriminator, load_state_file

    if cfg.pretrain_steps > cfg.steps:
        raise HawkStereoError(f"--pretrain-steps {cfg.pretrain_steps} exceeds --steps {cfg.steps}")
    torch.set_num_threads(max(1, cfg.threads))
    torch.use_deterministic_algorithms(True)
    torch.manual_seed(cfg.seed)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)

    images = load_images(cfg.images, use_skimage=cfg.skimage)
    pairs = load_pairs(cfg.pairs) if cfg.pairs else []
    sampler = CropSampler(images, crop=cfg.crop, degrade=cfg.degrade, seed=cfg.seed,
                          pairs=pairs, pair_fraction=cfg.pair_fraction)
    val_lr, val_hr = CropSampler(images, crop=cfg.crop, degrade=cfg.degrade,
                                 seed=cfg.seed + 1_000_003).batch(0, cfg.val_crops)
    val_lr_t = torch.from_numpy(val_lr)
    val_bicubic = _psnr(F.interpolate(val_lr_t, scale_factor=2, mode="bicubic",
                                      align_corners=False).clamp(0, 1).numpy(), val_hr)

    gen = build_generator(cfg)
    disc = Discriminator(cfg.d_width)
    opt_g = torch.optim.Adam(gen.parameters(), lr=cfg.lr, betas=(0.9, 0.999))
    opt_d = torch.optim.Adam(disc.parameters(), lr=cfg.lr, betas=(0.9, 0.999))
    pix = pixel_loss(cfg.pixel_loss)
    content = content_loss(cfg.content, cfg.pixel_loss)
    step, elapsed = 0, 0.0
    latest = out / "latest.pt"
    if resume and latest.is_file():
        ck = load_state_file(latest, "training checkpoint", weights_only=False)
        gen.load_state_dict(ck["gen"])
        disc.load_state_dict(ck["disc"])
        opt_g.load_state_dict(ck["opt_g"])
        opt_d.load_state_dict(ck["opt_d"])
        torch.set_rng_state(ck["torch_rng"])
        step, elapsed = ck["step"], ck["elapsed_s"]
        echo(f"resumed {latest} at step {step}")
    config_d = dataclasses.asdict(cfg)
    config_d["generator"] = gen.config.to_dict()
    config_d["images_per_group"] = images.summary()
    atomic_write_text(out / "config.json", json.dumps(config_d, indent=2))

    def checkpoint(path: Path, s: int) -> None:
        _save({"step": s, "elapsed_s": elapsed + (time.perf_counter() - t_start),
               "gen": gen.state_dict(), "disc": disc.state_dict(), "opt_g": opt_g.state_dict(),
               "opt_d": opt_d.state_dict(), "torch_rng": torch.get_rng_state(),
               "gen_config": gen.config.to_dict(), "train_config": dataclasses.asdict(cfg)}, path)

    def validate() -> float:
        gen.eval()
        with torch.no_grad():
            v = _psnr(gen(val_lr_t).clamp(0, 1).numpy(), val_hr)
        gen.train()
        return v

    log = open(out / "log.jsonl", "a", encoding="utf-8")
    t_start = time.perf_counter()
    last_ck = t_start
    acc: dict[str, list[float]] = {}
    bar = None
    if progress:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        bar = Progress(TextColumn("[bold]{task.fields[phase]}"), BarColumn(), MofNCompleteColumn(),
                       TimeRemainingColumn(), TextColumn("{task.fields[losses]}"))
        bar.start()
        task = bar.add_task("train", total=cfg.steps, completed=step, phase="", losses="")
    gen.train()
    disc.train()
    try:
        while step < cfg.steps:
            phase = 1 if step < cfg.pretrain_steps else 2
            lr = cfg.lr_at(step)
            for opt in (opt_g, opt_d):
                for group in opt.param_groups:
                    group["lr"] = lr
            lr_np, hr_np = sampler.batch(step, cfg.batch)
            lr_t, hr_t = torch.from_numpy(lr_np), torch.from_numpy(hr_np)
            losses = {}
            if phase == 1:
                sr = gen(lr_t)
                loss = pix(sr, hr_t)
                opt_g.zero_grad(set_to_none=True)
                loss.backward()
                opt_g.step()
                losses["pix"] = float(loss.detach())
            else:
                sr = gen(lr_t)
                real = disc.logits(hr_t)
                fake = disc.logits(sr.detach())
                d_loss = (F.binary_cross_entropy_with_logits(real, torch.ones_like(real))
                          + F.binary_cross_entropy_with_logits(fake, torch.zeros_like(fake)))
                opt_d.zero_grad(set_to_none=True)
                d_loss.backward()
                opt_d.step()
                adv_logit = disc.logits(sr)
                adv = F.binary_cross_entropy_with_logits(adv_logit, torch.ones_like(adv_logit))
                c = content(sr, hr_t)
                g_loss = c + cfg.adv_weight * adv
                opt_g.zero_grad(set_to_none=True)
                g_loss.backward()
                opt_g.step()
                losses.update(content=float(c.detach()), adv=float(adv.detach()), d=float(d_loss.detach()),
                              pix=float(pix(sr.detach(), hr_t)))
            for k, v in losses.items():
                acc.setdefault(k, []).append(v)
            step += 1
            if bar is not None:
                bar.update(task, completed=step, phase=f"phase {phase}",
                           losses=" ".join(f"{k}={v:.4f}" for k, v in losses.items()))
            now = time.perf_counter()
            end_of_phase1 = step == cfg.pretrain_steps
            if step % cfg.log_every == 0 or step == cfg.steps or end_of_phase1:
                rec = {"step": step, "phase": phase, "lr": lr,
                       "elapsed_s": round(elapsed + now - t_start, 1),
                       **{k: float(np.mean(v)) for k, v in acc.items()}}
                acc = {}
                if now - last_ck >= cfg.checkpoint_every_s or step == cfg.steps or end_of_phase1:
                    rec["val_psnr"] = round(validate(), 3)
                    rec["val_psnr_bicubic"] = round(val_bicubic, 3)
                    checkpoint(latest, step)
                    last_ck = now
                    if end_of_phase1:
                        checkpoint(out / "pretrain.pt", step)
                log.write(json.dumps(rec) + "\n")
                log.flush()
                if bar is None:
                    echo(json.dumps(rec))
        checkpoint(latest, step)
        checkpoint(out / "final.pt", step)
        if cfg.pretrain_steps == cfg.steps and not (out / "pretrain.pt").is_file():
            checkpoint(out / "pretrain.pt", step)
    finally:
        if bar is not None:
            bar.stop()
        log.close()
    summary = {"steps": step, "train_time_s": round(elapsed + time.perf_counter() - t_start, 1),
               "val_psnr": round(validate(), 3), "val_psnr_bicubic": round(val_bicubic, 3),
               "images_per_group": images.summary()}
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2))
    return summary


@click.command("train")
@click.option("--images", "images", multiple=True, required=True, type=click.Path(),
              help="training image folders (searched recursively; evaluation images are refused). "
                   "Repeat the option or pass several after one --images.")
@click.argument("more_images", nargs=-1, type=click.Path())
@click.option("--out", "out", required=True, type=click.Path(), help="run folder (checkpoints, logs)")
@click.option("--skimage/--no-skimage", default=True, show_default=True,
              help="also train on scikit-image's bundled images (never its Motorcycle pair)")
@click.option("--pair", "pairs", multiple=True, help="real x2 pair LR_PATH:HR_PATH (repeatable)")
@click.option("--pair-fraction", default=0.25, show_default=True, help="share of crops from real pairs")
@click.option("--steps", default=37_500, show_default=True, help="total steps (both phases)")
@click.option("--pretrain-steps", default=30_000, show_default=True, help="phase 1 (pixel loss) steps")
@click.option("--batch", default=16, show_default=True)
@click.option("--crop", default=96, show_default=True, help="HR crop size")
@click.option("--lr", default=1e-4, show_default=True, help="Adam learning rate (phase 2; phase 1 too unless --pretrain-lr)")
@click.option("--pretrain-lr", default=None, type=float, help="phase 1 learning rate (default: --lr)")
@click.option("--decay-start", default=10_000, show_default=True,
              help="step from which the learning rate decays exponentially to --decay-final x lr at the last step")
@click.option("--decay-final", default=0.1, show_default=True)
@click.option("--adv-weight", default=1e-3, show_default=True)
@click.option("--pixel-loss", type=click.Choice(["l1", "mse"]), default="l1", show_default=True)
@click.option("--content", default=None,
              help="phase 2 content loss: vgg19:PATH (local VGG19 state_dict), l1 or mse (default: the pixel loss)")
@click.option("--width", default=24, show_default=True, help="generator channels")
@click.option("--blocks", default=4, show_default=True, help="generator residual blocks")
@click.option("--d-width", default=16, show_default=True, help="discriminator base channels")
@click.option("--degrade", type=click.Choice(["mix", "aa", "cubic", "area"]), default="mix", show_default=True)
@click.option("--init", default=None, type=click.Path(),
              help="initialise from a pretrained SRGAN generator state_dict (64 ch, 5 blocks; RGB->grey)")
@click.option("--seed", default=0, show_default=True)
@click.option("--threads", default=1, show_default=True, help="torch CPU threads")
@click.option("--checkpoint-every", default=180.0, show_default=True, help="seconds between checkpoints")
@click.option("--log-every", default=100, show_default=True)
@click.option("--resume/--no-resume", default=True, show_default=True, help="continue from RUN_DIR/latest.pt")
@click.option("--progress/--no-progress", default=True, show_default=True, help="rich progress bar")
def sr_train_command(images, more_images, out, skimage, pairs, pair_fraction, steps, pretrain_steps,
                     batch, crop, lr, pretrain_lr, decay_start, decay_final, adv_weight, pixel_loss,
                     content, width, blocks, d_width, degrade, init, seed, threads, checkpoint_every,
                     log_every, resume, progress):
    """Train the HESR generator (phase 1 pixel loss, phase 2 SRGAN adversarial fine-tuning)."""
    try:
        import torch  # noqa: F401
    except ImportError:
        raise HawkStereoError("training needs torch: install the 'train' extra (see README)") from None
    cfg = TrainConfig(images=list(images) + list(more_images), out=str(out), skimage=skimage,
                      pairs=list(pairs), pair_fraction=pair_fraction, steps=steps,
                      pretrain_steps=pretrain_steps, batch=batch, crop=crop, lr=lr,
                      pretrain_lr=pretrain_lr, decay_start=decay_start, decay_final=decay_final,
                      adv_weight=adv_weight, pixel_loss=pixel_loss, content=content, width=width,
                      blocks=blocks, d_width=d_width, degrade=degrade, init=init, seed=seed,
                      threads=threads, checkpoint_every_s=checkpoint_every, log_every=log_every)
    summary = train(cfg, progress=progress, resume=resume, echo=click.echo)
    click.echo(json.dumps(summary))


if __name__ == "__main__":
    sr_train_command()
