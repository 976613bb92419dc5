"""The imitation objective: masked MSE on each task's real action dimensions."""

from __future__ import annotations

import torch


def masked_mse(predicted: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """MSE over each sample's real action dimensions only (padding never contributes)."""
    mask = mask.to(predicted.dtype)
    return ((predicted - target) ** 2 * mask).sum() / mask.sum().clamp_min(1.0)


def imitation_step(optimiser, predicted: torch.Tensor, data, index) -> float:
    """One behaviour-cloning step: masked MSE of ``predicted`` against the demonstrated
    actions of samples ``index`` of ``data`` (a DemoWindows); returns the loss."""
    loss = masked_mse(
        predicted,
        torch.from_numpy(data.actions[index]),
        torch.from_numpy(data.action_masks[index]),
    )
    optimiser.zero_grad()
    loss.backward()
    optimiser.step()
    return loss.item()
