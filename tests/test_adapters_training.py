"""Training the adapter policy: frame sharing, caches, warm-up, resume, selection, export."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch
from frozen_agents import TASKS, config

from cortexmt.policies.imitation.training import TrainingError


def test_sharing_frames_gives_the_same_actions_as_encoding_every_window(data, small_encoder):
    from cortexmt.policies.adapters.training_adapters import build_policy, embedding_rows

    policy = build_policy(config(), small_encoder).eval()
    index = np.array([0, 1, 2, 3, 20, 21, 22, 23])
    e = policy.task_embedding(torch.from_numpy(embedding_rows(TASKS)[data.task_positions[index]]))
    with torch.no_grad():
        shared = policy.act_on_samples(data, index, e)
        frames = torch.from_numpy(data.frames[data.windows[index]])
        stacked = policy(frames, torch.from_numpy(data.proprio[index]).float(), e)
    torch.testing.assert_close(shared, stacked, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("name", ["no-adapters", "c-middle-c-top"])
def test_cached_encoder_outputs_give_the_same_actions(data, small_encoder, name):
    from cortexmt.policies.adapters.training_adapters import build_policy, embedding_rows
    from cortexmt.policies.imitation.features import encode_frames_once

    policy = build_policy(config(preset=name), small_encoder).eval()  # middle: the identity
    cache = encode_frames_once(small_encoder, data.frames, batch=7, progress=False)
    index = np.array([0, 1, 2, 3, 20, 21, 22, 23])
    e = policy.task_embedding(torch.from_numpy(embedding_rows(TASKS)[data.task_positions[index]]))
    with torch.no_grad():
        encoded = policy.act_on_samples(data, index, e)
        cached = policy.act_on_samples(data, index, e, cache)
    torch.testing.assert_close(cached, encoded, rtol=1e-5, atol=1e-5)


def test_warmup_holds_the_middle_adapters_then_trains_them(data, small_encoder, tmp_path):
    from cortexmt.policies.adapters.training_adapters import AdaptersTrainer as Trainer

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
    from cortexmt.policies.adapters import configuration_adapters
    from cortexmt.policies.adapters.training_adapters import AdaptersTrainer

    random_middle = {**configuration_adapters.PRESETS["c-middle-c-top"], "zero_init_middle": False}
    monkeypatch.setitem(configuration_adapters.PRESETS, "c-middle-c-top", random_middle)
    with pytest.raises(TrainingError, match="identity"):
        AdaptersTrainer(config(warmup_epochs=1), data, tmp_path, small_encoder)


def test_a_run_can_start_from_another_runs_checkpoint(
    data, small_encoder, tmp_path, capsys, monkeypatch
):
    from cortexmt.policies.adapters.training_adapters import AdaptersTrainer as Trainer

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
    from cortexmt.cli.train import main
    from cortexmt.policies.imitation.training import STATE_FILE

    def no_datasets(tasks, observation, demos=None):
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
    with pytest.raises(TrainingError, match="other middle, top"):
        Trainer(
            config(preset="no-adapters", init_from=str(first.save())),
            data,
            tmp_path / "c",
            small_encoder,
        ).resume_or_start()


def test_embedding_rows_are_known_task_indices_not_positions():
    from cortexmt.policies.adapters.training_adapters import embedding_rows

    # Known-task order: adroit pen 0, relocate 1; dmc walker-stand 2, walker-walk 3,
    # reacher-easy 4, ...; metaworld assembly 7, ..., hammer 11.
    assert embedding_rows(TASKS).tolist() == [4, 11]
    assert embedding_rows(("metaworld-hammer", "adroit-pen")).tolist() == [11, 0]


def test_an_unknown_task_weighting_is_refused():
    with pytest.raises(ValueError, match="task_weighting must be one of"):
        config(task_weighting="inverse")


def test_batch_must_hold_whole_chunks():
    with pytest.raises(ValueError, match="multiple of chunk"):
        config(batch_size=10, chunk=4)


def test_resume_ends_where_an_uninterrupted_run_ends(data, small_encoder, tmp_path):
    from cortexmt.policies.adapters.training_adapters import AdaptersTrainer as Trainer

    straight = Trainer(config(), data, tmp_path / "a", small_encoder)
    for _ in range(2):
        straight.train_epoch(progress=False)
        straight.save()
    first = Trainer(config(epochs=1), data, tmp_path / "b", small_encoder)
    first.train_epoch(progress=False)
    first.save()
    assert not list((tmp_path / "b").glob("*.pt"))  # optimiser state in safetensors, no pickle
    with pytest.raises(TrainingError, match="other lr"):
        Trainer(config(lr=1e-2), data, tmp_path / "b", small_encoder).resume()
    with pytest.raises(TrainingError, match="other preset"):  # other parameters: refused first
        Trainer(config(preset="no-adapters"), data, tmp_path / "b", small_encoder).resume()
    # A finished 1-epoch run extended to 2 epochs ends where a 2-epoch run ends.
    resumed = Trainer(config(), data, tmp_path / "b", small_encoder)
    assert resumed.resume() and resumed.epoch == 1
    resumed.train_epoch(progress=False)
    for key, value in straight.policy.state_dict().items():
        assert torch.equal(value, resumed.policy.state_dict()[key]), key


def _train_to_the_end(trainer) -> list[list[float]]:
    """The rest of ``trainer``'s run as :func:`run_epochs` takes it (no validation): the
    losses of the steps of each epoch trained."""
    losses = []
    while trainer.epoch < trainer.config.epochs:
        trainer.train_epoch(progress=False)
        trainer.save()
        losses.append(trainer.step_losses)
    return losses


@pytest.mark.parametrize("cut_at_step", [5, 11])  # step 5 of epoch 1 (of 6 steps), of epoch 2
def test_an_epoch_cut_short_resumes_where_an_uninterrupted_one_ends(
    data, small_encoder, tmp_path, monkeypatch, cut_at_step
):
    from cortexmt.policies.adapters import training_adapters
    from cortexmt.policies.adapters.training_adapters import AdaptersTrainer as Trainer

    run = config(steps_per_epoch=6)
    straight = Trainer(run, data, tmp_path / "a", small_encoder, checkpoint_every=0)
    straight_losses = _train_to_the_end(straight)
    assert not (tmp_path / "a" / "partial.safetensors").exists()

    step, calls = training_adapters.imitation_step, []

    def cut(*args):  # a run stopped during step ``cut_at_step`` (steps counted from 1)
        calls.append(1)
        if len(calls) == cut_at_step:
            raise KeyboardInterrupt
        return step(*args)

    monkeypatch.setattr(training_adapters, "imitation_step", cut)
    with pytest.raises(KeyboardInterrupt):
        _train_to_the_end(Trainer(run, data, tmp_path / "b", small_encoder, checkpoint_every=2))
    monkeypatch.setattr(training_adapters, "imitation_step", step)
    partial = tmp_path / "b" / "partial.safetensors"
    assert partial.exists()  # saved after step 4 of the epoch under way

    resumed = Trainer(run, data, tmp_path / "b", small_encoder, checkpoint_every=2)
    finished = (cut_at_step - 1) // 6  # epochs done before the cut
    assert resumed.resume_or_start() == (finished > 0)  # an epoch's checkpoint to go on from
    assert resumed.epoch == finished and resumed._resume_at[0] == 4
    # The cut epoch's losses hold the steps taken before the cut, as the straight run's do.
    assert _train_to_the_end(resumed) == straight_losses[finished:]
    for key, value in straight.policy.state_dict().items():
        assert torch.equal(value, resumed.policy.state_dict()[key]), key
    assert not partial.exists()  # removed once its epoch's checkpoint was written


def test_an_epoch_cut_short_of_another_run_is_refused_and_a_stale_one_ignored(
    data, small_encoder, tmp_path
):
    from cortexmt.policies.adapters.training_adapters import AdaptersTrainer as Trainer

    run, partial = config(steps_per_epoch=6), tmp_path / "partial.safetensors"
    with pytest.raises(ValueError, match="checkpoint_every must be >= 0 steps, got -1"):
        Trainer(run, data, tmp_path, small_encoder, checkpoint_every=-1)
    trainer = Trainer(run, data, tmp_path, small_encoder)
    trainer._save_partial(4, [1.0] * 4)
    with pytest.raises(TrainingError, match="other lr; use a new --workdir"):
        Trainer(config(steps_per_epoch=6, lr=1e-2), data, tmp_path, small_encoder).resume_or_start()
    with pytest.raises(TrainingError, match="other steps_per_epoch; use a new --workdir"):
        Trainer(config(steps_per_epoch=4), data, tmp_path, small_encoder).resume_or_start()
    kept = partial.read_bytes()
    trainer._save_partial(6, [1.0] * 6)  # more steps than the epoch has
    with pytest.raises(TrainingError, match="other steps per epoch than its 6 taken"):
        Trainer(run, data, tmp_path, small_encoder).resume_or_start()
    partial.write_bytes(b"not safetensors")
    with pytest.raises(TrainingError, match="unreadable run state"):
        Trainer(run, data, tmp_path, small_encoder).resume_or_start()
    trainer.train_epoch(progress=False)
    trainer.save()
    assert not partial.exists()
    partial.write_bytes(kept)  # as if a crash came between the epoch's save and the removal
    later = Trainer(run, data, tmp_path, small_encoder)
    assert later.resume_or_start() and later.epoch == 1 and later._resume_at is None


def test_training_cli_checks_checkpoint_every(capsys):
    from cortexmt.cli.train import main

    with pytest.raises(SystemExit):
        main(["--checkpoint-every", "-3"])
    assert "--checkpoint-every must be a number of steps >= 0, got -3" in capsys.readouterr().err


def test_run_keeps_the_best_validated_epoch_and_exports_a_model_card(
    data, small_encoder, tmp_path, monkeypatch
):
    import json

    from cortexmt.policies.adapters import training_adapters as training
    from cortexmt.policies.adapters.configuration_adapters import AdaptersTrainConfig
    from cortexmt.policies.imitation.training import export_checkpoint

    scores = {2: 40.0, 4: 55.0, 6: 50.0}  # validation of epochs 2, 4, 6: epoch 4 is best
    monkeypatch.setattr(
        training,
        "score_on_validation_seeds",
        lambda agent, checkpoint, tasks, episodes, out, observation, threads=None: {
            "tasks": {"t": {"mean": scores[int(out.stem[-3:])]}}
        },
    )
    workdir = tmp_path / "run"
    workdir.mkdir()
    (workdir / "command.txt").write_text("cortexmt-train --epochs 6\n")
    best = training.train_adapters(
        config(epochs=6), data, workdir, progress=False, encoder=small_encoder
    )
    assert best.read_bytes() == (workdir / "epoch004.safetensors").read_bytes()
    assert (workdir / "validation.png").stat().st_size > 0
    export = tmp_path / "shipped.safetensors"
    card = json.loads(
        export_checkpoint(best, export, workdir, AdaptersTrainConfig.selection).read_text()
    )
    assert card["selection"] == AdaptersTrainConfig.selection
    assert export.read_bytes() == best.read_bytes()
    assert card["kind"] == "agent" and card["model"] == "adapters"
    assert card["selected_epoch"] == 4 and card["command"] == "cortexmt-train --epochs 6"
    assert [float(r["val_tasks_avg"] or "nan") for r in card["epochs"]][1::2] == [40, 55, 50]
    assert all(float(r["peak_rss_gb"]) > 0 for r in card["epochs"])
    assert card["training_seconds"] == pytest.approx(
        sum(float(r["seconds"]) for r in card["epochs"]), abs=0.2
    )


def test_a_run_at_set_threads_validates_and_records_at_them(
    data, small_encoder, tmp_path, monkeypatch
):
    """``--threads``: a run sharing the machine validates at its threads, and its
    checkpoints say so (a default run's records stay as they were)."""
    import json

    from safetensors import safe_open

    from cortexmt.policies.adapters import training_adapters as training
    from cortexmt.policies.imitation.distributed import Runtime

    seen = []

    def validate(agent, checkpoint, tasks, episodes, out, observation, threads=None):
        seen.append(threads)
        return {"tasks": {"t": {"mean": 1.0}}}

    monkeypatch.setattr(training, "score_on_validation_seeds", validate)
    runtime = Runtime(threads=1)
    best = training.train_adapters(
        config(epochs=2), data, tmp_path / "run", False, small_encoder, runtime=runtime
    )
    assert seen == [1]
    with safe_open(str(best), "pt") as f:
        assert json.loads(f.metadata()["extra"])["runtime"]["threads"] == 1
    assert "threads" not in Runtime().record()


def test_starting_at_set_threads_sets_torch_and_the_processes_it_spawns(monkeypatch):
    from cortexmt.policies.imitation.distributed import start

    monkeypatch.setenv("OMP_NUM_THREADS", "2")  # both restored after the test
    monkeypatch.delenv("MKL_NUM_THREADS", raising=False)
    before = torch.get_num_threads()
    try:
        runtime = start("cpu", threads=1)
        assert torch.get_num_threads() == 1 and runtime.threads == 1
        assert os.environ["OMP_NUM_THREADS"] == "1"
    finally:
        torch.set_num_threads(before)


def test_a_validation_interrupted_by_a_crash_is_done_on_resume(
    data, small_encoder, tmp_path, monkeypatch
):
    from cortexmt.policies.adapters import training_adapters as training
    from cortexmt.policies.imitation.training import run_log

    calls = []

    def validate(agent, checkpoint, tasks, episodes, out, observation, threads=None):
        calls.append(out.name)
        if len(calls) == 1:
            raise KeyboardInterrupt  # the machine goes away mid-validation
        return {"tasks": {"t": {"mean": 10.0 * len(calls)}}}

    monkeypatch.setattr(training, "score_on_validation_seeds", validate)
    workdir = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        training.train_adapters(
            config(epochs=4), data, workdir, progress=False, encoder=small_encoder
        )
    assert [r["val_tasks_avg"] for r in run_log(workdir).rows()] == ["", ""]
    training.train_adapters(config(epochs=4), data, workdir, progress=False, encoder=small_encoder)
    rows = run_log(workdir).rows()
    assert calls == ["val-epoch002.json"] * 2 + ["val-epoch004.json"]
    assert [r["val_tasks_avg"] for r in rows] == ["", "20.0", "", "30.0"]
    assert float(rows[1]["loss"]) > 0  # the epoch's own record kept


def test_a_frozen_prefix_gives_the_same_actions_as_the_whole_network(data, small_encoder):
    from cortexmt.policies.adapters.configuration_adapters import AdaptersConfig
    from cortexmt.policies.adapters.modeling_adapters import AdaptersPolicy
    from cortexmt.policies.imitation.features import encode_prefix_once

    torch.manual_seed(0)
    model_config = AdaptersConfig(encoder="small-test", embedding_dim=8, adapted_blocks=1)
    policy = AdaptersPolicy(model_config, small_encoder).eval()
    assert policy.first_adapted == 1 and len(policy.middle) == 1
    for adapter in policy.middle:  # moved from the identity: the task changes the tokens
        torch.nn.init.normal_(adapter.net[-1].weight, std=0.1)
    index = np.array([0, 1, 2, 3, 20, 21, 22, 23])
    e = torch.randn(len(index), 8)
    prefix = encode_prefix_once(small_encoder, data.frames, 1, batch=7, progress=False)
    assert prefix.shape == (len(data.frames), 5, 32)  # CLS + 4 patches of 16 px at 32 px
    with torch.no_grad():
        whole = policy.act_on_samples(data, index, e)
        from_prefix = policy.act_on_samples(data, index, e, prefix=prefix)
        half = encode_prefix_once(small_encoder, data.frames, 1, "float16", progress=False)
        rounded = policy.act_on_samples(data, index, e, prefix=half)
    torch.testing.assert_close(from_prefix, whole, rtol=1e-5, atol=1e-5)
    assert half.dtype == torch.float16
    torch.testing.assert_close(rounded, whole, rtol=0, atol=5e-2)  # fp16 storage: close, not equal
    with pytest.raises(ValueError, match="adapted_blocks must be in 1..2"):
        AdaptersPolicy(AdaptersConfig(encoder="small-test", adapted_blocks=3), small_encoder)
    with pytest.raises(ValueError, match="this config has none"):
        AdaptersConfig(middle="none", adapted_blocks=1)


def test_a_frozen_prefix_run_warms_up_then_trains_the_last_blocks(
    data, small_encoder, tmp_path, monkeypatch
):
    from cortexmt.policies.adapters import configuration_adapters
    from cortexmt.policies.adapters.training_adapters import AdaptersTrainer

    monkeypatch.setitem(
        configuration_adapters.PRESETS, "c-middle-c-top-last1", {"adapted_blocks": 1}
    )
    run = config(preset="c-middle-c-top-last1", warmup_epochs=1, middle_lr=1e-2)
    trainer = AdaptersTrainer(run, data, tmp_path, small_encoder)
    assert [g["lr"] for g in trainer.optimizer.param_groups] == [run.lr, 1e-2]
    trainer.train_epoch(progress=False)
    assert trainer._prefix is None and all(a.is_identity for a in trainer.policy.middle)
    trainer.train_epoch(progress=False)
    assert trainer._cache is None and trainer._prefix.shape[1] == 5  # the warm-up cache freed
    assert not any(a.is_identity for a in trainer.policy.middle)
    trainer.save()
    resumed = AdaptersTrainer(run, data, tmp_path, small_encoder)
    assert resumed.resume() and resumed.epoch == 2
    for key, value in trainer.policy.trainable_state_dict().items():
        assert torch.equal(value, resumed.policy.trainable_state_dict()[key]), key


def test_cached_epochs_draw_iid_samples_and_encoded_ones_share_frames(
    data, small_encoder, tmp_path
):
    from cortexmt.policies.adapters.configuration_adapters import ENCODED_CHUNK
    from cortexmt.policies.adapters.training_adapters import AdaptersTrainer

    trainer = AdaptersTrainer(config(chunk=None), data, tmp_path, small_encoder)
    assert trainer.samplers[True].chunk == 1 and trainer.samplers[False].chunk == ENCODED_CHUNK
    assert len(trainer.samplers[True].starts) == len(data)  # every sample can start a run
    # A run begun with an explicit chunk keeps it when the rerun leaves it unset.
    begun = AdaptersTrainer(config(chunk=4, epochs=1), data, tmp_path / "old", small_encoder)
    begun.train_epoch(progress=False)
    begun.save()
    again = AdaptersTrainer(config(chunk=None), data, tmp_path / "old", small_encoder)
    assert again.resume() and again.config.chunk == 4
    assert again.samplers[True].chunk == again.samplers[False].chunk == 4


def test_row_d_starts_from_a_trained_row_b_with_identity_middle_adapters(
    data, small_encoder, tmp_path, monkeypatch
):
    from cortexmt.policies.adapters import configuration_adapters
    from cortexmt.policies.adapters.training_adapters import AdaptersTrainer as Trainer
    from cortexmt.policies.adapters.training_adapters import embedding_rows

    b = Trainer(config(preset="no-adapters"), data, tmp_path / "b", small_encoder)
    b.train_epoch(progress=False)
    last1 = {**configuration_adapters.PRESETS["c-middle-last2"], "adapted_blocks": 1}
    monkeypatch.setitem(configuration_adapters.PRESETS, "c-middle-last1", last1)
    d_config = config(preset="c-middle-last1", init_from=str(b.save()))
    d = Trainer(d_config, data, tmp_path / "d", small_encoder)
    assert not d.resume_or_start()
    index = np.arange(8)
    rows = torch.from_numpy(embedding_rows(TASKS)[data.task_positions[index]])
    b.policy.eval(), d.policy.eval()
    with torch.no_grad():  # the same function before (d) trains its adapters
        torch.testing.assert_close(
            d.policy.act_on_samples(data, index, d.policy.task_embedding(rows)),
            b.policy.act_on_samples(data, index, b.policy.task_embedding(rows)),
        )
    d.train_epoch(progress=False)
    assert not any(a.is_identity for a in d.policy.middle)
    f_config = config(preset="c-middle-c-top", init_from=str(b.save()))
    with pytest.raises(TrainingError, match="other middle, top"):  # no top adapter to take
        Trainer(f_config, data, tmp_path / "f", small_encoder).resume_or_start()


@pytest.mark.parametrize("freeze_norm", [False, True])
def test_freeze_norm_keeps_batchnorm_statistics_in_epochs_that_encode(
    data, small_encoder, tmp_path, freeze_norm
):
    from cortexmt.policies.adapters.training_adapters import AdaptersTrainer

    run = config(epochs=2, warmup_epochs=1, freeze_norm=freeze_norm)
    trainer = AdaptersTrainer(run, data, tmp_path, small_encoder)
    norm = trainer.policy.policy[0]
    trainer.train_epoch(progress=False)  # cached: statistics move either way
    warmed = norm.running_mean.clone(), norm.running_var.clone(), norm.weight.detach().clone()
    trainer.train_epoch(progress=False)  # encodes frames
    assert torch.equal(norm.running_mean, warmed[0]) is freeze_norm
    assert torch.equal(norm.running_var, warmed[1]) is freeze_norm
    assert not torch.equal(norm.weight, warmed[2])  # its scale and shift still learn
