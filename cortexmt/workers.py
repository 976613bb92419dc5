"""Worker processes that play evaluation batches, one batch at a time each.

A process pool of the standard library cannot say which batch a dead worker held nor how it
died, and one death breaks every pending result; here each worker takes a batch over its
own pipe, so a death (the out-of-memory killer's SIGKILL, say) is reported with its signal
and that batch alone is played again, once. Workers end with the run that started them,
however it ends, and get their share of the cores for their math libraries.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import pickle
import signal
import sys
import threading
import traceback
from collections.abc import Callable, Iterator
from contextlib import suppress
from dataclasses import dataclass
from multiprocessing import get_context
from multiprocessing.connection import wait
from typing import Any

from cortexmt.agents import describe_error

log = logging.getLogger(__name__)


class WorkerError(RuntimeError):
    """A batch that could not be played in a worker: its worker died twice, or its error
    could not be carried back; or no worker could start (a Ray cluster not reached)."""


def usable_cores() -> int:
    """The cores this process may run on (its affinity: a container's or ``taskset``'s
    share), which can be fewer than the machine has."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def capped_by_user(threads: int) -> int:
    """``threads``, or the count the user set in ``OMP_NUM_THREADS`` if smaller (someone
    keeping cores free); a value that is no positive integer is ignored."""
    value = os.environ.get("OMP_NUM_THREADS", "").strip()
    return min(threads, int(value)) if value.isdigit() and int(value) > 0 else threads


def share_cores(threads: int, exact: bool = False) -> None:
    """Worker initialiser: each worker's math libraries get its share of the cores.

    Left at their default (every core), torch's threads in K workers oversubscribe the
    machine; on 2 cores and 2 workers that made pixel-agent episodes ~10x slower. A smaller
    count the user set in the environment is kept, a larger one is not (it was set for one
    process, e.g. ``OMP_NUM_THREADS=2`` for training, not for each of its validation
    workers), unless ``exact`` (a ``--threads`` asked for).
    """
    count = threads if exact else capped_by_user(threads)
    for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[name] = str(count)
    torch = sys.modules.get("torch")  # already imported: the variable came too late for it
    if torch is not None:
        torch.set_num_threads(count)


class WorkerTraceback(Exception):
    """The traceback of an error raised in a worker process (the cause of the re-raised
    error in the harness, so that it is not lost with the process)."""


@dataclass
class _Worker:
    """One process playing batches, given one at a time through its pipe."""

    process: Any
    connection: Any
    #: The ``run_batch`` arguments it is playing (``None``: idle).
    batch: tuple | None = None

    @classmethod
    def start(cls, play: Callable, sharing: tuple[int, bool]) -> _Worker:
        # Fresh processes: GL contexts and simulators must not be forked.
        context = get_context("spawn")
        ours, theirs = context.Pipe()
        process = context.Process(
            target=_serve, args=(theirs, play, *sharing), name="cortexmt-eval"
        )
        process.start()
        theirs.close()
        return cls(process, ours)

    def give(self, arguments: tuple) -> None:
        self.batch = arguments
        with suppress(OSError):  # it died meanwhile: its sentinel says so
            self.connection.send(arguments)

    def receive(self) -> list[dict[str, Any]] | None:
        """The finished batch's episodes (the worker's error is raised here); ``None`` if
        the worker died before sending them."""
        try:
            outcome = self.connection.recv()
        except (EOFError, OSError):
            return None
        episodes = episodes_of(outcome)
        self.batch = None
        return episodes


def play_in_workers(
    play: Callable, arguments: list[tuple], workers: int, sharing: tuple[int, bool]
) -> Iterator[tuple[tuple, list[dict[str, Any]]]]:
    """Plays each batch (``play``'s arguments, ``play`` a module-level function such as the
    harness's ``run_batch``) in one of ``workers`` processes; yields
    each batch's arguments and episodes as it finishes.

    A worker that dies mid-batch (killed by a signal: the out-of-memory killer's SIGKILL,
    say) is reported with how it ended, and its batch is played again, once, in a fresh
    process; a second death on that batch stops the run naming it. A batch's episodes are
    yielded once, by the process that finished it. Workers never outlive the run: they are
    stopped when it stops for any reason, and exit by themselves if this process dies.
    """
    queue = list(arguments)
    deaths: dict[tuple, str] = {}
    pool = [_Worker.start(play, sharing) for _ in range(min(workers, len(queue)))]
    try:
        while queue or any(worker.batch is not None for worker in pool):
            for worker in pool:
                if worker.batch is None and queue:
                    worker.give(queue.pop(0))
            busy = [worker.connection for worker in pool if worker.batch is not None]
            wait(busy + [worker.process.sentinel for worker in pool])
            for worker in pool:
                finished = worker.batch
                if finished is not None and worker.connection.poll():
                    episodes = worker.receive()
                    if episodes is not None:
                        yield finished, episodes
            replaced = (_replaced_if_dead(worker, queue, deaths, play, sharing) for worker in pool)
            pool = [worker for worker in replaced if worker is not None]
    finally:
        _stop(pool)


