"""Loading the paper's checkpoint layouts, on small checkpoints written here in those layouts."""

from __future__ import annotations

import pickle

import pytest
import torch
from safetensors.torch import save_file

from cortexmt.policies import encoders
from cortexmt.policies.encoders import (
    CheckpointError,
    EncoderSpec,
    Preprocessing,
    ViTConfig,
    build_vit,
    make_encoder,
)
from cortexmt.policies.encoders.checkpoints import load_strict, read_state_dict
from cortexmt.policies.encoders.mae import MAEConfig, MaskedAutoencoder

SMALL = ViTConfig(image_size=32, patch_size=16, width=32, depth=2, heads=2)


@pytest.fixture
def small_spec(monkeypatch):
    """A registered small encoder per checkpoint format (real layouts, tiny widths)."""

    def register(fmt, config=SMALL):
        spec = EncoderSpec(
            f"small-{fmt}", config, Preprocessing(None, config.image_size), fmt, None, "test"
        )
        monkeypatch.setitem(encoders.ENCODERS, spec.name, spec)
        return spec.name

    return register


def mae_layout(config=SMALL, seed=0) -> tuple[dict[str, torch.Tensor], MaskedAutoencoder]:
    """The whole MAE model's state in timm names, as VC-1 and MAE checkpoints hold it."""
    torch.manual_seed(seed)
    model = MaskedAutoencoder(MAEConfig(encoder=config, decoder_width=16, decoder_heads=2))
    state = {**model.encoder_state(), **model.decoder_state()}
    return state, model


def write_torch(path, state):
    torch.save({"model": state, "epoch": 3}, path)
    return path


def images(size=32):
    return torch.randn(2, 3, size, size, generator=torch.Generator().manual_seed(1))


@pytest.mark.parametrize("fmt", ["vc1", "mvp", "pvr"])
def test_paper_layouts_load_strictly_and_reproduce_the_network(tmp_path, small_spec, fmt):
    state, model = mae_layout()
    assert any(k.startswith("decoder") for k in state) and "mask_token" in state
    if fmt == "mvp":
        state = {**state, "head.weight": torch.zeros(10, 32), "head.bias": torch.zeros(10)}
    path = write_torch(tmp_path / f"{fmt}.pth", state)
    encoder = make_encoder(small_spec(fmt), weights=path)
    with torch.no_grad():
        expected = model.encoder.forward_features(images())
        got = encoder(images())
    torch.testing.assert_close(got.patches, expected[:, 1:])
    assert len(encoder.weights_sha256) == 64


def test_safetensors_encoder_file_loads(tmp_path, small_spec):
    state, model = mae_layout()
    save_file(model.encoder_state(), tmp_path / "enc.safetensors")
    encoder = make_encoder(small_spec("safetensors"), weights=tmp_path / "enc.safetensors")
    torch.testing.assert_close(encoder.vit.pos_embed, model.encoder.pos_embed)


def test_pos_embed_is_resampled_to_another_grid(tmp_path, small_spec):
    state, _ = mae_layout()
    path = write_torch(tmp_path / "vc1.pth", state)
    larger = ViTConfig(image_size=64, patch_size=16, width=32, depth=2, heads=2)
    encoder = make_encoder(small_spec("vc1", larger), weights=path)
    assert encoder.vit.pos_embed.shape == (1, 1 + 16, 32)
    torch.testing.assert_close(encoder.vit.pos_embed[:, 0], state["pos_embed"][:, 0])


def test_missing_key_is_named(tmp_path, small_spec):
    state, _ = mae_layout()
    del state["blocks.1.mlp.fc2.weight"]
    with pytest.raises(CheckpointError, match=r"missing key 'blocks.1.mlp.fc2.weight'"):
        make_encoder(small_spec("vc1"), weights=write_torch(tmp_path / "c.pth", state))


def test_unexpected_key_is_named(tmp_path, small_spec):
    state, _ = mae_layout()
    state["blocks.5.norm1.weight"] = torch.ones(32)
    with pytest.raises(CheckpointError, match=r"unexpected key 'blocks.5.norm1.weight'"):
        make_encoder(small_spec("vc1"), weights=write_torch(tmp_path / "c.pth", state))


def test_vc1_format_does_not_drop_a_classifier_head(tmp_path, small_spec):
    state, _ = mae_layout()
    state["head.weight"] = torch.zeros(10, 32)
    with pytest.raises(CheckpointError, match=r"unexpected key 'head.weight'"):
        make_encoder(small_spec("vc1"), weights=write_torch(tmp_path / "c.pth", state))


def test_shape_mismatch_is_named(tmp_path, small_spec):
    state, _ = mae_layout()
    state["blocks.0.attn.qkv.weight"] = torch.zeros(96, 16)
    with pytest.raises(CheckpointError, match=r"'blocks.0.attn.qkv.weight' has shape \(96, 16\)"):
        make_encoder(small_spec("vc1"), weights=write_torch(tmp_path / "c.pth", state))


def test_width_mismatch_of_positions_is_named(tmp_path):
    state, _ = mae_layout()
    state["pos_embed"] = torch.zeros(1, 5, 16)
    with pytest.raises(CheckpointError, match="pos_embed"):
        load_strict(build_vit(SMALL), state, "ckpt")


@pytest.mark.parametrize("fmt", ["vc1", "safetensors"])
def test_truncated_file_is_a_clear_error_naming_it(tmp_path, small_spec, fmt):
    state, model = mae_layout()
    path = tmp_path / "truncated.bin"
    if fmt == "vc1":
        write_torch(path, state)
    else:
        save_file(model.encoder_state(), path)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(CheckpointError, match="truncated.bin: not a readable"):
        make_encoder(small_spec(fmt), weights=path)


def test_a_file_without_the_model_key_says_what_it_found(tmp_path, small_spec):
    state, _ = mae_layout()
    torch.save({"state_dict": state}, tmp_path / "c.pth")
    with pytest.raises(CheckpointError, match=r'expected a dict with key "model", found'):
        make_encoder(small_spec("vc1"), weights=tmp_path / "c.pth")


class Payload:
    def __reduce__(self):
        return (print, ("this must never run",))


def test_checkpoints_are_never_executed(tmp_path, small_spec, capsys):
    path = tmp_path / "evil.pth"
    with open(path, "wb") as stream:
        pickle.dump({"model": Payload()}, stream, protocol=2)
    with pytest.raises(CheckpointError, match="weights_only"):
        make_encoder(small_spec("vc1"), weights=path)
    assert "this must never run" not in capsys.readouterr().out


def test_missing_file_and_unknown_format(tmp_path):
    with pytest.raises(CheckpointError, match="no such checkpoint file"):
        read_state_dict(tmp_path / "absent.pth", "vc1")
    with pytest.raises(ValueError, match="format must be one of"):
        read_state_dict(tmp_path / "absent.pth", "onnx")
