"""The evaluation harness: any registered agent, scored the same way on the same episodes.

Episodes are fixed by split and index (validation seeds 400+i, test seeds 500+i) and run
in fixed lockstep batches of one task, so a score never depends on scheduling. Finished
batches are journalled (one SQLite transaction each, :mod:`cortexmt.journal`) next to the
output file; an interrupted run picks up from the journal and never recomputes a finished
episode, provided it plays the same weights (the journal holds the checkpoint's hash).

Batches are played by :func:`cortexmt.lockstep.run_batch`, here, in local worker processes
or on Ray actors. Whatever goes wrong is an :class:`EvaluationError` naming agent, task and
step (or the file): an agent that misbehaves in a batch (:mod:`cortexmt.lockstep`), a
worker process that dies twice on one batch (once is reported and the batch played again).
Worker processes never outlive the run that started them.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import platform
import sys
import tempfile
import threading
import time
import warnings
from collections.abc import Iterator, Sequence
from contextlib import ExitStack, closing, contextmanager, nullcontext
from dataclasses import asdict, dataclass, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from cortexmt import devices, fewshot
from cortexmt.agents import (
    Agent,
    check_device,
    import_path_of,
    path_safe_name,
)
from cortexmt.atomic import write_atomically
from cortexmt.catalogue import CATALOGUE, DEFAULT_OBSERVATION, ObservationConfig
from cortexmt.journal import Journal
from cortexmt.lockstep import EvaluationError, forget_agents, keep_agent, load_to_play, run_batch
from cortexmt.metrics import aggregates
from cortexmt.provenance import cpu, git_commit
from cortexmt.workers import (
    WorkerError,
    capped_by_user,
    play_in_workers,
    usable_cores,
)

#: The results schema (``leaderboard/schema.json``); version 2 added ``render_size``.
SCHEMA_VERSION = 2
FIRST_SEED = {"val": 400, "test": 500}
#: Where batches are played: this machine's worker processes, or Ray actors.
BACKENDS = ("local", "ray")

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class EvalConfig:
    agent: str
    tasks: tuple[str, ...]
    split: str = "test"
    episodes: int = 100
    checkpoint: str | None = None
    #: Keyword options for the agent's constructor, as (key, value) string pairs.
    agent_options: tuple[tuple[str, str], ...] = ()
    #: Processes that play batches: worker processes, or Ray actors (``None``, Ray only: as
    #: many as the cluster's CPUs hold at ``threads`` each).
    workers: int | None = 1
    batch_size: int = 10
    #: The scale of the frames the agent sees (image size, render size before the crop).
    observation: ObservationConfig = DEFAULT_OBSERVATION
    video_dir: str | None = None
    #: Few-shot setting: demonstrations per unseen task the agent adapts from (0: off).
    fewshot_demos: int = 0
    #: The agent's adaptation method in the few-shot setting (e.g. ``te-search``).
    adapt: str = "te-search"
    #: Math-library threads of each process that plays episodes. ``None``: the cores shared
    #: among the workers. Floating-point sums depend on the thread count, so a torch agent's
    #: episodes are bit-identical across ``workers`` only at one fixed ``threads``.
    threads: int | None = None
    #: Seconds an agent's ``act`` (or ``reset``) may take before the run stops naming agent,
    #: task and step (``None``: no limit). It changes no episode, so no journal holds it.
    step_timeout: float | None = None
    #: ``local`` (worker processes) or ``ray`` (actors on the Ray cluster at ``address``,
    #: ``None``: a Ray instance started on this machine for the run). Scores do not depend
    #: on it, so no journal holds it.
    backend: str = "local"
    address: str | None = None
    #: Where agents that run torch models put them (``cpu``, ``cuda``, ``cuda:N``).
    device: str = "cpu"
    command: str = ""

    def __post_init__(self) -> None:
        if self.split not in FIRST_SEED:
            raise ValueError(f"split must be one of {sorted(FIRST_SEED)}, got {self.split!r}")
        if not 0 < self.episodes <= 100:
            raise ValueError(
                f"episodes must be in 1..100 (seeds stay in the split), got {self.episodes}"
            )
        if self.fewshot_demos < 0:
            raise ValueError(f"fewshot_demos must be >= 0, got {self.fewshot_demos}")
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")
        if self.address is not None and self.backend != "ray":
            raise ValueError("an address is a Ray cluster's: it needs backend 'ray'")
        if self.workers is None and self.backend != "ray":
            raise ValueError("workers=None (as many as the cluster holds) needs backend 'ray'")
        if (self.workers is not None and self.workers < 1) or self.batch_size < 1:
            raise ValueError("workers and batch_size must be >= 1")
        devices.check_name(self.device)
        if "device" in dict(self.agent_options):
            raise ValueError("the device is not an agent option: use --device")
        if self.threads is not None and self.threads < 1:
            raise ValueError(f"threads must be >= 1, got {self.threads}")
        if self.step_timeout is not None and not self.step_timeout > 0:  # NaN included
            raise ValueError(f"step_timeout must be > 0 seconds, got {self.step_timeout}")
        if not isinstance(self.observation, ObservationConfig):
            raise ValueError(f"observation must be an ObservationConfig, got {self.observation!r}")
        for task in self.tasks:
            CATALOGUE.get(task)

    def batches(self) -> list[tuple[str, tuple[int, ...]]]:
        """The fixed (task, seeds) batches of this run."""
        first = FIRST_SEED[self.split]
        seeds = [first + i for i in range(self.episodes)]
        return [
            (task, tuple(seeds[i : i + self.batch_size]))
            for task in self.tasks
            for i in range(0, len(seeds), self.batch_size)
        ]

    def fingerprint(self, checkpoint: dict[str, Any] | None = None) -> dict[str, Any]:
        """What a resumed run must share with the interrupted one, code commit, weights and
        CPU included: a results file records one commit, one checkpoint hash and one CPU, so
        its episodes must all come from them. The weights go by hash, not path (a file
        replaced at the same path is other weights, and the same file in another checkout
        of the commit, a worktree at another path, is the same weights): ``checkpoint`` is
        their :func:`checkpoint_record`, by default that of ``self.checkpoint`` (an agent's
        default weights are known once it is loaded)."""
        keys = ("agent", "tasks", "split", "episodes", "batch_size")
        shared = {
            k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items() if k in keys
        }
        shared["image_size"] = self.observation.image_size
        weights = checkpoint or checkpoint_record(self.checkpoint)
        shared["checkpoint"] = (
            {k: v for k, v in weights.items() if k != "path"} if weights else None
        )
        # Absent when unused, so journals of runs without them still resume.
        if self.observation.crops:
            shared["render_size"] = self.observation.render_size
        if self.agent_options:
            shared["agent_options"] = dict(self.agent_options)
        if self.fewshot_demos:
            shared["fewshot"] = {"demos": self.fewshot_demos, "adapt": self.adapt}
        if self.threads is not None:
            shared["threads"] = self.threads
        if self.device != "cpu":
            shared["device"] = self.device
        if self.backend == "local":  # episodes replay bit for bit on the CPU that played them
            shared["cpu"] = cpu()
        return {**shared, "commit": git_commit()}

    def threads_per_process(self) -> int:
        """``threads``, else the cores shared among the workers, or fewer if the user set
        fewer (``OMP_NUM_THREADS``); a Ray actor's 1. A larger value the user set is not
        kept: it is one process's count (``cortexmt-train``'s, say), and each of K workers
        taking it would oversubscribe the cores K-fold."""
        if self.threads is not None:
            return self.threads
        if self.backend == "ray":
            return 1  # what each actor reserves of its node's CPUs
        return capped_by_user(max(1, usable_cores() // self.workers))

    def plays_here(self) -> bool:
        """Whether batches are played in this process (one local worker)."""
        return self.backend == "local" and self.workers == 1


def checkpoint_path(checkpoint: str | None, agent: Agent) -> str | None:
    """The weights file ``agent`` plays: ``checkpoint``, else the default it loaded (the
    ``checkpoint`` its :meth:`Agent.config` reports, as the shipped agents do, if a file);
    ``None`` for an agent without weights."""
    if checkpoint is not None:
        return checkpoint
    default = agent.config().get("checkpoint")
    return str(default) if default is not None and Path(default).is_file() else None


def checkpoint_record(path: str | None) -> dict[str, Any] | None:
    """The weights at ``path`` as a run's journal and results file name them: path,
    SHA-256 and, where the file's metadata names one, the encoder (name and weights hash)
    it was trained on, which loading it requires."""
    if path is None:
        return None
    record = {"path": str(path), "sha256": hashlib.sha256(Path(path).read_bytes()).hexdigest()}
    encoder = _named_encoder(Path(path))
    if encoder is not None:
        record["encoder"] = encoder
    return record


def _named_encoder(path: Path) -> dict[str, Any] | None:
    """The encoder an agent checkpoint's metadata names (``policy_files.save_policy`` writes
    it), or ``None`` for a file that is no safetensors checkpoint or names none."""
    from safetensors import SafetensorError, safe_open

    try:
        with safe_open(str(path), "np") as handle:
            encoder = (handle.metadata() or {}).get("encoder")
        return json.loads(encoder) if encoder is not None else None
    except (SafetensorError, OSError, ValueError):
        return None


# --- the run --------------------------------------------------------------------------


@dataclass
class _Run:
    """One run of a call: what it plays, where its results and journal go, and the agent
    loaded in this process (which describes the agent, adapts it in the few-shot setting
    and, when batches are played here, plays them)."""

    config: EvalConfig
    out: Path
    journal: Journal
    agent: Agent
    checkpoint: dict[str, Any] | None
    adaptation: dict[str, Any] | None
    adaptations: dict[str, str]
    #: Seconds of play to this run's last batch, over every call that played it.
    wall_time: float = 0.0


def _arguments(config: EvalConfig, batches, adaptations: dict[str, str]) -> list[tuple]:
    """``run_batch``'s arguments for each of ``batches`` of ``config``."""
    first = FIRST_SEED[config.split]

    def video(task: str, seeds: tuple[int, ...]) -> str | None:
        if config.video_dir is None or seeds[0] != first:
            return None  # one video per task: its first episode
        return str(Path(config.video_dir) / f"{config.agent}_{task}_seed{first}.mp4")

    return [
        (
            config.agent,
            config.checkpoint,
            task,
            seeds,
            config.observation,
            video(task, seeds),
            config.agent_options,
            adaptations.get(task),
            config.step_timeout,
            config.device,
        )
        for task, seeds in batches
    ]


