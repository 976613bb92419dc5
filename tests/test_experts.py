import numpy as np
import pytest

from conftest import make
from cortexmt.envs.experts import make_expert
from cortexmt.envs.experts.mlp import SquashedMLP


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
            action = np.zeros(30)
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


def test_every_task_has_an_expert_class():
    from cortexmt.catalogue import CATALOGUE

    for spec in CATALOGUE:
        if spec.benchmark != "dmc":  # DMC experts need trained weights, tested below
            expert = make_expert(spec.name)
            assert callable(expert.act) and callable(expert.reset)


def test_dmc_expert_walks():
    """The shipped walker-walk actor, run with numpy from its safetensors file."""
    from cortexmt.catalogue import get_task
    from cortexmt.envs.experts.dmc import DMCExpert, evaluate

    expert = DMCExpert("dmc-walker-walk")
    assert expert.policy.card["task"] == "dmc-walker-walk"
    returns = evaluate(expert.policy, get_task("dmc-walker-walk"), episodes=2, first_seed=0)
    assert min(returns) / 10 >= 85


def test_dmc_expert_without_weights_says_how_to_train(tmp_path):
    from cortexmt.envs.experts.dmc import DMCExpert

    with pytest.raises(FileNotFoundError, match="cortexmt-train-expert --task dmc-reacher-easy"):
        DMCExpert("dmc-reacher-easy", path=tmp_path / "missing.safetensors")
