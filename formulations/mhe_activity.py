"""Which bounds of an MHE window solution are active (:mod:`formulations.mhe`, paper 001).

:class:`ConstraintActivity` reads the active bounds and their multipliers of one window
solution, either from a canonical :class:`~solvers.solution.QPSolution` or from stage-wise
values; :func:`summarize_activity` turns a run's per-sample activity into fractions.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from formulations.mhe_parameters import NW, NX, NY
from solvers import ACTIVE_TOL, QPSolution

if TYPE_CHECKING:
    from formulations.mhe import MHEWindow


@dataclass(frozen=True, eq=False)
class ConstraintActivity:
    """Which bounds of one window solution are active, with their multipliers.

    Boolean arrays by stage: ``x_lower/x_upper (N+1, 4)``, ``w_lower/w_upper (N, 4)``,
    ``v_lower/v_upper (N+1, 2)`` (``v = y - C x`` at its lower / upper bound, i.e. the row
    ``C x`` at its upper / lower bound), ``poly (N+1, M)``, ``psi (N+1,)`` (the flux lower
    bound); multipliers in the convention of :mod:`solvers.problem` (``y >= 0`` at an upper
    bound of the row): ``y_x, y_w, y_v`` (the multiplier of the ``C x`` row), ``y_poly``,
    ``y_psi``.
    """

    x_lower: np.ndarray
    x_upper: np.ndarray
    w_lower: np.ndarray
    w_upper: np.ndarray
    v_lower: np.ndarray
    v_upper: np.ndarray
    poly: np.ndarray
    psi: np.ndarray
    y_x: np.ndarray
    y_w: np.ndarray
    y_v: np.ndarray
    y_poly: np.ndarray
    y_psi: np.ndarray

    @classmethod
    def of(cls, window: MHEWindow, sol: QPSolution) -> ConstraintActivity:
        """Activity of ``sol`` (a solution of ``window``'s QP, canonical row ordering)."""
        g = window.row_groups
        lo, up, y = sol.active_lower, sol.active_upper, sol.y
        nv = window.n_v
        gc = g["C"]
        gv = gc[:, :nv]
        M = window.n_poly
        gp = gc[:, nv : nv + M]
        gs = gc[:, nv + M :]
        N = window.N
        if nv:
            v_lower, v_upper, y_v = up[gv], lo[gv], y[gv]
        else:
            v_lower = v_upper = np.zeros((N + 1, NY), dtype=bool)
            y_v = np.zeros((N + 1, NY))
        return cls(
            x_lower=lo[g["x"]],
            x_upper=up[g["x"]],
            w_lower=lo[g["w"]],
            w_upper=up[g["w"]],
            v_lower=v_lower,
            v_upper=v_upper,
            poly=lo[gp] | up[gp],
            psi=(lo[gs] | up[gs]).any(axis=1),
            y_x=y[g["x"]],
            y_w=y[g["w"]],
            y_v=y_v,
            y_poly=y[gp],
            y_psi=y[gs].sum(axis=1),
        )

    @classmethod
    def from_stages(
        cls,
        window: MHEWindow,
        x: np.ndarray,
        w: np.ndarray,
        y_x: np.ndarray,
        y_w: np.ndarray,
        y_d: np.ndarray,
    ) -> ConstraintActivity:
        """Activity from stage-wise values (``x (N+1, 4)``, ``w (N, 4)``, multipliers of the x,
        w and ``C x`` bounds), decided by the rule of :mod:`solvers.solution`."""
        ymax = max(float(np.max(np.abs(a), initial=0.0)) for a in (y_x, y_w, y_d))
        big = ACTIVE_TOL * (1 + ymax)

        def sides(
            val: np.ndarray, lb: np.ndarray, ub: np.ndarray, y: np.ndarray
        ) -> tuple[np.ndarray, np.ndarray]:
            with np.errstate(invalid="ignore"):
                near_u = (ub - val) <= ACTIVE_TOL * (1 + np.abs(ub))
                near_l = (val - lb) <= ACTIVE_TOL * (1 + np.abs(lb))
            return np.isfinite(lb) & (near_l | (y < -big)), np.isfinite(ub) & (near_u | (y > big))

        xl, xu = sides(x, window.x_lb, window.x_ub, y_x)
        wl, wu = sides(w, window.w_lb, window.w_ub, y_w)
        dl, du = sides(np.einsum("kij,kj->ki", window.C, x), window.d_lb, window.d_ub, y_d)
        nv, M = window.n_v, window.n_poly
        if nv:
            v_lower, v_upper, y_v = du[:, :nv], dl[:, :nv], y_d[:, :nv]
        else:
            v_lower = v_upper = np.zeros((window.N + 1, NY), dtype=bool)
            y_v = np.zeros((window.N + 1, NY))
        return cls(
            x_lower=xl,
            x_upper=xu,
            w_lower=wl,
            w_upper=wu,
            v_lower=v_lower,
            v_upper=v_upper,
            poly=dl[:, nv : nv + M] | du[:, nv : nv + M],
            psi=(dl[:, nv + M :] | du[:, nv + M :]).any(axis=1),
            y_x=y_x,
            y_w=y_w,
            y_v=y_v,
            y_poly=y_d[:, nv : nv + M],
            y_psi=y_d[:, nv + M :].sum(axis=1),
        )

    def groups(self) -> dict[str, np.ndarray]:
        """Per bound group and state (summed over sides), a bool ``(stages,)`` array.

        Keys ``x1..x4``, ``w1..w4``, ``v1, v2``, ``poly``, ``psi``; entry ``k`` says whether that
        group is active at stage ``k`` of the window (``N`` is the newest sample).
        """
        out: dict[str, np.ndarray] = {}
        for j in range(NX):
            out[f"x{j + 1}"] = self.x_lower[:, j] | self.x_upper[:, j]
        for j in range(NW):
            out[f"w{j + 1}"] = self.w_lower[:, j] | self.w_upper[:, j]
        for j in range(NY):
            out[f"v{j + 1}"] = self.v_lower[:, j] | self.v_upper[:, j]
        out["poly"] = np.asarray(self.poly.any(axis=1))
        out["psi"] = np.asarray(self.psi)
        return out

    @property
    def is_active(self) -> bool:
        """Whether any bound of the window is active."""
        return bool(np.any([a.any() for a in self.groups().values()]))


def summarize_activity(timeline: dict[str, np.ndarray]) -> dict[str, float]:
    """Fraction of samples at which each group is active anywhere in the window.

    ``timeline[group]`` is a bool ``(samples, stages)`` array (one row per sample, as
    stacked from :meth:`ConstraintActivity.groups`).
    """
    return {name: float(np.mean(a.any(axis=1))) if a.size else 0.0 for name, a in timeline.items()}
