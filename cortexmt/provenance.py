"""Where CortexMT keeps its caches, and what code produced an artefact."""

from __future__ import annotations

import os
import subprocess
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
