"""Where a training run computes: the device, mixed precision, and the processes of a
data-parallel run (``torchrun --nproc-per-node N --no-python cortexmt-train ...``).

Every process draws the same global batch (a step's randomness depends only on
``(seed, epoch, step)``) and computes its own contiguous share of it (:meth:`Runtime.shard`);
the loss is scaled so that DDP's average of the processes' gradients is the gradient of the
global batch's loss (:func:`~cortexmt.policies.imitation.objective.imitation_step`), and the
policy's input BatchNorm normalises over the global batch (:meth:`Runtime.global_batch_norm`).
N processes and one therefore compute the same thing, up to the order of floating-point
sums. Rank 0 alone writes checkpoints, logs and validates; the others wait for it on a
group of their own whose timeout allows for that (:data:`LONG_WAIT`), while the collectives
of a step give up after the run's own timeout, so a hung rank cannot hold the others for
ever.
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass, field
from datetime import timedelta

import torch

from cortexmt.policies.imitation.training import TrainingError

#: ``--amp`` precisions; float16 needs a gradient scaler and a CUDA device.
AMP_DTYPES = {"bfloat16": torch.bfloat16, "float16": torch.float16}
#: How long the other ranks wait for rank 0's own work (validation, feature caching).
LONG_WAIT = timedelta(hours=12)
#: Default timeout of a step's collectives, in seconds (``--dist-timeout``).
STEP_TIMEOUT = 600.0


@dataclass(frozen=True)
class Runtime:
    """A process's place in a training run; the default is one process on the CPU in fp32,
    which computes exactly what training computed before devices and processes existed."""

    device: str = "cpu"
    amp: str | None = None
    rank: int = 0
    world_size: int = 1
    #: The group rank 0's solo work is waited for on (``None`` in a single process).
    waits: object = field(default=None, compare=False, repr=False)
    #: Math threads the run computes and validates at (``--threads``: a run sharing the
    #: machine with another); ``None``: torch's default, validation on two workers.
    threads: int | None = None

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def label(self) -> str:
        """Prefix of this process's error messages: which rank failed."""
        return f"rank {self.rank} of {self.world_size}: " if self.world_size > 1 else ""

    def record(self) -> dict:
        """What checkpoints and model cards say about where the run computed."""
        record = {"device": self.device, "amp": self.amp, "processes": self.world_size}
        return record | ({"threads": self.threads} if self.threads is not None else {})

    def check_global_batch(self, batch_size: int) -> None:
        """Equal shares, so that every rank's share of the BatchNorm gather is the same size
        and every rank's loss weighs the same."""
        if batch_size % self.world_size:
            raise TrainingError(
                f"batch_size {batch_size} (the global batch) must split evenly between the "
                f"{self.world_size} processes"
            )

    def shard(self, index):
        """This rank's contiguous share of a global batch (the whole batch in one process)."""
        if self.world_size == 1:
            return index
        size = len(index) // self.world_size
        return index[self.rank * size : (self.rank + 1) * size]

    def autocast(self):
        if self.amp is None:
            return contextlib.nullcontext()
        return torch.autocast(torch.device(self.device).type, dtype=AMP_DTYPES[self.amp])

    def grad_scaler(self):
        """float16 gradients underflow without loss scaling; bfloat16 and fp32 need none."""
        return torch.amp.GradScaler("cuda") if self.amp == "float16" else None

    def wait_for_main(self) -> None:
        """Every rank waits here until rank 0 has reached it too (no-op in one process)."""
        if self.world_size > 1:
            torch.distributed.barrier(group=self.waits)

    @contextlib.contextmanager
    def main_first(self):
        """Rank 0 runs the block before the others: what it computes and stores (encoder
        outputs in the feature store) the others then read instead of computing again."""
        if not self.is_main:
            self.wait_for_main()
        yield
        if self.is_main:
            self.wait_for_main()

    def mean_over_ranks(self, values: list[float]) -> list[float]:
        """Each value averaged over the ranks (unchanged in one process): per-step losses of
        the shares, scaled as :func:`imitation_step` scales them, become the global batch's."""
        if self.world_size == 1:
            return values
        tensor = torch.tensor(values, dtype=torch.float64, device=self.device)
        torch.distributed.all_reduce(tensor)
        return (tensor / self.world_size).tolist()

    def same_on_every_rank(self, value, what: str) -> None:
        """Raises when the ranks disagree on ``value`` (e.g. which epoch a run resumes
        from: a work folder that only some ranks' filesystems hold)."""
        if self.world_size == 1:
            return
        seen = [None] * self.world_size
        torch.distributed.all_gather_object(seen, value, group=self.waits)
        if any(other != seen[0] for other in seen):
            by_rank = ", ".join(f"rank {r}: {v}" for r, v in enumerate(seen))
            raise TrainingError(f"the ranks disagree on {what} ({by_rank})")

    def data_parallel(self, module: torch.nn.Module, find_unused: bool) -> torch.nn.Module:
        """``module`` wrapped in DDP (itself in one process). ``find_unused``: some trained
        parameters take no part in this phase's steps (middle adapters in cached epochs);
        DDP then leaves their gradients at None on every rank, as one process would, so the
        optimiser skips them. Buffers are synced when DDP starts, not at every step: every
        rank's BatchNorm sees the whole global batch (:meth:`global_batch_norm`), so their
        running statistics stay equal without it."""
        if self.world_size == 1:
            return module
        return torch.nn.parallel.DistributedDataParallel(
            module, find_unused_parameters=find_unused, forward_sync_buffers=False
        )

    def global_batch_norm(self, model: torch.nn.Module) -> list:
        """Makes every BatchNorm of ``model`` in training mode normalise over the global
        batch: its input is gathered from the ranks (with gradients, so the statistics'
        share of each rank's gradient is exact), normalised whole, and each rank keeps its
        own rows. The running statistics are then those of one process on the whole batch.
        In eval mode (``--freeze-norm``) nothing is gathered. torch's ``SyncBatchNorm``
        would do the same but runs on CUDA only; this runs wherever the process group does.
        Returns the hook handles."""
        if self.world_size == 1:
            return []
        from torch.distributed._functional_collectives import all_gather_single

        group = torch.distributed.group.WORLD

        def gather(module, args):
            if module.training:
                return (all_gather_single(args[0].contiguous(), 0, group),)
            return None

        def own_rows(module, args, output):
            if module.training:
                return self.shard(output)
            return None

        handles = []
        for module in model.modules():
            if isinstance(module, torch.nn.modules.batchnorm._BatchNorm):
                handles += [
                    module.register_forward_pre_hook(gather),
                    module.register_forward_hook(own_rows),
                ]
        return handles