def _replaced_if_dead(
    worker: _Worker,
    queue: list[tuple],
    deaths: dict[tuple, str],
    play: Callable,
    sharing: tuple[int, bool],
) -> _Worker | None:
    """``worker`` while it lives; once dead, its batch (if any) goes back to the front of
    ``queue`` (see :func:`_lost_batch`) and a fresh worker takes its place if there is work
    left (``None`` if not)."""
    if worker.process.is_alive():
        return worker
    if worker.batch is not None:
        queue.insert(0, _lost_batch(worker, deaths))
    return _Worker.start(play, sharing) if queue else None


def _lost_batch(worker: _Worker, deaths: dict[tuple, str]) -> tuple:
    """The batch a dead worker was playing, to play again (see :func:`count_death`)."""
    how = _how_it_ended(worker.process)
    hint = ""
    if worker.process.exitcode == -signal.SIGKILL:
        hint = (
            ". SIGKILL is the out-of-memory killer's signal: if memory is short, use fewer workers"
        )
    count_death(deaths, worker.batch, how, hint)
    log.warning(
        "a worker (pid %d) died, %s, while playing %s; playing it again in a fresh process "
        "(once)%s",
        worker.process.pid,
        how,
        batch_name(worker.batch),
        hint,
    )
    return worker.batch


def count_death(deaths: dict[tuple, str], arguments: tuple, how: str, hint: str = "") -> None:
    """Notes that the process playing ``arguments`` (``run_batch``'s) died ``how``; the
    second death of one batch is a :class:`WorkerError` naming the batch and both deaths."""
    if arguments in deaths:
        raise WorkerError(
            f"{batch_name(arguments)}: its worker died twice ({deaths[arguments]}, then {how}); "
            f"not played a third time{hint}"
        )
    deaths[arguments] = how


def batch_name(arguments: tuple) -> str:
    """A batch as messages name it, from its ``run_batch`` arguments: task and seeds."""
    return f"{arguments[2]} {list(arguments[3])}"


def _how_it_ended(process: Any) -> str:
    code = process.exitcode
    if code is not None and code < 0:
        return f"killed by {signal.Signals(-code).name}"
    return f"exited with code {code}"


def _stop(pool: list[_Worker]) -> None:
    """Ends every worker: an idle one leaves when its pipe closes; a busy one (the run
    stopped mid-batch: an error, Ctrl-C) is terminated, so that nothing plays on."""
    for worker in pool:
        worker.connection.close()
        if worker.batch is not None:
            worker.process.terminate()
    for worker in pool:
        worker.process.join(10)
        if worker.process.is_alive():
            worker.process.kill()
            worker.process.join()


def _serve(connection: Any, play: Callable, threads: int, exact: bool) -> None:
    """A worker's life: batches in, their episodes (or the error) out, until the harness
    closes the pipe or ends."""
    _exit_with_harness()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C goes to the harness, which stops us
    share_cores(threads, exact)
    while True:
        try:
            arguments = connection.recv()
        except EOFError:
            return
        connection.send(outcome_of(play, arguments))


def outcome_of(play: Callable, arguments: tuple) -> tuple[str, Any, str | None]:
    """``play(*arguments)`` as a worker sends it back: its episodes, or its error (whatever
    it is, Ctrl-C included: the harness decides) with the traceback as text."""
    try:
        return "done", play(*arguments), None
    except BaseException as error:
        return "failed", _portable(error), traceback.format_exc()


def episodes_of(outcome: tuple[str, Any, str | None]) -> list[dict[str, Any]]:
    """The episodes of an :func:`outcome_of`, or its error raised here, with the worker's
    traceback as its cause."""
    status, value, text = outcome
    if status == "failed":
        raise value from WorkerTraceback(text)
    return value


def _portable(error: BaseException) -> BaseException:
    """``error`` if it survives the trip to the harness (pickled, then rebuilt), else an
    :class:`WorkerError` saying what it was."""
    try:
        pickle.loads(pickle.dumps(error))
    except Exception:
        return WorkerError(f"in a worker: {describe_error(error)}")
    return error


def _exit_with_harness() -> None:
    """Ends this worker the moment the process that started it ends, however it ends
    (SIGTERM, SIGKILL, a crash), where a worker mid-batch would otherwise play on as an
    orphan at full CPU. A thread waits on the harness's sentinel: no polling."""
    harness = multiprocessing.parent_process()
    if harness is None:
        return

    def wait_then_exit() -> None:
        harness.join()
        os._exit(1)

    threading.Thread(target=wait_then_exit, name="exit-with-harness", daemon=True).start()
