"""MAE pretraining of the cpu-scale encoder: the model, resume, and the probe's R²."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cortexmt.policies.encoders import Preprocessing, ViTConfig, build_vit
from cortexmt.policies.encoders.evaluate import probe_r2
from cortexmt.policies.encoders.mae import MAEConfig, MaskedAutoencoder, sincos_positions
from cortexmt.policies.encoders.pretrain import (
    HELD_OUT_DEMOS,
    PretrainConfig,
    Trainer,
    learning_rate,
    read_log,
    shift_images,
    split_demos,
    train,
)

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
    return Trainer(TINY, config, tmp_path, Preprocessing(resize=None, crop=32))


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
    assert [row["step"] for row in read_log(tmp_path / "resumed" / "log.csv")] == [6]


def test_resume_refuses_another_configuration(tmp_path):
    run = trainer(tmp_path)
    run.train_step(pool())
    run.save()
    other = Trainer(
        TINY, PretrainConfig(steps=99, batch_size=8), tmp_path, Preprocessing(resize=None, crop=32)
    )
    with pytest.raises(SystemExit, match="another configuration"):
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


def test_probe_r2_separates_signal_from_noise():
    generator = torch.Generator().manual_seed(0)
    x = torch.randn(1200, 8, generator=generator)
    weights = torch.randn(8, 4, generator=generator)
    mask = torch.tensor([1.0, 1.0, 1.0, 0.0]).expand(1200, 4)
    task = torch.zeros(1200, dtype=torch.long)
    signal = torch.tanh(x @ weights)
    noise = torch.randn(1200, 4, generator=generator)
    fit = probe_r2(
        x[:1000],
        signal[:1000],
        mask[:1000],
        x[1000:],
        signal[1000:],
        mask[1000:],
        task[1000:],
        epochs=60,
    )
    chance = probe_r2(
        x[:1000],
        noise[:1000],
        mask[:1000],
        x[1000:],
        noise[1000:],
        mask[1000:],
        task[1000:],
        epochs=60,
    )
    assert fit[0] > 0.9
    assert chance[0] < 0.1


def test_frame_pool_takes_pretraining_demos_and_noisy_rollouts_once(monkeypatch, tmp_path):
    import cortexmt.datasets as datasets
    from cortexmt.policies.encoders import pretrain

    def episode(value, steps=6):
        return {"frames": np.full((steps + 1, 4, 4, 3), value, np.uint8), "seed": np.asarray(0)}

    demos = [episode(v) for v in range(HELD_OUT_DEMOS + 2)]
    calls = []

    def fake_record(spec, seed, image_size, action_noise=0.0):
        calls.append((spec.name, seed, action_noise))
        return episode(200)

    monkeypatch.setattr(datasets, "load_episodes", lambda task, size, home=None: demos)
    monkeypatch.setattr(datasets, "record_episode", fake_record)
    frames = pretrain.task_frames("metaworld-hammer", 4, tmp_path)
    stride = pretrain.FRAME_STRIDE
    per_episode = len(range(0, 7, stride))
    assert len(frames) == (2 + pretrain.NOISY_ROLLOUTS) * per_episode
    assert set(np.unique(frames)) == {0, 1, 200}  # held-out demos (2..) never enter the pool
    assert all(
        noise == pretrain.ACTION_NOISE and seed >= pretrain.NOISY_FIRST_SEED
        for _, seed, noise in calls
    )
    again = pretrain.task_frames("metaworld-hammer", 4, tmp_path)
    assert len(calls) == pretrain.NOISY_ROLLOUTS and np.array_equal(frames, again)
