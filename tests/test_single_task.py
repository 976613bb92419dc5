"""Row (a): single-task heads on cached CLS features, their agent and their training CLI."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from frozen_agents import TASKS

from cortexmt.agents import TaskInfo
from cortexmt.policies.imitation.policy_files import save_policy


def test_single_task_policies_train_save_and_act(data, small_encoder, tmp_path):
    from cortexmt.policies.single_task.agent import SingleTaskAgent
    from cortexmt.policies.single_task.training_single_task import (
        SingleTaskTrainConfig,
        build_single_task,
        train_single_task,
    )

    policies = build_single_task(TASKS, small_encoder)
    data.actions[:] = 0.5
    losses = train_single_task(policies, data, SingleTaskTrainConfig(epochs=20), progress=False)
    assert set(losses) == set(TASKS) and max(losses.values()) < 0.05
    agent = SingleTaskAgent(str(save_policy(tmp_path / "a.safetensors", policies.eval())))
    agent.reset(TaskInfo.of("metaworld-hammer"), [0, 1])
    hammer = np.flatnonzero(data.task_positions == 1)[5:7]
    pixels = data.frames[data.windows[hammer]]  # two training windows of the task
    actions = agent.act({"pixels": pixels, "proprio": np.zeros((2, 30), np.float32)})
    with torch.no_grad():
        features = policies.features(torch.from_numpy(pixels.reshape(-1, 32, 32, 3)))
        expected = policies.act("metaworld-hammer", features.reshape(2, 3, -1), torch.zeros(2, 30))
    np.testing.assert_allclose(actions, expected.clamp(-1, 1).numpy(), atol=1e-5)
    with pytest.raises(ValueError, match="no single-task policy for adroit-pen"):
        agent.reset(TaskInfo.of("adroit-pen"), [0])


@pytest.mark.parametrize(
    "option",
    [
        ["--chunk", "1"],
        ["--warmup-epochs", "2"],
        ["--preset", "no-adapters"],
        ["--val-every", "3"],
        ["--checkpoint-every", "100"],
    ],
)
def test_training_cli_refuses_adapters_options_for_row_a(option, capsys, monkeypatch):
    import cortexmt.datasets as datasets
    from cortexmt.cli.train import main

    def no_datasets(tasks, observation, demos=None):
        raise AssertionError("refused options must stop the run before any dataset is read")

    monkeypatch.setattr(datasets, "DemoWindows", no_datasets)
    with pytest.raises(SystemExit):
        main(["--agent", "single-task-cls", *option])
    assert (
        f"{option[0]}: options of --agent adapters, not single-task-cls" in capsys.readouterr().err
    )


def test_training_cli_gives_row_a_its_own_defaults(tmp_path, monkeypatch):
    import cortexmt.cli.train as train_cli
    from cortexmt.policies.single_task.configuration_single_task import SingleTaskTrainConfig

    seen = {}
    monkeypatch.setattr("cortexmt.datasets.DemoWindows", lambda tasks, observation, demos: "data")
    monkeypatch.setattr(
        train_cli, "_train", lambda agent, cfg, data, wd, runtime, every: seen.update(cfg=cfg)
    )
    argv = ["--agent", "single-task-cls", "--tasks", "adroit-pen", "--lr", "0.01"]
    assert train_cli.main([*argv, "--workdir", str(tmp_path)]) == 0
    assert seen["cfg"] == SingleTaskTrainConfig(tasks=("adroit-pen",), lr=0.01)
    assert seen["cfg"].epochs == 20  # the shipped row (a)'s recipe, not the adapters' default
    assert (tmp_path / "command.txt").read_text().startswith("cortexmt-train --agent single")


def test_training_cli_passes_the_demo_count_to_the_datasets(tmp_path, monkeypatch):
    import cortexmt.cli.train as train_cli

    read = {}
    monkeypatch.setattr(
        "cortexmt.datasets.DemoWindows",
        lambda tasks, observation, demos: read.update(tasks=tasks, demos=demos),
    )
    monkeypatch.setattr(train_cli, "_train", lambda agent, cfg, data, wd, runtime, every: None)
    argv = ["--agent", "single-task-cls", "--tasks", "dmc", "--workdir", str(tmp_path)]
    assert train_cli.main(argv) == 0
    assert read["demos"] is None  # each task's protocol count (TaskSpec.demos)
    assert train_cli.main([*argv, "--demos", "25"]) == 0
    assert read["demos"] == 25 and len(read["tasks"]) == 5
    with pytest.raises(SystemExit):
        train_cli.main([*argv, "--demos", "0"])


def test_each_training_seed_starts_the_heads_from_its_own_weights(
    data, small_encoder, tmp_path, monkeypatch
):
    import cortexmt.policies.single_task.training_single_task as training
    from cortexmt.policies.single_task.configuration_single_task import SingleTaskTrainConfig

    started_from = []

    def no_training(policies, *args, **kwargs):
        started_from.append({k: v.clone() for k, v in policies.heads.state_dict().items()})
        return {task: 0.0 for task in TASKS}

    monkeypatch.setattr(training, "train_single_task", no_training)
    monkeypatch.setattr(
        training,
        "score_on_validation_seeds",
        lambda *args: {"tasks": {task: {"mean": 0.0} for task in TASKS}},
    )
    for n, seed in enumerate([0, 1, 0]):
        config = SingleTaskTrainConfig(tasks=TASKS, seed=seed)
        training.run_single_task(config, data, tmp_path / str(n), False, small_encoder)
    seed0, seed1, seed0_again = started_from
    assert all(torch.equal(seed0[k], seed0_again[k]) for k in seed0)
    linear = [k for k, v in seed0.items() if v.dim() == 2]  # norms start at ones and zeros
    assert linear and not any(torch.equal(seed0[k], seed1[k]) for k in linear)