def _run_batches(
    config: EvalConfig, pending, adaptations: dict[str, str]
) -> Iterator[tuple[str, tuple[int, ...], list[dict]]]:
    for args, episodes in _played(config, _arguments(config, pending, adaptations), {}):
        yield args[2], args[3], episodes


def _played(
    config: EvalConfig, arguments: list[tuple], played_on: dict[str, Any]
) -> Iterator[tuple[tuple, list[dict]]]:
    """Plays ``arguments`` (``run_batch``'s, of one run or several) where ``config`` says:
    in this process, in local worker processes or in Ray actors; yields each batch's
    arguments and episodes as it finishes. ``played_on`` gets what the results record of
    where they were played."""
    played_on["backend"] = config.backend
    if config.backend == "local":
        played_on.update(devices.describe(config.device))
    if config.plays_here():
        with torch_threads(config.threads):
            for args in arguments:
                yield args, run_batch(*args)
        return
    try:
        if config.backend == "ray":
            from cortexmt.ray_backend import play_on_ray

            threads = config.threads_per_process()
            where = (config.address, config.workers, threads, config.device)
            yield from play_on_ray(run_batch, arguments, *where, played_on)
        else:
            sharing = (config.threads_per_process(), config.threads is not None)
            yield from play_in_workers(run_batch, arguments, config.workers, sharing)
    except WorkerError as error:
        raise EvaluationError(str(error)) from None


