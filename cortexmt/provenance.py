"""Where CortexMT keeps its caches, and what code produced an artefact."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path


def cortexmt_home() -> Path:
    """``$CORTEXMT_HOME``, default ``~/.cache/cortexmt``: datasets and training state."""
    return Path(os.environ.get("CORTEXMT_HOME", Path.home() / ".cache" / "cortexmt"))


def git_commit() -> str:
    """The commit of the checkout this package runs from, or ``unknown`` outside one."""
    out = subprocess.run(
        ["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=Path(__file__).parent
    )
    return out.stdout.strip() or "unknown"


#: The ``hardware`` fields of a results file that say which CPU, and which torch build on it,
#: played it (see :func:`cpu`).
CPU_FIELDS = ("cpu_vendor", "cpu_model", "cpu_capability", "torch_build")


def cpu() -> dict[str, str]:
    """What decides how this machine's float kernels round: the CPU's vendor and model (from
    ``/proc/cpuinfo``, where there is one) and, once torch is loaded, the instruction set its
    kernels dispatch to and torch's build (its version with the local tag, ``2.14.1+cu130``:
    the pin ``torch==2.14.1`` resolves to other builds on other indexes, and each bundles its
    own MKL and oneDNN). The same torch computation on identical inputs gives other bits on
    another CPU (the shipped policy's actions differed by 1.5e-6 between an AMD EPYC and the
    machine that wrote ``tests/data/adapters_regression.safetensors``), and a closed-loop
    episode carries such a difference to another return: episodes replay bit for bit on a
    CPU like the one that played them."""
    found = {}
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        lines = []
    for line in lines:
        key, _, value = line.partition(":")
        field = {"vendor_id": "cpu_vendor", "model name": "cpu_model"}.get(key.strip())
        if field and field not in found:
            found[field] = value.strip()
    torch = sys.modules.get("torch")
    if torch is not None:
        found["cpu_capability"] = torch.backends.cpu.get_cpu_capability()
        found["torch_build"] = torch.__version__
    return found
