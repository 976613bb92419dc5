"""The task-conditioned adapter policy (the paper's architecture; ARCHITECTURE.md and the
README's reference-agent section).

A frame goes through the frozen ViT with a middle adapter after every block
(``s <- s + alpha_l([s, e])``), then the aggregation layer psi over the final patch tokens
(or the CLS token) and the top adapter tau. Three frame representations ``r0, r1, r2``
(oldest first) become the policy input ``[r2 - r1, r1 - r0, r2, proprio, e]``.

Frames are encoded *distinct*: training batches and evaluation histories share frames,
so :meth:`AdaptersPolicy.represent` takes a flat set of frames, each with its own task
embedding, and :meth:`AdaptersPolicy.act_from_representations` assembles the windows;
:meth:`AdaptersPolicy.act_on_samples` does both for samples of a DemoWindows.
"""

from __future__ import annotations

import torch
from torch import nn

from cortexmt.catalogue import ACTION_SIZE, FRAME_STACK, PROPRIO_SIZE
from cortexmt.policies.adapters.configuration_adapters import AdaptersConfig
from cortexmt.policies.encoders import EncoderOutput, FrozenViT
from cortexmt.policies.imitation.batches import distinct_frames


class MiddleAdapter(nn.Module):
    """Residual bottleneck applied to every token after a block; reads ``e`` when conditioned."""

    def __init__(self, width: int, embedding_dim: int, zero_init: bool = True) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(width + embedding_dim, width // 2), nn.GELU(), nn.Linear(width // 2, width)
        )
        if zero_init:  # start as the identity: the pre-trained features, unperturbed
            nn.init.zeros_(self.net[-1].weight)
            nn.init.zeros_(self.net[-1].bias)

    @property
    def is_identity(self) -> bool:
        last = self.net[-1]
        return not (last.weight.any() or last.bias.any())

    def forward(self, tokens: torch.Tensor, embedding: torch.Tensor | None) -> torch.Tensor:
        return tokens + self.net(_with_embedding(tokens, embedding))


class TopAdapter(nn.Module):
    """Two-layer map of the aggregated representation (no residual)."""

    def __init__(self, width: int, embedding_dim: int) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(width + embedding_dim, width), nn.ReLU(), nn.Linear(width, width)
        )

    def forward(self, representation: torch.Tensor, embedding: torch.Tensor | None):
        return self.net(_with_embedding(representation, embedding))


def _with_embedding(x: torch.Tensor, embedding: torch.Tensor | None) -> torch.Tensor:
    if embedding is None:
        return x
    if x.ndim == 3:  # tokens: the same embedding for every token of a frame
        embedding = embedding[:, None, :].expand(-1, x.shape[1], -1)
    return torch.cat([x, embedding], dim=-1)


