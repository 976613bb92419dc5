"""Frozen pre-trained ViT encoders, found by name.

``mae-tiny-cortexmt`` is the embedded default (cpu scale, weights shipped under
``policies/weights``); ``mae-tiny-cortexmt-10k`` is the same model pretrained longer, shipped
beside it because the agents were trained on the default's features. The paper-scale
encoders cannot be downloaded here: their specs are registered so a user with the file can
pass it, ``make_encoder("vc1-vitb", weights=PATH)``.
``pretrained=False`` gives the same architecture randomly initialised (tests, baselines).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from cortexmt.policies.encoders.checkpoints import (
    FORMATS,
    CheckpointError,
    file_sha256,
    load_strict,
    read_state_dict,
)
from cortexmt.policies.encoders.vit import (
    EncoderOutput,
    FrozenViT,
    Preprocessing,
    ViTConfig,
    build_vit,
)

WEIGHTS_DIR = Path(__file__).resolve().parent.parent / "weights"

__all__ = [
    "ENCODERS",
    "CheckpointError",
    "EncoderOutput",
    "EncoderSpec",
    "FrozenViT",
    "Preprocessing",
    "ViTConfig",
    "build_vit",
    "get_encoder_spec",
    "make_encoder",
    "register_encoder",
    "shipped_encoders",
]


@dataclass(frozen=True)
class EncoderSpec:
    name: str
    config: ViTConfig
    preprocessing: Preprocessing
    checkpoint_format: str
    #: File name under ``policies/weights`` when the weights ship with CortexMT.
    shipped_weights: str | None
    #: Where the weights come from, for error messages and model cards.
    source: str
    #: For weights CortexMT makes: the ``cortexmt-pretrain`` steps they were registered with,
    #: so an export under this name cannot ship a run of another length.
    pretraining_steps: int | None = None

    def __post_init__(self) -> None:
        if self.checkpoint_format not in FORMATS:
            raise ValueError(f"{self.name}: format must be one of {FORMATS}")

    @property
    def default_weights(self) -> Path | None:
        return None if self.shipped_weights is None else WEIGHTS_DIR / self.shipped_weights

    def companion(self, suffix: str) -> str:
        """The name of a file shipped beside the weights: ``-decoder.safetensors``, ``.json``
        (the model card), ``-eval.json``, ``-loss.png``."""
        if self.shipped_weights is None:
            raise ValueError(f"{self.name}: its weights are not shipped, so nothing is beside them")
        return self.shipped_weights.removesuffix(".safetensors") + suffix


VIT_B16_224 = ViTConfig(image_size=224, patch_size=16, width=768, depth=12, heads=12)
#: VC-1's evaluation transform: resize the shorter side to 256 (bicubic), centre-crop 224.
RESIZE_256_CROP_224 = Preprocessing(resize=256, crop=224)

ENCODERS: dict[str, EncoderSpec] = {}


def register_encoder(spec: EncoderSpec) -> EncoderSpec:
    if spec.name in ENCODERS:
        raise ValueError(f"encoder {spec.name!r} is already registered")
    ENCODERS[spec.name] = spec
    return spec


for _name, _steps in (("mae-tiny-cortexmt", 3000), ("mae-tiny-cortexmt-10k", 10000)):
    register_encoder(
        EncoderSpec(
            _name,
            ViTConfig(image_size=96, patch_size=16, width=192, depth=12, heads=3),
            Preprocessing(resize=96, crop=96),
            "safetensors",
            f"{_name}.safetensors",
            f"MAE-pretrained by CortexMT for {_steps} steps on frames of the 12 known tasks "
            f"(cortexmt-pretrain --encoder {_name})",
            pretraining_steps=_steps,
        )
    )
del _name, _steps
register_encoder(
    EncoderSpec(
        "vc1-vitb",
        VIT_B16_224,
        RESIZE_256_CROP_224,
        "vc1",
        None,
        "VC-1 ViT-B/16 (eai-vc, vc1_vitb.pth)",
    )
)
register_encoder(
    EncoderSpec(
        # MVP's simulated tasks feed 224-px centre crops; the shorter side is brought to 224 first.
        "mvp-vitb",
        VIT_B16_224,
        Preprocessing(resize=224, crop=224),
        "mvp",
        None,
        "MVP ViT-B/16 (vitb-mae-egosoup.pth)",
    )
)
register_encoder(
    EncoderSpec(
        "pvr-vitb",
        VIT_B16_224,
        RESIZE_256_CROP_224,
        "pvr",
        None,
        "MAE ImageNet ViT-B/16 as evaluated by PVR (mae_pretrain_vit_base.pth)",
    )
)


def shipped_encoders() -> list[str]:
    """The encoders whose weights come with CortexMT (those ``cortexmt-pretrain`` makes)."""
    return [name for name, spec in ENCODERS.items() if spec.shipped_weights is not None]


def get_encoder_spec(name: str) -> EncoderSpec:
    try:
        return ENCODERS[name]
    except KeyError:
        raise KeyError(f"unknown encoder {name!r}; known: {', '.join(sorted(ENCODERS))}") from None


def make_encoder(
    name: str,
    weights: str | Path | None = None,
    *,
    pretrained: bool = True,
    seed: int = 0,
) -> FrozenViT:
    """The frozen encoder ``name``, with ``weights`` (a file) or the shipped ones.

    ``pretrained=False`` skips loading: the timm initialisation drawn from ``seed``.
    """
    spec = get_encoder_spec(name)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        vit = build_vit(spec.config)
    if not pretrained:
        return FrozenViT(spec.name, spec.config, spec.preprocessing, vit, weights_sha256=None)
    path = Path(weights) if weights is not None else spec.default_weights
    if path is None:
        raise CheckpointError(
            f"{name}: weights are not shipped with CortexMT and cannot be downloaded here; "
            f"pass weights=PATH to your copy of {spec.source}"
        )
    load_strict(vit, read_state_dict(path, spec.checkpoint_format), path)
    return FrozenViT(spec.name, spec.config, spec.preprocessing, vit, file_sha256(path))