#: The fingerprint's keys that plan the episodes: a few-shot adaptation depends on none of
#: them (each task's is its own, made from its demos before any episode is played).
EPISODE_PLAN = ("tasks", "split", "episodes", "batch_size")


def adaptation_fingerprint(fingerprint: dict[str, Any]) -> dict[str, Any]:
    """What a saved few-shot adaptation must share with the run reusing it: the run's
    :meth:`EvalConfig.fingerprint` less the plan of its episodes."""
    return {k: v for k, v in fingerprint.items() if k not in EPISODE_PLAN}


@contextmanager
def torch_threads(threads: int | None):
    """This process's math (its batches, a few-shot adaptation) at ``threads`` torch
    threads (unchanged when ``None``)."""
    torch = sys.modules.get("torch") if threads is not None else None
    if torch is None:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def replay_batches(
    config: EvalConfig, batches, agent: Agent, adaptations: dict[str, str], workers: int = 1
) -> Iterator[tuple[str, tuple[int, ...], list[dict]]]:
    """Plays some of ``config``'s batches again as the run played them: the same lockstep
    batches, ``config.threads`` torch threads, each task's adaptation file; in this process
    with ``agent`` (loaded from ``config``), or in ``workers`` local processes that load it
    from ``config`` themselves. ``cortexmt.verify`` checks results with it."""
    if workers == 1:
        forget_agents()
        keep_agent(agent, config.agent, config.checkpoint, config.agent_options, config.device)
    here = replace(config, workers=workers, backend="local", address=None)
    yield from _run_batches(here, batches, adaptations)


