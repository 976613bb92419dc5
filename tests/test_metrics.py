import numpy as np
import pytest

from cortexmt.catalogue import CATALOGUE, Metric
from cortexmt.metrics import aggregates, episode_score


def test_episode_scores_follow_each_rule():
    last = Metric("last_step_success")
    assert episode_score(last, [0, 0, 0], [True, True, False]) == 0.0
    assert episode_score(last, [0, 0, 0], [False, False, True]) == 100.0
    steps = Metric("success_steps", min_success_steps=2)
    assert episode_score(steps, [0] * 4, [True, True, False, False]) == 0.0  # needs more than 2
    assert episode_score(steps, [0] * 4, [True, True, True, False]) == 100.0
    returns = Metric("scaled_return", return_divisor=10.0)
    assert episode_score(returns, [0.5] * 500, [False] * 500) == pytest.approx(25.0)
    with pytest.raises(ValueError):
        episode_score(last, [0.0], [])


def test_aggregates_follow_the_paper():
    means = {s.name: float(i) for i, s in enumerate(CATALOGUE)}  # adroit 0-1, dmc 2-6, mw 7-26
    result = aggregates(means)
    assert result["adroit"] == 0.5 and result["dmc"] == 4.0 and result["metaworld"] == 9.0
    assert result["benchmarks_avg"] == pytest.approx((0.5 + 4.0 + 9.0) / 3)
    assert result["tasks_avg"] == pytest.approx(sum(range(12)) / 12)
    assert result["few_shot_mean"] == pytest.approx(sum(range(12, 27)) / 15)


def test_partial_task_sets_get_complete_aggregates_and_marked_subsets():
    assert aggregates({"adroit-pen": 10.0, "adroit-relocate": 30.0}) == {
        "adroit": 20.0,
        "tasks_avg_subset": 20.0,
    }
    assert aggregates({}) == {}


def test_standard_error_adds_the_tasks_variances_of_their_means():
    from cortexmt.metrics import mean_and_standard_error

    mean, error = mean_and_standard_error({"a": [0.0, 100.0], "b": [20.0, 20.0, 20.0, 20.0]})
    assert mean == 35.0
    # task a: sample variance 5000 over 2 episodes; task b: no spread; two tasks
    assert error == pytest.approx(np.sqrt(5000 / 2) / 2)
    assert mean_and_standard_error({"a": [10.0], "b": [0.0, 1.0]}) == (5.25, None)
    with pytest.raises(ValueError, match="at least one episode"):
        mean_and_standard_error({"a": []})
    with pytest.raises(ValueError, match="no tasks"):
        mean_and_standard_error({})


#: Four episodes of two tasks. All eight scores sorted: 0, 10, 20, 30, 40, 50, 60, 100; the
#: interquartile mean leaves out the lowest and highest quarter (two each) and averages
#: 20, 30, 40, 50: 35.0. The mean over tasks: (15 + 62.5) / 2 = 38.75.
HAND = {"a": [0.0, 10.0, 20.0, 30.0], "b": [40.0, 50.0, 60.0, 100.0]}


def test_score_matrix_is_episodes_by_tasks():
    from cortexmt.metrics import score_matrix

    matrix = score_matrix(HAND)
    assert matrix.shape == (4, 2)
    assert matrix[:, 1].tolist() == HAND["b"]
    with pytest.raises(ValueError, match="same number"):
        score_matrix({"a": [0.0, 1.0], "b": [0.0]})
    with pytest.raises(ValueError, match="no tasks"):
        score_matrix({})


def test_interval_estimates_are_rliables_iqm_and_mean_with_seeded_intervals():
    from cortexmt.metrics import BOOTSTRAP_REPS, interval_estimates

    np.random.seed(123)
    expected_next = np.random.random()
    np.random.seed(123)
    estimates = interval_estimates(HAND)
    assert np.random.random() == expected_next  # the caller's global generator is left alone
    assert estimates["iqm"].point == pytest.approx(35.0)
    assert estimates["mean"].point == pytest.approx(38.75)
    for interval in estimates.values():
        assert 0.0 <= interval.low <= interval.point <= interval.high <= 100.0
        assert interval.high > interval.low
    assert interval_estimates(HAND) == estimates  # same scores, same seed: same bounds
    assert interval_estimates(HAND, seed=1) != estimates
    assert BOOTSTRAP_REPS == 2000
    constant = interval_estimates({"a": [20.0] * 3, "b": [20.0] * 3}, reps=200)
    assert all((i.point, i.low, i.high) == pytest.approx((20.0,) * 3) for i in constant.values())


def test_interval_estimates_resample_tasks_as_well_as_episodes():
    from cortexmt.metrics import interval_estimates

    # no spread within either task: only the choice of tasks moves the mean (0 or 100
    # when a resample draws one task twice), so the interval reaches both ends
    mean = interval_estimates({"a": [0.0] * 5, "b": [100.0] * 5}, reps=500)["mean"]
    assert (mean.point, mean.low, mean.high) == pytest.approx((50.0, 0.0, 100.0))


def test_performance_profiles_are_score_distributions_with_bands():
    from cortexmt.metrics import performance_profiles

    # four episode scores 0, 50, 50, 100: above 0: 3 of 4; above 50: 1; above 100: none
    matrices = {"x": np.array([[0.0, 50.0], [100.0, 50.0]])}
    profiles, bands = performance_profiles(matrices, taus=np.array([0.0, 50.0, 100.0]), reps=300)
    assert profiles["x"] == pytest.approx([0.75, 0.25, 0.0])
    low, high = bands["x"]
    assert np.all(low <= profiles["x"]) and np.all(profiles["x"] <= high)
    again = performance_profiles(matrices, taus=np.array([0.0, 50.0, 100.0]), reps=300)[1]
    assert np.array_equal(again["x"], bands["x"])
