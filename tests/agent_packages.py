"""Agents installed the way a user's package installs them: modules and an entry-point
table on ``sys.path``, so the tests go through the same registry as ``pip install``."""

from __future__ import annotations

import importlib
import sys
import textwrap
from pathlib import Path


def install_agent_package(
    site: Path, name: str, modules: dict[str, str], entry_points: str, monkeypatch
) -> Path:
    """Writes ``modules`` (module name -> source) and a ``name`` distribution whose
    ``[cortexmt.agents]`` entry points are ``entry_points`` into ``site``, puts it first on
    ``sys.path`` for the test, and forgets any earlier import of those modules."""
    site.mkdir(parents=True, exist_ok=True)
    for module, source in modules.items():
        (site / f"{module}.py").write_text(source)
        sys.modules.pop(module, None)
    info = site / f"{name.replace('-', '_')}-1.0.dist-info"
    info.mkdir(exist_ok=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(textwrap.dedent(entry_points))
    monkeypatch.syspath_prepend(str(site))
    importlib.invalidate_caches()
    return site
