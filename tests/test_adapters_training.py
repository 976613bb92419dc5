"""Training the adapter policy: frame sharing, sampling, checkpoints, resume, the agent."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cortexmt.agents import TaskInfo
from cortexmt.policies import encoders
from cortexmt.policies.adapters.checkpoint import load_policy, save_policy
from cortexmt.policies.encoders import CheckpointError, EncoderSpec, Preprocessing, ViTConfig

SMALL = ViTConfig(image_size=32, patch_size=16, width=32, depth=2, heads=2)
TASKS = ("dmc-reacher-easy", "metaworld-hammer")


@pytest.fixture
def small_encoder(monkeypatch):
    spec = EncoderSpec("small-test", SMALL, Preprocessing(None, 32), "safetensors", None, "test")
    monkeypatch.setitem(encoders.ENCODERS, spec.name, spec)
    return encoders.make_encoder("small-test", pretrained=False)


def fake_episode(seed, steps):
    rng = np.random.default_rng(seed)
    return {
        "frames": rng.integers(0, 256, (steps + 1, 32, 32, 3), dtype=np.uint8),
        "proprio": rng.normal(size=(steps + 1, 30)).astype(np.float32),
        "actions": rng.uniform(-1, 1, (steps, 30)).astype(np.float32),
        "rewards": np.zeros(steps),
        "success": np.zeros(steps + 1, bool),
        "seed": np.asarray(seed),
    }


@pytest.fixture
def data(monkeypatch):
    import cortexmt.datasets as datasets

    episodes = {
        task: [fake_episode(10 * i + j, 12 + j) for j in range(2)] for i, task in enumerate(TASKS)
    }
    monkeypatch.setattr(
        datasets, "load_episodes", lambda task, size=96, home=None: episodes[encoders_task(task)]
    )
    return datasets.DemoWindows(TASKS)


def encoders_task(task):
    from cortexmt.catalogue import get_task

    return get_task(task).name


def config(**overrides):
    from cortexmt.policies.adapters.training import TrainConfig

    values = dict(tasks=TASKS, epochs=2, batch_size=8, chunk=4, steps_per_epoch=3)
    return TrainConfig(**{**values, **overrides})


def test_sharing_frames_gives_the_same_actions_as_encoding_every_window(data, small_encoder):
    from cortexmt.policies.adapters.training import (
        build_policy,
        embedding_rows,
        shared_forward,
        stacked_forward,
    )

    policy = build_policy(config(), small_encoder).eval()
    index = np.array([0, 1, 2, 3, 20, 21, 22, 23])
    rows = embedding_rows(TASKS)
    with torch.no_grad():
        shared = shared_forward(policy, data, index, rows)
        stacked = stacked_forward(policy, data, index, rows)
    torch.testing.assert_close(shared, stacked, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("name", ["no-adapters", "c-middle-c-top"])
def test_cached_encoder_outputs_give_the_same_actions(data, small_encoder, name):
    from cortexmt.policies.adapters.training import (
        build_policy,
        embedding_rows,
        encode_frames_once,
        shared_forward,
    )

    policy = build_policy(config(preset=name), small_encoder).eval()  # middle: the identity
    cache = encode_frames_once(small_encoder, data.frames, batch=7, progress=False)
    index, rows = np.array([0, 1, 2, 3, 20, 21, 22, 23]), embedding_rows(TASKS)
    with torch.no_grad():
        encoded = shared_forward(policy, data, index, rows)
        cached = shared_forward(policy, data, index, rows, cache)
    torch.testing.assert_close(cached, encoded, rtol=1e-5, atol=1e-5)


def test_warmup_holds_the_middle_adapters_then_trains_them(data, small_encoder, tmp_path):
    from cortexmt.policies.adapters.training import Trainer

    trainer = Trainer(config(epochs=2, warmup_epochs=1), data, tmp_path, small_encoder)
    before = {k: v.clone() for k, v in trainer.policy.state_dict().items()}
    assert trainer.uses_cache()
    trainer.train_epoch(progress=False)
    after = trainer.policy.state_dict()
    assert all(a.is_identity for a in trainer.policy.middle)
    assert not torch.equal(before["policy.1.weight"], after["policy.1.weight"])
    assert not trainer.uses_cache()
    trainer.train_epoch(progress=False)
    assert trainer._cache is None  # freed once the adapters move
    assert not any(a.is_identity for a in trainer.policy.middle)


def test_warmup_refuses_random_middle_adapters(data, small_encoder, tmp_path, monkeypatch):
    from cortexmt.policies.adapters import training
    from cortexmt.policies.adapters.configuration_adapters import preset

    monkeypatch.setattr(training, "preset", lambda name: preset(name, zero_init_middle=False))
    with pytest.raises(ValueError, match="identity"):
        training.Trainer(config(warmup_epochs=1), data, tmp_path, small_encoder)


def test_a_run_can_start_from_another_runs_checkpoint(
    data, small_encoder, tmp_path, capsys, monkeypatch
):
    from cortexmt.policies.adapters.training import Trainer

    first = Trainer(config(warmup_epochs=1), data, tmp_path / "a", small_encoder)
    first.train_epoch(progress=False)
    start = first.save()
    second_config = config(init_from=str(start), lr=1e-5)
    second = Trainer(second_config, data, tmp_path / "b", small_encoder)
    assert not second.resume_or_start()
    for key, value in first.policy.trainable_state_dict().items():
        assert torch.equal(value, second.policy.trainable_state_dict()[key])
    assert second.epoch == 0 and not second.optimizer.state  # its own schedule and optimiser
    second.train_epoch(progress=False)
    assert not any(a.is_identity for a in second.policy.middle)
    second.save()
    start.unlink()  # a resumed run reads its own epochs, not the file it started from
    resumed = Trainer(second_config, data, tmp_path / "b", small_encoder)
    assert resumed.resume_or_start() and resumed.epoch == 1
    for key, value in second.policy.trainable_state_dict().items():
        assert torch.equal(value, resumed.policy.trainable_state_dict()[key])
    import cortexmt.datasets as datasets
    from cortexmt.policies.adapters.training import STATE_FILE, main

    def no_datasets(tasks):
        raise datasets.DatasetError("datasets reached")

    monkeypatch.setattr(datasets, "DemoWindows", no_datasets)
    missing = ["--init-from", str(tmp_path / "missing.safetensors")]
    with pytest.raises(SystemExit):  # refused before any dataset is read
        main([*missing, "--workdir", str(tmp_path / "fresh")])
    assert "no checkpoint at" in capsys.readouterr().err
    (tmp_path / "begun").mkdir()
    (tmp_path / "begun" / STATE_FILE).touch()
    assert main([*missing, "--workdir", str(tmp_path / "begun")]) == 1
    assert "datasets reached" in capsys.readouterr().err  # a resumed run does not need the file
    with pytest.raises(ValueError, match="other middle, top"):
        Trainer(
            config(preset="no-adapters", init_from=str(first.save())),
            data,
            tmp_path / "c",
            small_encoder,
        ).resume_or_start()


def test_embedding_rows_are_known_task_indices_not_positions():
    from cortexmt.catalogue import CATALOGUE
    from cortexmt.policies.adapters.training import embedding_rows

    assert embedding_rows(TASKS).tolist() == [CATALOGUE.index(t) for t in TASKS]
    assert embedding_rows(TASKS).tolist() != [0, 1]


def test_chunks_never_cross_an_episode(data):
    from cortexmt.policies.adapters.training import ChunkSampler

    sampler = ChunkSampler(data.windows, 4)
    episode = np.cumsum(data.windows[:, 0] == data.windows[:, -1])
    for seed in range(20):
        index = sampler.batch(16, np.random.default_rng(seed)).reshape(-1, 4)
        assert all(len(set(episode[chunk])) == 1 for chunk in index)
        assert (np.diff(index, axis=1) == 1).all()


@pytest.mark.parametrize(
    ("weighting", "expected"),
    [("length", None), ("uniform", [0.5, 0.5]), ("sqrt", [1 / 3, 2 / 3])],
)
def test_task_weighting_sets_how_often_each_task_is_drawn(weighting, expected):
    from cortexmt.policies.adapters.training import ChunkSampler

    # Task 0 has 10 samples, task 1 has 40 (one episode each): sqrt weights them 1 : 2.
    windows = np.concatenate(
        [np.repeat(np.arange(10)[:, None], 3, 1), 10 + np.repeat(np.arange(40)[:, None], 3, 1)]
    )
    windows[0], windows[10] = 0, 10  # the first step repeats its frame: an episode starts
    task_ids = np.repeat([0, 1], [10, 40])
    sampler = ChunkSampler(windows, 1, task_ids, weighting)
    if expected is None:
        assert sampler.probabilities is None
        return
    share = [sampler.probabilities[task_ids[sampler.starts] == t].sum() for t in (0, 1)]
    assert share == pytest.approx(expected)
    drawn = task_ids[sampler.batch(20_000, np.random.default_rng(0))]
    assert np.mean(drawn == 0) == pytest.approx(expected[0], abs=0.02)


def test_an_unknown_task_weighting_is_refused():
    with pytest.raises(ValueError, match="task_weighting must be one of"):
        config(task_weighting="inverse")


def test_resume_ends_where_an_uninterrupted_run_ends(data, small_encoder, tmp_path):
    from cortexmt.policies.adapters.training import Trainer

    straight = Trainer(config(), data, tmp_path / "a", small_encoder)
    for _ in range(2):
        straight.train_epoch(progress=False)
        straight.save()
    first = Trainer(config(epochs=1), data, tmp_path / "b", small_encoder)
    first.train_epoch(progress=False)
    first.save()
    assert not list((tmp_path / "b").glob("*.pt"))  # optimiser state in safetensors, no pickle
    with pytest.raises(SystemExit, match="other lr"):
        Trainer(config(lr=1e-2), data, tmp_path / "b", small_encoder).resume()
    with pytest.raises(SystemExit, match="other preset"):  # other parameters: refused first
        Trainer(config(preset="no-adapters"), data, tmp_path / "b", small_encoder).resume()
    # A finished 1-epoch run extended to 2 epochs ends where a 2-epoch run ends.
    resumed = Trainer(config(), data, tmp_path / "b", small_encoder)
    assert resumed.resume() and resumed.epoch == 1
    resumed.train_epoch(progress=False)
    for key, value in straight.policy.state_dict().items():
        assert torch.equal(value, resumed.policy.state_dict()[key]), key


def test_run_keeps_the_best_validated_epoch_and_exports_a_model_card(
    data, small_encoder, tmp_path, monkeypatch
):
    import json

    from cortexmt.policies.adapters import training

    scores = {2: 40.0, 4: 55.0, 6: 50.0}  # validation of epochs 2, 4, 6: epoch 4 is best
    monkeypatch.setattr(
        training,
        "validate",
        lambda checkpoint, cfg, out: {"tasks": {"t": {"mean": scores[int(out.stem[-3:])]}}},
    )
    workdir = tmp_path / "run"
    workdir.mkdir()
    (workdir / "command.txt").write_text("cortexmt-train --epochs 6\n")
    best = training.run(config(epochs=6), data, workdir, progress=False, encoder=small_encoder)
    assert best.read_bytes() == (workdir / "epoch004.safetensors").read_bytes()
    assert (workdir / "validation.png").stat().st_size > 0
    export = tmp_path / "shipped.safetensors"
    export.write_bytes(best.read_bytes())
    card = json.loads(training.write_card(workdir, best, export).read_text())
    assert card["selected_epoch"] == 4 and card["command"] == "cortexmt-train --epochs 6"
    assert [float(r["val_tasks_avg"] or "nan") for r in card["epochs"]][1::2] == [40, 55, 50]
    assert all(float(r["peak_rss_gb"]) > 0 for r in card["epochs"])
    assert card["training_seconds"] == pytest.approx(
        sum(float(r["seconds"]) for r in card["epochs"]), abs=0.2
    )


def test_a_validation_interrupted_by_a_crash_is_done_on_resume(
    data, small_encoder, tmp_path, monkeypatch
):
    from cortexmt.policies.adapters import training

    calls = []

    def validate(checkpoint, cfg, out):
        calls.append(out.name)
        if len(calls) == 1:
            raise KeyboardInterrupt  # the machine goes away mid-validation
        return {"tasks": {"t": {"mean": 10.0 * len(calls)}}}

    monkeypatch.setattr(training, "validate", validate)
    workdir = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        training.run(config(epochs=4), data, workdir, progress=False, encoder=small_encoder)
    assert [r["val_tasks_avg"] for r in training.read_log(workdir / "log.csv")] == ["", ""]
    training.run(config(epochs=4), data, workdir, progress=False, encoder=small_encoder)
    rows = training.read_log(workdir / "log.csv")
    assert calls == ["val-epoch002.json"] * 2 + ["val-epoch004.json"]
    assert [r["val_tasks_avg"] for r in rows] == ["", "20.0", "", "30.0"]
    assert float(rows[1]["loss"]) > 0  # the epoch's own record kept


def test_a_validation_records_the_eval_command_that_reproduces_it(tmp_path, monkeypatch):
    import shlex

    import cortexmt.cli.eval as eval_cli
    import cortexmt.evaluation as evaluation
    from cortexmt.policies.adapters import training

    seen = []

    def evaluate(eval_config, out, progress=True):
        seen.append((eval_config, str(out)))
        return {"tasks": {}}

    monkeypatch.setattr(evaluation, "evaluate", evaluate)
    monkeypatch.setattr(eval_cli, "evaluate", evaluate)
    monkeypatch.setattr(eval_cli, "results_table", lambda results: "")
    out = tmp_path / "val epoch002.json"  # a space, which the command must quote
    training.validate_agent("adapters", tmp_path / "e.safetensors", config(), out)
    recorded = seen[0][0].command
    assert recorded.startswith("cortexmt-eval ")
    assert eval_cli.main(shlex.split(recorded)[1:]) == 0
    assert seen[1] == seen[0]  # the same configuration, command included, and output


def test_checkpoint_round_trip_and_encoder_check(data, small_encoder, tmp_path):
    from cortexmt.policies.adapters.training import build_policy

    policy = build_policy(config(), small_encoder).eval()
    path = save_policy(tmp_path / "p.safetensors", policy, {"epoch": 1})
    loaded, metadata = load_policy(path, encoder=small_encoder)
    assert metadata["extra"] == {"epoch": 1}
    for key, value in policy.trainable_state_dict().items():
        assert torch.equal(value, loaded.trainable_state_dict()[key])
    assert not any(k.startswith("encoder.") for k in loaded.trainable_state_dict())
    other = encoders.make_encoder("mae-tiny-cortexmt", pretrained=False)
    with pytest.raises(CheckpointError, match="trained on encoder"):
        load_policy(path, encoder=other)


def test_agent_reuses_frames_and_matches_a_full_encode(data, small_encoder, tmp_path, monkeypatch):
    from cortexmt.policies.adapters.agent import AdaptersAgent
    from cortexmt.policies.adapters.configuration_adapters import AdaptersConfig
    from cortexmt.policies.adapters.modeling_adapters import AdaptersPolicy

    torch.manual_seed(0)
    policy = AdaptersPolicy(AdaptersConfig(encoder="small-test", embedding_dim=8), small_encoder)
    path = save_policy(tmp_path / "p.safetensors", policy.eval())
    agent = AdaptersAgent(str(path))
    calls = []
    original = agent._represent
    monkeypatch.setattr(agent, "_represent", lambda f: calls.append(len(f)) or original(f))
    agent.reset(TaskInfo.of("metaworld-hammer"), [0, 1])
    frames = np.random.default_rng(0).integers(0, 256, (6, 2, 32, 32, 3), dtype=np.uint8)
    proprio = np.zeros((2, 30), np.float32)
    for step in range(4):
        history = [frames[max(step + k - 2, 0)] for k in range(3)]
        pixels = np.stack(history, axis=1)
        actions = agent.act({"pixels": pixels, "proprio": proprio})
        with torch.no_grad():
            e = policy.task_embedding(torch.full((2,), 11))
            expected = policy(torch.from_numpy(pixels), torch.from_numpy(proprio), e)
        np.testing.assert_allclose(actions, expected.clamp(-1, 1).numpy(), atol=1e-5)
    assert calls == [2, 2, 2, 2, 2, 2]  # three frames at reset, then only the newest


def test_unseen_tasks_need_an_adapted_embedding(small_encoder, tmp_path):
    from cortexmt.policies.adapters.agent import AdaptersAgent
    from cortexmt.policies.adapters.configuration_adapters import AdaptersConfig
    from cortexmt.policies.adapters.modeling_adapters import AdaptersPolicy

    policy = AdaptersPolicy(AdaptersConfig(encoder="small-test", embedding_dim=8), small_encoder)
    agent = AdaptersAgent(str(save_policy(tmp_path / "p.safetensors", policy)))
    with pytest.raises(ValueError, match="unseen task"):
        agent.reset(TaskInfo.of("metaworld-door-open"), [0])


def test_batch_must_hold_whole_chunks():
    with pytest.raises(ValueError, match="multiple of chunk"):
        config(batch_size=10, chunk=4)


def test_embedding_search_changes_no_weight_and_fits_the_demos(data, small_encoder):
    from cortexmt.policies.adapters.configuration_adapters import AdaptersConfig
    from cortexmt.policies.adapters.fewshot import SearchConfig, search_embedding
    from cortexmt.policies.adapters.modeling_adapters import AdaptersPolicy

    torch.manual_seed(0)
    policy = AdaptersPolicy(AdaptersConfig(encoder="small-test", embedding_dim=8), small_encoder)
    data.actions[:] = 0.7  # a behaviour the embedding alone can express
    before = {k: v.clone() for k, v in policy.state_dict().items()}
    seen = []
    embedding, losses = search_embedding(
        policy, data, SearchConfig(steps=150, chunk=4), after_step=lambda n, e: seen.append((n, e))
    )
    for key, value in policy.state_dict().items():
        assert torch.equal(value, before[key]), key
    assert embedding.shape == (8,) and embedding.abs().sum() > 0
    # the hook that tunes the number of steps sees every step's embedding, the last one returned
    assert [n for n, _ in seen] == list(range(1, 151)) and torch.equal(seen[-1][1], embedding)
    assert not torch.equal(seen[0][1], embedding)
    assert np.mean(losses[-5:]) < 0.75 * np.mean(losses[:5])


def test_finetuning_keeps_its_weights_to_the_adapted_task(data, small_encoder, tmp_path):
    """``--adapt finetune``: the unseen task gets its own trained copy (the loss falls); the
    agent's weights, and so its actions on known tasks, are exactly as before."""
    from cortexmt.policies.adapters.agent import WEIGHTS_PREFIX, AdaptersAgent
    from cortexmt.policies.adapters.configuration_adapters import AdaptersConfig
    from cortexmt.policies.adapters.fewshot import FinetuneConfig, finetune
    from cortexmt.policies.adapters.modeling_adapters import AdaptersPolicy

    torch.manual_seed(0)
    policy = AdaptersPolicy(AdaptersConfig(encoder="small-test", embedding_dim=8), small_encoder)
    data.actions[:] = 0.7
    path = save_policy(tmp_path / "p.safetensors", policy.eval())
    _, _, losses = finetune(policy, data, FinetuneConfig(steps=60, lr=1e-3))
    assert np.mean(losses[-5:]) < 0.5 * np.mean(losses[:5])

    agent = AdaptersAgent(str(path), finetune_steps=40)
    before = {k: v.clone() for k, v in agent.policy.state_dict().items()}
    observation = {
        "pixels": np.random.default_rng(1).integers(0, 256, (1, 3, 32, 32, 3), dtype=np.uint8),
        "proprio": np.zeros((1, 30), np.float32),
    }
    known, unseen = TaskInfo.of("metaworld-hammer"), TaskInfo.of("metaworld-door-open")
    agent.reset(known, [0])
    known_actions = agent.act(observation)
    state = agent.adapt(unseen, data, "finetune")
    assert any(k.startswith(WEIGHTS_PREFIX + "middle.") for k in state)
    assert not any(k.startswith(WEIGHTS_PREFIX + "encoder.") for k in state)
    for key, value in agent.policy.state_dict().items():
        assert torch.equal(value, before[key]), key
    agent.reset(unseen, [0])
    tuned = agent.policy.state_dict()
    assert any(not torch.equal(tuned[k], before[k]) for k in before if k.startswith("middle."))
    assert not np.allclose(agent.act(observation), known_actions)
    agent.reset(known, [0])
    np.testing.assert_array_equal(agent.act(observation), known_actions)
    with pytest.raises(ValueError, match="adapts by"):
        agent.adapt(unseen, data, "prompt-tuning")


