"""The equivalence test a replay on another CPU passes or fails (no simulator: differences
built here)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from cortexmt.verification.equivalence import (
    EPISODES_PER_TASK,
    MARGIN,
    equivalence,
    paired_error,
)


def test_the_tost_by_hand():
    differences = {"a": [1.0, -1.0, 2.0, 0.0], "b": [0.5, 0.5, -0.5, 1.0]}
    shares = [np.var(d, ddof=1) / 4 for d in differences.values()]
    error = math.sqrt(sum(shares)) / 2
    dof = sum(shares) ** 2 / sum(s**2 / 3 for s in shares)
    difference = (0.5 + 0.375) / 2
    test = equivalence(differences, margin=2.0)
    assert test.difference == pytest.approx(difference)
    assert test.error == pytest.approx(error) and test.dof == pytest.approx(dof)
    lower = stats.t.sf((difference + 2.0) / error, dof)
    upper = stats.t.sf((2.0 - difference) / error, dof)
    assert test.p_value == pytest.approx(max(lower, upper))
    half = stats.t.ppf(0.95, dof) * error
    assert (test.low, test.high) == pytest.approx((difference - half, difference + half))
    assert test.passed == (test.p_value < 0.05)


def test_the_p_value_and_the_interval_agree():
    """p < 0.05 exactly when the 90 % interval lies inside the margin."""
    generator = np.random.default_rng(1)
    for _ in range(200):
        shift = generator.uniform(-8, 8)
        differences = {t: generator.normal(shift, 10, size=12) for t in "abcd"}
        test = equivalence(differences, margin=5.0)
        inside = test.low > -5.0 and test.high < 5.0
        assert (test.p_value < 0.05) == inside


def test_equal_differences_are_known_exactly():
    assert equivalence({"a": [0.0] * 5, "b": [0.0] * 5}).passed
    inside = equivalence({"a": [-3.0] * 5})
    assert inside.error == 0.0 and inside.equivalent and inside.low == inside.high == -3.0
    assert not equivalence({"a": [-10.0] * 5}, margin=6.0).equivalent


def test_a_single_differing_episode_leaves_the_error_unknown():
    # A task of one episode whose difference is 0 adds nothing (here: b's error alone).
    assert paired_error({"a": np.array([0.0]), "b": np.array([1.0, 2.0])}) == (
        pytest.approx(math.sqrt(0.5 / 2) / 2),
        pytest.approx(1.0),
    )
    test = equivalence({"a": [100.0], "b": [1.0, 2.0]})
    assert test.error is None and not test.passed and test.p_value == 1.0


def test_one_task_moved_the_same_way_fails_the_per_task_check():
    generator = np.random.default_rng(0)
    differences = {t: generator.normal(0, 20, size=20) for t in "abcdefghijk"}
    assert equivalence(differences).shifted_tasks == {}
    differences["moved"] = np.full(20, -10.0)
    test = equivalence(differences)
    assert test.equivalent and test.shifted_tasks == {"moved": -10.0} and not test.passed


def test_noise_alone_rarely_moves_a_task():
    """Holm at 1 % over 12 tasks: honest noise flags a task in about 1 % of replays."""
    generator = np.random.default_rng(2)
    flagged = sum(
        bool(equivalence({t: generator.normal(0, 30, size=20) for t in range(12)}).shifted_tasks)
        for _ in range(400)
    )
    assert flagged <= 12  # 3 %: well above the expected 4 of 400


def test_the_designed_constants_and_a_bad_margin():
    assert EPISODES_PER_TASK >= 10 and 0 < MARGIN <= 10
    with pytest.raises(ValueError, match="the margin must be > 0 points, got 0"):
        equivalence({"a": [1.0, 2.0]}, margin=0)
    with pytest.raises(ValueError, match="every task needs at least one paired difference"):
        equivalence({"a": []})
