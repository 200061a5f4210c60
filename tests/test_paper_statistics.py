"""``casadi_codesign.paper.statistics`` and ``cases``: means and standard errors, paired improvements, S2 predictions."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.stats

from casadi_codesign.paper.cases import CHANNELS, STATE_INDEX
from casadi_codesign.paper.statistics import mean_se, paired_improvement, predicted_improvement
from casadi_codesign.vehicle.rigid_body import STATE_NAMES


def test_state_index_follows_the_model_state_order():
    assert set(STATE_INDEX) == set(CHANNELS)
    for channel, i in STATE_INDEX.items():
        assert STATE_NAMES[i] == channel


def test_mean_and_standard_error_skip_missing_runs():
    values = [1.0, None, 2.5, float("nan"), 4.0, 3.0]
    kept = [1.0, 2.5, 4.0, 3.0]
    m, se = mean_se(values)
    assert m == pytest.approx(np.mean(kept))
    assert se == pytest.approx(scipy.stats.sem(kept))
    assert mean_se([2.0]) == (2.0, None)
    assert mean_se([None, float("inf")]) == (None, None)


def test_paired_improvement_of_a_known_case():
    # The optimal halves every seed's error: 50 % with no spread of the ratio.
    value, se = paired_improvement([2.0, 4.0, 6.0], [1.0, 2.0, 3.0])
    assert value == pytest.approx(50.0)
    assert se == pytest.approx(0.0, abs=1e-12)
    # A seed that diverged in either layout is dropped from both.
    value, _ = paired_improvement([2.0, 4.0, 100.0], [1.0, 2.0, float("nan")])
    assert value == pytest.approx(50.0)
    assert paired_improvement([1.0], [0.5]) == (pytest.approx(50.0), None)
    assert paired_improvement([], []) == (None, None)


def test_paired_standard_error_matches_the_spread_over_replications():
    # The delta-method standard error of the paired ratio of means must match the
    # standard deviation of the estimate over independent replications.
    rng = np.random.default_rng(5)
    n, reps = 40, 2000
    estimates, ses = [], []
    for _ in range(reps):
        common = rng.normal(1.0, 0.2, n)
        sub = common + rng.normal(0.0, 0.05, n)
        opt = 0.8 * common + rng.normal(0.0, 0.05, n)
        value, se = paired_improvement(sub, opt)
        estimates.append(value)
        ses.append(se)
    assert np.mean(estimates) == pytest.approx(20.0, abs=0.2)
    assert np.mean(ses) == pytest.approx(np.std(estimates, ddof=1), rel=0.08)


def test_predicted_improvement_is_the_ratio_of_standard_deviations_of_the_channel():
    rng = np.random.default_rng(3)
    L = rng.normal(size=(12, 12))
    S2_sub = L @ L.T + 12 * np.eye(12)
    S2_opt = 0.25 * S2_sub
    S2_opt[8, 8] = S2_sub[8, 8]  # yaw unchanged
    for channel in CHANNELS:
        expected = 0.0 if channel == "yaw" else 50.0
        assert predicted_improvement(S2_sub, S2_opt, channel) == pytest.approx(expected, abs=1e-9)
    # Independent of a common intensity: W S2 gives the same prediction.
    assert predicted_improvement(7 * S2_sub, 7 * S2_opt, "x") == pytest.approx(50.0)
    assert predicted_improvement(S2_opt, S2_sub, "pitch") == pytest.approx(100 * (1 - math.sqrt(4.0)))
