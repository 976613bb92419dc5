"""Agent checkpoints: the trained weights in safetensors, the frozen encoder by reference.

A checkpoint file holds every trained tensor (adapters, aggregation, policy, task
embeddings, heads) and, in its metadata, the model kind, its configuration, the encoder's
name and weights digest and the observation scale of the frames it was trained on.
Loading rebuilds the encoder from its own weights and refuses a different file than the one
the agent was trained on.

A model class declares its own kind: ``checkpoint_kind`` (the name written into the file)
and ``config_class`` (with ``to_dict`` / ``from_dict``); loading is always asked for a model
class, so a file of another kind is refused by name and this module knows no agent.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from cortexmt.atomic import write_atomically
from cortexmt.catalogue import DEFAULT_OBSERVATION, ObservationConfig
from cortexmt.policies.encoders import CheckpointError, FrozenViT, make_encoder


def save_policy(
    path: str | Path,
    policy,
    extra: dict[str, Any] | None = None,
    observation: ObservationConfig | None = None,
):
    """Writes the checkpoint; ``observation``: the scale of the frames it was trained on
    (training runs give their datasets' scale)."""
    from safetensors.torch import save_file

    tensors = {k: v.detach().contiguous() for k, v in policy.trainable_state_dict().items()}
    metadata = {
        "kind": policy.checkpoint_kind,
        "config": json.dumps(policy.config.to_dict()),
        "encoder": json.dumps(policy.encoder.reference),
        "extra": json.dumps(extra or {}),
    }
    if observation is not None:
        metadata["observation"] = json.dumps(dataclasses.asdict(observation))
    return write_atomically(path, lambda tmp: save_file(tensors, tmp, metadata))


def trained_observation(metadata: dict[str, Any]) -> ObservationConfig:
    """The observation scale a checkpoint (its :func:`read_metadata`) was trained at; those
    written before the scale was recorded were all trained at the default one."""
    recorded = metadata.get("observation")
    return DEFAULT_OBSERVATION if recorded is None else ObservationConfig(**recorded)


def read_metadata(path: str | Path) -> dict[str, Any]:
    from safetensors import SafetensorError, safe_open

    try:
        with safe_open(str(path), "pt") as handle:
            raw = handle.metadata() or {}
    except (SafetensorError, OSError) as error:
        raise CheckpointError(f"{path}: not a readable agent checkpoint ({error})") from None
    missing = {"kind", "config", "encoder"} - set(raw)
    if missing:
        raise CheckpointError(f"{path}: not an agent checkpoint (no {sorted(missing)} metadata)")
    return {key: value if key == "kind" else json.loads(value) for key, value in raw.items()}


def load_policy(
    path: str | Path,
    model_class: type,
    encoder: FrozenViT | None = None,
    encoder_weights: str | Path | None = None,
):
    """The ``model_class`` policy in eval mode and its metadata; a checkpoint of another kind
    is refused. ``encoder_weights`` for paper-scale encoders, whose files are the user's."""
    from safetensors.torch import load_file

    metadata = read_metadata(path)
    if metadata["kind"] != model_class.checkpoint_kind:
        raise CheckpointError(
            f"{path}: a {metadata['kind']!r} checkpoint, expected {model_class.checkpoint_kind!r}"
        )
    config = model_class.config_class.from_dict(metadata["config"])
    reference = metadata["encoder"]
    if encoder is None:
        pretrained = reference["weights_sha256"] is not None
        encoder = make_encoder(config.encoder, encoder_weights, pretrained=pretrained)
    if encoder.reference != reference:
        raise CheckpointError(
            f"{path}: trained on encoder {reference}, but the encoder given is {encoder.reference}"
        )
    policy = model_class(config, encoder)
    load_trained_tensors(policy, load_file(path), path)
    return policy.eval(), metadata


def load_trained_tensors(policy, tensors: dict, source) -> None:
    """Puts a checkpoint's tensors (every trained one; the frozen encoder is not among them)
    into ``policy``; tensors that do not fit it are a :class:`CheckpointError` naming
    ``source``."""
    missing, unexpected = policy.load_state_dict(tensors, strict=False)
    missing = [k for k in missing if not k.startswith("encoder.")]
    if missing or unexpected:
        raise CheckpointError(
            f"{source}: does not match its configuration (missing {missing[:3]}, "
            f"unexpected {unexpected[:3]})"
        )


def load_agent_checkpoint(checkpoint: str | None, default: Path, model_class: type):
    """(path, policy, metadata) for an agent: ``checkpoint`` or the shipped ``default``."""
    path = Path(checkpoint) if checkpoint is not None else default
    if not path.exists():
        kind = model_class.checkpoint_kind
        raise FileNotFoundError(
            f"no {kind} checkpoint at {path}; train one with `cortexmt-train --agent {kind}` "
            "or pass --checkpoint"
        )
    policy, metadata = load_policy(path, model_class)
    return path, policy, metadata


def training_record(metadata: dict[str, Any]) -> dict[str, Any] | None:
    """How a checkpoint was trained, as its training run recorded it (run configuration with
    its seed, epoch, commit): what a results file carries so that runs of one recipe on
    different training seeds can be told apart and grouped. ``None`` for a checkpoint
    saved outside a training run."""
    extra = metadata.get("extra") or {}
    if "train" not in extra:
        return None
    record = {"train": extra["train"], "epoch": extra.get("epoch"), "commit": extra.get("commit")}
    if "demos" in extra:  # demonstrations read per task; absent: LEGACY_DEMOS of each
        record["demos"] = extra["demos"]
    return record
