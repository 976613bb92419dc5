"""Single-task policies on frozen CLS features (the paper's row (a)).

The encoder is frozen and has no adapters, so a frame's feature never changes: training
encodes every frame once and fits each task's MLP on the cached features, which takes
minutes rather than hours.
"""

from __future__ import annotations

import torch
from torch import nn

from cortexmt.catalogue import ACTION_SIZE, FRAME_STACK, PROPRIO_SIZE
from cortexmt.policies.encoders import FrozenViT
from cortexmt.policies.single_task.configuration_single_task import SingleTaskConfig


def task_key(task: str) -> str:
    return task.replace("-", "_")  # module names cannot hold dashes


class SingleTaskPolicies(nn.Module):
    checkpoint_kind = "single-task-cls"
    config_class = SingleTaskConfig

    def __init__(self, config: SingleTaskConfig, encoder: FrozenViT) -> None:
        super().__init__()
        self.config, self.encoder = config, encoder
        width = encoder.width
        self.heads = nn.ModuleDict()
        for task in config.tasks:
            size = FRAME_STACK * width + PROPRIO_SIZE
            layers: list[nn.Module] = [nn.BatchNorm1d(size)]
            for hidden in config.hidden:
                layers += [nn.Linear(size, hidden), nn.ReLU()]
                size = hidden
            layers.append(nn.Linear(size, ACTION_SIZE))
            self.heads[task_key(task)] = nn.Sequential(*layers)

    @torch.no_grad()
    def features(self, frames: torch.Tensor) -> torch.Tensor:
        """uint8 ``(N, H, W, 3)`` -> CLS features ``(N, width)``."""
        return self.encoder.encode_frames(frames).cls

    def act(self, task: str, features: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        """``features`` ``(B, 3, width)`` oldest frame first -> actions ``(B, 30)``."""
        r0, r1, r2 = features.unbind(dim=1)
        return self.heads[task_key(task)](torch.cat([r2 - r1, r1 - r0, r2, proprio], dim=1))

    def trainable_state_dict(self) -> dict[str, torch.Tensor]:
        return {k: v for k, v in self.state_dict().items() if not k.startswith("encoder.")}
