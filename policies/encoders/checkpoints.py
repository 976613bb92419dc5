"""Reading encoder weights: the paper's checkpoints and CortexMT's own safetensors.

Every format ends as a state dict in timm's key names, checked strictly against the network:
a missing key, an unexpected key or a shape mismatch is an error naming the key, never a
partially initialised encoder.

Formats (all ViT-B/16 with a CLS token, fused ``qkv`` with bias, final ``norm``):

``vc1``   VC-1 (eai-vc ``vc1_vitb.pth``): ``torch.load(path)["model"]``, the whole MAE model in
          timm names. ``decoder*`` and ``mask_token`` belong to the MAE decoder and are dropped.
``mvp``   MVP (``vitb-mae-egosoup.pth``): the same ``["model"]`` layout; its ViT is timm's with
          the classifier removed, so ``head*``/``pre_logits*`` are dropped too if present,
          and the decoder keys as above.
``pvr``   The MAE ImageNet ViT-B (``mae_pretrain_vit_base.pth``, ``_full`` with the decoder)
          that PVR evaluates: ``["model"]`` in timm names; decoder keys dropped.
``safetensors``  CortexMT's own encoders: a flat safetensors file in timm names.

``pos_embed`` is resampled (bicubic, CLS row kept) when the checkpoint's grid differs from the
network's, so a 224-px checkpoint can serve at another resolution.
"""

from __future__ import annotations

import hashlib
import zipfile
from pathlib import Path

import torch

#: Key prefixes each format drops before the strict load (the MAE decoder, classifier heads).
DROPPED_PREFIXES = {
    "vc1": ("decoder", "mask_token"),
    "mvp": ("decoder", "mask_token", "head", "pre_logits"),
    "pvr": ("decoder", "mask_token"),
    "safetensors": (),
}
FORMATS = tuple(DROPPED_PREFIXES)


class CheckpointError(ValueError):
    """A weights file that cannot become this encoder; the message names file and key."""


def file_sha256(path: str | Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        for chunk in iter(lambda: stream.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def read_state_dict(path: str | Path, fmt: str) -> dict[str, torch.Tensor]:
    """The file's tensors in timm names, with the format's extra keys dropped."""
    if fmt not in DROPPED_PREFIXES:
        raise ValueError(f"checkpoint format must be one of {FORMATS}, got {fmt!r}")
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    state = _read_safetensors(path) if fmt == "safetensors" else _read_torch(path)
    dropped = DROPPED_PREFIXES[fmt]
    return {key: value for key, value in state.items() if not key.startswith(dropped)}


def _read_safetensors(path: Path) -> dict[str, torch.Tensor]:
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    try:
        return load_file(path)
    except (SafetensorError, OSError, ValueError) as error:
        raise CheckpointError(f"{path}: not a readable safetensors file ({error})") from None


def _read_torch(path: Path) -> dict[str, torch.Tensor]:
    try:
        # weights_only: a checkpoint is data, never code to execute.
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError) as error:
        raise CheckpointError(f"{path}: not a readable torch checkpoint ({error})") from None
    except Exception as error:  # the unpickler's own errors for disallowed or broken objects
        raise CheckpointError(
            f"{path}: cannot be loaded with weights_only=True ({error})"
        ) from None
    if not isinstance(payload, dict) or "model" not in payload:
        found = sorted(payload) if isinstance(payload, dict) else type(payload).__name__
        raise CheckpointError(f'{path}: expected a dict with key "model", found {found}')
    state = payload["model"]
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise CheckpointError(f'{path}: "model" must map key names to tensors')
    return state


def load_strict(vit: torch.nn.Module, state: dict[str, torch.Tensor], source: str | Path) -> None:
    """Copy ``state`` into ``vit``; any key or shape disagreement is a :class:`CheckpointError`."""
    from timm.layers import resample_abs_pos_embed

    expected = vit.state_dict()
    state = dict(state)
    if "pos_embed" in state and "pos_embed" in expected:
        state["pos_embed"] = _match_positions(
            state["pos_embed"], expected["pos_embed"], vit, resample_abs_pos_embed, source
        )
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing:
        raise CheckpointError(f"{source}: missing key {missing[0]!r} ({len(missing)} missing)")
    if unexpected:
        raise CheckpointError(
            f"{source}: unexpected key {unexpected[0]!r} ({len(unexpected)} unexpected)"
        )
    for key, tensor in state.items():
        if tensor.shape != expected[key].shape:
            raise CheckpointError(
                f"{source}: key {key!r} has shape {tuple(tensor.shape)}, the network expects "
                f"{tuple(expected[key].shape)}"
            )
    vit.load_state_dict(state, strict=True)


def _match_positions(positions, expected, vit, resample, source) -> torch.Tensor:
    if positions.shape == expected.shape:
        return positions
    prefix = vit.num_prefix_tokens
    old_patches = positions.shape[1] - prefix
    old_grid = round(old_patches**0.5)
    if positions.ndim != 3 or old_grid**2 != old_patches or positions.shape[2] != expected.shape[2]:
        raise CheckpointError(
            f"{source}: key 'pos_embed' has shape {tuple(positions.shape)}, which is no square "
            f"grid of width {expected.shape[2]} (the network expects {tuple(expected.shape)})"
        )
    new_grid = vit.patch_embed.grid_size
    return resample(
        positions, new_size=list(new_grid), old_size=[old_grid, old_grid], num_prefix_tokens=prefix
    )