def evaluate(
    config: EvalConfig,
    out: str | Path | None,
    progress: bool = True,
    agent: Agent | None = None,
    overwrite: bool = False,
) -> dict[str, Any]:
    """Runs (or resumes) an evaluation and writes its results file; returns the results.

    ``out=None``: nothing is kept (journal and adaptations live in a temporary folder for the
    run). An ``out`` that already holds a file is refused unless ``overwrite`` (a run whose
    results file is not written yet resumes from its journal). ``agent``: an instance to
    score instead of loading ``config.agent`` by name; it lives in this process, so
    ``config.workers`` must be 1 (local backend).
    """
    if out is None:
        with tempfile.TemporaryDirectory(prefix="cortexmt-eval-") as scratch:
            outs = [Path(scratch) / "results.json"]
            return _evaluate([config], outs, progress, agent, keep=False)[0]
    return _evaluate([config], [Path(out)], progress, agent, keep=True, overwrite=overwrite)[0]


def evaluate_many(
    configs: Sequence[EvalConfig],
    outs: Sequence[str | Path],
    progress: bool = True,
    overwrite: bool = False,
) -> list[dict[str, Any]]:
    """Runs (or resumes) several evaluations in one call, their batches fanned out together
    over one backend (``cortexmt-eval --sweep``); each run's results file, journal and
    resume are exactly :func:`evaluate`'s. Returns their results, in order. The runs share
    how they are played (backend, address, workers, threads, device)."""
    paths = [Path(out) for out in outs]
    return _evaluate(list(configs), paths, progress, None, keep=True, overwrite=overwrite)


def _evaluate(
    configs: list[EvalConfig],
    outs: list[Path],
    progress: bool,
    agent: Agent | None,
    keep: bool,
    overwrite: bool = False,
) -> list[dict[str, Any]]:
    _check_runs(configs, outs, agent)
    for config, out in zip(configs, outs, strict=True):
        _check_before_playing(config, out, by_name=agent is None, overwrite=overwrite)
    with ExitStack() as stack:
        # Taken first, so that a second process on an --out is refused before loading anything.
        journals = [
            stack.enter_context(Journal(out, config.batches()).open())
            for config, out in zip(configs, outs, strict=True)
        ]
        forget_agents()
        runs = [
            _prepare(config, out, journal, agent)
            for config, out, journal in zip(configs, outs, journals, strict=True)
        ]
        played_on = _play(runs, progress)
        return [_finish(run, played_on, keep) for run in runs]