class AdaptersPolicy(nn.Module):
    checkpoint_kind = "adapters"
    config_class = AdaptersConfig

    def __init__(self, config: AdaptersConfig, encoder: FrozenViT) -> None:
        super().__init__()
        self.config, self.encoder = config, encoder
        width, e_dim = encoder.width, config.embedding_dim
        self.task_embedding = nn.Embedding(config.num_tasks, e_dim)
        depth = encoder.config.depth
        adapted = depth if config.adapted_blocks is None else config.adapted_blocks
        if not 1 <= adapted <= depth:
            raise ValueError(
                f"adapted_blocks must be in 1..{depth} for {encoder.name}, got {adapted}"
            )
        #: The first block with an adapter after it; the blocks before see no task.
        self.first_adapted = depth - adapted
        self.middle = (
            nn.ModuleList(
                MiddleAdapter(width, e_dim if config.middle == "c" else 0, config.zero_init_middle)
                for _ in range(adapted)
            )
            if config.middle != "none"
            else None
        )
        if config.representation == "tokens":
            # psi: every final patch token, flattened, through one linear layer + ReLU.
            self.aggregation = nn.Sequential(
                nn.Flatten(), nn.Linear(encoder.config.num_patches * width, width), nn.ReLU()
            )
        else:
            self.aggregation = None
        self.top = (
            TopAdapter(width, e_dim if config.top == "c" else 0) if config.top != "none" else None
        )
        policy_in = FRAME_STACK * width + PROPRIO_SIZE + (e_dim if config.condition_policy else 0)
        layers: list[nn.Module] = [nn.BatchNorm1d(policy_in)]
        for size in config.policy_hidden:
            layers += [nn.Linear(policy_in, size), nn.ReLU()]
            policy_in = size
        layers.append(nn.Linear(policy_in, ACTION_SIZE))
        self.policy = nn.Sequential(*layers)

    def represent(self, images: torch.Tensor, embedding: torch.Tensor) -> torch.Tensor:
        """Preprocessed frames ``(F, 3, S, S)`` and their tasks' embeddings -> ``(F, width)``."""
        return self.head(self.encode(images, embedding), embedding)

    def encode(self, images: torch.Tensor, embedding: torch.Tensor) -> EncoderOutput:
        """The frozen ViT's output with the middle adapters inserted after its blocks."""
        return self.encoder(images, after_block=self._after_block(embedding))

    def encode_from_prefix(self, tokens: torch.Tensor, embedding: torch.Tensor) -> EncoderOutput:
        """The same output from the tokens entering block :attr:`first_adapted` (what the
        frozen, task-blind prefix computes: cacheable)."""
        return self.encoder.forward_from(tokens, self.first_adapted, self._after_block(embedding))

    def _after_block(self, embedding: torch.Tensor):
        if self.middle is None:
            return None
        middle_e = embedding if self.config.middle == "c" else None
        first, middle = self.first_adapted, self.middle

        def after_block(index: int, tokens: torch.Tensor) -> torch.Tensor:
            return middle[index - first](tokens, middle_e) if index >= first else tokens

        return after_block

    def head(self, out: EncoderOutput, embedding: torch.Tensor) -> torch.Tensor:
        """Aggregation (or CLS) and top adapter: the encoder's output -> ``(F, width)``.
        Separate from :meth:`encode` so that training can feed cached encoder outputs
        while the middle adapters are the identity."""
        rep = out.cls if self.aggregation is None else self.aggregation(out.patches)
        if self.top is not None:
            rep = self.top(rep, embedding if self.config.top == "c" else None)
        return rep

    def act_from_representations(
        self,
        representations: torch.Tensor,
        windows: torch.Tensor,
        proprio: torch.Tensor,
        embedding: torch.Tensor,
    ) -> torch.Tensor:
        """``windows`` ``(B, 3)`` index ``representations`` (oldest frame first) -> ``(B, 30)``."""
        r0, r1, r2 = (representations[windows[:, i]] for i in range(FRAME_STACK))
        parts = [r2 - r1, r1 - r0, r2, proprio]
        if self.config.condition_policy:
            parts.append(embedding)
        return self.policy(torch.cat(parts, dim=1))

    def forward(
        self, frames: torch.Tensor, proprio: torch.Tensor, embedding: torch.Tensor
    ) -> torch.Tensor:
        """Stacked uint8 frames ``(B, 3, H, W, 3)`` -> actions ``(B, 30)``; encodes 3B frames."""
        batch = frames.shape[0]
        images = self.encoder.preprocessing(frames.reshape(-1, *frames.shape[2:]))
        per_frame_e = embedding.repeat_interleave(FRAME_STACK, dim=0)
        reps = self.represent(images, per_frame_e)
        windows = torch.arange(batch * FRAME_STACK).view(batch, FRAME_STACK)
        return self.act_from_representations(reps, windows, proprio, embedding)

    def act_on_samples(
        self,
        data,
        index,
        embedding: torch.Tensor,
        cache: EncoderOutput | None = None,
        prefix: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Actions for samples ``index`` of ``data`` (a DemoWindows) given each sample's
        embedding ``(B, d_e)``, encoding each distinct frame of the batch once with the
        embedding of a sample it belongs to. With ``cache`` (the encoder's output for every
        frame of ``data``, valid while the middle adapters are the identity) nothing is
        encoded; with ``prefix`` (every frame's tokens entering block :attr:`first_adapted`)
        only the adapted blocks run. The caches and ``data`` stay in host memory: a batch's
        rows go to ``embedding``'s device (nothing moves on the CPU)."""
        device = embedding.device
        distinct, inverse, owner = distinct_frames(data.windows[index])
        frame_e = embedding[owner.to(device)]
        rows = torch.from_numpy(distinct)
        if cache is not None:
            out = EncoderOutput(
                cls=cache.cls[rows].to(device), patches=cache.patches[rows].to(device)
            )
        elif prefix is not None:
            out = self.encode_from_prefix(prefix[rows].to(device).float(), frame_e)
        else:
            frames = torch.from_numpy(data.frames[distinct]).to(device)
            out = self.encode(self.encoder.preprocessing(frames), frame_e)
        reps = self.head(out, frame_e)
        proprio = torch.from_numpy(data.proprio[index]).float().to(device)
        return self.act_from_representations(reps, inverse.to(device), proprio, embedding)

    def trainable_state_dict(self) -> dict[str, torch.Tensor]:
        """Everything but the frozen encoder, which a checkpoint references by name + hash."""
        return {
            key: value for key, value in self.state_dict().items() if not key.startswith("encoder.")
        }
