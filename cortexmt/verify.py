"""``cortexmt-leaderboard verify``: play some of a results file's episodes again and check
their scores and returns bit for bit against the file.

A results file records what reproduces each episode: agent, options, checkpoint (path and
SHA-256), commit, split, observation scale (image size, render size), the command (whose
``--batch-size`` fixes the lockstep batches), the threads per worker and, for a few-shot run,
its adaptation. An episode repeats
exactly only if all of these do, and two of them are easy to miss:

* The batch: a torch agent's forward pass over a batch of 10 rows can give a row other bits
  than the same row alone (seen here: ``torch.nn.Linear`` on 1 row vs inside 10, at one
  thread), so an episode is replayed inside the whole batch the run played it in.
* The threads: floating-point sums depend on the torch thread count, so the replay runs at
  the run's threads per worker (recorded since the harness records them; inferred from the
  run's cores and workers before that, and said so).

What verify cannot hold fixed is said in its report: the code (this checkout against the
recorded commit) and the CPU. It refuses, rather than replaying, when the weights' hash or
the simulators' pinned versions differ, since no equality would be expected then.

A run played on another CPU (or torch build) cannot replay bit for bit: the kernels round
differently and a closed-loop episode carries that to another return. ``statistical`` checks
it as far as that allows: the replayed episodes are other draws of the same episodes, so
their scores, paired seed by seed with the recorded ones, must differ by no more than chance
(:data:`CONSISTENT_WITHIN` paired standard errors). That catches a shifted result (scores
edited or from other weights or code), not one edited episode among many.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.metadata
import itertools
import json
import platform
import random
import re
import shlex
import subprocess
import sys
import tempfile
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cortexmt.agents import Agent, AgentError, TaskInfo, load_agent
from cortexmt.evaluation import (
    EvalConfig,
    EvaluationError,
    checkpoint_path,
    checkpoint_record,
    replay_batches,
    torch_threads,
)
from cortexmt.leaderboard import migrated, observation_of, read_json
from cortexmt.metrics import mean_and_standard_error
from cortexmt.provenance import CPU_FIELDS, cpu, git_commit

#: The packages whose versions define the benchmark's physics and rendering (pyproject.toml
#: pins them exactly).
SIMULATORS = ("mujoco", "metaworld", "dm-control", "gymnasium-robotics", "gymnasium")
#: The checkout this package runs from: recorded relative paths and commits are its.
PROJECT = Path(__file__).resolve().parent.parent
#: How the harness's own command line appears in a results file.
HARNESS = "cortexmt-eval"
#: A statistical verification passes when the mean of the replayed - recorded scores lies
#: within this many paired standard errors of 0 (an honest run fails 0.3 % of the time).
CONSISTENT_WITHIN = 3.0


class VerifyError(RuntimeError):
    """A results file that cannot be replayed as recorded: verification refused, not failed."""


@dataclass(frozen=True)
class Replayed:
    """One episode as the file records it and as it played again."""

    task: str
    seed: int
    chosen: bool
    recorded: dict[str, Any]
    replayed: dict[str, Any] | None  # None: its task's adaptation differed, not replayed

    @property
    def equal(self) -> bool:
        return self.replayed is not None and all(
            self.recorded[key] == self.replayed[key] for key in ("score", "return")
        )


@dataclass
class Verification:
    path: Path
    seed: int
    per_task: int
    batch_size: int
    episodes: list[Replayed] = field(default_factory=list)
    #: Tasks whose adaptation, made again, did not give the recorded file (its hash).
    adaptation_mismatches: dict[str, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    #: Compared as paired samples (:data:`CONSISTENT_WITHIN`), not bit for bit.
    statistical: bool = False

    @property
    def ok(self) -> bool:
        if self.adaptation_mismatches:
            return False
        if not self.statistical:
            return all(e.equal for e in self.episodes)
        by_task = self._score_differences()
        if not any(any(d) for d in by_task.values()):
            return True  # every score as recorded (returns may differ by rounding)
        mean, error = mean_and_standard_error(by_task)
        if not error:  # no spread to judge a difference by (or one episode of a task)
            return False
        return abs(mean) <= CONSISTENT_WITHIN * error

    def _score_differences(self) -> dict[str, list[float]]:
        """Replayed - recorded score of each replayed episode, by task."""
        by_task: dict[str, list[float]] = {}
        for e in self.episodes:
            if e.replayed is not None:
                by_task.setdefault(e.task, []).append(e.replayed["score"] - e.recorded["score"])
        return by_task

    def report(self) -> str:
        lines = [
            f"verify {self.path}: episodes chosen per task: {self.per_task} (--seed {self.seed})"
        ]
        lines += [f"  {note}" for note in self.notes]
        for task in dict.fromkeys(e.task for e in self.episodes):
            lines += ["", *_task_table(task, [e for e in self.episodes if e.task == task])]
        lines += ["", *self._explanation(), self._summary()]
        return "\n".join(lines)

    def _summary(self) -> str:
        equal = sum(e.equal for e in self.episodes)
        chosen = sum(e.chosen for e in self.episodes)
        counts = (
            f"{equal} of {len(self.episodes)} replayed episodes equal ({chosen} chosen, "
            f"the rest their batchmates in batches of {self.batch_size})"
        )
        if not self.statistical:
            return f"{'all equal' if self.ok else 'MISMATCH'}: {counts}"
        mean, error = mean_and_standard_error(self._score_differences())
        spread = f" ± {error:.2f}" if error is not None else " (a task has 1 episode: no error)"
        verdict = "consistent" if self.ok else "INCONSISTENT"
        return (
            f"{verdict}: replayed - recorded score {mean:+.2f}{spread}, mean over tasks with its "
            f"paired standard error (consistent: every score equal, or the mean within "
            f"{CONSISTENT_WITHIN:g} paired errors of 0); {counts}"
        )

    def _explanation(self) -> list[str]:
        if self.ok:
            return []
        lines = [
            f"adaptation of {task} differs: {why} (its episodes were not replayed)"
            for task, why in self.adaptation_mismatches.items()
        ]
        if self.statistical:
            return [
                *lines,
                "Replayed with the recorded configuration on the pinned simulators: the recorded "
                "scores are further from these than another CPU's rounding explains, so they "
                "were not produced by this configuration (or by other code; see the notes above).",
            ]
        for e in self.episodes:
            if e.replayed is not None and not e.equal:
                lines.append(
                    f"{e.task} seed {e.seed}: recorded score {e.recorded['score']!r} return "
                    f"{e.recorded['return']!r}, replayed score {e.replayed['score']!r} return "
                    f"{e.replayed['return']!r}"
                )
        lines.append(
            "Replayed with the recorded agent, options, weights, split, observation scale, "
            "batches and threads, on the pinned simulators: the recorded numbers were not "
            "produced by this configuration, or by other code or another CPU (see the notes above)."
        )
        return lines


def _task_table(task: str, episodes: list[Replayed]) -> list[str]:
    lines = [
        f"{task} (* chosen, others played in the same batch)",
        "| seed | recorded score | recorded return | replayed score | replayed return | equal |",
        "|---|---|---|---|---|---|",
    ]
    for e in episodes:
        replayed = [repr(e.replayed[k]) for k in ("score", "return")] if e.replayed else ["-"] * 2
        lines.append(
            f"| {e.seed}{'*' if e.chosen else ''} | {e.recorded['score']!r} | "
            f"{e.recorded['return']!r} | {' | '.join(replayed)} | {'yes' if e.equal else 'NO'} |"
        )
    return lines


# --- what the file records ---------------------------------------------------------------


def load_results(path: Path, schema: dict[str, Any]) -> dict[str, Any]:
    """The results file (migrated to the current schema version), checked against the
    leaderboard's schema only: verify replays any results file (one task, a few episodes),
    not just complete submissions."""
    import jsonschema

    data = migrated(path, read_json(path, follow_symlinks=True))
    error = jsonschema.exceptions.best_match(
        jsonschema.Draft202012Validator(schema).iter_errors(data)
    )
    if error is not None:
        where = "/".join(str(p) for p in error.path) or "(top level)"
        raise VerifyError(f"{path}: not a results file: field {where}: {error.message}")
    return data


def harness_arguments(data: dict[str, Any]) -> list[str] | None:
    """The recorded ``cortexmt-eval`` command's arguments; ``None`` if the file records
    another command (a script of its own), whose settings cannot be read."""
    try:
        words = shlex.split(data["command"])
    except ValueError:
        return None
    if not words or Path(words[0]).name != HARNESS:
        return None
    return words[1:]


def option(arguments: list[str], name: str) -> str | None:
    """The last value of ``--name VALUE`` or ``--name=VALUE`` (argparse keeps the last)."""
    value = None
    for index, word in enumerate(arguments):
        if word == name and index + 1 < len(arguments):
            value = arguments[index + 1]
        elif word.startswith(name + "="):
            value = word[len(name) + 1 :]
    return value


def recorded_batch_size(data: dict[str, Any], arguments: list[str] | None) -> tuple[int, str]:
    """The lockstep batch size of the run, and how it is known: the command's
    ``--batch-size``, else ``cortexmt-eval``'s default at the recorded commit."""
    if arguments is None:
        raise VerifyError(
            f"the file records the command {data['command']!r}, not a {HARNESS} command, so the "
            "lockstep batch size its episodes were played in is unknown (and an episode of a "
            "batched agent can depend on its batch)"
        )
    given = option(arguments, "--batch-size")
    if given is not None:
        return int(given), "--batch-size in the recorded command"
    source = git_show(data["commit"], "cortexmt/cli/eval.py")
    found = re.search(r'"--batch-size",\s*type=int,\s*default=(\d+)', source or "")
    if found is None:
        raise VerifyError(
            f"the recorded command gives no --batch-size and {HARNESS}'s default at commit "
            f"{data['commit']} cannot be read (not in this checkout: fetch it), so the lockstep "
            "batch size is unknown"
        )
    return int(found.group(1)), f"{HARNESS}'s default at commit {data['commit'][:10]}"


