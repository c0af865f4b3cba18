"""Named stage settings (``--preset``, ``run_pipeline(preset=...)``), chosen by measurement.

How each was chosen, and its measured numbers: docs/presets.md (`hawkstereo bench presets` on every
GT pair of ../shared/data). A preset fills the stage settings the caller leaves unset (None);
anything passed explicitly wins.
"""

from __future__ import annotations

from hawkstereo.errors import HawkStereoError

STAGES = ("enhance", "upscale", "matcher", "fovea_px", "fovea_matcher")

PRESETS: dict[str, dict] = {
    # native SGBM 3-way: the quickest classic native candidate within 1 bad-3 point of the best of them
    # (hehdr/sgbm, 16.70); hehdr/sgbm-3way (16.96) is 4 ms slower per 640x400 frame
    "fast": {"enhance": "none", "upscale": "none", "matcher": "sgbm-3way", "fovea_px": None, "fovea_matcher": None},
    # native SGBM 3-way + bicubic deep fovea on far tiles only, with HEHDR where the views are lit differently
    # (enhance "auto": chosen by leave-one-out, `hawkstereo bench adaptive`, docs/hehdr.md section 7; the
    # presets benchmark chose hehdr always, which costs bad-3 on the pairs lit alike). The fovea stays SGBM
    # 3-way's: BM there wins the presets' far-field error (1.83 against 2.18 %) but its window costs the map's
    # trunks (precision 0.88-0.93 against 0.91-1.00, radius error 2.9-5.3 against 1.7-3.1 cm: docs/presets.md)
    "hawk": {
        "enhance": "auto",
        "upscale": "bicubic",
        "matcher": "sgbm-3way",
        "fovea_px": 10.0,
        "fovea_matcher": None,
    },
    # HITNet on overlapping 240x320 tiles at the image's own resolution (needs the HITNet model), only on the
    # tiles where SGBM 3-way is unsure (gate: `bench.presets_learned.gate_choice`, leave-one-out, issue 19's
    # +1 bad-3 margin), with the SGBM 3-way deep fovea on far tiles (docs/presets.md, docs/presets_learned.md;
    # BM's, which the presets rule chose, is not shipped for hawk's reason above)
    "best": {
        "enhance": "none",
        "upscale": "bicubic",
        "matcher": "hitnet-tiled",
        "fovea_px": 10.0,
        "fovea_matcher": "sgbm-3way",
        "matcher_params": {"gate": 0.2},
    },
}
DEFAULT_PRESET = "hawk"  # what `hawkstereo depth` runs with no stage options; needs no data files
LEGACY = {"enhance": "none", "upscale": "none", "matcher": "sgbm", "fovea_px": None, "fovea_matcher": None}


def preset_params(preset: str | None, matcher: str) -> dict:
    """The matcher parameters a preset gives its own matcher (none when another matcher was asked for)."""
    base = PRESETS.get(preset or "", {})
    return dict(base.get("matcher_params") or {}) if base.get("matcher") == matcher else {}


def resolve(preset: str | None, **given) -> dict:
    """Stage settings: the explicit values in ``given`` (non-None), else the preset's, else the legacy defaults."""
    if preset is None:
        base = LEGACY
    else:
        if preset not in PRESETS:
            raise HawkStereoError(f"unknown preset '{preset}'; known: {', '.join(PRESETS)}")
        base = PRESETS[preset]
    out = {k: (given[k] if given.get(k) is not None else base[k]) for k in STAGES}
    if given.get("upscale") == "none" and given.get("fovea_px") is None:
        out["fovea_px"] = None  # an explicit --upscale none turns the preset's deep fovea off
    return out
