import numpy as np
import pytest

from conftest import make
from cortexmt.catalogue import ACTION_SIZE, CATALOGUE, get_task, select_tasks
from cortexmt.envs.experts import make_expert
from cortexmt.envs.experts.adroit import RelocateExpert
from cortexmt.envs.experts.adroit_pen import PenExpert
from cortexmt.envs.experts.dmc import DMCExpert
from cortexmt.envs.experts.metaworld import MetaWorldExpert
from cortexmt.envs.experts.mlp import SquashedMLP

DMC_TASKS = [spec.name for spec in select_tasks("dmc", "known")]


def test_mlp_round_trip_and_card(tmp_path):
    rng = np.random.default_rng(0)
    weights = [
        (rng.normal(size=(8, 5)), rng.normal(size=8)),
        (rng.normal(size=(2, 8)), rng.normal(size=2)),
    ]
    policy = SquashedMLP(
        [(w.astype(np.float32), b.astype(np.float32)) for w, b in weights], {"task": "t"}
    )
    policy.save(tmp_path / "p.safetensors")
    loaded = SquashedMLP.load(tmp_path / "p.safetensors")
    x = rng.normal(size=(3, 5))
    np.testing.assert_array_equal(loaded(x), policy(x))
    expected = np.tanh(
        np.maximum(x @ weights[0][0].T + weights[0][1], 0) @ weights[1][0].T + weights[1][1]
    )
    np.testing.assert_allclose(loaded(x), expected, atol=1e-5)
    assert loaded.card == {"task": "t"}
    with pytest.raises(ValueError, match="expected inputs of size 5"):
        loaded(np.zeros(4))


def test_mlp_rejects_broken_files(tmp_path):
    path = tmp_path / "broken.safetensors"
    path.write_bytes(b"not a safetensors file")
    with pytest.raises(ValueError, match="cannot read expert weights"):
        SquashedMLP.load(path)


def _last_step_success(task: str, seeds) -> list[bool]:
    env = make(task, pixels=False)
    expert = make_expert(task)
    results = []
    for seed in seeds:
        env.reset(seed=seed)
        expert.reset()
        done = False
        while not done:
            action = np.zeros(ACTION_SIZE)
            action[:4] = expert.act(env.unwrapped)
            _, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        results.append(info["success"])
    return results


@pytest.mark.slow
@pytest.mark.parametrize("task", ["metaworld-door-open", "metaworld-handle-press"])
def test_metaworld_expert_succeeds_at_the_last_step(task):
    """The raw scripted policies score 0/10 here under the last-step rule."""
    assert all(_last_step_success(task, seeds=range(3)))


def test_every_task_has_an_expert_of_its_kind():
    by_benchmark = {"metaworld": MetaWorldExpert, "dmc": DMCExpert}
    by_name = {"adroit-pen": PenExpert, "adroit-relocate": RelocateExpert}
    for spec in CATALOGUE:
        expert = make_expert(spec.env_id)  # env ids are accepted as well as names
        kind = by_name[spec.name] if spec.benchmark == "adroit" else by_benchmark[spec.benchmark]
        assert type(expert) is kind, spec.name


def test_every_known_dmc_task_ships_an_actor():
    assert DMC_TASKS == [
        "dmc-walker-stand",
        "dmc-walker-walk",
        "dmc-reacher-easy",
        "dmc-cheetah-run",
        "dmc-finger-spin",
    ]


@pytest.mark.parametrize("task", DMC_TASKS)
def test_shipped_dmc_actor_drives_its_task(task):
    """Each shipped actor loads, reads its task's state and returns varying, valid actions."""
    spec = get_task(task)
    expert = make_expert(task)
    assert expert.policy.card["task"] == task  # the weights file is this task's actor
    assert expert.policy.output_size == spec.action_dim
    env = make(task, pixels=False)
    env.reset(seed=500)
    expert.reset()
    steps, actions = 40, []
    for _ in range(steps):
        action = expert.act(env.unwrapped)
        assert action.shape == (spec.action_dim,)  # the task's native action
        assert np.all(np.isfinite(action))
        assert np.all((action >= -1) & (action <= 1))
        np.testing.assert_array_equal(expert.act(env.unwrapped), action)  # deterministic
        actions.append(action)
        padded = np.zeros(ACTION_SIZE)
        padded[: spec.action_dim] = action
        env.step(padded)
    env.close()
    actions = np.stack(actions)
    # The actor answers the state: a new action at most steps, and every
    # component moves (a constant or dead output would not).
    assert len(np.unique(actions, axis=0)) > steps // 2
    assert np.all(np.ptp(actions, axis=0) > 0.1)


def test_dmc_expert_walks():
    """The shipped walker-walk actor, run with numpy from its safetensors file."""
    from cortexmt.envs.experts.dmc import validation_returns

    expert = DMCExpert("dmc-walker-walk")
    assert expert.policy.card["task"] == "dmc-walker-walk"
    returns = validation_returns(
        expert.policy, get_task("dmc-walker-walk"), episodes=2, first_seed=0
    )
    assert min(returns) / 10 >= 85


def test_dmc_expert_without_weights_says_how_to_train(tmp_path):
    with pytest.raises(FileNotFoundError, match="cortexmt-train-expert --task dmc-reacher-easy"):
        DMCExpert("dmc-reacher-easy", path=tmp_path / "missing.safetensors")
