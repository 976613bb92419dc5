"""What must hold of this machine before a replay, and how it compares with the run's: the
simulators pinned at the run's commit (else not verifiable), and the CPU and torch build
(the same: compared bit for bit; another: as paired samples)."""

from __future__ import annotations

import importlib.metadata
import platform
import re
import tomllib
from typing import Any

from cortexmt.provenance import CPU_FIELDS, cpu, git_commit
from cortexmt.verification.inputs import NotVerifiable
from cortexmt.verification.recorded import git_show

#: The packages whose versions define the benchmark's physics and rendering (pyproject.toml
#: pins them exactly).
SIMULATORS = ("mujoco", "metaworld", "dm-control", "gymnasium-robotics", "gymnasium")


def pinned_simulators(pyproject: str) -> dict[str, str]:
    """The exact (``==``) pins of :data:`SIMULATORS` among a pyproject's dependencies."""
    pins = {}
    for requirement in tomllib.loads(pyproject)["project"]["dependencies"]:
        name, sep, version = requirement.partition("==")
        name = re.sub(r"\[.*\]", "", name).strip().lower().replace("_", "-")
        if sep and name in SIMULATORS:
            pins[name] = version.split(";")[0].strip()
    return pins


def installed_versions() -> dict[str, str | None]:
    versions: dict[str, str | None] = {}
    for name in SIMULATORS:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def check_simulators(commit: str) -> str:
    """Not verifiable when the simulators installed are not those pinned at the results'
    commit; returns a note (saying so when the commit's pins cannot be read)."""
    pyproject = git_show(commit, "pyproject.toml")
    if pyproject is None:
        return (
            f"simulator pins: cannot be checked, commit {commit} is not in this checkout "
            "(fetch it to check them)"
        )
    pins, installed = pinned_simulators(pyproject), installed_versions()
    differ = [
        f"{name} {version} at the results' commit, {installed[name] or 'not'} installed"
        for name, version in pins.items()
        if installed[name] != version
    ]
    if differ:
        raise NotVerifiable(f"simulator pins differ: {'; '.join(differ)}")
    return "simulator pins: " + ", ".join(f"{n}=={v}" for n, v in pins.items()) + " (as installed)"


def _cpu_text(description: dict[str, Any]) -> str:
    return " / ".join(str(description[k]) for k in CPU_FIELDS if k in description) or "unknown"


def replay_mode(hardware: dict[str, Any]) -> tuple[str, str]:
    """``exact`` where the file records this machine's CPU (vendor, model, torch's
    instruction set) and torch build (:func:`cortexmt.provenance.cpu`; torch's fields only
    once an agent has loaded it), else ``reproduced``; and a note saying which."""
    here = cpu()
    recorded = {k: hardware[k] for k in CPU_FIELDS if k in hardware}
    compared = [k for k in recorded if k in here]
    if not compared:
        return "reproduced", (
            f"CPU played on: not recorded (files of this age; here {_cpu_text(here)}): compared "
            "as paired samples, not bit for bit"
        )
    if any(here[k] != recorded[k] for k in compared):
        return "reproduced", (
            f"CPU: played on {_cpu_text(recorded)}, here {_cpu_text(here)}: torch's float "
            "kernels round differently there, so compared as paired samples, not bit for bit"
        )
    return "exact", f"CPU: {_cpu_text(recorded)} (as recorded): compared bit for bit"


def provenance_note(data: dict[str, Any]) -> str:
    """What verify does not hold fixed: the code."""
    here = git_commit()
    code = "the same commit" if here == data["commit"] else f"this checkout's {here[:10]}"
    recorded = data["hardware"]
    machine = f"{recorded.get('machine', '?')}, {recorded.get('cpus', '?')} cpus"
    return (
        f"code: recorded commit {data['commit'][:10]}, replayed with {code}; machine: recorded "
        f"{machine}, here {platform.machine()}"
    )
