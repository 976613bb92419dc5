"""The adapter policy's architecture: presets, conditioning, masking, the frozen encoder."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from cortexmt.policies.adapters.configuration_adapters import (
    ADAPTED_BLOCK_COUNTS,
    PAPER_SCALE,
    PRESETS,
    AdaptersConfig,
    preset,
)
from cortexmt.policies.adapters.modeling_adapters import AdaptersPolicy
from cortexmt.policies.encoders import make_encoder
from cortexmt.policies.imitation.objective import masked_mse


@pytest.fixture(scope="module")
def encoder():
    return make_encoder("mae-tiny-cortexmt", pretrained=False)


def batch(n=4, size=96, seed=0):
    generator = torch.Generator().manual_seed(seed)
    frames = torch.randint(0, 256, (n, 3, size, size, 3), dtype=torch.uint8, generator=generator)
    return frames, torch.randn(n, 30, generator=generator)


def policy(name, encoder, **overrides):
    torch.manual_seed(0)
    return AdaptersPolicy(preset(name, embedding_dim=16, **overrides), encoder).eval()


@pytest.mark.parametrize("name", list(PRESETS))
def test_every_preset_maps_a_batch_to_30_actions(name, encoder):
    model = policy(name, encoder)
    frames, proprio = batch()
    actions = model(frames, proprio, model.task_embedding(torch.tensor([0, 1, 2, 11])))
    assert actions.shape == (4, 30) and torch.isfinite(actions).all()


@pytest.mark.parametrize("k", ADAPTED_BLOCK_COUNTS)
def test_every_preset_with_middle_adapters_has_last_k_variants_and_no_other_does(k):
    for name in [n for n in PRESETS if not n.rsplit("-", 1)[-1].startswith("last")]:
        base = preset(name)
        if base.middle == "none":
            assert f"{name}-last{k}" not in PRESETS
        else:
            assert preset(f"{name}-last{k}") == dataclasses.replace(base, adapted_blocks=k)


def outputs_with_two_embeddings(model):
    frames, proprio = batch()
    reps = []
    for task in (0, 5):
        e = model.task_embedding(torch.full((4,), task))
        images = model.encoder.preprocessing(frames[:, -1])
        reps.append(model.represent(images, e))
    return reps


# Random middle adapters: zero-initialised ones are the identity and read nothing yet.
def test_non_conditioned_adapters_ignore_the_embedding(encoder):
    model = policy("c-middle-nc-top", encoder, middle="nc", zero_init_middle=False)
    first, second = outputs_with_two_embeddings(model)
    torch.testing.assert_close(first, second)


@pytest.mark.parametrize("name", ["c-middle", "c-top-only", "c-middle-c-top"])
def test_conditioned_adapters_read_the_embedding(name, encoder):
    first, second = outputs_with_two_embeddings(policy(name, encoder, zero_init_middle=False))
    assert (first - second).abs().max() > 1e-4


def test_zero_initialised_middle_adapters_start_as_the_identity(encoder):
    model = policy("c-middle-c-top", encoder)
    assert all(adapter.is_identity for adapter in model.middle)
    images = model.encoder.preprocessing(batch()[0][:, -1])
    e = model.task_embedding(torch.full((4,), 3))
    with torch.no_grad():
        torch.testing.assert_close(model.encode(images, e).patches, model.encoder(images).patches)
    random = policy("c-middle-c-top", encoder, zero_init_middle=False)
    assert not any(adapter.is_identity for adapter in random.middle)


def test_policy_without_e_sees_the_task_through_the_adapters_only(encoder):
    model = policy("policy-without-e", encoder)
    assert model.policy[0].num_features == 3 * 192 + 30


def test_masked_loss_ignores_padding_dimensions():
    predicted, target = torch.zeros(2, 30), torch.zeros(2, 30)
    mask = torch.zeros(2, 30)
    mask[:, :4] = 1
    target[:, 4:] = 100.0  # garbage where the task has no action
    assert masked_mse(predicted, target, mask) == 0
    target[:, 0] = 2.0
    assert masked_mse(predicted, target, mask) == pytest.approx(4 * 2 / 8)


def test_a_training_step_changes_everything_but_the_encoder(encoder):
    model = policy("c-middle-c-top", encoder).train()
    frozen = {k: v.clone() for k, v in model.encoder.state_dict().items()}
    trainable = {k: v.clone() for k, v in model.trainable_state_dict().items()}
    optimiser = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=1e-3)
    frames, proprio = batch()
    e = model.task_embedding(torch.tensor([0, 1, 2, 3]))
    loss = masked_mse(model(frames, proprio, e), torch.ones(4, 30), torch.ones(4, 30))
    loss.backward()
    optimiser.step()
    for key, value in model.encoder.state_dict().items():
        assert torch.equal(value, frozen[key]), key
    changed = [
        k for k, v in model.trainable_state_dict().items() if not torch.equal(v, trainable[k])
    ]
    assert any(k.startswith("middle.") for k in changed)
    assert any(k.startswith("top.") for k in changed)
    assert "task_embedding.weight" in changed
    assert not any(k.startswith("encoder.") for k in model.trainable_state_dict())


def test_paper_preset_builds_and_takes_a_training_step_on_two_samples():
    config = AdaptersConfig(**PAPER_SCALE)
    vc1 = make_encoder(config.encoder, pretrained=False)
    model = AdaptersPolicy(config, vc1).train()
    optimiser = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=1e-5)
    frames, proprio = batch(2, 224)
    e = model.task_embedding(torch.tensor([0, 7]))
    assert e.shape == (2, 1024)
    loss = masked_mse(model(frames, proprio, e), torch.zeros(2, 30), torch.ones(2, 30))
    loss.backward()
    optimiser.step()
    assert torch.isfinite(loss)


def test_config_rejects_unknown_values_saying_what_is_allowed():
    with pytest.raises(ValueError, match=r"middle must be one of \('none', 'nc', 'c'\)"):
        AdaptersConfig(middle="yes")
    with pytest.raises(KeyError, match="unknown preset"):
        preset("g")
    with pytest.raises(ValueError, match="unknown adapters config fields"):
        AdaptersConfig.from_dict({"middel": "c"})
    config = preset("cls")
    assert AdaptersConfig.from_dict(config.to_dict()) == config
