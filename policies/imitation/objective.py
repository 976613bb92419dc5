"""The imitation objective: masked MSE on each task's real action dimensions."""

from __future__ import annotations

import torch


def masked_mse(
    predicted: torch.Tensor,
    target: torch.Tensor,
    mask: torch.Tensor,
    dimensions: torch.Tensor | None = None,
) -> torch.Tensor:
    """MSE over each sample's real action dimensions only (padding never contributes).
    ``dimensions``: what the squared errors are divided by, when not ``mask``'s own sum."""
    mask = mask.to(predicted.dtype)
    dimensions = mask.sum() if dimensions is None else dimensions
    return ((predicted - target) ** 2 * mask).sum() / dimensions.clamp_min(1.0)


def imitation_step(optimiser, predicted: torch.Tensor, data, index, batch=None, scaler=None):
    """One behaviour-cloning step: masked MSE of ``predicted`` against the demonstrated
    actions of samples ``index`` of ``data`` (a DemoWindows); returns the loss.

    Data-parallel: ``index`` is this process's share of the global ``batch``. The share's
    squared errors are divided by the real action dimensions of the whole batch over the
    number of shares, so the mean of the processes' losses, and DDP's mean of their
    gradients, are the global batch's. ``scaler``: a float16 run's gradient scaler."""
    device = predicted.device
    mask = torch.from_numpy(data.action_masks[index]).to(device)
    dimensions = None
    if batch is not None and len(batch) != len(index):
        shares = len(batch) // len(index)
        dimensions = torch.tensor(float(data.action_masks[batch].sum()) / shares, device=device)
    loss = masked_mse(
        predicted.float(), torch.from_numpy(data.actions[index]).to(device), mask, dimensions
    )
    optimiser.zero_grad()
    if scaler is None:
        loss.backward()
        optimiser.step()
    else:
        scaler.scale(loss).backward()
        scaler.step(optimiser)
        scaler.update()
    return loss.item()
