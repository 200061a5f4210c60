r"""The disturbance intensity fitted to the paper's optimal layouts, and the sub-optimal column it predicts.

With a diagonal intensity :math:`W = \operatorname{diag}(w_{f_x}, \dots, w_{\tau_z})` the closed-loop covariance
is linear in the intensities, :math:`S_2 = \sum_j w_j S_2^{(j)}`, where :math:`S_2^{(j)}` solves the Lyapunov
equation :math:`A_f S + S A_f^T + b_j b_j^T = 0` with :math:`b_j` the j-th column of :math:`B_d` alone.  The
predicted RMSE² of axis i is then :math:`\sum_j w_j S_2^{(j)}[i, i]` (plus, optionally, a layout-independent
floor :math:`\sigma_p^2` on x, y, z and :math:`\sigma_a^2` on roll, pitch, yaw: measurement noise, drift, what
does not depend on the layout).  :func:`fit_intensity` finds the non-negative intensities by non-negative least
squares on the **relative** residuals, rows :math:`\sum_j w_j S_2^{(j)}[i, i] / r_i^2 = 1` with :math:`r_i` the
paper's RMSE (so metres and radians weigh alike), on the optimal layouts' Table II (or III) column; the
sub-optimal column is then predicted with the same intensity, an out-of-sample test of the linear model.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg
import scipy.optimize

from ..simulation.noise import mahalanobis_to_saturation
from .cases import CHANNELS, PAPER_HOVER, PAPER_WIND, STATE_INDEX

__all__ = [
    "DISTURBANCES",
    "FLOORS",
    "calibrate",
    "fit_intensity",
    "margin_at",
    "predicted_rmse",
    "s2_contributions",
]

#: The disturbance axes of ``d = [f_d, t_d]`` in ``B_d``'s column order.
DISTURBANCES = ("fx", "fy", "fz", "tx", "ty", "tz")
#: The layout-independent floors (variance added to the position axes, to the attitude axes).
FLOORS = ("position", "attitude")
_POSITION = ("x", "y", "z")


def s2_contributions(ev) -> np.ndarray:
    """``C[i, j]``: variance of axis ``CHANNELS[i]`` caused by disturbance ``j`` at unit intensity, shape (6, 6)."""
    Af = ev.A - ev.B @ ev.K
    out = np.zeros((len(CHANNELS), len(DISTURBANCES)))
    for j in range(len(DISTURBANCES)):
        b = ev.Bd[:, j : j + 1]
        S = scipy.linalg.solve_continuous_lyapunov(Af, -b @ b.T)
        out[:, j] = [S[STATE_INDEX[c], STATE_INDEX[c]] for c in CHANNELS]
    return out


def _floor_columns() -> np.ndarray:
    """The floors' columns (6, 2): position floor on x, y, z; attitude floor on yaw, pitch, roll."""
    return np.array([[1.0, 0.0] if c in _POSITION else [0.0, 1.0] for c in CHANNELS])


def _design(contributions: np.ndarray, floor: bool) -> np.ndarray:
    return np.hstack([contributions, _floor_columns()]) if floor else contributions


def fit_intensity(contributions: list, targets: list, floor: bool = False) -> dict:
    """NNLS fit of the intensities (and floors) to RMSE ``targets``, relative residuals.

    Parameters
    ----------
    contributions : list of ndarray (6, 6)
        :func:`s2_contributions` of each fitted layout.
    targets : list of ndarray (6,)
        The RMSEs to match, in ``CHANNELS`` order (m, rad).
    floor : bool
        Also fit the position and attitude floors (variances, m² and rad²).

    Returns
    -------
    dict
        ``intensity`` {fx … tz} (the problem's disturbance units squared times s), ``floor`` {position, attitude}
        (zeros when not fitted), ``residuals`` per layout {axis: predicted/paper − 1}, ``rms_relative_residual``.
    """
    rows = [_design(C, floor) / np.asarray(r, float)[:, None] ** 2 for C, r in zip(contributions, targets)]
    M = np.vstack(rows)
    x, _ = scipy.optimize.nnls(M, np.ones(M.shape[0]))
    w = x[: len(DISTURBANCES)]
    fl = x[len(DISTURBANCES) :] if floor else np.zeros(len(FLOORS))
    residuals = [
        {c: float(v) for c, v in zip(CHANNELS, predicted_rmse(C, w, fl) / np.asarray(r, float) - 1.0)}
        for C, r in zip(contributions, targets)
    ]
    flat = np.array([v for res in residuals for v in res.values()])
    return {
        "intensity": dict(zip(DISTURBANCES, map(float, w))),
        "floor": dict(zip(FLOORS, map(float, fl))),
        "residuals": residuals,
        "rms_relative_residual": float(np.sqrt(np.mean(flat**2))),
    }


def predicted_rmse(contributions: np.ndarray, intensity, floor=None) -> np.ndarray:
    """RMSE per axis (``CHANNELS`` order) predicted at ``intensity`` (six values) plus ``floor`` (two)."""
    var = np.asarray(contributions) @ np.asarray(intensity, float)
    if floor is not None:
        var = var + _floor_columns() @ np.asarray(floor, float)
    return np.sqrt(var)


