"""navkf: a real-time 1-D navigation estimator (closed-loop error-state Kalman filter).

Public API: :mod:`navkf.estimator` (pure math), :mod:`navkf.core.samples` (bus records),
:mod:`navkf.errors` (the exception tree), :mod:`navkf.client` (Zenoh subscriber).
"""

from navkf.core.samples import AccelSample, Estimate, PositionFix, Status, Truth, VelocityFix
from navkf.errors import NavkfError

__version__ = "0.1.0"

__all__ = [
    "AccelSample",
    "Estimate",
    "NavkfError",
    "PositionFix",
    "Status",
    "Truth",
    "VelocityFix",
    "__version__",
]
