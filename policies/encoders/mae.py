"""Masked autoencoding around a :func:`~cortexmt.policies.encoders.vit.build_vit` encoder.

The encoder keeps timm's module names, so its state dict *is* the shipped encoder file; the
light decoder lives beside it under ``decoder.*``/``mask_token`` (the keys the checkpoint
loaders drop). Targets are the input's normalised pixels (no per-patch normalisation), so a
reconstruction can be compared with the image in pixel units.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial

import numpy as np
import torch
from torch import nn

from cortexmt.policies.encoders.vit import ViTConfig, build_vit


@dataclass(frozen=True)
class MAEConfig:
    encoder: ViTConfig = field(default_factory=ViTConfig)
    mask_ratio: float = 0.75
    decoder_width: int = 128
    decoder_depth: int = 2
    decoder_heads: int = 4

    def __post_init__(self) -> None:
        if not 0.0 < self.mask_ratio < 1.0:
            raise ValueError(f"mask_ratio must be in (0, 1), got {self.mask_ratio}")

    @property
    def masked_patches(self) -> int:
        return int(round(self.encoder.num_patches * self.mask_ratio))


def sincos_positions(width: int, grid: int) -> torch.Tensor:
    """Fixed 2-D sine-cosine positions, ``(1, 1 + grid**2, width)`` with a zero CLS row."""
    if width % 4:
        raise ValueError(f"sin-cos positions need a width divisible by 4, got {width}")
    quarter = width // 4
    frequencies = 1.0 / 10000 ** (np.arange(quarter, dtype=np.float64) / quarter)
    ys, xs = np.meshgrid(np.arange(grid), np.arange(grid), indexing="ij")
    parts = []
    for coordinate in (ys.reshape(-1), xs.reshape(-1)):
        angles = np.outer(coordinate, frequencies)
        parts += [np.sin(angles), np.cos(angles)]
    table = np.concatenate([np.zeros((1, width))] + [np.concatenate(parts, axis=1)])
    return torch.from_numpy(table).float().unsqueeze(0)


class MaskedAutoencoder(nn.Module):
    def __init__(self, config: MAEConfig) -> None:
        super().__init__()
        from timm.models.vision_transformer import Block

        self.config = config
        enc = config.encoder
        self.encoder = build_vit(enc)
        # Fixed positions, as MAE pretraining does: random masking gives learned ones little
        # to go on. Stored in the state dict, so the frozen encoder loads them like any key.
        self.encoder.pos_embed.data.copy_(sincos_positions(enc.width, enc.grid))
        self.encoder.pos_embed.requires_grad_(False)
        width = config.decoder_width
        self.decoder_embed = nn.Linear(enc.width, width)
        self.mask_token = nn.Parameter(torch.zeros(1, 1, width))
        self.register_buffer("decoder_pos", sincos_positions(width, enc.grid), persistent=False)
        norm = partial(nn.LayerNorm, eps=1e-6)
        self.decoder_blocks = nn.ModuleList(
            Block(width, config.decoder_heads, 4.0, qkv_bias=True, norm_layer=norm)
            for _ in range(config.decoder_depth)
        )
        self.decoder_norm = norm(width)
        self.decoder_pred = nn.Linear(width, enc.patch_size**2 * 3)
        nn.init.normal_(self.mask_token, std=0.02)

    def patchify(self, images: torch.Tensor) -> torch.Tensor:
        """``(N, 3, H, W)`` -> ``(N, patches, p*p*3)`` in row-major patch order."""
        p, grid = self.config.encoder.patch_size, self.config.encoder.grid
        n = images.shape[0]
        patches = images.reshape(n, 3, grid, p, grid, p).permute(0, 2, 4, 3, 5, 1)
        return patches.reshape(n, grid * grid, p * p * 3)

    def unpatchify(self, patches: torch.Tensor) -> torch.Tensor:
        p, grid = self.config.encoder.patch_size, self.config.encoder.grid
        n = patches.shape[0]
        images = patches.reshape(n, grid, grid, p, p, 3).permute(0, 5, 1, 3, 2, 4)
        return images.reshape(n, 3, grid * p, grid * p)

    def random_masks(self, batch: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """``(batch, patches)`` booleans, True where a patch is hidden from the encoder."""
        patches = self.config.encoder.num_patches
        order = torch.rand(batch, patches, generator=generator).argsort(dim=1)
        masks = torch.zeros(batch, patches, dtype=torch.bool)
        masks.scatter_(1, order[:, : self.config.masked_patches], True)
        return masks

    def encode_visible(self, images: torch.Tensor, masks: torch.Tensor) -> torch.Tensor:
        vit = self.encoder
        tokens = vit.patch_embed(images) + vit.pos_embed[:, 1:]
        n, _, width = tokens.shape
        visible = tokens[~masks].reshape(n, -1, width)
        cls = (vit.cls_token + vit.pos_embed[:, :1]).expand(n, -1, -1)
        return vit.norm(vit.blocks(torch.cat([cls, visible], dim=1)))

    def decode(self, latent: torch.Tensor, masks: torch.Tensor) -> torch.Tensor:
        """Encoder output -> predicted patches for every position (CLS dropped)."""
        n, patches = masks.shape
        embedded = self.decoder_embed(latent)
        full = self.mask_token.expand(n, patches, -1).clone()
        full[~masks] = embedded[:, 1:].reshape(-1, embedded.shape[-1])
        tokens = torch.cat([embedded[:, :1], full], dim=1) + self.decoder_pos
        for block in self.decoder_blocks:
            tokens = block(tokens)
        return self.decoder_pred(self.decoder_norm(tokens))[:, 1:]

    def forward(
        self, images: torch.Tensor, masks: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean squared error over the masked patches, and the predicted patches."""
        predicted = self.decode(self.encode_visible(images, masks), masks)
        error = (predicted - self.patchify(images)).pow(2).mean(dim=-1)
        return error[masks].mean(), predicted

    def encoder_state(self) -> dict[str, torch.Tensor]:
        return {k: v.detach().contiguous() for k, v in self.encoder.state_dict().items()}

    def decoder_state(self) -> dict[str, torch.Tensor]:
        return {
            k: v.detach().contiguous()
            for k, v in self.state_dict().items()
            if not k.startswith("encoder.")
        }
