"""The state-BC diagnostic script (``runs/protocol/adroit_state_bc.py``): the pieces that
decide what its numbers mean, on tiny data built here (no simulator)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from cortexmt.catalogue import get_task

SCRIPT = Path(__file__).resolve().parents[1] / "runs" / "protocol" / "adroit_state_bc.py"


@pytest.fixture(scope="module")
def script():
    spec = importlib.util.spec_from_file_location("adroit_state_bc", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _episode(steps: int, success_steps: int, state_dim: int = 3) -> dict[str, np.ndarray]:
    success = np.zeros(steps, dtype=bool)
    success[:success_steps] = True
    return {
        "states": np.arange((steps + 1) * state_dim, dtype=np.float32).reshape(steps + 1, -1),
        "actions": np.arange(steps * 2, dtype=np.float32).reshape(steps, 2),
        "rewards": np.zeros(steps),
        "success": success,
    }


def test_a_demonstration_needs_more_success_steps_than_the_metric_asks(script):
    pen = get_task("adroit-pen")  # more than 20 successful steps of 100
    assert script.is_demonstration(pen, _episode(100, 21))
    assert not script.is_demonstration(pen, _episode(100, 20))


def test_each_action_is_paired_with_the_state_read_before_it(script):
    first, second = _episode(4, 0), _episode(2, 0)
    states, actions = script.pairs([first, second])
    assert states.shape == (6, 3) and actions.shape == (6, 2)
    np.testing.assert_array_equal(states[:4], first["states"][:4])
    np.testing.assert_array_equal(states[4:], second["states"][:2])
    np.testing.assert_array_equal(actions[4:], second["actions"])


def test_a_constant_state_component_is_centred_not_blown_up(script):
    states = np.array([[1.0, 5.0], [3.0, 5.0]], dtype=np.float32)
    mean, std = script.standardiser(states)
    np.testing.assert_allclose(mean, [2.0, 5.0])
    np.testing.assert_allclose(std, [1.0, 1.0])


def test_training_reports_at_the_asked_epochs_and_fits_a_linear_map(script):
    rng = np.random.default_rng(0)
    states = rng.normal(size=(256, 4)).astype(np.float32)
    actions = (states @ rng.normal(size=(4, 2)) * 0.3).astype(np.float32)
    reports = [(epoch, mse) for epoch, _, mse in script.train(states, actions, [1, 25], seed=0)]
    assert [epoch for epoch, _ in reports] == [1, 25]
    assert reports[1][1] < 0.2 * reports[0][1]


def test_summary_gives_the_standard_error_over_episodes(script):
    episodes = [
        {"score": s, "success_steps": k, "success_any": k > 0}
        for s, k in [(100.0, 30), (0.0, 5), (0.0, 0), (100.0, 25)]
    ]
    result = script.summary(episodes)
    assert result["score_mean"] == 50.0
    assert result["score_stderr"] == pytest.approx(np.std([100, 0, 0, 100], ddof=1) / 2)
    assert result["success_any_pct"] == 75.0
    assert result["mean_success_steps"] == 15.0


def test_the_change_input_is_the_step_since_the_previous_state_zero_at_the_first(script):
    states = np.array([[1.0, 2.0], [4.0, 2.0], [4.0, 7.0]], dtype=np.float32)
    np.testing.assert_array_equal(script.policy_inputs(states, with_change=False), states)
    inputs = script.policy_inputs(states, with_change=True)
    np.testing.assert_array_equal(inputs[:, :2], states)
    np.testing.assert_array_equal(inputs[:, 2:], [[0.0, 0.0], [3.0, 0.0], [0.0, 5.0]])


def test_the_goal_gap_reads_the_last_three_state_components(script):
    states = np.array([[9.0, 3.0, 0.0, 4.0], [9.0, 0.0, 0.0, 1.0]])
    np.testing.assert_allclose(script.goal_gap(states), [5.0, 1.0])


def test_a_residual_policy_adds_the_joints_in_action_units_to_the_mlp(script):
    import torch

    mean, std = np.zeros(3), np.ones(3)
    scale = (np.array([1.0, -1.0]), np.array([2.0, 4.0]))
    absolute = script.StatePolicy(mean, std, 2)
    residual = script.StatePolicy(mean, std, 2, joint_scale=scale)
    for policy in (absolute, residual):
        torch.nn.init.zeros_(policy.net[-1].weight)
        torch.nn.init.zeros_(policy.net[-1].bias)
    states = torch.tensor([[3.0, 3.0, 9.0]])
    with torch.no_grad():
        np.testing.assert_allclose(absolute(states).numpy(), [[0.0, 0.0]])
        np.testing.assert_allclose(residual(states).numpy(), [[1.0, 1.0]])