def _check_runs(configs: list[EvalConfig], outs: list[Path], agent: Agent | None) -> None:
    """Refuses what cannot be played together: an Agent object anywhere but in this process,
    runs that differ in how they are played, two runs on one results file."""
    playing = ("backend", "address", "workers", "threads", "device", "step_timeout")
    first = configs[0]
    if agent is not None and not (first.plays_here() and first.device == "cpu"):
        raise ValueError(
            "an Agent object is scored in this process, where its own code put it: workers must "
            f"be 1 on the local backend and device 'cpu', got {first.workers} worker(s), backend "
            f"{first.backend!r}, device {first.device!r} (register the agent to fan out)"
        )
    for config in configs[1:]:
        differing = [k for k in playing if getattr(config, k) != getattr(first, k)]
        if differing:
            raise ValueError(f"runs played together must share {', '.join(differing)}")
    if len({out.resolve() for out in outs}) < len(outs):
        raise ValueError("two runs write the same results file")


def _check_before_playing(
    config: EvalConfig, out: Path, by_name: bool, overwrite: bool = False
) -> None:
    """Refuses at once what would otherwise fail later: a checkpoint that is not there
    (found when hashed, after loading) and an ``out`` that is a folder (found when the
    results are written, after the whole run); an ``out`` that holds results already
    (another run's, lost when this one is written) unless ``overwrite``; a step timeout
    where no timer can run; a device the agent does not take or this machine lacks (a Ray
    cluster's GPUs are counted once it is reached); a Ray address nothing answers at."""
    if config.checkpoint is not None and not Path(config.checkpoint).is_file():
        what = "a folder, not a file" if Path(config.checkpoint).is_dir() else "no such file"
        raise EvaluationError(f"checkpoint {config.checkpoint}: {what}")
    if out.is_dir():
        example = out / f"{path_safe_name(config.agent)}-{config.split}.json"
        raise EvaluationError(f"--out {out} is a folder; name the results file, e.g. {example}")
    if (out.exists() or out.is_symlink()) and not overwrite:
        raise EvaluationError(
            f"--out {out} already exists (an earlier run's results): name a new results file, "
            "or replace it with --overwrite (overwrite=True from Python)"
        )
    in_main_thread = threading.current_thread() is threading.main_thread()
    if config.step_timeout is not None and config.plays_here() and not in_main_thread:
        raise ValueError(
            "step_timeout times in-process batches from the main thread only: call from it, "
            "or use workers >= 2"
        )
    if by_name:
        check_device(config.agent, config.device)
    if config.backend == "local":
        devices.check_available(config.device)
    elif config.address is not None:
        from cortexmt.ray_backend import probe

        try:
            probe(config.address)  # before anything loads: an unreachable cluster fails in seconds
        except WorkerError as error:
            raise EvaluationError(str(error)) from None


def _prepare(config: EvalConfig, out: Path, journal: Journal, agent: Agent | None) -> _Run:
    """Loads this process's copy of the agent (a bad name or option fails before anything
    plays), checks that the journal is this run's and, in the few-shot setting, adapts.
    The copy sits on ``config.device`` only if it plays the batches itself: elsewhere it
    would hold device memory that the processes playing them need."""
    here = config.device if config.plays_here() else "cpu"
    if agent is None:
        agent = load_to_play(config.agent, config.checkpoint, config.agent_options, here)
    checkpoint = checkpoint_record(checkpoint_path(config.checkpoint, agent))
    fingerprint = config.fingerprint(checkpoint)
    journal.resume(fingerprint)
    # In-process batches reuse this instance.
    keep_agent(agent, config.agent, config.checkpoint, config.agent_options, here)
    with torch_threads(config.threads):  # its math depends on the threads, like the episodes'
        adaptation, adaptations = _adapt(config, agent, out, adaptation_fingerprint(fingerprint))
    return _Run(
        config, out, journal, agent, checkpoint, adaptation, adaptations, journal.earlier_seconds
    )


def _finish(run: _Run, played_on: dict[str, Any], keep: bool) -> dict[str, Any]:
    """The run's results, written to its file (if ``keep``) before its journal goes."""
    played = [(batch, run.journal.done[batch]) for batch in run.config.batches()]
    results = _results(run.config, run.agent, run.checkpoint, played, run.wall_time, played_on)
    if run.adaptation is not None:
        results["adaptation"] = run.adaptation
    if keep:
        text = json.dumps(results, indent=1) + "\n"
        write_atomically(run.out, lambda temporary: Path(temporary).write_text(text))
    run.journal.delete()  # only now: the results file holds every batch
    return results


