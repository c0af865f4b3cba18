"""Typed parameter objects (HEHDR, SR training): validated once, CLIs made from their fields; renamed names."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hawkstereo.enhance.hehdr import HehdrParams, hehdr
from hawkstereo.errors import HawkStereoError
from hawkstereo.sr.train import TrainConfig, sr_train_command

# ---------------------------------------------------------------- HEHDR


@pytest.mark.parametrize(
    ("field", "value", "allowed"),
    [
        ("illum", "box", "'guided', 'gaussian', 'none'"),
        ("domain", "sqrt", "'log', 'linear'"),
        ("tone", "rainbow", "'gauss', 'uniform', 'linear'"),
    ],
)
def test_hehdr_modes_name_the_field_the_value_and_the_choices(field, value, allowed):
    with pytest.raises(HawkStereoError) as info:
        HehdrParams(**{field: value})
    assert str(info.value) == f"hehdr: {field} must be one of {allowed}, got {value!r}"


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("alpha", 1.5),
        ("alpha", "half"),
        ("knots", 1),
        ("sd", 0.0),
        ("tail", 50.0),
        ("sample_step", 0),
        ("eps", float("nan")),
        ("radius", -3.0),
        ("clip_frac", 0.0),
    ],
)
def test_hehdr_numbers_out_of_range_are_refused(field, value):
    with pytest.raises(HawkStereoError, match=f"hehdr: {field} must be"):
        HehdrParams(**{field: value})


def test_hehdr_checks_its_parameters_before_any_pixel():
    with pytest.raises(HawkStereoError, match="tone"):  # not the view's dtype: the parameters come first
        hehdr(np.zeros((8, 8), np.float32), np.zeros((8, 8), np.float32), tone="rainbow")
    with pytest.raises(HawkStereoError, match=r"unknown parameter\(s\) alhpa; known: clip_match, alpha"):
        hehdr(np.zeros((8, 8), np.uint8), np.zeros((8, 8), np.uint8), alhpa=0.3)


def test_hehdr_keywords_and_params_are_the_same_call(motorcycle):
    left, right = motorcycle.left, motorcycle.right
    params = HehdrParams(alpha=1.0, tone="linear", sd=25.0)
    by_object = hehdr(left, right, params)
    by_keywords = hehdr(left, right, alpha=1.0, tone="linear", sd=25.0)
    on_top = hehdr(left, right, HehdrParams(alpha=1.0), tone="linear", sd=25.0)
    for a, b, c in zip(by_object, by_keywords, on_top):
        assert np.array_equal(a, b) and np.array_equal(a, c)
    with pytest.raises(dataclasses.FrozenInstanceError):
        params.alpha = 0.2


# ---------------------------------------------------------------- SR training


def test_train_config_is_validated_once_when_made():
    with pytest.raises(HawkStereoError, match="--pretrain-steps 5 exceeds --steps 3"):
        TrainConfig(steps=3, pretrain_steps=5)
    with pytest.raises(HawkStereoError, match="sr train: pixel_loss must be one of 'l1', 'mse', got 'l3'"):
        TrainConfig(pixel_loss="l3")
    with pytest.raises(HawkStereoError, match="sr train: crop must be an even size"):
        TrainConfig(crop=33)
    with pytest.raises(HawkStereoError, match="sr train: learning_rate must be positive"):
        TrainConfig(learning_rate=0.0)


def test_learning_rate_schedule():
    cfg = TrainConfig(
        steps=100, pretrain_steps=40, learning_rate=1e-4, pretrain_learning_rate=1e-3, decay_start=60, decay_final=0.1
    )
    assert cfg.learning_rate_at(0) == 1e-3 and cfg.learning_rate_at(39) == 1e-3
    assert cfg.learning_rate_at(40) == 1e-4 and cfg.learning_rate_at(60) == 1e-4
    assert cfg.learning_rate_at(80) == pytest.approx(1e-4 * 0.1**0.5)


def _parsed(*argv: str) -> dict:
    ctx = sr_train_command.make_context("train", ["--images", "imgs", "--out", "run", *argv])
    return ctx.params


def test_train_cli_is_made_from_the_config_fields():
    params = _parsed()
    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    assert fields <= set(params), fields - set(params)
    defaults = TrainConfig()
    for name in fields - {"images", "out", "pairs"}:  # required on the command line, or repeatable
        assert params[name] == getattr(defaults, name), name
    assert params["images"] == ("imgs",) and params["pairs"] == ()


def test_train_cli_keeps_the_old_option_names():
    params = _parsed(
        "--lr",
        "2e-4",
        "--pretrain-lr",
        "1e-3",
        "--checkpoint-every",
        "60",
        "--pair",
        "a:b",
        "--no-skimage",
        "--degrade",
        "aa",
    )
    assert params["learning_rate"] == 2e-4 and params["pretrain_learning_rate"] == 1e-3
    assert params["checkpoint_every_s"] == 60.0 and params["pairs"] == ("a:b",)
    assert params["skimage"] is False and params["degrade"] == "aa"
    assert _parsed("--learning-rate", "3e-4")["learning_rate"] == 3e-4


# ---------------------------------------------------------------- renamed names


def test_synth_layout_takes_metres():
    from hawkstereo.synth.scene import make_layout, sun_sky

    layout = make_layout(3, "orderly", n_rows=2, y_range_m=(0.0, 40.0), board_y_m=20.0, board_z_m=1.4)
    assert layout.board.y == 20.0 and layout.board.z == 1.4
    assert sun_sky("noon").name == "noon"
    with pytest.raises(HawkStereoError, match="unknown lighting 'dawn'"):
        sun_sky("dawn")
