"""Pure estimation core: models, discretization, Kalman filters, the seed's four approaches.

No I/O, clocks, threads or logging here: the service, replay and demo drive it.
"""

from navkf.estimator.approaches import (
    APPROACHES,
    Approach,
    ClosedLoopKF,
    DirectIntegration,
    FilteredInput,
    OpenLoopKF,
    make_approach,
)
from navkf.estimator.config import AccelOutcome, AidOutcome, Health, NavigatorConfig
from navkf.estimator.discretize import discretize, first_order, van_loan
from navkf.estimator.kalman import Innovation, KalmanFilter
from navkf.estimator.model import STANDARD_GRAVITY_MPS2, AccelErrorModel, ErrorStateModel
from navkf.estimator.navigator import Navigator
from navkf.estimator.run import Trajectory, run_arrays

__all__ = [
    "APPROACHES",
    "STANDARD_GRAVITY_MPS2",
    "AccelErrorModel",
    "AccelOutcome",
    "AidOutcome",
    "Approach",
    "ClosedLoopKF",
    "DirectIntegration",
    "ErrorStateModel",
    "FilteredInput",
    "Health",
    "Innovation",
    "KalmanFilter",
    "Navigator",
    "NavigatorConfig",
    "OpenLoopKF",
    "Trajectory",
    "discretize",
    "first_order",
    "make_approach",
    "run_arrays",
    "van_loan",
]
