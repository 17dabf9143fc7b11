"""Paper 000's drive, its observer parameter cases (Tables I and II) and its Table II values."""

from __future__ import annotations

from dataclasses import replace

from mhe_drive.drive.parameters import MotorParameters

#: the drive parameter set of paper 000
DRIVE = "eull2020"

#: Table II parameter cases: factors applied to the observer's model (R, L_d, L_q, psi_f)
PARAM_CASES: dict[str, tuple[float, float, float, float]] = {
    "nominal": (1.0, 1.0, 1.0, 1.0),
    "0.8Ld": (1.0, 0.8, 1.0, 1.0),
    "1.2Ld": (1.0, 1.2, 1.0, 1.0),
    "0.6Lq": (1.0, 1.0, 0.6, 1.0),
    "1.4Lq": (1.0, 1.0, 1.4, 1.0),
    "0.9psi": (1.0, 1.0, 1.0, 0.9),
    "1.1psi": (1.0, 1.0, 1.0, 1.1),
    "tableI": (0.0, 1.2, 1.4, 1.1),  # R -100 %, L_d +20 %, L_q +40 %, psi +10 %
}

#: 000 Table II, RMS current ripple [A] at 1400 rpm: (optimization rho=10, rho=0.01, linear)
PAPER_TABLE_II: dict[str, tuple[float, float, float]] = {
    "nominal": (0.271, 0.251, 0.279),
    "0.8Ld": (0.237, 0.216, 0.275),
    "1.2Ld": (0.340, 0.304, 0.275),
    "0.6Lq": (0.289, 0.392, 0.275),
    "1.4Lq": (0.233, 0.232, 0.275),
    "0.9psi": (0.305, 0.286, 0.275),
    "1.1psi": (0.304, 0.286, 0.275),
    "tableI": (0.272, 0.277, 0.266),
}

#: the estimators of paper 000: its optimization-based observer and the linear one of its ref. [13]
OBSERVERS = ("virtual-flux", "linear-observer")


def observer_motor(motor: MotorParameters, param_case: str) -> MotorParameters:
    """The observer's own copy of ``motor`` with the factors of ``param_case`` (:data:`PARAM_CASES`)."""
    f_R, f_d, f_q, f_psi = PARAM_CASES[param_case]
    return replace(
        motor, R=f_R * motor.R, L_d=f_d * motor.L_d, L_q=f_q * motor.L_q, psi_f=f_psi * motor.psi_f
    )


def paper_ripple(estimator: str, rho: float, param_case: str) -> float:
    """The paper's Table II value [A] for a case: the linear column for the
    ``linear-observer``, else the rho = 10 column for ``rho >= 1`` and the rho = 0.01 column
    below."""
    col = 2 if estimator == "linear-observer" else (0 if rho >= 1.0 else 1)
    return PAPER_TABLE_II[param_case][col]
