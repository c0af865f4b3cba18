"""Matching stage: rectified pair -> disparity on the input grid.

Contract: ``fn(left, right, *, calib, eta, params) -> float32 HxW`` (pixels of the input grid,
NaN = invalid). ``calib`` is already scaled to the input grid; ``params`` are given in
native-grid units and the matcher scales those measured in pixels by ``eta``.
"""

from hawkstereo.registry import Registry

MATCHERS = Registry(
    "matcher",
    {
        "bm": "hawkstereo.stereo.classic:match_bm",
        "sgbm": "hawkstereo.stereo.classic:match_sgbm",
        "sgbm-3way": "hawkstereo.stereo.classic:match_sgbm_3way",
        "sgbm-hh": "hawkstereo.stereo.classic:match_sgbm_hh",
        "sgbm-hh4": "hawkstereo.stereo.classic:match_sgbm_hh4",
        "onnx": "hawkstereo.stereo.learned:make_onnx_matcher",
        "hitnet": "hawkstereo.stereo.learned:hitnet_default",
        "hitnet-tiled": "hawkstereo.stereo.learned:hitnet_tiled",
    },
    factories={"onnx": "PATH"},
)
