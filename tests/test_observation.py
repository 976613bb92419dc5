"""The observation scale as one value (``ObservationConfig``): validated once, carried by the
env, collection, datasets, training, evaluation and results files."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from cortexmt.catalogue import DEFAULT_OBSERVATION, ObservationConfig, get_task
from cortexmt.datasets import DatasetError, dataset_dir, dataset_id, load_episodes
from cortexmt.evaluation import EvalConfig

TASK = "dmc-reacher-easy"
#: A small scale that crops: rendered at 72, the central 64 kept.
CROPPED = ObservationConfig(64, 72)
SCHEMA = Path(__file__).parents[1] / "leaderboard" / "schema.json"


def test_the_default_is_the_cpu_scale_without_a_crop():
    assert (DEFAULT_OBSERVATION.image_size, DEFAULT_OBSERVATION.render_size) == (96, 96)
    assert ObservationConfig(64) == ObservationConfig(64, None) == ObservationConfig(64, 64)
    assert not ObservationConfig(64).crops and CROPPED.crops
    assert [str(ObservationConfig()), ObservationConfig(224, 256).label] == [
        "96px",
        "224px from 256",
    ]
    assert CROPPED.command_line() == ["--image-size", "64", "--render-size", "72"]
    assert ObservationConfig(64).command_line() == ["--image-size", "64"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        CROPPED.render_size = 80


@pytest.mark.parametrize(
    "image_size, render_size, message",
    [
        (4, None, "image_size must be an int >= 8, got 4"),
        (True, None, "image_size must be an int >= 8, got True"),
        (96.0, None, "image_size must be an int >= 8, got 96.0"),
        (96, 96.0, r"render_size must be an int or None \(no crop\), got 96.0"),
        (64, 32, r"render_size \(32\) must be >= image_size \(64\): frames are centre-cropped"),
    ],
)
def test_a_bad_scale_says_what_was_expected_and_what_came(image_size, render_size, message):
    with pytest.raises(ValueError, match=message):
        ObservationConfig(image_size, render_size)


def test_the_env_takes_the_scale_as_one_value_or_as_two_sizes():
    env_id = get_task(TASK).env_id
    one = gym.make(env_id, observation=ObservationConfig(16, 24)).reset(seed=3)[0]["pixels"]
    two = gym.make(env_id, image_size=16, render_size=24).reset(seed=3)[0]["pixels"]
    assert one.shape == (3, 16, 16, 3) and np.array_equal(one, two)
    wide = gym.make(env_id, image_size=24).reset(seed=3)[0]["pixels"]
    np.testing.assert_array_equal(one, wide[:, 4:20, 4:20])
    with pytest.raises(ValueError, match="give observation or image_size/render_size, not both"):
        gym.make(env_id, image_size=16, observation=ObservationConfig(16))


def test_each_scale_has_its_own_dataset_id_and_the_default_keeps_todays(tmp_path):
    assert dataset_id(TASK) == f"cortexmt/{TASK}/expert-96px-v0"  # datasets on disk still load
    assert dataset_id(TASK, ObservationConfig(96, 96)) == dataset_id(TASK)
    assert dataset_id(TASK, ObservationConfig(64)) == f"cortexmt/{TASK}/expert-64px-v0"
    assert dataset_id(TASK, CROPPED) == f"cortexmt/{TASK}/expert-64px-from-72-v0"
    assert dataset_dir(TASK, CROPPED, tmp_path) != dataset_dir(
        TASK, ObservationConfig(64), tmp_path
    )
    with pytest.raises(DatasetError, match="--image-size 64 --render-size 72`"):
        load_episodes(TASK, CROPPED, tmp_path)


def test_the_journal_fingerprint_holds_the_render_size():
    def fingerprint(observation):
        return EvalConfig(agent="random", tasks=(TASK,), observation=observation).fingerprint()

    uncropped, cropped = fingerprint(ObservationConfig(64)), fingerprint(CROPPED)
    assert uncropped != cropped and cropped["render_size"] == 72
    assert uncropped["image_size"] == cropped["image_size"] == 64
    # Runs without a crop fingerprint as before the render size existed: their journals resume.
    assert "render_size" not in uncropped
    with pytest.raises(ValueError, match="observation must be an ObservationConfig, got 64"):
        EvalConfig(agent="random", tasks=(TASK,), observation=64)


@pytest.mark.parametrize("command", ["collect", "eval", "train"])
def test_the_commands_refuse_a_render_size_below_the_image_size(command, capsys):
    from cortexmt.cli import collect, eval, train

    main = {"collect": collect.main, "eval": eval.main, "train": train.main}[command]
    with pytest.raises(SystemExit) as stopped:
        main(
            ["--agent", "random"] * (command == "eval")
            + ["--image-size", "64", "--render-size", "32"]
        )
    assert stopped.value.code == 2
    assert "render_size (32) must be >= image_size (64)" in capsys.readouterr().err


@pytest.mark.slow
def test_collect_train_and_evaluate_at_a_cropped_scale(tmp_path, monkeypatch, capsys):
    """One demonstration collected at 64 px cropped from 72, one training step on it (the
    shipped cpu-scale encoder), its validation and a test episode at the same scale; every
    stage records the scale. Nothing is read from the user's ``$CORTEXMT_HOME``."""
    import jsonschema

    from cortexmt.cli.collect import main as collect
    from cortexmt.cli.eval import main as evaluate
    from cortexmt.cli.train import main as train
    from cortexmt.policies.imitation.policy_files import read_metadata, trained_observation

    home = tmp_path / "home"
    monkeypatch.setenv("CORTEXMT_HOME", str(home))
    scale = CROPPED.command_line()
    assert collect(["--tasks", TASK, "--demos", "1", *scale]) == 0
    assert f"cortexmt/{TASK}/expert-64px-from-72-v0" in capsys.readouterr().out
    metadata = json.loads((dataset_dir(TASK, CROPPED, home) / "data" / "metadata.json").read_text())
    assert (metadata["cortexmt"]["image_size"], metadata["cortexmt"]["render_size"]) == (64, 72)
    (episode,) = load_episodes(TASK, CROPPED, home)
    made = gym.make(get_task(TASK).env_id, observation=CROPPED)
    first = made.reset(seed=int(episode["seed"]))[0]["pixels"][-1]
    np.testing.assert_array_equal(episode["frames"][0], first)  # the crop went through

    workdir = tmp_path / "run"
    steps = ["--epochs", "1", "--steps-per-epoch", "1", "--batch-size", "8", "--val-episodes", "1"]
    steps += ["--demos", "1"]  # the one collected (the protocol reads its own count)
    at_default = ["--tasks", TASK, *steps, "--workdir", str(tmp_path / "elsewhere")]
    assert train(at_default) == 1  # no dataset at 96 px: training reads the scale it is given
    assert "no dataset for dmc-reacher-easy at 96px" in capsys.readouterr().err
    assert train(["--tasks", TASK, *scale, *steps, "--workdir", str(workdir)]) == 0
    best = workdir / "best.safetensors"
    assert trained_observation(read_metadata(best)) == CROPPED
    validation = json.loads((workdir / "val-epoch001.json").read_text())
    assert (validation["image_size"], validation["render_size"]) == (64, 72)
    assert "--render-size 72" in validation["command"]

    out = tmp_path / "test.json"
    arguments = ["--agent", "adapters", "--checkpoint", str(best), "--tasks", TASK]
    assert evaluate([*arguments, "--episodes", "1", *scale, "--out", str(out)]) == 0
    results = json.loads(out.read_text())
    assert (results["schema_version"], results["image_size"], results["render_size"]) == (2, 64, 72)
    jsonschema.validate(results, json.loads(SCHEMA.read_text()))
