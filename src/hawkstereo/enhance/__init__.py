"""Enhancement stage: make both views easier to match (exposure, shadow, dusk).

Contract: ``fn(left uint8 HxW, right uint8 HxW) -> (left, right)``, same shape and dtype,
inputs never mutated.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from hawkstereo.registry import Registry

ENHANCERS = Registry(
    "enhancer",
    {
        "none": "hawkstereo.enhance.classic:identity",
        "he": "hawkstereo.enhance.classic:histogram_equalisation",
        "clahe": "hawkstereo.enhance.classic:clahe",
        "retinex": "hawkstereo.enhance.retinex:msr",
        "hehdr-paper": "hawkstereo.enhance.hehdr:hehdr_paper",
        "hehdr": "hawkstereo.enhance.hehdr:hehdr",
        "auto": "hawkstereo.enhance.adaptive:adaptive_hehdr",  # hehdr where the views are lit differently
    },
)


def per_view(fn: Callable[[np.ndarray], np.ndarray]):
    """Turn a single-image function into a pair enhancer that treats each view on its own."""

    def pair_fn(left: np.ndarray, right: np.ndarray, **params):
        return fn(left, **params), fn(right, **params)

    pair_fn.__name__ = fn.__name__
    pair_fn.__doc__ = fn.__doc__
    return pair_fn
