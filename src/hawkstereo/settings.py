"""What one pair goes through, as every command and library call takes it: `PipelineSettings`.

One frozen object, validated once on construction (before any file is read), that `depth`, `eval`,
`batch` and `map` build from the same options (`hawkstereo.options`) and `run_pipeline` takes. It
turns into the pipeline's keywords in one place (`pipeline_kwargs`) and into one record of what
actually ran (`record`: the preset resolved to its stages) for every summary.json, frame.json and
map.json (`run_record`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from hawkstereo import checks
from hawkstereo.errors import HawkStereoError
from hawkstereo.presets import DEFAULT_PRESET, preset_params, resolve


def _positive(name: str, value) -> None:
    if value is None:
        return
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
        raise HawkStereoError(f"{name} must be a positive number, got {value!r}")


@dataclass(frozen=True)
class PipelineSettings:
    """The stages (``preset`` fills those left None; preset None = enhance none, upscale none, matcher
    sgbm), their parameters, the checks and the depth limits of every output."""

    preset: str | None = DEFAULT_PRESET
    enhance: str | None = None
    upscale: str | None = None
    matcher: str | None = None
    matcher_params: dict = field(default_factory=dict)
    fovea_px: float | None = None
    fovea_matcher: str | None = None
    postprocess: str = "none"
    check_rectification: bool = True  # once per pair in `depth`; once per recording in `batch` and `map`
    max_megapixels: float | None = checks.DEFAULT_MAX_MEGAPIXELS
    min_depth_m: float | None = None
    max_depth_m: float | None = None
    max_sigma: str | None = None  # "0.5" (metres) or "5%" (of the depth); see uncertainty.parse_max_sigma

    def __post_init__(self):
        from hawkstereo.postprocess import check_name

        resolve(self.preset)  # an unknown preset: one line
        check_name(self.postprocess)
        params = dict(self.matcher_params or {})
        for key, value in params.items():
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise HawkStereoError(f"--param {key}: '{value}' is not a finite number")
        object.__setattr__(self, "matcher_params", params)
        _positive("--fovea", self.fovea_px)
        _positive("--max-megapixels", self.max_megapixels)
        _positive("--min-depth", self.min_depth_m)
        _positive("--max-depth", self.max_depth_m)
        if self.min_depth_m is not None and self.max_depth_m is not None and self.min_depth_m >= self.max_depth_m:
            raise HawkStereoError(f"--min-depth {self.min_depth_m:g} must be below --max-depth {self.max_depth_m:g}")
        if self.max_sigma is not None:
            self.sigma_limit  # noqa: B018 - parsed now, so a bad value is refused before any frame

    @property
    def stages(self) -> dict:
        """enhance, upscale, matcher, fovea_px, fovea_matcher: the preset resolved with what was given."""
        return resolve(
            self.preset,
            enhance=self.enhance,
            upscale=self.upscale,
            matcher=self.matcher,
            fovea_px=self.fovea_px,
            fovea_matcher=self.fovea_matcher,
        )

    @property
    def params(self) -> dict:
        """The matcher's parameters: the preset's for its own matcher (`presets.preset_params`), then those given."""
        return {**preset_params(self.preset, self.stages["matcher"]), **self.matcher_params}

    @property
    def sigma_limit(self) -> tuple[float, bool] | None:
        """``max_sigma`` as (value, relative), or None."""
        from hawkstereo.uncertainty import parse_max_sigma

        return None if self.max_sigma is None else parse_max_sigma(self.max_sigma)

    def pipeline_kwargs(self, check_rectification: bool | None = None) -> dict:
        """The keywords of `pipeline.run_pipeline`; ``check_rectification`` overrides the setting (a
        recording checks its first frame only)."""
        check = self.check_rectification if check_rectification is None else check_rectification
        return {
            "preset": self.preset,
            "enhance": self.enhance,
            "upscale": self.upscale,
            "matcher": self.matcher,
            "matcher_params": dict(self.matcher_params),
            "fovea_px": self.fovea_px,
            "fovea_matcher": self.fovea_matcher,
            "postprocess": self.postprocess,
            "check_rectification": check,
            "max_megapixels": self.max_megapixels,
        }

    def output_limits(self) -> dict:
        """The keywords of `outputs.write_depth_outputs` that limit every output."""
        return {"max_depth_m": self.max_depth_m, "min_depth_m": self.min_depth_m, "max_sigma": self.sigma_limit}

    def record(self) -> dict:
        """What runs, JSON-safe: the preset resolved to its stages, then every other setting."""
        return {
            "preset": self.preset,
            **self.stages,
            "matcher_params": self.params,
            "postprocess": self.postprocess,
            "check_rectification": self.check_rectification,
            "max_megapixels": self.max_megapixels,
            "min_depth_m": self.min_depth_m,
            "max_depth_m": self.max_depth_m,
            "max_sigma": self.max_sigma,
        }


def run_record(settings: PipelineSettings, calib, calibration_file=None) -> dict:
    """The one layout of what ran, shared by summary.json (`depth`), frame.json (`batch`) and map.json
    (`map`): the settings and the calibration (its file, format and geometry; None for `depth` without one)."""
    if calib is None:
        return {"settings": settings.record(), "calibration": None}
    provenance = calib.provenance()
    if calibration_file is not None:
        provenance["file"] = str(calibration_file)
    return {"settings": settings.record(), "calibration": {**provenance, **calib.to_dict()}}


# What `depth` and `batch` write (`--outputs`); each kind names its files in `outputs.write_depth_outputs`.
OUTPUT_KINDS = ("disparity", "depth", "uncertainty", "cloud", "png")
METRIC_OUTPUTS = ("depth", "cloud")  # need a calibration; without one the uncertainty is in disparity px


def parse_outputs(text) -> frozenset | None:
    """``--outputs disparity,png``: the kinds to write (None: every kind, what is written by default)."""
    if text is None:
        return None
    kinds = [k.strip() for k in str(text).split(",") if k.strip()]
    unknown = sorted(set(kinds) - set(OUTPUT_KINDS))
    if unknown or not kinds:
        raise HawkStereoError(
            f"--outputs '{text}': expected a comma list of {', '.join(OUTPUT_KINDS)}"
            + (f" (unknown: {', '.join(unknown)})" if unknown else "")
        )
    return frozenset(kinds)
