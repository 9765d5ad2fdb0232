"""The seed's continuous error-state model (EE 570 Kalman Filtering Example, eqs. 16-25).

State ``x = [δp, δv, b]`` (m, m/s, m/s²): position error, velocity error and the
accelerometer bias, with ``δ(·) = true - estimated``. The accelerometer reads
``ã = a + b + w_a`` (eq. 17); the bias is first-order Gauss-Markov
``ḃ = -b/T_c + w_b`` (eq. 18) with ``Q_b = 2 σ_BI² / T_c`` (eq. 20)::

        ⎡0  1    0  ⎤       ⎡0  0  0⎤        ⎡0    0         0     ⎤
    F = ⎢0  0   -1  ⎥   G = ⎢0 -1  0⎥   Q(t) = ⎢0  VRW²       0     ⎥
        ⎣0  0 -1/T_c⎦       ⎣0  0  1⎦        ⎣0    0   2σ_BI²/T_c  ⎦

    H = [1 0 0],  R = σ_p²

Datasheet units (mg, mg/√Hz) are converted to SI here and nowhere else.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from navkf.config.ranges import check, check_fields
from navkf.estimator.discretize import discretize, seed_exact

__all__ = [
    "STANDARD_GRAVITY_MPS2",
    "AccelErrorModel",
    "ErrorStateModel",
]

STANDARD_GRAVITY_MPS2 = 9.80665
"""1 g in m/s² (the conversion for every "mg" on a datasheet)."""


@dataclass(frozen=True, slots=True)
class AccelErrorModel:
    """Accelerometer error model in SI units.

    ``vrw_mps2_per_rthz`` is the velocity random walk (white-noise density, also
    m/s/√s); ``bias_instability_mps2`` and ``bias_tau_s`` the Gauss-Markov bias
    standard deviation and correlation time.
    """

    vrw_mps2_per_rthz: float = 1.0e-3 * STANDARD_GRAVITY_MPS2
    bias_instability_mps2: float = 7.0e-3 * STANDARD_GRAVITY_MPS2
    bias_tau_s: float = 6.0

    def __post_init__(self) -> None:
        check_fields(self, ("vrw_mps2_per_rthz", "bias_instability_mps2", "bias_tau_s"))

    @classmethod
    def from_datasheet(
        cls,
        vrw_mg_per_rthz: float = 1.0,
        bias_instability_mg: float = 7.0,
        bias_tau_s: float = 6.0,
        *,
        gravity_mps2: float = STANDARD_GRAVITY_MPS2,
    ) -> AccelErrorModel:
        """Build from datasheet units: VRW in mg/√Hz, bias instability in mg.

        ``gravity_mps2`` is the value of 1 g the datasheet's "mg" refers to.
        """
        # in the units the user wrote, so a problem names the datasheet key
        check("vrw_mg_per_rthz", vrw_mg_per_rthz)
        check("bias_instability_mg", bias_instability_mg)
        check("gravity_mps2", gravity_mps2)
        return cls(
            vrw_mps2_per_rthz=vrw_mg_per_rthz * 1e-3 * gravity_mps2,
            bias_instability_mps2=bias_instability_mg * 1e-3 * gravity_mps2,
            bias_tau_s=bias_tau_s,
        )

    @property
    def white_psd(self) -> float:
        """PSD of ``w_a`` [(m/s²)²/Hz] = VRW²."""
        return self.vrw_mps2_per_rthz**2

    @property
    def bias_psd(self) -> float:
        """PSD of ``w_b`` [(m/s²)²/s] = 2 σ_BI² / T_c (eq. 20)."""
        return 2.0 * self.bias_instability_mps2**2 / self.bias_tau_s

    def white_std_mps2(self, rate_hz: float) -> float:
        """Per-sample standard deviation of ``w_a`` at ``rate_hz``: √(F_s · VRW²)."""
        return math.sqrt(rate_hz * self.white_psd)


@dataclass(frozen=True, slots=True)
class ErrorStateModel:
    """The seed's three-state error model plus the aid and initial uncertainty.

    ``discretization`` is ``"van_loan"`` (exact, matrix exponential: the default,
    right for every step the pipeline takes, up to ``max_time_jump_s``) or
    ``"first_order"`` (the seed's Φ ≈ I + FΔt and eq. 29: 22 % off in Φ over a 1 s
    step); see :mod:`.discretize`. Each step length is discretized once and cached.
    """

    accel: AccelErrorModel = AccelErrorModel()
    position_std_m: float = 2.5
    rate_hz: float = 100.0
    discretization: str = "van_loan"
    initial_position_std_m: float = 2.5
    initial_velocity_std_mps: float = 0.1
    initial_bias_std_mps2: float | None = None  # None: σ_BI, the bias's own prior

    def __post_init__(self) -> None:
        if self.discretization not in ("first_order", "van_loan"):
            raise ValueError(
                f"discretization must be 'first_order' or 'van_loan', got {self.discretization!r}"
            )
        if not isinstance(self.accel, AccelErrorModel):
            raise ValueError(f"accel must be an AccelErrorModel, got {self.accel!r}")
        # ranges: navkf.config.ranges.RANGES (initial_bias_std_mps2 None = σ_BI)
        check_fields(
            self,
            (
                "position_std_m",
                "rate_hz",
                "initial_position_std_m",
                "initial_velocity_std_mps",
                "initial_bias_std_mps2",
            ),
        )

    @property
    def dt_s(self) -> float:
        """Nominal filter step 1/F_s."""
        return 1.0 / self.rate_hz

    def F(self) -> NDArray[np.float64]:
        """Continuous dynamics matrix, shape (3, 3) (eq. 24)."""
        return np.array(
            [[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [0.0, 0.0, -1.0 / self.accel.bias_tau_s]]
        )

    def G(self) -> NDArray[np.float64]:
        """Noise input matrix, shape (3, 3) (eq. 24)."""
        return np.diag([0.0, -1.0, 1.0])

    def Qc(self) -> NDArray[np.float64]:
        """Continuous process-noise PSD, shape (3, 3) (eq. 25)."""
        return np.diag([0.0, self.accel.white_psd, self.accel.bias_psd])

    def H(self) -> NDArray[np.float64]:
        """Measurement matrix, shape (1, 3) (eq. 28)."""
        return np.array([[1.0, 0.0, 0.0]])

    def R(self, std_m: float | None = None) -> NDArray[np.float64]:
        """Aid noise variance, shape (1, 1): σ_p² (or ``std_m``² of one fix)."""
        std = self.position_std_m if std_m is None else std_m
        return np.array([[std * std]])

    def P0(self) -> NDArray[np.float64]:
        """Initial error covariance, shape (3, 3), diagonal."""
        bias_std = (
            self.accel.bias_instability_mps2
            if self.initial_bias_std_mps2 is None
            else self.initial_bias_std_mps2
        )
        return np.diag(
            [self.initial_position_std_m**2, self.initial_velocity_std_mps**2, bias_std**2]
        )

    def discrete(
        self, dt_s: float | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(Φ, Q_d)`` for a step of ``dt_s`` (default 1/F_s), both shape (3, 3).

        Exact (``van_loan``) is evaluated in closed form for this F
        (:func:`~navkf.estimator.discretize.seed_exact`): the same numbers as Van
        Loan's matrix exponential to rounding, without its overflow for steps of
        many T_c or SciPy's import at the first step.
        """
        step_s = self.dt_s if dt_s is None else dt_s
        if self.discretization == "van_loan":
            accel = self.accel
            return seed_exact(accel.bias_tau_s, accel.white_psd, accel.bias_psd, step_s)
        return discretize(self.F(), self.G(), self.Qc(), step_s, method=self.discretization)
