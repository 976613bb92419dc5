"""The frozen ViT every reference agent reads its features from.

Adapters sit *between* blocks, so the encoder is exposed in pieces rather than as one
``forward``: :meth:`FrozenViT.embed` (patchify + position, CLS first), the ``blocks``, and
:meth:`FrozenViT.finish` (the last norm). :meth:`FrozenViT.forward` runs them in order and
calls an optional ``after_block(i, tokens)`` between blocks, which is where a middle adapter
goes. The network is timm's :class:`~timm.models.vision_transformer.VisionTransformer`, so the
paper's checkpoints (timm key names) load without translation.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import partial

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclass(frozen=True)
class ViTConfig:
    """Shape of a plain ViT (CLS token, learned or fixed absolute positions, final norm)."""

    image_size: int = 96
    patch_size: int = 16
    width: int = 192
    depth: int = 12
    heads: int = 3
    mlp_ratio: float = 4.0

    def __post_init__(self) -> None:
        if self.image_size % self.patch_size:
            raise ValueError(
                f"image_size must be a multiple of patch_size, got {self.image_size} and "
                f"{self.patch_size}"
            )
        if self.width % self.heads:
            raise ValueError(f"width must be divisible by heads, got {self.width}, {self.heads}")

    @property
    def grid(self) -> int:
        return self.image_size // self.patch_size

    @property
    def num_patches(self) -> int:
        return self.grid**2


@dataclass(frozen=True)
class Preprocessing:
    """How uint8 frames become the encoder's input; part of an encoder's definition."""

    #: Shorter side is resized to this (bicubic, antialiased) before the crop; ``None`` skips it.
    resize: int | None
    #: Centre crop, equal to the encoder's input size.
    crop: int
    mean: tuple[float, float, float] = IMAGENET_MEAN
    std: tuple[float, float, float] = IMAGENET_STD

    def __call__(self, frames: torch.Tensor) -> torch.Tensor:
        """``(N, H, W, 3)`` uint8 frames -> ``(N, 3, crop, crop)`` normalised floats.

        Frames already at the crop size (the env rendered 256 and cropped 224, say) are only
        normalised: resizing them again would zoom in.
        """
        if frames.dtype != torch.uint8 or frames.ndim != 4 or frames.shape[-1] != 3:
            raise ValueError(
                "expected uint8 frames of shape (N, H, W, 3), got "
                f"{frames.dtype} {tuple(frames.shape)}"
            )
        images = frames.permute(0, 3, 1, 2).float().div_(255.0)
        already_cropped = tuple(images.shape[-2:]) == (self.crop, self.crop)
        needs_resize = self.resize is not None and min(images.shape[-2:]) != self.resize
        if not already_cropped and needs_resize:
            height, width = images.shape[-2:]
            scale = self.resize / min(height, width)
            size = (round(height * scale), round(width * scale))
            images = F.interpolate(images, size=size, mode="bicubic", antialias=True)
            images = images.clamp_(0.0, 1.0)
        images = _centre_crop(images, self.crop)
        mean = images.new_tensor(self.mean).view(1, 3, 1, 1)
        std = images.new_tensor(self.std).view(1, 3, 1, 1)
        return (images - mean) / std


def _centre_crop(images: torch.Tensor, size: int) -> torch.Tensor:
    height, width = images.shape[-2:]
    if height < size or width < size:
        raise ValueError(f"cannot centre-crop {size} px from {height}x{width} images")
    top, left = (height - size) // 2, (width - size) // 2
    return images[..., top : top + size, left : left + size]


def build_vit(config: ViTConfig):
    """The timm network for ``config``; the one constructor pretraining and loading share."""
    from timm.models.vision_transformer import VisionTransformer

    return VisionTransformer(
        img_size=config.image_size,
        patch_size=config.patch_size,
        embed_dim=config.width,
        depth=config.depth,
        num_heads=config.heads,
        mlp_ratio=config.mlp_ratio,
        qkv_bias=True,
        num_classes=0,
        global_pool="token",
        norm_layer=partial(nn.LayerNorm, eps=1e-6),
    )


@dataclass
class EncoderOutput:
    cls: torch.Tensor  # (N, width): the CLS token after the final norm
    #: (N, num_patches, width): the patch tokens after the final norm (None: not kept)
    patches: torch.Tensor | None


class FrozenViT(nn.Module):
    """A pre-trained ViT whose weights never change.

    Its parameters have ``requires_grad=False`` and it stays in eval mode whatever
    ``train()`` is called with, so an agent holding it as a submodule can be trained and
    optimised as a whole. Gradients still flow *through* it to whatever is inserted
    between its blocks. Agents save :attr:`reference` (name + weights digest) instead of
    these weights.
    """

    def __init__(
        self,
        name: str,
        config: ViTConfig,
        preprocessing: Preprocessing,
        vit: nn.Module,
        weights_sha256: str | None,
    ) -> None:
        super().__init__()
        if preprocessing.crop != config.image_size:
            raise ValueError(
                f"{name}: preprocessing crops {preprocessing.crop} px but the ViT takes "
                f"{config.image_size} px"
            )
        self.name, self.config, self.preprocessing = name, config, preprocessing
        self.weights_sha256 = weights_sha256
        self.vit = vit.requires_grad_(False).eval()

    @property
    def reference(self) -> dict[str, str | None]:
        return {"name": self.name, "weights_sha256": self.weights_sha256}

    @property
    def width(self) -> int:
        return self.config.width

    @property
    def blocks(self) -> nn.ModuleList | nn.Sequential:
        return self.vit.blocks

    def train(self, mode: bool = True) -> FrozenViT:
        super().train(mode)
        self.vit.eval()  # dropout/drop-path stay off: the features are those it was trained with
        return self

    def embed(self, images: torch.Tensor) -> torch.Tensor:
        """Preprocessed images -> the token sequence entering block 0 (CLS first)."""
        vit = self.vit
        return vit.norm_pre(vit.patch_drop(vit._pos_embed(vit.patch_embed(images))))

    def finish(self, tokens: torch.Tensor) -> EncoderOutput:
        normed = self.vit.norm(tokens)
        return EncoderOutput(cls=normed[:, 0], patches=normed[:, self.vit.num_prefix_tokens :])

    def forward(
        self,
        images: torch.Tensor,
        after_block: Callable[[int, torch.Tensor], torch.Tensor] | None = None,
    ) -> EncoderOutput:
        return self.forward_from(self.embed(images), 0, after_block)

    def tokens_entering(self, images: torch.Tensor, block: int) -> torch.Tensor:
        """Preprocessed images -> the tokens entering block ``block`` (nothing inserted):
        what a frozen prefix of the network computes, cacheable for a whole dataset."""
        tokens = self.embed(images)
        for prefix_block in list(self.blocks)[:block]:
            tokens = prefix_block(tokens)
        return tokens

    def forward_from(
        self,
        tokens: torch.Tensor,
        block: int,
        after_block: Callable[[int, torch.Tensor], torch.Tensor] | None = None,
    ) -> EncoderOutput:
        """The rest of the network from the tokens entering block ``block``; ``after_block(i,
        tokens)`` (block indices of the whole network) feeds its result to the next block."""
        for index, later_block in enumerate(list(self.blocks)[block:], start=block):
            tokens = later_block(tokens)
            if after_block is not None:
                tokens = after_block(index, tokens)
        return self.finish(tokens)

    def encode_frames(self, frames: torch.Tensor) -> EncoderOutput:
        """uint8 ``(N, H, W, 3)`` frames straight to features (preprocessing included)."""
        return self(self.preprocessing(frames))

    @torch.no_grad()
    def encode_dataset(
        self, frames: np.ndarray, batch: int = 256, desc: str | None = None
    ) -> Iterator[tuple[int, EncoderOutput]]:
        """``(first row, output)`` for uint8 ``frames`` ``(N, H, W, 3)``, ``batch`` at a time,
        with a progress bar when ``desc`` is given: whole datasets are encoded once for the
        caches of training and probes, and each caller keeps only the parts it needs. The
        frames go to the encoder's device, the outputs stay there."""
        from tqdm import tqdm

        for start in tqdm(range(0, len(frames), batch), desc=desc, disable=desc is None):
            chunk = torch.from_numpy(frames[start : start + batch]).to(self.device)
            yield start, self.encode_frames(chunk)

    @property
    def device(self) -> torch.device:
        return self.vit.patch_embed.proj.weight.device
