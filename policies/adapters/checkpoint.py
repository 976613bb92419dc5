"""Agent checkpoints: the trained weights in safetensors, the frozen encoder by reference.

A checkpoint file holds every trained tensor (adapters, aggregation, policy, task
embeddings) and, in its metadata, the configuration and the encoder's name and weights
digest. Loading rebuilds the encoder from its own weights and refuses a different file
than the one the agent was trained on.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from cortexmt.atomic import write_atomically
from cortexmt.policies.adapters.configuration_adapters import AdaptersConfig
from cortexmt.policies.adapters.modeling_adapters import AdaptersPolicy
from cortexmt.policies.encoders import CheckpointError, FrozenViT, make_encoder


def save_policy(path: str | Path, policy: AdaptersPolicy, extra: dict[str, Any] | None = None):
    from safetensors.torch import save_file

    tensors = {k: v.detach().contiguous() for k, v in policy.trainable_state_dict().items()}
    metadata = {
        "config": json.dumps(policy.config.to_dict()),
        "encoder": json.dumps(policy.encoder.reference),
        "extra": json.dumps(extra or {}),
    }
    return write_atomically(path, lambda tmp: save_file(tensors, tmp, metadata))


def read_metadata(path: str | Path) -> dict[str, Any]:
    from safetensors import SafetensorError, safe_open

    try:
        with safe_open(str(path), "pt") as handle:
            raw = handle.metadata() or {}
    except (SafetensorError, OSError) as error:
        raise CheckpointError(f"{path}: not a readable agent checkpoint ({error})") from None
    missing = {"config", "encoder"} - set(raw)
    if missing:
        raise CheckpointError(f"{path}: not an adapters checkpoint (no {sorted(missing)} metadata)")
    return {key: json.loads(value) for key, value in raw.items()}


def load_policy(
    path: str | Path,
    encoder: FrozenViT | None = None,
    encoder_weights: str | Path | None = None,
) -> tuple[AdaptersPolicy, dict[str, Any]]:
    """The policy in eval mode and its metadata; ``encoder_weights`` for paper-scale encoders."""
    from safetensors.torch import load_file

    metadata = read_metadata(path)
    config = AdaptersConfig.from_dict(metadata["config"])
    reference = metadata["encoder"]
    if encoder is None:
        pretrained = reference["weights_sha256"] is not None
        encoder = make_encoder(config.encoder, encoder_weights, pretrained=pretrained)
    if encoder.reference != reference:
        raise CheckpointError(
            f"{path}: trained on encoder {reference}, but the encoder given is {encoder.reference}"
        )
    policy = AdaptersPolicy(config, encoder)
    state = load_file(path)
    missing, unexpected = policy.load_state_dict(state, strict=False)
    missing = [k for k in missing if not k.startswith("encoder.")]
    if missing or unexpected:
        raise CheckpointError(
            f"{path}: does not match its configuration (missing {missing[:3]}, "
            f"unexpected {unexpected[:3]})"
        )
    return policy.eval(), metadata