def recorded_threads(data: dict[str, Any], arguments: list[str] | None) -> tuple[int, str]:
    """The torch threads each worker played with, and how they are known."""
    hardware = data["hardware"]
    if isinstance(hardware.get("threads_per_worker"), int):
        return hardware["threads_per_worker"], "recorded"
    given = option(arguments or [], "--threads")
    if given is not None:
        return int(given), "--threads in the recorded command"
    cpus, workers = hardware.get("cpus"), hardware.get("workers", 1)
    if not isinstance(cpus, int) or not isinstance(workers, int) or workers < 1:
        return 1, "not recorded (1 assumed)"
    threads = max(1, cpus // workers)
    return threads, (
        f"inferred: {cpus} cpus / {workers} workers (files of this age do not record them, nor "
        "an OMP_NUM_THREADS that set fewer)"
    )


def recorded_config(path: Path, data: dict[str, Any]) -> tuple[EvalConfig, list[str]]:
    """The run's :class:`EvalConfig` as far as an episode depends on it, and notes on how
    its batch size and threads are known."""
    arguments = harness_arguments(data)
    batch_size, batch_source = recorded_batch_size(data, arguments)
    threads, threads_source = recorded_threads(data, arguments)
    adaptation = data.get("adaptation") or {}
    named = option(arguments or [], "--checkpoint")
    config = EvalConfig(
        agent=data["agent"],
        tasks=tuple(data["tasks"]),
        split=data["split"],
        episodes=data["episodes_per_task"],
        checkpoint=_checkpoint_to_load(data["checkpoint"], named),
        agent_options=tuple((data.get("agent_options") or {}).items()),
        batch_size=batch_size,
        observation=observation_of(path, data),
        threads=threads,
        fewshot_demos=adaptation.get("demos", 0),
        adapt=adaptation.get("method", "te-search"),
    )
    notes = [
        f"batch size {batch_size} ({batch_source})",
        f"threads per worker: {threads} ({threads_source})",
    ]
    return config, notes


def _checkpoint_to_load(recorded: dict[str, Any] | None, named: str | None) -> str | None:
    """The weights file to load as the run did: the recorded one where the command named one,
    ``None`` (the agent's default) where it named none."""
    if named is None:
        return None
    return str(resolve(recorded["path"] if recorded is not None else named))


def git_show(commit: str, path: str) -> str | None:
    """``path`` at ``commit`` of this checkout, or ``None`` where that cannot be read."""
    try:
        shown = subprocess.run(
            ["git", "show", f"{commit}:{path}"], capture_output=True, text=True, cwd=PROJECT
        )
    except OSError:
        return None
    return shown.stdout if shown.returncode == 0 else None


# --- refusals ------------------------------------------------------------------------------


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
    """Refuses when the simulators installed are not those pinned at the results' commit;
    returns a note (saying so when the commit's pins cannot be read)."""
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
        raise VerifyError(f"simulator pins differ: {'; '.join(differ)}")
    return "simulator pins: " + ", ".join(f"{n}=={v}" for n, v in pins.items()) + " (as installed)"


def resolve(recorded: str) -> Path:
    """A recorded checkpoint path: as given if it exists from here, else from the checkout
    (runs record paths relative to the folder they ran in, the checkout's root)."""
    path = Path(recorded)
    return path if path.is_absolute() or path.exists() else PROJECT / path


def check_weights(recorded: dict[str, Any] | None, path: str | None) -> None:
    """Refuses weights other than those the run played (by SHA-256), and weights where the
    run recorded none."""
    if recorded is None:
        if path is not None:
            raise VerifyError(
                f"the results record no checkpoint, but the agent plays {path}: the weights the "
                "run played are unknown"
            )
        return
    if path is None or not Path(path).is_file():
        raise VerifyError(f"checkpoint {recorded['path']}: no such file here ({path})")
    found = checkpoint_record(path)["sha256"]
    if found != recorded["sha256"]:
        raise VerifyError(
            f"checkpoint {path}: its SHA-256 is {found}, the results were played with "
            f"{recorded['sha256']}"
        )


def load_checked_agent(config: EvalConfig, data: dict[str, Any]) -> Agent:
    """The recorded agent on the recorded weights (checked by hash before loading a named
    file, and after loading for an agent's default weights)."""
    if config.checkpoint is not None:
        check_weights(data["checkpoint"], config.checkpoint)
    try:
        agent = load_agent(config.agent, config.checkpoint, **dict(config.agent_options))
    except (AgentError, KeyError, ValueError) as error:
        raise VerifyError(f"agent {config.agent!r} cannot be loaded here: {error}") from None
    if config.checkpoint is None:
        check_weights(data["checkpoint"], checkpoint_path(None, agent))
    return agent


# --- the replay ------------------------------------------------------------------------------


def choose_episodes(data: dict[str, Any], per_task: int, seed: int) -> dict[str, list[int]]:
    """``per_task`` reset seeds of each task, drawn at random from ``seed``."""
    generator = random.Random(seed)
    chosen = {}
    for task, entry in data["tasks"].items():
        seeds = [episode["seed"] for episode in entry["episodes"]]
        chosen[task] = sorted(generator.sample(seeds, min(per_task, len(seeds))))
    return chosen


def batches_to_replay(
    config: EvalConfig, chosen: dict[str, list[int]]
) -> list[tuple[str, tuple[int, ...]]]:
    """The run's batches that hold a chosen episode, each whole."""
    batches = config.batches()
    for task, seeds in chosen.items():
        played = {s for t, batch in batches if t == task for s in batch}
        if not set(seeds) <= played:
            raise VerifyError(
                f"{task}: seeds {sorted(set(seeds) - played)} are not among the episodes the "
                f"harness plays for split {config.split!r} ({config.episodes} per task)"
            )
    return [(t, batch) for t, batch in batches if set(batch) & set(chosen.get(t, ()))]


def verify(
    path: Path,
    schema: dict[str, Any],
    per_task: int = 3,
    seed: int | None = None,
    checkpoint: Path | None = None,
    say: Callable[[str], None] = lambda line: print(line, file=sys.stderr),
    workers: int = 1,
    statistical: bool = False,
) -> Verification:
    """Replays ``per_task`` episodes of each task of the results file at ``path`` (with the
    rest of their batches) and compares them with the file; raises :class:`VerifyError`
    where the replay cannot be the run's (weights, simulators, an unknown batch size).
    ``checkpoint``: the recorded weights found elsewhere (a file since replaced at the
    recorded path, say), held to the same hash. ``workers``: processes replaying batches at
    once, each loading the weights checked here and playing at the run's threads.
    ``statistical``: a run of another CPU is replayed and compared as paired samples, not
    refused (see the module's docstring)."""
    if per_task < 1:
        raise ValueError(f"episodes per task must be >= 1, got {per_task}")
    seed = random.SystemRandom().randrange(2**32) if seed is None else seed
    data = load_results(path, schema)
    config, notes = recorded_config(path, data)
    if checkpoint is not None:
        config = _elsewhere(config, data, checkpoint)
    notes.insert(0, check_simulators(data["commit"]))
    notes.append(_provenance_note(data))
    chosen = choose_episodes(data, per_task, seed)
    batches = batches_to_replay(config, chosen)
    result = Verification(
        path, seed, per_task, config.batch_size, notes=notes, statistical=statistical
    )
    say(f"verify: --seed {seed}; {len(batches)} batches to replay")
    agent = load_checked_agent(config, data)
    notes.append(check_cpu(data["hardware"], statistical))  # torch is loaded now, if used
    with tempfile.TemporaryDirectory(prefix="cortexmt-verify-") as scratch:
        adaptations = adaptation_files(data, agent, config, Path(scratch), result, say)
        playable = [b for b in batches if b[0] not in result.adaptation_mismatches]
        replayed = _replay(config, playable, agent, adaptations, say, workers)
    recorded = {t: {e["seed"]: e for e in entry["episodes"]} for t, entry in data["tasks"].items()}
    for task, batch in batches:
        for s in batch:
            result.episodes.append(
                Replayed(task, s, s in chosen[task], recorded[task][s], replayed.get((task, s)))
            )
    return result


def _elsewhere(config: EvalConfig, data: dict[str, Any], checkpoint: Path) -> EvalConfig:
    if data["checkpoint"] is None:
        raise VerifyError(f"--checkpoint {checkpoint}: the results record no weights to replace")
    return dataclasses.replace(config, checkpoint=str(checkpoint))


def _replay(config, batches, agent, adaptations, say, workers) -> dict[tuple[str, int], dict]:
    episodes = {}
    try:
        for task, seeds, played in replay_batches(config, batches, agent, adaptations, workers):
            say(f"verify: replayed {task} seeds {seeds[0]}..{seeds[-1]}")
            episodes.update({(task, e["seed"]): e for e in played})
    except EvaluationError as error:
        raise VerifyError(f"the replay stopped: {error}") from None
    return episodes


def _provenance_note(data: dict[str, Any]) -> str:
    """What verify does not hold fixed: the code (and the CPU, where the file does not say
    which played it; :func:`check_cpu` refuses another one where it does)."""
    here = git_commit()
    code = "the same commit" if here == data["commit"] else f"this checkout's {here[:10]}"
    recorded = data["hardware"]
    machine = f"{recorded.get('machine', '?')}, {recorded.get('cpus', '?')} cpus"
    return (
        f"code: recorded commit {data['commit'][:10]}, replayed with {code}; CPU: recorded "
        f"{machine}, here {platform.machine()}"
    )


def _cpu_text(description: dict[str, Any]) -> str:
    return " / ".join(str(description[k]) for k in CPU_FIELDS if k in description) or "unknown"


def check_cpu(hardware: dict[str, Any], statistical: bool = False) -> str:
    """Refuses a file played on another CPU than this one (vendor, model, torch's instruction
    set) or by another torch build (:func:`cortexmt.provenance.cpu`), unless ``statistical``:
    the same torch computation rounds differently there, so its episodes cannot be replayed
    bit for bit. Returns a note; for files that do not record their CPU (written before the
    harness recorded it), that the replay holds only on a CPU like the run's."""
    here = cpu()
    recorded = {k: hardware[k] for k in CPU_FIELDS if k in hardware}
    if not recorded:
        return (
            f"CPU played on: not recorded (files of this age; here {_cpu_text(here)}): a torch "
            "agent's episodes replay bit for bit only on a CPU like the run's, so a mismatch "
            "may be the CPU's (leaderboard/verification/README.md)"
        )
    differ = {k: v for k, v in recorded.items() if k in here and here[k] != v}
    if differ and statistical:
        return (
            f"CPU: played on {_cpu_text(recorded)}, here {_cpu_text(here)}: compared as paired "
            "samples, not bit for bit"
        )
    if differ:
        raise VerifyError(
            f"the run was played on another CPU or torch build ({_cpu_text(recorded)}; here "
            f"{_cpu_text(here)}): torch's float kernels round differently there, and an "
            "episode carries that to another return, so it cannot be replayed bit for bit "
            "here; verify it on a machine with the run's CPU, or with --statistical"
        )
    return f"CPU: {_cpu_text(recorded)} (as recorded)"


# --- few-shot adaptations ----------------------------------------------------------------------


def adaptation_files(
    data: dict[str, Any], agent: Agent, config: EvalConfig, folder: Path, result, say
) -> dict[str, str]:
    """Each adapted task's adaptation file, as the run played it: rebuilt from the state the
    results file holds where that gives the recorded file (its SHA-256), else adapted again
    from the same demos (it must give the recorded file, but for a statistical verification).
    Mismatches go to ``result``."""
    adaptation = data.get("adaptation")
    if adaptation is None:
        return {}
    files = {}
    for task, record in adaptation["tasks"].items():
        path = folder / f"{task}.safetensors"
        writers = _writers(record, adaptation["method"])
        if _rebuilt_from_record(record, writers, path):
            result.notes.append(f"{task}: adaptation from the results file's state")
        else:
            say(f"verify: adapting to {task} again from its {adaptation['demos']} demos")
            if _adapt_again(agent, task, adaptation, writers, config, path):
                result.notes.append(f"{task}: adapted again, the recorded file's hash")
            elif result.statistical:  # another CPU's adaptation: part of what is compared
                result.notes.append(
                    f"{task}: adapted again, other arrays than the recorded file; its "
                    "episodes are played with them"
                )
            else:
                result.adaptation_mismatches[task] = (
                    f"adapted again from demos {record['demo_seeds']}, it gives other arrays "
                    f"than the recorded file {record['sha256']}"
                )
                continue
        files[task] = str(path)
    return files


def _writers(record: dict[str, Any], method: str) -> list:
    """Ways :func:`cortexmt.fewshot.prepare` has written an adaptation file from its arrays
    (today's one metadata entry, and the three entries of text of files written before it):
    each ``write(arrays, path)``; the recorded hash says which one a run used."""
    from safetensors.numpy import save_file

    from cortexmt import fewshot

    older = {
        "seconds": f"{record['seconds']:.2f}",
        "demo_seeds": ",".join(map(str, record["demo_seeds"])),
        "method": method,
    }
    return [
        lambda arrays, path: fewshot.write_adaptation(
            path, arrays, record["seconds"], record["demo_seeds"], method
        ),
        lambda arrays, path: save_file(arrays, str(path), older),
    ]


def _written_as_recorded(arrays: dict, writers: list, record: dict, path: Path) -> bool:
    """Writes ``arrays`` each way in turn until the file is the recorded one."""
    for write in writers:
        write(arrays, path)
        if record["sha256"] in file_hashes(path):
            return True
    return False


def _rebuilt_from_record(record: dict[str, Any], writers: list, path: Path) -> bool:
    """Writes the recorded state as the adaptation file; ``True`` if it is the recorded file.
    The state is kept flattened and as float64: it is tried as flat float32 arrays (what
    agents return), then float64, and the recorded hash decides."""
    if "state" not in record:
        return False
    return any(
        _written_as_recorded(
            {k: np.asarray(v, dtype) for k, v in record["state"].items()}, writers, record, path
        )
        for dtype in (np.float32, np.float64)
    )


def _adapt_again(
    agent: Agent, task: str, adaptation: dict, writers: list, config: EvalConfig, path: Path
) -> bool:
    """Adapts to ``task`` again from the run's demos; ``True`` if that gives its file."""
    from cortexmt import fewshot
    from cortexmt.datasets import DatasetError

    try:
        demos, seeds = fewshot.demonstrations(task, adaptation["demos"], config.observation)
    except DatasetError as error:
        raise VerifyError(
            f"{task}: its adaptation is not in the results file (only its hash), and adapting "
            f"again needs its demonstrations under $CORTEXMT_HOME: {error}"
        ) from None
    record = adaptation["tasks"][task]
    if seeds != record["demo_seeds"]:
        raise VerifyError(
            f"{task}: the run adapted from demo seeds {record['demo_seeds']}, found {seeds}"
        )
    with torch_threads(config.threads):
        state = agent.adapt(TaskInfo.of(task), demos, adaptation["method"])
    arrays = {k: np.ascontiguousarray(v) for k, v in state.items()}
    return _written_as_recorded(arrays, writers, record, path)


def file_hashes(path: Path) -> set[str]:
    """The SHA-256 a safetensors file has under every order of its metadata keys.
    safetensors writes the metadata from a hash map, in an order that changes from one
    process to the next, so the same arrays and metadata make files of several hashes (of
    the 15 adaptations of one committed run, 5 come out in the order written today)."""
    raw = path.read_bytes()
    size = int.from_bytes(raw[:8], "little")
    header, body = json.loads(raw[8 : 8 + size]), raw[8 + size :]
    metadata = header.pop("__metadata__", None)
    orders = itertools.permutations(metadata) if metadata else [()]
    hashes = {hashlib.sha256(raw).hexdigest()}
    for order in orders:
        front = {"__metadata__": {k: metadata[k] for k in order}} if metadata else {}
        text = json.dumps({**front, **header}, separators=(",", ":")).encode()
        text += b" " * (-len(text) % 8)
        hashes.add(hashlib.sha256(len(text).to_bytes(8, "little") + text + body).hexdigest())
    return hashes
