"""hawkstereo: longer-range, lighting-robust stereo depth for cheap stereo cameras.

The functional core lives in one module per stage (calib, enhance, upscale, stereo,
geometry, metrics); `pipeline.run_pipeline` composes them by name.
"""

from hawkstereo.errors import HawkStereoError

__version__ = "0.1.0"
__all__ = ["HawkStereoError", "__version__"]
