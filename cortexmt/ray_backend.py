"""Evaluation batches played by Ray actors, on this machine or on a cluster.

The same lockstep batches and the same ``run_batch`` as the local worker processes
(:mod:`cortexmt.workers`): only where they run changes. An actor is one long-lived process
that keeps what it has loaded (each agent, built on the first batch that needs it, and the
simulators' GL context) from batch to batch. Ray places the actors on the cluster's nodes by
the CPUs (and share of a GPU) each reserves; this process hands each idle actor the next
batch, and alone writes the journal, from the episodes it takes back, so a batch is
committed once whatever happens to an actor. An actor that dies mid-batch (its node lost,
the out-of-memory killer) is replaced and its batch played again, once, as a dead local
worker's is.

Ray is imported here only, so only ``--backend ray`` pays for it.
"""

from __future__ import annotations

import logging
import math
import os
import socket
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from typing import Any

from cortexmt.agents import describe_error
from cortexmt.devices import uses_gpu
from cortexmt.provenance import git_commit
from cortexmt.workers import (
    WorkerError,
    batch_name,
    count_death,
    episodes_of,
    outcome_of,
    share_cores,
    usable_cores,
)

log = logging.getLogger(__name__)

#: Seconds to reach a cluster's address: Ray itself retries an unreachable one for minutes.
CONNECT_TIMEOUT = 5.0
#: The object store of a Ray instance started for a run: an episode's record is a few
#: bytes, and Ray's default (30 % of the memory) would only take shared memory from others.
OBJECT_STORE_BYTES = 200 * 2**20
INSTALL_HINT = "pip install 'cortexmt[ray]'"


class _Player:
    """What a Ray actor runs: the batches it is given, one at a time. The agents it builds
    stay in the harness's own per-process cache, so each is built once per actor."""

    def __init__(self, play: Callable, threads: int) -> None:
        share_cores(threads, exact=True)  # the CPUs it reserved
        self._play = play

    def ready(self) -> dict[str, Any]:
        """Who it is: the commit it runs (checked against the harness's), pid and node."""
        import ray

        return {"commit": git_commit(), "pid": os.getpid(), "node": ray.util.get_node_ip_address()}

    def play(self, arguments: tuple) -> tuple:
        return outcome_of(self._play, arguments)


@dataclass
class _Member:
    """A started actor and who it said it is."""

    actor: Any
    who: dict[str, Any]


def play_on_ray(
    play: Callable,
    arguments: list[tuple],
    address: str | None,
    workers: int | None,
    threads: int,
    device: str,
    played_on: dict[str, Any],
) -> Iterator[tuple[tuple, list[dict[str, Any]]]]:
    """Plays each batch (``play``'s arguments) in one of ``workers`` actors (``None``: as
    many as the cluster's CPUs hold, ``threads`` each) on the Ray cluster at ``address``
    (``None``: a Ray instance started on this machine for the run); yields each batch's
    arguments and episodes as it finishes. ``played_on`` gets the cluster's description."""
    if not arguments:
        return
    ray = _import_ray()
    with _connected(ray, address):
        resources = ray.cluster_resources()
        count = _actor_count(resources, workers, threads, len(arguments))
        gpus = _gpu_share(resources, device, count)
        nodes = sum(1 for node in ray.nodes() if node.get("Alive"))
        played_on.update(device=device, workers=count, threads_per_worker=threads, ray_nodes=nodes)
        yield from _Pool(ray, play, threads, gpus).run(arguments, count)


def _import_ray():
    try:
        import ray
    except ImportError:
        message = f"--backend ray needs Ray, which is not installed: {INSTALL_HINT}"
        raise WorkerError(message) from None
    return ray


@contextmanager
def _connected(ray, address: str | None):
    """This process's Ray session: one already open (left open), else the cluster at
    ``address``, else a Ray instance started here; what is opened here is closed after."""
    if address is not None:
        probe(address)
    if ray.is_initialized():
        yield
        return
    try:
        if address is None:
            ray.init(
                num_cpus=usable_cores(),
                include_dashboard=False,
                object_store_memory=OBJECT_STORE_BYTES,
                logging_level=logging.WARNING,
            )
        else:
            ray.init(address=address, logging_level=logging.WARNING)
    except (ConnectionError, RuntimeError, ValueError) as error:
        where = "on this machine" if address is None else f"at {address}"
        raise WorkerError(f"no Ray cluster {where}: {describe_error(error)}") from None
    try:
        yield
    finally:
        ray.shutdown()


def probe(address: str) -> None:
    """Fails within :data:`CONNECT_TIMEOUT` seconds where ``ray.init`` would retry an
    unreachable address for minutes (``auto``, the cluster this machine belongs to, is
    Ray's to find, and fails fast)."""
    if address == "auto":
        return
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        raise WorkerError(
            f"--address {address}: expected HOST:PORT (the head node's, as `ray start --head` "
            "prints it) or auto"
        )
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=CONNECT_TIMEOUT).close()
    except OSError as error:
        reason = error.strerror or describe_error(error)
        raise WorkerError(
            f"no Ray cluster reachable at {address} ({reason}): start one with "
            "`ray start --head`, or check --address"
        ) from None


