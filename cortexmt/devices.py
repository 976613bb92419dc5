"""Where an agent's torch models run: ``cpu``, ``cuda`` or ``cuda:N``.

The device is a harness option (``cortexmt-eval --device``), not an agent option: the
harness checks it once, before anything is loaded, hands it to the agents that take one and
records it with the results. Floating-point sums differ between a CPU and a GPU, so a
resumed run must be played on the device of the interrupted one (the journal holds it).
"""

from __future__ import annotations

import re
from typing import Any

DEVICES_HELP = "cpu | cuda | cuda:N"
_FORM = re.compile(r"cpu|cuda(:\d+)?")


class DeviceError(RuntimeError):
    """A device this machine (or cluster) does not have."""


def check_name(device: str) -> str:
    """``device`` if it is written as one (``ValueError`` otherwise): a typo is refused before
    anything is imported, let alone loaded."""
    if not isinstance(device, str) or _FORM.fullmatch(device) is None:
        raise ValueError(f"device must be {DEVICES_HELP}, got {device!r}")
    return device


def uses_gpu(device: str) -> bool:
    return device.startswith("cuda")


def check_available(device: str) -> None:
    """Refuses, in one line, a CUDA device this process cannot use: torch built without
    CUDA, no GPU visible, or an index past the last GPU."""
    if not uses_gpu(device):
        return
    import torch

    if not torch.cuda.is_available():
        why = "torch built without CUDA" if torch.version.cuda is None else "no GPU visible"
        raise DeviceError(
            f"--device {device}: CUDA is not available on this machine (torch "
            f"{torch.__version__}, {why}); use --device cpu"
        )
    count = torch.cuda.device_count()
    index = int(device.partition(":")[2] or 0)
    if index >= count:
        raise DeviceError(
            f"--device {device}: this machine has {count} CUDA device(s), cuda:0 to "
            f"cuda:{count - 1}"
        )


def describe(device: str) -> dict[str, Any]:
    """The device as a results file's hardware block records it (the GPU's name for CUDA)."""
    record: dict[str, Any] = {"device": device}
    if uses_gpu(device):
        import torch

        record["gpu"] = torch.cuda.get_device_name(torch.device(device))
    return record
