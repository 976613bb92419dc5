"""The shared imitation layer: samplers, checkpoints, validation through the harness."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch
from frozen_agents import TASKS, config

from cortexmt.catalogue import ObservationConfig
from cortexmt.policies import encoders
from cortexmt.policies.adapters.modeling_adapters import AdaptersPolicy
from cortexmt.policies.encoders import CheckpointError
from cortexmt.policies.imitation.policy_files import load_policy, save_policy


def test_chunks_never_cross_an_episode(data):
    from cortexmt.policies.imitation.batches import ChunkSampler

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
    from cortexmt.policies.imitation.batches import ChunkSampler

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


def test_checkpoint_round_trip_and_encoder_check(data, small_encoder, tmp_path):
    from cortexmt.policies.adapters.training_adapters import build_policy

    policy = build_policy(config(), small_encoder).eval()
    path = save_policy(tmp_path / "p.safetensors", policy, {"epoch": 1})
    loaded, metadata = load_policy(path, AdaptersPolicy, encoder=small_encoder)
    assert metadata["extra"] == {"epoch": 1}
    for key, value in policy.trainable_state_dict().items():
        assert torch.equal(value, loaded.trainable_state_dict()[key])
    assert not any(k.startswith("encoder.") for k in loaded.trainable_state_dict())
    other = encoders.make_encoder("mae-tiny-cortexmt", pretrained=False)
    with pytest.raises(CheckpointError, match="trained on encoder"):
        load_policy(path, AdaptersPolicy, encoder=other)


@pytest.mark.parametrize("threads", [None, 1])
def test_a_validation_records_the_eval_command_that_reproduces_it(tmp_path, monkeypatch, threads):
    import shlex

    import cortexmt.cli.eval as eval_cli
    import cortexmt.evaluation as evaluation
    from cortexmt.policies.imitation.training import score_on_validation_seeds

    seen = []

    def evaluate(eval_config, out, progress=True, overwrite=False):
        seen.append((eval_config, str(out)))
        return {"tasks": {}}

    monkeypatch.setattr(evaluation, "evaluate", evaluate)
    monkeypatch.setattr(eval_cli, "evaluate", evaluate)
    monkeypatch.setattr(eval_cli, "results_table", lambda results: "")
    out = tmp_path / "val epoch002.json"  # a space, which the command must quote
    scale = ObservationConfig(64, 72)  # the training data's, which validation plays at
    score_on_validation_seeds("adapters", tmp_path / "e.safetensors", TASKS, 5, out, scale, threads)
    recorded = seen[0][0].command
    assert recorded.startswith("cortexmt-eval ") and seen[0][0].observation == scale
    # A run given its threads validates on one worker at them; else on two at the default.
    expected = (1, 1) if threads else (None, min(2, os.cpu_count()))
    assert (seen[0][0].threads, seen[0][0].workers) == expected
    assert eval_cli.main(shlex.split(recorded)[1:]) == 0
    assert seen[1] == seen[0]  # the same configuration, command included, and output


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--steps-per-epoch", "-5"], "steps_per_epoch must be an integer >= 1, got -5"),
        (["--steps-per-epoch", "0"], "steps_per_epoch must be an integer >= 1, got 0"),
        (["--lr", "nan"], "lr must be a finite number > 0, got nan"),
        (["--middle-lr", "inf"], "middle_lr must be a finite number > 0, got inf"),
        (["--agent", "single-task-cls", "--lr", "-1"], "lr must be a finite number > 0"),
        (["--tasks", "metaworld-hamer"], "unknown CortexMT task 'metaworld-hamer'"),
        (["--threads", "0"], "--threads must be a whole number >= 1, got 0"),
    ],
)
def test_training_cli_refuses_bad_numbers_and_task_names_before_reading_data(
    argv, message, capsys, monkeypatch
):
    import cortexmt.datasets as datasets
    from cortexmt.cli.train import main

    def no_datasets(tasks, observation, demos=None):
        raise AssertionError("datasets reached")

    monkeypatch.setattr(datasets, "DemoWindows", no_datasets)
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_a_damaged_run_state_is_refused_naming_the_file(data, small_encoder, tmp_path):
    from cortexmt.policies.adapters.training_adapters import AdaptersTrainer
    from cortexmt.policies.imitation.training import TrainingError

    trainer = AdaptersTrainer(config(), data, tmp_path, small_encoder)
    trainer.train_epoch(progress=False)
    trainer.save()
    state = trainer.state_path()
    state.write_bytes(state.read_bytes()[: state.stat().st_size // 2])  # a copy cut short
    with pytest.raises(TrainingError, match=r"state\.safetensors: unreadable run state"):
        AdaptersTrainer(config(), data, tmp_path, small_encoder).resume_or_start()


def test_stored_encoder_outputs_are_read_back_not_recomputed(
    data, small_encoder, tmp_path, monkeypatch
):
    from cortexmt.policies.imitation import features

    encoder = small_encoder
    encoder.weights_sha256 = "0" * 64  # stands for a shipped encoder's recorded weights
    first = features.encode_frames_once(encoder, data.frames, progress=False, store=tmp_path)
    prefix = features.encode_prefix_once(encoder, data.frames, 1, "float16", store=tmp_path)
    assert len(list(tmp_path.glob("*.safetensors"))) == 2

    def no_encoding(*args, **kwargs):
        raise AssertionError("encoded again")

    monkeypatch.setattr(features, "_encode_every_frame", no_encoding)
    monkeypatch.setattr(features, "_prefix_of_every_frame", no_encoding)
    again = features.encode_frames_once(encoder, data.frames, progress=False, store=tmp_path)
    torch.testing.assert_close(again.patches, first.patches, rtol=0, atol=0)
    torch.testing.assert_close(again.cls, first.cls, rtol=0, atol=0)
    stored_prefix = features.encode_prefix_once(encoder, data.frames, 1, "float16", store=tmp_path)
    assert torch.equal(stored_prefix, prefix) and stored_prefix.dtype == torch.float16
    other_frames = data.frames.copy()
    other_frames[0, 0, 0, 0] ^= 1  # one value changed: another key, so computed afresh
    with pytest.raises(AssertionError, match="encoded again"):
        features.encode_frames_once(encoder, other_frames, progress=False, store=tmp_path)
    encoder.weights_sha256 = None  # unrecorded weights are never stored nor read
    with pytest.raises(AssertionError, match="encoded again"):
        features.encode_frames_once(encoder, data.frames, progress=False, store=tmp_path)


def test_an_unreadable_stored_file_is_computed_again(data, small_encoder, tmp_path):
    from cortexmt.policies.imitation import features

    encoder = small_encoder
    encoder.weights_sha256 = "1" * 64
    first = features.encode_frames_once(encoder, data.frames, progress=False, store=tmp_path)
    (path,) = tmp_path.glob("*.safetensors")
    path.write_bytes(path.read_bytes()[:100])
    again = features.encode_frames_once(encoder, data.frames, progress=False, store=tmp_path)
    torch.testing.assert_close(again.patches, first.patches, rtol=0, atol=0)
    assert path.stat().st_size > 100  # written again, whole


@pytest.mark.parametrize("agent", ["single-task-cls", "adapters"])
def test_an_exported_card_says_how_its_agents_run_kept_the_weights(agent, tmp_path, monkeypatch):
    import cortexmt.cli.train as train_cli
    import cortexmt.policies.imitation.training as training
    from cortexmt.policies import train_config_class

    exported = {}
    monkeypatch.setattr("cortexmt.datasets.DemoWindows", lambda tasks, observation, demos: "data")
    monkeypatch.setattr(
        train_cli, "_train", lambda agent, cfg, data, wd, runtime, every: wd / "best"
    )
    monkeypatch.setattr(
        training, "export_checkpoint", lambda *args: exported.update(args=args) or "card"
    )
    argv = ["--agent", agent, "--tasks", "adroit-pen", "--workdir", str(tmp_path / "run")]
    assert train_cli.main([*argv, "--export", str(tmp_path / "w.safetensors")]) == 0
    selection = exported["args"][-1]
    assert selection == train_config_class(agent).selection
    assert selection.startswith("none") == (agent == "single-task-cls")  # (a) keeps its last