def _actor_count(resources: dict[str, float], workers: int | None, threads: int, batches: int):
    """The actors to start: ``workers`` (``None``: as many as the cluster's CPUs hold at
    ``threads`` each), never more than the CPUs hold (an actor Ray cannot place would hold
    its batch for ever) nor than there are batches."""
    cpus = int(resources.get("CPU", 0))
    fit = cpus // threads
    if fit < 1:
        raise WorkerError(
            f"the Ray cluster has {cpus} CPU(s), fewer than the {threads} each actor reserves "
            "(--threads)"
        )
    if workers is not None and workers > fit:
        log.warning(
            "the Ray cluster's %d CPUs hold %d actors of %d thread(s), not %d: starting %d",
            cpus,
            fit,
            threads,
            workers,
            fit,
        )
    return min(fit if workers is None else min(workers, fit), batches)


def _gpu_share(resources: dict[str, float], device: str, actors: int) -> float:
    """The share of a GPU each actor reserves: the cluster's GPUs split evenly among the
    actors (at most one each); Ray then makes the actor's own GPU its ``cuda``."""
    if not uses_gpu(device):
        return 0.0
    if device != "cuda":
        raise WorkerError(
            f"--device {device} names a GPU of one machine; with --backend ray use --device "
            "cuda (Ray gives each actor its GPU)"
        )
    gpus = resources.get("GPU", 0)
    if gpus <= 0:
        raise WorkerError("--device cuda: the Ray cluster has no GPU")
    return min(1.0, math.floor(gpus / actors * 1e4) / 1e4)


class _Pool:
    """The actors of one run, each given a batch whenever it is idle."""

    def __init__(self, ray, play: Callable, threads: int, gpus: float) -> None:
        self.ray = ray
        self.play, self.threads = play, threads
        self.actor_class = ray.remote(_Player).options(
            num_cpus=threads, num_gpus=gpus, max_restarts=0, max_task_retries=0
        )

    def run(self, arguments: list[tuple], count: int) -> Iterator[tuple[tuple, list[dict]]]:
        """Plays ``arguments`` on ``count`` actors, yields each batch as it finishes; an actor
        gets work only once it has started, so one Ray cannot place yet delays nothing."""
        queue, deaths = list(arguments), {}
        starting: dict[Any, Any] = {}  # ready() result -> actor
        running: dict[Any, tuple[_Member, tuple]] = {}  # play() result -> actor, batch
        idle: list[_Member] = []
        for _ in range(count):
            self._start(starting)
        try:
            while queue or running:
                while idle and queue:
                    member, batch = idle.pop(), queue.pop(0)
                    running[member.actor.play.remote(batch)] = (member, batch)
                (done,), _ = self.ray.wait([*running, *starting], num_returns=1)
                if done in starting:
                    idle.append(self._started(starting.pop(done), done))
                    continue
                member, batch = running.pop(done)
                try:
                    outcome = self.ray.get(done)
                except self.ray.exceptions.RayActorError as error:
                    queue.insert(0, self._lost(member, batch, error, deaths))
                    self._start(starting)
                    continue
                idle.append(member)
                yield batch, episodes_of(outcome)
        finally:
            actors = [*starting.values(), *(m.actor for m in idle)]
            for actor in actors + [m.actor for m, _ in running.values()]:
                self._kill(actor)  # a batch still playing is dropped, never journalled

    def _kill(self, actor: Any) -> None:
        with suppress(Exception):  # never in the way of the error that stopped the run
            self.ray.kill(actor)

    def _start(self, starting: dict[Any, Any]) -> None:
        actor = self.actor_class.remote(self.play, self.threads)
        starting[actor.ready.remote()] = actor

    def _started(self, actor: Any, ready: Any) -> _Member:
        """The started actor, refused if it could not start or runs another commit than this
        process (its episodes would not be the ones the results file names)."""
        try:
            who = self.ray.get(ready)
        except self.ray.exceptions.RayError as error:
            raise WorkerError(f"a Ray actor could not start: {_first_line(error)}") from None
        here = git_commit()
        if who["commit"] != here:
            raise WorkerError(
                f"the Ray actor on node {who['node']} runs cortexmt at commit {who['commit']}, "
                f"this process at {here}: install the same commit on every node"
            )
        return _Member(actor, who)

    def _lost(self, member: _Member, batch: tuple, error: Exception, deaths: dict) -> tuple:
        """The batch a dead actor was playing, to play again (once: see ``count_death``)."""
        how = f"pid {member.who['pid']} on {member.who['node']}: {_first_line(error)}"
        count_death(deaths, batch, how)
        self._kill(member.actor)  # if only unreachable, it must not play on
        log.warning(
            "a Ray actor died while playing %s (%s); playing it again in a fresh actor (once)",
            batch_name(batch),
            how,
        )
        return batch


def _first_line(error: Exception) -> str:
    lines = str(error).strip().splitlines()
    return lines[0] if lines else type(error).__name__
