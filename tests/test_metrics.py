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


def test_partial_task_sets_get_only_complete_aggregates():
    assert aggregates({"adroit-pen": 10.0, "adroit-relocate": 30.0}) == {"adroit": 20.0}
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