def test_single_task_policies_train_save_and_act(data, small_encoder, tmp_path):
    from cortexmt.policies.single_task.agent import SingleTaskAgent
    from cortexmt.policies.single_task.training import (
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
    hammer = np.flatnonzero(data.task_ids == 1)[5:7]
    pixels = data.frames[data.windows[hammer]]  # two training windows of the task
    actions = agent.act({"pixels": pixels, "proprio": np.zeros((2, 30), np.float32)})
    with torch.no_grad():
        features = policies.features(torch.from_numpy(pixels.reshape(-1, 32, 32, 3)))
        expected = policies.act("metaworld-hammer", features.reshape(2, 3, -1), torch.zeros(2, 30))
    np.testing.assert_allclose(actions, expected.clamp(-1, 1).numpy(), atol=1e-5)
    with pytest.raises(ValueError, match="no single-task policy for adroit-pen"):
        agent.reset(TaskInfo.of("adroit-pen"), [0])


@pytest.mark.slow
@pytest.mark.parametrize("agent", ["adapters", "single-task-cls"])
def test_frozen_encoder_agents_run_in_the_harness(agent, tmp_path):
    """Checkpoints on the (randomly initialised) cpu-scale encoder, scored end to end."""
    from cortexmt.evaluation import EvalConfig, evaluate
    from cortexmt.policies.adapters.configuration_adapters import AdaptersConfig
    from cortexmt.policies.adapters.modeling_adapters import AdaptersPolicy
    from cortexmt.policies.single_task.training import build_single_task

    encoder = encoders.make_encoder("mae-tiny-cortexmt", pretrained=False)
    task = "adroit-pen"  # 100 steps: the shortest episodes
    if agent == "adapters":
        model = AdaptersPolicy(AdaptersConfig(embedding_dim=8), encoder)
    else:
        model = build_single_task([task], encoder)
    path = save_policy(tmp_path / "agent.safetensors", model.eval())
    config = EvalConfig(
        agent=agent, tasks=(task,), split="val", episodes=2, batch_size=2, checkpoint=str(path)
    )
    results = evaluate(config, tmp_path / "r.json", progress=False)
    assert len(results["tasks"][task]["episodes"]) == 2
    assert results["config"]["checkpoint"] == str(path)
    again = evaluate(config, tmp_path / "again.json", progress=False)
    assert again["tasks"][task]["episodes"] == results["tasks"][task]["episodes"]


def test_test_time_ablations_draw_reproducible_embeddings(small_encoder, tmp_path):
    from cortexmt.policies.adapters.agent import AdaptersAgent
    from cortexmt.policies.adapters.configuration_adapters import AdaptersConfig
    from cortexmt.policies.adapters.modeling_adapters import AdaptersPolicy

    policy = AdaptersPolicy(AdaptersConfig(encoder="small-test", embedding_dim=8), small_encoder)
    path = str(save_policy(tmp_path / "p.safetensors", policy))
    table = policy.task_embedding.weight.detach()
    hammer = TaskInfo.of("metaworld-hammer")
    picked = AdaptersAgent(path, task_embedding="random-learned")
    picked.reset(hammer, [500, 501, 502, 503])
    assert all(any(torch.equal(row, t) for t in table) for row in picked._embedding)
    rows = {tuple(row.tolist()) for row in picked._embedding}
    assert len(rows) > 1  # a different pick per episode
    random = AdaptersAgent(path, task_embedding="random")
    random.reset(hammer, [500, 501])
    first = random._embedding.clone()
    random.reset(hammer, [500, 501])
    assert torch.equal(first, random._embedding)
    assert not any(torch.allclose(row, t) for row in first for t in table)
    with pytest.raises(ValueError, match="task_embedding must be one of"):
        AdaptersAgent(path, task_embedding="zeros")


def test_harness_passes_agent_options_and_rejects_unknown_ones(tmp_path):
    from cortexmt.agents import load_agent
    from cortexmt.evaluation import EvalConfig

    with pytest.raises(ValueError, match="agent 'random' takes no option 'task_embedding'"):
        load_agent("random", task_embedding="random")
    config = EvalConfig(
        agent="random",
        tasks=("dmc-reacher-easy",),
        split="val",
        episodes=1,
        agent_options=(("task_embedding", "random"),),
    )
    assert config.fingerprint()["agent_options"] == {"task_embedding": "random"}
    assert "agent_options" not in EvalConfig(agent="random", tasks=("adroit-pen",)).fingerprint()


def test_fewshot_evaluation_adapts_once_and_records_the_embedding(
    small_encoder, tmp_path, monkeypatch
):
    """The harness adapts to an unseen task from its demos, saves it, and resumes with it."""
    import cortexmt.datasets as datasets
    from cortexmt import fewshot
    from cortexmt.evaluation import EvalConfig, evaluate
    from cortexmt.policies.adapters.configuration_adapters import AdaptersConfig
    from cortexmt.policies.adapters.modeling_adapters import AdaptersPolicy

    task = "metaworld-door-open"
    demos = [fake_episode(j, 12) for j in range(3)]
    monkeypatch.setattr(datasets, "load_episodes", lambda name, size=96, home=None: demos)
    policy = AdaptersPolicy(AdaptersConfig(encoder="small-test", embedding_dim=8), small_encoder)
    path = save_policy(tmp_path / "p.safetensors", policy.eval())
    adapted = []
    from cortexmt.policies.adapters.agent import AdaptersAgent

    original = AdaptersAgent.adapt
    monkeypatch.setattr(
        AdaptersAgent, "adapt", lambda self, *a: adapted.append(a[0].name) or original(self, *a)
    )
    config = EvalConfig(
        agent="adapters",
        tasks=(task,),
        split="test",
        episodes=1,
        checkpoint=str(path),
        image_size=32,
        fewshot_demos=2,
        agent_options=(("search_steps", "3"),),
    )
    out = tmp_path / "few.json"
    first = fewshot.prepare(AdaptersAgent(str(path), search_steps=3), [task], 2, "te-search", out)
    assert first[task]["demo_seeds"] == [0, 1] and len(first[task]["state"]["embedding"]) == 8
    results = evaluate(config, out, progress=False)
    assert adapted == [task]  # prepared once; the run reused the saved adaptation
    assert results["adaptation"]["tasks"][task]["state"] == first[task]["state"]
    assert results["adaptation"]["demos"] == 2
    with pytest.raises(ValueError, match="known task"):
        fewshot.prepare(
            AdaptersAgent(str(path)), ["metaworld-hammer"], 2, "te-search", tmp_path / "k.json"
        )