def _adapt(
    config: EvalConfig, agent: Agent, out: Path, made_by: dict[str, Any]
) -> tuple[dict | None, dict[str, str]]:
    """Few-shot setting: the adaptation's record for the results, and each adapted task's
    file; ``(None, {})`` outside it. ``made_by``: the run's :func:`adaptation_fingerprint`."""
    if not config.fewshot_demos:
        return None, {}
    records = fewshot.prepare(
        agent, config.tasks, config.fewshot_demos, config.adapt, out, made_by, config.observation
    )
    adaptation = {"method": config.adapt, "demos": config.fewshot_demos, "tasks": records}
    files = {task: str(fewshot.adaptation_dir(out) / f"{task}.safetensors") for task in records}
    return adaptation, files


def _play(runs: list[_Run], progress: bool) -> dict[str, Any]:
    """Plays the batches the runs' journals lack, all runs' together, journalling each in
    its own run's journal as it finishes; returns where they were played."""
    from tqdm import tqdm
    from tqdm.contrib.logging import logging_redirect_tqdm

    owner: dict[tuple, _Run] = {}
    for run in runs:
        pending = [b for b in run.config.batches() if b not in run.journal.done]
        for args in _arguments(run.config, pending, run.adaptations):
            if args in owner:
                raise ValueError(f"{owner[args].out} and {run.out} are the same run")
            owner[args] = run
    total = sum(len(run.config.tasks) * run.config.episodes for run in runs)
    bar = tqdm(
        total=total,
        initial=total - sum(len(args[3]) for args in owner),
        unit="ep",
        desc=runs[0].config.agent if len(runs) == 1 else f"{len(runs)} runs",
        disable=not progress,
    )
    # Reports (a worker's death) go above the bar, not into it.
    reports = logging_redirect_tqdm() if progress else nullcontext()
    played_on: dict[str, Any] = {}
    started = time.time()
    # Closed however the loop ends, so that its workers are stopped at once.
    with bar, reports, closing(_played(runs[0].config, list(owner), played_on)) as played:
        for args, episodes in played:
            run = owner[args]
            run.wall_time = run.journal.earlier_seconds + time.time() - started
            run.journal.add(args[2], args[3], episodes, run.wall_time)
            bar.update(len(args[3]))
    return played_on


def _python_call(agent: Agent | str, arguments: dict[str, Any]) -> str:
    """How a run started from Python is recorded in its results file's ``command``: the call
    itself (an Agent object by its class, since its code is the user's)."""
    who = repr(agent) if isinstance(agent, str) else f"<{type(agent).__qualname__} object>"
    given = ", ".join(f"{key}={value!r}" for key, value in arguments.items() if value is not None)
    return f"cortexmt.evaluate({who}, {given})"


def evaluate_agent(
    agent: Agent | str,
    tasks: str | Sequence[str] = "known",
    split: str = EvalConfig.split,  # cortexmt-eval's defaults: one set, EvalConfig's
    episodes: int = EvalConfig.episodes,
    out: str | Path | None = None,
    *,
    checkpoint: str | None = None,
    workers: int = 1,
    progress: bool = False,
    overwrite: bool = False,
    **options: Any,
) -> dict[str, Any]:
    """Scores ``agent`` (an :class:`Agent` object, or a name: registered, or an import path
    ``package.module:Class``) from Python; returns the results (the schema ``cortexmt-eval``
    writes) and writes them to ``out`` only if given (an existing file only if
    ``overwrite``). ``tasks``: as ``--tasks`` takes them (``known``, ``unknown``, a
    benchmark, names); ``options``: the rest of :class:`EvalConfig` (``batch_size``,
    ``observation`` (an :class:`~cortexmt.catalogue.ObservationConfig`), ``threads``,
    ``fewshot_demos``, ``adapt``, ``agent_options``, ...).

    An object's results name its class by import path (``my_pkg.agent:MyAgent``), as
    ``cortexmt-eval --agent`` takes it, where the class has one; a class of ``__main__`` or
    of a function has none: its results name it by its bare name, and a
    :class:`NotReplayable` warning says they cannot be replayed.

        results = cortexmt.evaluate(MyAgent(), tasks=["dmc-reacher-easy"], episodes=2)
        results["aggregates"]["tasks_avg_subset"]  # 1 of the 12 known tasks: a subset's mean
    """
    names = [tasks] if isinstance(tasks, str) else list(tasks)
    resolved = tuple(spec.name for spec in CATALOGUE.resolve(names))
    instance = None if isinstance(agent, str) else agent
    if instance is not None and not isinstance(instance, Agent):
        raise TypeError(
            f"agent must be an Agent object or a registered name (or an import path, "
            f"package.module:ClassName), got {type(agent).__name__}"
        )
    name = agent if instance is None else _recorded_name(type(instance))
    call = dict(tasks=names, split=split, episodes=episodes, checkpoint=checkpoint)
    call.update(workers=workers, **options)
    options.setdefault("command", _python_call(agent, call))
    config = EvalConfig(
        agent=name,
        tasks=resolved,
        split=split,
        episodes=episodes,
        checkpoint=checkpoint,
        workers=workers,
        **options,
    )
    return evaluate(config, out, progress=progress, agent=instance, overwrite=overwrite)