def margin_at(ev, intensity) -> float:
    """Least Mahalanobis distance of the hover thrust to saturation at the diagonal ``intensity`` (σ)."""
    Af = ev.A - ev.B @ ev.K
    S = scipy.linalg.solve_continuous_lyapunov(Af, -ev.Bd @ np.diag(intensity) @ ev.Bd.T)
    sigma = np.sqrt(np.clip(np.diag(ev.K @ S @ ev.K.T), 0.0, None))
    return float(mahalanobis_to_saturation(ev.ubar[None, :], sigma, ev.problem.u_min, ev.problem.u_max)[0])


def _paper_column(paper: dict, name: str, column: int) -> np.ndarray | None:
    values = [paper[name][c][column] for c in CHANNELS]
    return None if any(v is None for v in values) else np.array(values, dtype=float)


def _prediction(fit: dict, C_sub: np.ndarray, C_opt: np.ndarray, paper: dict, name: str) -> dict:
    """The sub-optimal column and % improvements predicted by a fit, beside the paper's."""
    w, fl = list(fit["intensity"].values()), list(fit["floor"].values())
    sub, opt = predicted_rmse(C_sub, w, fl), predicted_rmse(C_opt, w, fl)
    p_sub = _paper_column(paper, name, 0)
    out = {
        "predicted_optimal": dict(zip(CHANNELS, map(float, opt))),
        "predicted_suboptimal": dict(zip(CHANNELS, map(float, sub))),
        "paper_suboptimal": None if p_sub is None else dict(zip(CHANNELS, map(float, p_sub))),
        "predicted_improvement": dict(zip(CHANNELS, map(float, 100 * (1 - opt / sub)))),
        "paper_improvement": {c: paper[name][c][2] for c in CHANNELS},
    }
    if p_sub is not None:
        out["suboptimal_relative_error"] = dict(zip(CHANNELS, map(float, sub / p_sub - 1)))
        pct = np.array([paper[name][c][2] for c in CHANNELS], dtype=float)
        out["improvement_mae_pp"] = float(np.mean(np.abs(100 * (1 - opt / sub) - pct)))
    return out


def _panel_entry(fit, C, name, paper, evs) -> dict:
    entry = dict(fit, residuals=fit["residuals"][0] if len(fit["residuals"]) == 1 else fit["residuals"])
    entry.update(_prediction(fit, C[name]["sub"], C[name]["opt"], paper, name))
    w = list(fit["intensity"].values())
    entry["margin_sigma"] = {key: margin_at(evs[name][key], w) for key in ("opt", "sub")}
    return entry


def calibrate(lay: dict, table: str = "hover") -> dict:
    """Fits per panel (A, B), jointly, and jointly with floors, on the optimal column of Table II (``hover``) or
    III (``wind``); each with the predicted sub-optimal column of ``lay[panel]["sub"]``.

    ``lay`` is one reading's layouts (:func:`.layouts.choose_layouts`).  Every entry carries the S2 contributions
    it was fitted on (``contributions`` {panel: {opt, sub}: 6×6 rows ``CHANNELS``, columns ``DISTURBANCES``}),
    so the fit can be recomputed without the package.
    """
    paper = PAPER_HOVER if table == "hover" else PAPER_WIND
    names = ("panel-a", "panel-b")
    evs = {name: {key: lay[name][key] for key in ("opt", "sub")} for name in names}
    C = {name: {key: s2_contributions(evs[name][key]) for key in ("opt", "sub")} for name in names}
    targets = {name: _paper_column(paper, name, 1) for name in names}
    out: dict = {}
    for name in names:
        out[name] = _panel_entry(fit_intensity([C[name]["opt"]], [targets[name]]), C, name, paper, evs)
    for label, floor in (("joint", False), ("joint_with_floor", True)):
        fit = fit_intensity([C[n]["opt"] for n in names], [targets[n] for n in names], floor=floor)
        out[label] = {
            **fit,
            "residuals": dict(zip(names, fit["residuals"])),
            "panels": {
                n: {**_prediction(fit, C[n]["sub"], C[n]["opt"], paper, n)}
                | {"margin_sigma": {k: margin_at(evs[n][k], list(fit["intensity"].values())) for k in ("opt", "sub")}}
                for n in names
            },
        }
    out["contributions"] = {n: {k: C[n][k].tolist() for k in ("opt", "sub")} for n in names}
    out["paper_optimal"] = {n: dict(zip(CHANNELS, map(float, targets[n]))) for n in names}
    out["table"] = "Table II" if table == "hover" else "Table III"
    out["weighting"] = "relative: rows divided by the paper's RMSE squared, target 1"
    out["rows"], out["columns"] = list(CHANNELS), list(DISTURBANCES)
    out["suboptimal_theta_deg"] = {n: [math.degrees(t) for t in evs[n]["sub"].theta] for n in names}
    return out
