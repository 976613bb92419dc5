"""MAE pretraining of the cpu-scale encoder: the model, resume, and the probe's R²."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from cortexmt.policies.encoders import Preprocessing, ViTConfig, build_vit
from cortexmt.policies.encoders.mae import MAEConfig, MaskedAutoencoder, sincos_positions
from cortexmt.policies.encoders.pretrain import (
    HELD_OUT_DEMOS,
    MAETrainer,
    PretrainConfig,
    PretrainingError,
    learning_rate,
    read_losses,
    shift_images,
    split_demos,
    train,
)
from cortexmt.policies.encoders.probe import ProbeSet, probe_r2, summarise_probe

TINY = MAEConfig(
    encoder=ViTConfig(image_size=32, patch_size=8, width=32, depth=2, heads=2),
    decoder_width=16,
    decoder_depth=1,
    decoder_heads=2,
)


def pool(n=64, seed=0):
    rng = np.random.default_rng(seed)
    # Smooth frames with structure a model can learn: colour ramps with a random offset.
    ramp = np.linspace(0, 200, 32, dtype=np.float32)
    frames = ramp[None, :, None, None] + rng.uniform(0, 55, (n, 1, 1, 3))
    return np.broadcast_to(frames, (n, 32, 32, 3)).astype(np.uint8).copy()


def trainer(tmp_path, steps=6, lr=3e-4):
    config = PretrainConfig(steps=steps, batch_size=8, lr=lr, warmup_steps=2, shift=2)
    return MAETrainer(TINY, config, tmp_path, Preprocessing(resize=None, crop=32))


def test_patchify_round_trips_and_masks_hide_three_quarters():
    model = MaskedAutoencoder(TINY)
    images = torch.randn(3, 3, 32, 32)
    assert model.patchify(images).shape == (3, 16, 8 * 8 * 3)
    torch.testing.assert_close(model.unpatchify(model.patchify(images)), images)
    masks = model.random_masks(5, torch.Generator().manual_seed(0))
    assert masks.sum(dim=1).tolist() == [12] * 5


def test_encoder_state_is_exactly_a_timm_vit():
    model = MaskedAutoencoder(TINY)
    assert set(model.encoder_state()) == set(build_vit(TINY.encoder).state_dict())
    assert all(k.startswith(("decoder", "mask_token")) for k in model.decoder_state())


def test_positions_are_fixed_sincos():
    model = MaskedAutoencoder(TINY)
    assert not model.encoder.pos_embed.requires_grad
    torch.testing.assert_close(model.encoder.pos_embed, sincos_positions(32, 4))


def test_training_lowers_the_masked_patch_loss(tmp_path):
    run = trainer(tmp_path, steps=60, lr=2e-3)
    frames = pool()
    first = np.mean([run.train_step(frames) for _ in range(5)])
    while run.step < 60:
        last = run.train_step(frames)
    assert last < 0.5 * first


def test_resume_ends_where_an_uninterrupted_run_ends(tmp_path):
    frames = pool()
    straight = trainer(tmp_path / "straight")
    train(straight, frames, checkpoint_every=2, progress=False)
    interrupted = trainer(tmp_path / "resumed")
    for _ in range(4):
        interrupted.train_step(frames)
        if interrupted.step % 2 == 0:
            interrupted.save()
    resumed = trainer(tmp_path / "resumed")
    assert resumed.resume() and resumed.step == 4
    train(resumed, frames, checkpoint_every=2, progress=False)
    for key, value in straight.model.state_dict().items():
        torch.testing.assert_close(value, resumed.model.state_dict()[key], rtol=0, atol=0)
    assert [row["step"] for row in read_losses(tmp_path / "resumed" / "log.csv")] == [6]


def test_resume_refuses_another_configuration(tmp_path):
    run = trainer(tmp_path)
    run.train_step(pool())
    run.save()
    other = MAETrainer(
        TINY, PretrainConfig(steps=99, batch_size=8), tmp_path, Preprocessing(resize=None, crop=32)
    )
    with pytest.raises(PretrainingError, match="another configuration"):
        other.resume()


def test_learning_rate_warms_up_then_decays():
    config = PretrainConfig(steps=100, lr=1.0, warmup_steps=10)
    assert learning_rate(config, 0) == pytest.approx(0.1)
    assert learning_rate(config, 9) == pytest.approx(1.0)
    assert learning_rate(config, 100) == pytest.approx(0.0)


def test_shift_moves_images_by_at_most_the_shift():
    images = torch.zeros(4, 3, 16, 16)
    images[:, :, 8, 8] = 1.0
    moved = shift_images(images, 2, torch.Generator().manual_seed(0))
    for image in moved:
        y, x = (image[0] == 1).nonzero()[0].tolist()
        assert abs(y - 8) <= 2 and abs(x - 8) <= 2


def test_pretraining_refuses_unseen_tasks():
    with pytest.raises(ValueError, match="known tasks only"):
        split_demos("metaworld-door-open", 96)


def test_held_out_demos_are_the_last_of_the_dataset(monkeypatch):
    import cortexmt.datasets as datasets

    episodes = [{"seed": np.asarray(s)} for s in range(HELD_OUT_DEMOS + 3)]
    monkeypatch.setattr(datasets, "load_episodes", lambda task, size, home=None: episodes)
    train_part, held_out = split_demos("metaworld-assembly", 96)
    assert [int(e["seed"]) for e in held_out] == list(range(3, HELD_OUT_DEMOS + 3))
    assert len(train_part) == 3


def probe_set(x, y, valid_dims=3):
    mask = torch.zeros(y.shape[1])
    mask[:valid_dims] = 1.0
    return ProbeSet(x, y, mask.expand(len(x), -1), torch.zeros(len(x), dtype=torch.long))


def linear_data(n, seed=0, noise=0.0, dims=8):
    generator = torch.Generator().manual_seed(seed)
    x = torch.randn(n, dims, generator=generator)
    weights = torch.randn(dims, 4, generator=torch.Generator().manual_seed(99))
    y = torch.tanh(x @ weights) + noise * torch.randn(n, 4, generator=generator)
    return x, y


def test_probe_r2_separates_signal_from_noise():
    signal = [probe_set(*linear_data(n, seed)) for n, seed in ((1000, 0), (200, 1), (200, 2))]
    fit, epoch = probe_r2(*signal, epochs=30)
    assert fit[0] > 0.9 and 1 <= epoch <= 30
    generator = torch.Generator().manual_seed(3)
    noise = [
        probe_set(s.features, torch.randn(s.actions.shape, generator=generator)) for s in signal
    ]
    chance, _ = probe_r2(*noise, epochs=30)
    assert chance[0] < 0.1


def test_probe_keeps_the_epoch_that_scores_best_on_selection():
    # 40 noisy samples in 64 dims: the probe overfits as epochs go on.
    fit = probe_set(*linear_data(40, 0, noise=1.0, dims=64))
    select = probe_set(*linear_data(400, 1, dims=64))
    scores = {epochs: probe_r2(fit, select, select, epochs=epochs) for epochs in (1, 3, 40)}
    (late, best_epoch), (first, _) = scores[40], scores[1]
    assert best_epoch < 40  # a probe run to the end would have scored lower
    assert late[0] >= max(first[0], scores[3][0][0])  # the same run's best, over more epochs


def test_probe_summary_pairs_the_encoders_seed_by_seed():
    pretrained = {
        "per_seed": [{"a": 0.5, "b": 0.3}, {"a": 0.7, "b": 0.1}],  # a floor at 0 changes nothing
        "selected_epochs": [3, 4],
    }
    random_init = {
        "per_seed": [{"a": 0.4, "b": 0.2}, {"a": -0.9, "b": 0.3}],
        "selected_epochs": [2, 2],
    }
    summary = summarise_probe(pretrained, random_init)
    assert summary["pretrained"]["per_seed_mean"] == [0.4, 0.4]
    assert summary["random_init"]["mean"] == pytest.approx(0.0)  # seeds 0.3 and -0.3
    assert summary["difference"]["mean"] == pytest.approx(0.4)
    assert summary["difference"]["se"] == pytest.approx(0.3)  # (0.1, 0.7): sd 0.424 / sqrt 2
    assert summary["random_init"]["floored"]["mean"] == pytest.approx(0.225)  # 0.3 and 0.15
    assert summary["difference"]["floored"]["mean"] == pytest.approx(0.175)
    assert summary["pretrained"]["per_task"] == {"a": 0.6, "b": 0.2}
    assert (summary["difference"]["tasks_higher"], summary["difference"]["tasks"]) == (1, 2)


def tiny_spec(name: str, weights: str, steps: int | None = None):
    from cortexmt.policies.encoders import EncoderSpec

    return EncoderSpec(
        name, TINY.encoder, Preprocessing(None, 32), "safetensors", weights, "test", steps
    )


def test_export_writes_the_files_the_spec_names(tmp_path):
    from safetensors import safe_open

    from cortexmt.policies.encoders.pretrain import export

    run = trainer(tmp_path / "work", steps=2)
    train(run, pool(), checkpoint_every=1, progress=False)
    spec = tiny_spec("tiny-longer", "tiny-v2.safetensors", steps=2)
    path = export(run, 64, tmp_path, "cortexmt-pretrain --steps 2", spec)
    assert path == tmp_path / "tiny-v2.safetensors"
    with safe_open(path, "pt") as weights:
        assert weights.metadata()["encoder"] == "tiny-longer"
        assert set(weights.keys()) == set(build_vit(TINY.encoder).state_dict())
    card = json.loads((tmp_path / "tiny-v2.json").read_text())
    assert (card["kind"], card["name"]) == ("encoder", "tiny-v2.safetensors")
    assert (card["encoder"], card["steps"]) == ("tiny-longer", 2)
    assert (tmp_path / "tiny-v2-decoder.safetensors").exists()


def test_pretrain_refuses_to_export_a_run_of_another_length_than_registered(capsys, tmp_path):
    from cortexmt.cli.pretrain import main
    from cortexmt.policies.encoders import get_encoder_spec

    assert get_encoder_spec("mae-tiny-cortexmt-10k").pretraining_steps == 10000
    argv = ["--encoder", "mae-tiny-cortexmt-10k", "--workdir", str(tmp_path), "--export"]
    with pytest.raises(SystemExit):
        main([*argv, str(tmp_path / "out"), "--steps", "3000"])
    assert "registered as 10000 steps" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # refused before any frame was gathered


def test_frame_pool_takes_pretraining_demos_and_noisy_rollouts_once(monkeypatch, tmp_path):
    import cortexmt.collection as collection
    import cortexmt.datasets as datasets
    from cortexmt.policies.encoders import pretrain

    def episode(value, steps=6):
        return {"frames": np.full((steps + 1, 4, 4, 3), value, np.uint8), "seed": np.asarray(0)}

    demos = [episode(v) for v in range(HELD_OUT_DEMOS + 2)]
    calls = []

    def fake_record(spec, seed, image_size, make_expert, action_noise=0.0):
        calls.append((spec.name, seed, action_noise))
        return episode(200)

    monkeypatch.setattr(datasets, "load_episodes", lambda task, size, home=None: demos)
    monkeypatch.setattr(collection, "record_episode", fake_record)
    frames = pretrain.task_frames("metaworld-hammer", 8, tmp_path)
    stride = pretrain.FRAME_STRIDE
    per_episode = len(range(0, 7, stride))
    assert len(frames) == (2 + pretrain.NOISY_ROLLOUTS) * per_episode
    assert set(np.unique(frames)) == {0, 1, 200}  # held-out demos (2..) never enter the pool
    assert all(
        noise == pretrain.ACTION_NOISE and seed >= pretrain.NOISY_FIRST_SEED
        for _, seed, noise in calls
    )
    again = pretrain.task_frames("metaworld-hammer", 8, tmp_path)
    assert len(calls) == pretrain.NOISY_ROLLOUTS and np.array_equal(frames, again)


def test_evaluate_encoder_reports_reconstruction_and_a_paired_probe(monkeypatch, tmp_path):
    """The whole command on a tiny shipped-style encoder and two fake tasks; then the same
    run's pretraining checkpoint, which must measure exactly as its exported files do."""
    from safetensors.torch import save_file

    from cortexmt.cli import evaluate_encoder as module
    from cortexmt.policies import encoders
    from cortexmt.policies.encoders import probe as probe_module

    spec = tiny_spec("tiny-shipped", "tiny-shipped.safetensors")
    monkeypatch.setitem(encoders.ENCODERS, spec.name, spec)
    run = trainer(tmp_path / "work", steps=2)
    train(run, pool(), checkpoint_every=1, progress=False)
    save_file(run.model.encoder_state(), tmp_path / "tiny-shipped.safetensors")
    save_file(run.model.decoder_state(), tmp_path / "tiny-shipped-decoder.safetensors")
    monkeypatch.setattr(probe_module, "MAEConfig", lambda encoder: TINY)
    rng = np.random.default_rng(0)

    def part(n):
        return pool(n, int(rng.integers(99))), rng.uniform(-1, 1, (n, 30)).astype(np.float32)

    tasks = ("dmc-reacher-easy", "metaworld-hammer")
    data = {task: {"fit": part(40), "select": part(12), "test": part(12)} for task in tasks}
    monkeypatch.setattr(probe_module, "gather", lambda image_size: data)
    out = tmp_path / "eval.json"
    argv = ["--encoder", "tiny-shipped", "--weights-dir", str(tmp_path), "--out", str(out)]
    assert module.main([*argv, "--pictures", str(tmp_path / "pictures"), "--probe-seeds", "2"]) == 0
    report = json.loads(out.read_text())
    assert report["encoder"] == "tiny-shipped"
    shipped = tmp_path / "tiny-shipped.safetensors"
    assert report["weights"]["sha256"] == encoders.file_sha256(shipped)
    assert set(report["reconstruction"]) == {"adroit", "dmc", "metaworld", "all"} - {"adroit"}
    assert report["reconstruction"]["dmc"]["frames"] == 12
    assert set(report["probe_r2"]) == {"protocol", "patches", "cls"}
    probe = report["probe_r2"]["patches"]
    assert len(probe["pretrained"]["per_seed_mean"]) == 2
    assert set(probe["random_init"]["per_task"]) == set(tasks)
    assert probe["difference"]["mean"] == pytest.approx(
        probe["pretrained"]["mean"] - probe["random_init"]["mean"], abs=1e-3
    )
    assert sorted(p.name for p in (tmp_path / "pictures").iterdir()) == [
        "reconstruction-dmc.png",
        "reconstruction-metaworld.png",
    ]
    with pytest.raises(SystemExit):
        module.main([*argv, "--probe-seeds", "1"])

    state = ["--encoder", "tiny-shipped", "--pretraining-state", str(run.checkpoint_path)]
    with pytest.raises(SystemExit):  # without --out it would replace the shipped report
        module.main(state)
    from_state = tmp_path / "from-state.json"
    assert module.main([*state, "--out", str(from_state), "--probe-seeds", "2"]) == 0
    checkpoint = json.loads(from_state.read_text())
    assert checkpoint["weights"]["step"] == 2
    assert (tmp_path / "from-state-pictures" / "reconstruction-dmc.png").exists()
    for part in ("reconstruction", "probe_r2"):
        assert checkpoint[part] == report[part]


def test_evaluate_encoder_names_what_is_wrong_with_a_pretraining_state(capsys, tmp_path):
    from cortexmt.cli.evaluate_encoder import main

    run = trainer(tmp_path / "work", steps=1)
    run.save()  # the tiny architecture, not the shipped encoder's
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(run.checkpoint_path.read_bytes()[:1000])
    torch.save({"weights": 1}, tmp_path / "other.pt")
    expected = {
        run.checkpoint_path: "does not hold mae-tiny-cortexmt's architecture",
        truncated: "is not a readable torch file",
        tmp_path / "other.pt": "expected a cortexmt-pretrain state.pt",
        tmp_path / "missing.pt": "no file at",
    }
    for path, message in expected.items():
        argv = ["--pretraining-state", str(path), "--out", str(tmp_path / "eval.json")]
        with pytest.raises(SystemExit):
            main(argv)
        assert message in capsys.readouterr().err
    assert not (tmp_path / "eval.json").exists()