#: One process on the CPU in fp32: how training ran before devices and processes existed.
SINGLE_PROCESS = Runtime()


class StepForward(torch.nn.Module):
    """A training step's forward as a module of its own, holding the ``model`` it uses:
    what DDP wraps when a step's forward is not the model's ``forward`` (DDP reduces the
    gradients of what the wrapped module's forward used)."""

    def __init__(self, model: torch.nn.Module, forward) -> None:
        super().__init__()
        self.model, self._forward = model, forward

    def forward(self, *args):
        return self._forward(*args)


def resolve_device(name: str, local_rank: int = 0, processes: int = 1) -> str:
    """``cpu``, ``cuda`` or ``cuda:N`` as the device this process trains on; under several
    processes ``cuda`` is the local rank's GPU. A device this machine lacks is a
    ``ValueError`` in a sentence, not a CUDA traceback later."""
    try:
        device = torch.device(name)
    except RuntimeError:
        raise ValueError(f"--device must be cpu, cuda or cuda:N, got {name!r}") from None
    if device.type == "cpu":
        return "cpu"
    if device.type != "cuda":
        raise ValueError(f"--device must be cpu, cuda or cuda:N, got {name!r}")
    if not torch.cuda.is_available():
        raise ValueError(f"--device {name}: torch finds no CUDA device on this machine")
    if device.index is not None and processes > 1:
        raise ValueError(
            f"--device {name}: under torchrun each process takes its local rank's GPU; "
            "pass --device cuda"
        )
    index = local_rank if device.index is None else device.index
    if index >= torch.cuda.device_count():
        raise ValueError(f"--device {name}: cuda:{index} is not one of this machine's GPUs")
    return f"cuda:{index}"


def check_amp(amp: str | None, device: str) -> None:
    if amp is not None and amp not in AMP_DTYPES:
        raise ValueError(f"--amp must be one of {tuple(AMP_DTYPES)}, got {amp!r}")
    if amp == "float16" and not device.startswith("cuda"):
        raise ValueError("--amp float16 needs --device cuda; on the CPU use --amp bfloat16")
    if amp == "bfloat16" and device.startswith("cuda") and not torch.cuda.is_bf16_supported():
        raise ValueError(f"--amp bfloat16: {device} has no bfloat16; use --amp float16")


def launched_processes() -> tuple[int, int, int]:
    """(rank, local rank, world size) that ``torchrun`` gives this process; (0, 0, 1)
    without it."""
    env = os.environ
    return int(env.get("RANK", 0)), int(env.get("LOCAL_RANK", 0)), int(env.get("WORLD_SIZE", 1))


def start(
    device: str, amp: str | None = None, timeout: float = STEP_TIMEOUT, threads: int | None = None
) -> Runtime:
    """This process's :class:`Runtime`; under ``torchrun`` with several processes, joins
    the process group (gloo on the CPU, nccl on GPUs) with ``timeout`` seconds for a
    collective, and a second, gloo group for waiting on rank 0 (:data:`LONG_WAIT`).
    ``device`` comes from :func:`resolve_device`; ``threads``, when given, becomes the math
    libraries' thread count of this process (and of what it spawns)."""
    if threads is not None:
        from cortexmt.workers import share_cores

        share_cores(threads, exact=True)
    rank, _, world_size = launched_processes()
    if world_size == 1:
        return Runtime(device, amp, threads=threads)
    backend = "nccl" if device.startswith("cuda") else "gloo"
    if backend == "nccl":
        torch.cuda.set_device(torch.device(device))
    torch.distributed.init_process_group(backend, timeout=timedelta(seconds=timeout))
    waits = torch.distributed.new_group(backend="gloo", timeout=LONG_WAIT)
    return Runtime(device, amp, rank, world_size, waits, threads)


def stop(runtime: Runtime) -> None:
    if runtime.world_size > 1 and torch.distributed.is_initialized():
        torch.distributed.destroy_process_group()