class NotReplayable(UserWarning):
    """An agent object whose class no other process can import by name: its results cannot
    be replayed (``cortexmt-leaderboard verify``)."""


def _recorded_name(cls: type) -> str:
    """How the results of an object of ``cls`` name their agent: its import path where it
    has one (so it can be loaded again), else its bare name, with a :class:`NotReplayable`
    warning."""
    path = import_path_of(cls)
    if path is not None:
        return path
    if cls.__module__ == "__main__":
        where = "is defined in __main__ (a script or notebook)"
    elif "<locals>" in cls.__qualname__:
        where = f"is defined in a function ({cls.__module__}.{cls.__qualname__})"
    else:
        where = f"is not found at {cls.__module__}:{cls.__qualname__}"
    warnings.warn(
        f"{cls.__name__} {where}, so no other process can import it by name: its results "
        f"record agent {cls.__name__!r} and cannot be replayed; define the class at the top "
        "level of an importable module to record its import path",
        NotReplayable,
        stacklevel=4,  # the caller of cortexmt.evaluate
    )
    return cls.__name__


def _results(
    config: EvalConfig,
    agent: Agent,
    checkpoint: dict[str, Any] | None,
    batches,
    wall_time: float,
    played_on: dict[str, Any],
) -> dict[str, Any]:
    """The results file's contents; ``played_on``: the backend, device and (Ray) cluster that
    played the batches, which the hardware block records beside this machine's."""
    tasks: dict[str, dict[str, Any]] = {}
    for (task, _), episodes in batches:
        tasks.setdefault(task, {"episodes": []})["episodes"].extend(episodes)
    for entry in tasks.values():
        scores = [e["score"] for e in entry["episodes"]]
        entry["mean"], entry["std"] = float(np.mean(scores)), float(np.std(scores))
        entry["success_any"] = 100.0 * float(np.mean([e["success_any"] for e in entry["episodes"]]))
    return {
        "schema_version": SCHEMA_VERSION,
        "agent": config.agent,
        "privileged": agent.privileged,
        "needs_pixels": agent.needs_pixels,
        "config": agent.config(),
        "agent_options": dict(config.agent_options),
        # Path and hash only (the schema's): the checkpoint's hash covers the encoder it names.
        "checkpoint": {k: checkpoint[k] for k in ("path", "sha256")} if checkpoint else None,
        "commit": git_commit(),
        "command": config.command,
        "split": config.split,
        "first_seed": FIRST_SEED[config.split],
        "episodes_per_task": config.episodes,
        "image_size": config.observation.image_size,
        "render_size": config.observation.render_size,
        "tasks": tasks,
        "aggregates": aggregates({name: entry["mean"] for name, entry in tasks.items()}),
        "hardware": {
            "machine": platform.machine(),
            "processor": platform.processor() or "unknown",
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "workers": config.workers,
            "threads_per_worker": config.threads_per_process(),
            # The CPU that played, where it is this one (Ray actors may run elsewhere).
            **(cpu() if config.backend == "local" else {}),
            **played_on,
        },
        "wall_time_s": round(wall_time, 1),
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
    }
