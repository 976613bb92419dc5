"""The frozen ViT: what adapters see of it, that it stays frozen, and its preprocessing."""

from __future__ import annotations

import pytest
import torch

from cortexmt.policies.encoders import (
    ENCODERS,
    CheckpointError,
    Preprocessing,
    ViTConfig,
    get_encoder_spec,
    make_encoder,
    register_encoder,
    shipped_encoders,
)
from cortexmt.policies.encoders.checkpoints import file_sha256


def frames(n=2, size=96, seed=0):
    generator = torch.Generator().manual_seed(seed)
    return torch.randint(0, 256, (n, size, size, 3), dtype=torch.uint8, generator=generator)


@pytest.fixture(scope="module")
def encoder():
    return make_encoder("mae-tiny-cortexmt", pretrained=False)


def test_outputs_patch_tokens_without_cls_and_the_cls_token(encoder):
    out = encoder.encode_frames(frames())
    assert out.cls.shape == (2, 192)
    assert out.patches.shape == (2, 36, 192)
    reference = encoder.vit.forward_features(encoder.preprocessing(frames()))
    torch.testing.assert_close(out.cls, reference[:, 0])
    torch.testing.assert_close(out.patches, reference[:, 1:])


def test_after_block_sees_every_block_and_feeds_the_next(encoder):
    seen = []

    def zero_after_last(index, tokens):
        seen.append((index, tuple(tokens.shape)))
        return torch.zeros_like(tokens) if index == encoder.config.depth - 1 else tokens

    out = encoder(encoder.preprocessing(frames()), after_block=zero_after_last)
    assert seen == [(i, (2, 37, 192)) for i in range(12)]
    # LayerNorm of an all-zero token is its bias: the replacement reached the output.
    torch.testing.assert_close(out.patches[0, 0], encoder.vit.norm.bias)


def test_stays_frozen_but_passes_gradients_to_inserted_modules(encoder):
    adapter = torch.nn.Linear(192, 192)
    before = {k: v.clone() for k, v in encoder.state_dict().items()}
    encoder.train()
    assert not encoder.vit.training
    assert not any(p.requires_grad for p in encoder.parameters())
    optimiser = torch.optim.SGD(list(adapter.parameters()) + list(encoder.parameters()), lr=1.0)
    out = encoder(encoder.preprocessing(frames()), after_block=lambda i, s: s + adapter(s))
    out.patches.sum().backward()
    optimiser.step()
    assert adapter.weight.grad is not None and adapter.weight.grad.abs().sum() > 0
    assert all(p.grad is None for p in encoder.parameters())
    for key, value in encoder.state_dict().items():
        assert torch.equal(value, before[key]), key


def test_reference_names_the_weights_not_carries_them(encoder):
    assert encoder.reference == {"name": "mae-tiny-cortexmt", "weights_sha256": None}


def test_vc1_preprocessing_resizes_256_and_crops_224():
    processed = get_encoder_spec("vc1-vitb").preprocessing(frames(1, 300))
    assert processed.shape == (1, 3, 224, 224)
    white = get_encoder_spec("vc1-vitb").preprocessing(
        torch.full((1, 256, 320, 3), 255, dtype=torch.uint8)
    )
    expected = (1 - torch.tensor([0.485, 0.456, 0.406])) / torch.tensor([0.229, 0.224, 0.225])
    torch.testing.assert_close(white[0, :, 100, 100], expected)


def test_frames_already_at_the_crop_size_are_only_normalised():
    preprocessing = Preprocessing(resize=256, crop=224, mean=(0, 0, 0), std=(1, 1, 1))
    batch = frames(1, 224)
    torch.testing.assert_close(preprocessing(batch), batch.permute(0, 3, 1, 2).float() / 255)


@pytest.mark.parametrize(
    "bad", [torch.zeros(2, 96, 96, 3), torch.zeros(2, 3, 96, 96, dtype=torch.uint8)]
)
def test_preprocessing_rejects_wrong_frames_saying_what_came(bad):
    with pytest.raises(ValueError, match=r"expected uint8 frames of shape \(N, H, W, 3\)"):
        get_encoder_spec("mae-tiny-cortexmt").preprocessing(bad)


def test_registry_lists_the_paper_backbones_and_rejects_duplicates():
    assert {"vc1-vitb", "mvp-vitb", "pvr-vitb", "mae-tiny-cortexmt"} <= set(ENCODERS)
    with pytest.raises(ValueError, match="already registered"):
        register_encoder(ENCODERS["vc1-vitb"])
    with pytest.raises(KeyError, match="unknown encoder 'vc2'"):
        make_encoder("vc2")


@pytest.mark.parametrize("name", shipped_encoders())
def test_every_shipped_encoder_loads_its_committed_weights(name):
    encoder = make_encoder(name)  # a strict load: a missing file or key fails here
    assert encoder.reference == {
        "name": name,
        "weights_sha256": file_sha256(get_encoder_spec(name).default_weights),
    }


def test_paper_checkpoints_must_be_supplied():
    with pytest.raises(CheckpointError, match="pass weights=PATH"):
        make_encoder("vc1-vitb")


def test_paper_scale_encoder_builds_and_runs_at_224():
    vc1 = make_encoder("vc1-vitb", pretrained=False)
    assert sum(p.numel() for p in vc1.parameters()) == pytest.approx(85.8e6, rel=0.01)
    with torch.no_grad():
        out = vc1.encode_frames(frames(1, 256))
    assert out.patches.shape == (1, 196, 768)


def test_random_initialisation_depends_on_the_seed_only():
    a, b = (make_encoder("mae-tiny-cortexmt", pretrained=False, seed=s) for s in (0, 0))
    c = make_encoder("mae-tiny-cortexmt", pretrained=False, seed=1)
    assert torch.equal(a.vit.blocks[0].attn.qkv.weight, b.vit.blocks[0].attn.qkv.weight)
    assert not torch.equal(a.vit.blocks[0].attn.qkv.weight, c.vit.blocks[0].attn.qkv.weight)


def test_config_rejects_patches_that_do_not_tile_the_image():
    with pytest.raises(ValueError, match="multiple of patch_size"):
        ViTConfig(image_size=100, patch_size=16)


def test_torch_models_run_after_software_rendering():
    """A DMC frame rendered with osmesa, then a timm forward: the triton/LLVM clash segfaulted."""
    import subprocess
    import sys

    script = (
        "import cortexmt, gymnasium as gym, torch\n"
        "env = gym.make('CortexMT/dmc-reacher-easy-v0', image_size=32); env.reset(seed=0)\n"
        "import torch._dynamo\n"
        "from cortexmt.policies.encoders import make_encoder\n"
        "e = make_encoder('mae-tiny-cortexmt', pretrained=False)\n"
        "print(e.encode_frames(torch.zeros(1, 96, 96, 3, dtype=torch.uint8)).cls.shape)\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "torch.Size([1, 192])" in done.stdout
