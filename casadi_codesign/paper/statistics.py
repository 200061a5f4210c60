"""Statistics of the experiments: means with standard errors, paired % improvements, S2 predictions."""

from __future__ import annotations

import math

import numpy as np

from .cases import STATE_INDEX

__all__ = ["mean_se", "paired_improvement", "predicted_improvement"]


def mean_se(values) -> tuple[float | None, float | None]:
    """Mean and its standard error ``std(ddof=1)/√n`` across independent runs."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if v.size == 0:
        return None, None
    return float(v.mean()), (float(v.std(ddof=1) / math.sqrt(v.size)) if v.size > 1 else None)


def paired_improvement(sub, opt) -> tuple[float | None, float | None]:
    r"""``100 (1 - mean(opt)/mean(sub))`` and its delta-method standard error.

    ``sub[i]`` and ``opt[i]`` come from the same seed ``i``; seeds are independent, so
    with :math:`R = \bar o/\bar s`, :math:`\mathrm{se}(R) = \mathrm{sd}(o_i - R s_i) / (\sqrt n\,\bar s)`.
    """
    s, o = np.asarray(sub, dtype=float), np.asarray(opt, dtype=float)
    ok = np.isfinite(s) & np.isfinite(o)
    s, o = s[ok], o[ok]
    if s.size == 0 or s.mean() == 0:
        return None, None
    R = o.mean() / s.mean()
    se = float(np.std(o - R * s, ddof=1) / (math.sqrt(s.size) * s.mean())) if s.size > 1 else None
    return float(100.0 * (1.0 - R)), (None if se is None else 100.0 * se)


def predicted_improvement(S2_sub: np.ndarray, S2_opt: np.ndarray, channel: str) -> float:
    """``100 (1 - σ_opt/σ_sub)`` from the Lyapunov covariances (any common intensity ``s I``)."""
    i = STATE_INDEX[channel]
    return float(100.0 * (1.0 - math.sqrt(S2_opt[i, i] / S2_sub[i, i])))
