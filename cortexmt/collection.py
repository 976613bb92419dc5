"""Building the demonstration datasets: expert rollouts rendered through the CortexMT envs.

The expert comes from the caller (``make_expert``: the CLI passes the shipped ones), so the
core names none. Collection is resumable: every finished episode is staged as its own
``.npz`` (no pickle), written atomically; a re-run skips staged episodes (recording a damaged
one again), and the dataset is assembled only when all are present, then moved into place in
one rename.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import shutil
import tempfile
import warnings
import zipfile
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from cortexmt.atomic import write_atomically
from cortexmt.catalogue import (
    ACTION_SIZE,
    DEFAULT_OBSERVATION,
    ObservationConfig,
    TaskSpec,
    get_task,
)
from cortexmt.datasets import (
    DEMO_FIRST_SEED,
    DEMO_SEED_LIMIT,
    DatasetError,
    check_demo_count,
    dataset_dir,
    dataset_id,
    has_checksums,
    load_episodes,
    minari_datasets_path,
)
from cortexmt.metrics import episode_score
from cortexmt.provenance import cortexmt_home, git_commit

#: Makes the expert of a task by name, e.g. ``cortexmt.envs.experts.make_expert`` (the shipped
#: ones). Collection runs it in worker processes, so it must be picklable (a module-level
#: function): the core names no expert of its own.
ExpertFactory = Callable[[str], Any]

log = logging.getLogger(__name__)


def record_episode(
    spec: TaskSpec,
    seed: int,
    observation: ObservationConfig,
    make_expert: ExpertFactory,
    action_noise: float = 0.0,
) -> dict[str, np.ndarray]:
    """One episode of ``make_expert(task)`` from reset seed ``seed``, through the env agents see
    at the ``observation`` scale.

    ``action_noise`` adds Gaussian noise (drawn from ``seed``) to every expert action before
    clipping: off-distribution states for encoder pretraining, never for demonstrations.
    """
    import gymnasium as gym

    env = gym.make(spec.env_id, observation=observation)
    expert = make_expert(spec.name)
    noise = np.random.default_rng(seed)
    try:
        observation, _ = env.reset(seed=seed)
        expert.reset()
        frames, proprio = [observation["pixels"][-1]], [observation["proprio"]]
        actions, rewards, successes = [], [], [False]
        done = False
        while not done:
            action = np.zeros(ACTION_SIZE, dtype=np.float32)
            native = expert.act(env.unwrapped)
            if action_noise:
                native = native + noise.normal(0.0, action_noise, size=spec.action_dim)
            action[: spec.action_dim] = np.clip(native, -1.0, 1.0)
            observation, reward, terminated, truncated, info = env.step(action)
            frames.append(observation["pixels"][-1])
            proprio.append(observation["proprio"])
            actions.append(action)
            rewards.append(reward)
            successes.append(info["success"])
            done = terminated or truncated
        return {
            "frames": np.stack(frames),
            "proprio": np.stack(proprio).astype(np.float32),
            "actions": np.stack(actions),
            "rewards": np.asarray(rewards, dtype=np.float64),
            "success": np.asarray(successes, dtype=bool),
            "terminated": np.asarray(terminated, dtype=bool),
            "seed": np.asarray(seed),
            "simulator_seed": np.asarray(env.unwrapped.simulator_seed),
        }
    finally:
        env.close()


def _stage_episode(
    task: str, seed: int, observation: ObservationConfig, staging: str, make_expert: ExpertFactory
) -> str:
    path = _staged_path(Path(staging), seed)
    if not path.exists():
        episode = record_episode(get_task(task), seed, observation, make_expert)
        write_atomically(path, lambda temporary: _save_npz(temporary, episode))
    return str(path)


def _save_npz(path: str, arrays: dict[str, np.ndarray]) -> None:
    with open(path, "wb") as handle:  # a file object: numpy must not append ".npz"
        np.savez(handle, **arrays)


def _load_npz(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as data:
            return {key: data[key] for key in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as error:
        raise DatasetError(f"staged episode {path} is unreadable ({error})") from None


def _staged_episode(path: Path) -> dict[str, np.ndarray] | None:
    """The episode staged at ``path``, or ``None`` to record it: none is there, or the one
    there is damaged (cut short, or a byte changed: the zip's CRC), which is said and
    removed. Recorded again rather than refused: a staged file is this module's own cache of
    a deterministic rollout, so recording it gives the same episode back and asks the user
    nothing (a grown dataset is still checked against the episodes it held)."""
    if not path.exists():
        return None
    try:
        return _load_npz(path)
    except DatasetError as error:
        log.warning("%s; recording it again", error)
        path.unlink()
        return None


def _just_recorded(path: Path) -> dict[str, np.ndarray]:
    """An episode staged a moment ago: unreadable now, the disk is at fault, not the cache."""
    try:
        return _load_npz(path)
    except DatasetError as error:
        raise DatasetError(f"{error} right after recording; is its disk full or failing?") from None


@dataclass(frozen=True)
class CollectionReport:
    task: str
    path: Path
    episodes: int
    newly_recorded: int
    #: Mean score of the kept episodes under the task's metric (``TaskSpec.metric``), 0-100.
    mean_score: float
    size_bytes: int
    #: Why the dataset on disk was recorded again ("" if it was not): the error reading it.
    replaced_damaged: str = ""
    #: Whether a dataset written before checksums had them added in place (arrays unchanged).
    checksums_added: bool = False


def collect(
    task: str,
    demos: int,
    make_expert: ExpertFactory,
    observation: ObservationConfig = DEFAULT_OBSERVATION,
    workers: int = 1,
    home: Path | None = None,
    command: str = "",
    progress: bool = True,
) -> CollectionReport:
    """Builds (or finishes, or grows) the dataset of ``task`` with the expert that
    ``make_expert`` gives for it, at the ``observation`` scale; returns what is on disk.

    A demonstration is an episode the expert solves (score 100 under the task's rule;
    every DMC episode counts): seeds are tried in order from ``DEMO_FIRST_SEED`` and the
    first ``demos`` solved ones are kept, so the same command always keeps the same seeds.
    Hence a dataset of fewer demos is the start of a larger one: asked for more, collection
    records the larger one (the expert is deterministic) and replaces the dataset only if its
    first episodes equal the old ones, so results computed from the old demos still hold.

    A dataset on disk that cannot be read back whole (a checksum that no longer matches, a
    truncated file) is recorded again and replaced; a complete one written before checksums
    gets them in place (:func:`add_missing_checksums`).
    """
    spec = get_task(task)
    check_demo_count(demos)
    target = dataset_dir(spec.name, observation, home)
    previous, damage = _read_existing(spec, target, observation, home)
    if previous:
        if len(previous) == demos:
            added = add_missing_checksums(target / "data")
            return _report(spec, target, previous, 0, checksums_added=added)
        if len(previous) > demos:
            raise DatasetError(
                f"{target} holds {len(previous)} demonstrations, more than {demos}; the "
                "few-shot harness reads a dataset's first N (--fewshot-demos N), or delete it "
                "to rebuild with fewer"
            )
    staging = (home or cortexmt_home()) / "staging" / dataset_id(spec.name, observation)
    staging.mkdir(parents=True, exist_ok=True)
    kept: list[dict[str, np.ndarray]] = []
    next_seed, newly_recorded = DEMO_FIRST_SEED, 0
    while len(kept) < demos:
        seeds = list(range(next_seed, next_seed + demos - len(kept)))
        if seeds[-1] >= DEMO_SEED_LIMIT:
            raise DatasetError(
                f"the {spec.name} expert solved only {len(kept)} episodes of seeds "
                f"{DEMO_FIRST_SEED}..{DEMO_SEED_LIMIT - 1}; {demos} were asked for"
            )
        staged = {s: _staged_episode(_staged_path(staging, s)) for s in seeds}
        missing = [s for s, episode in staged.items() if episode is None]
        _record(spec.name, missing, observation, staging, workers, progress, make_expert)
        newly_recorded += len(missing)
        episodes = [
            staged[s] if staged[s] is not None else _just_recorded(_staged_path(staging, s))
            for s in seeds
        ]
        kept.extend(e for e in episodes if _is_demonstration(spec, e))
        next_seed = seeds[-1] + 1
    if not _starts_with(kept, previous):
        raise DatasetError(
            f"{target}: the episodes recorded now differ from the {len(previous)} it holds (has "
            f"the expert or the simulator changed?); delete it to rebuild with {demos}"
        )
    _write_minari(spec, kept, observation, target, command)
    shutil.rmtree(staging)
    episodes = load_episodes(spec.name, observation, home)
    return _report(spec, target, episodes, newly_recorded, replaced_damaged=damage)


def _read_existing(spec, target, observation, home) -> tuple[list[dict[str, np.ndarray]], str]:
    """The episodes of the dataset already at ``target`` and, if it cannot be read back
    whole, why (then no episodes: a damaged dataset is recorded again, never trusted)."""
    if not target.exists():
        return [], ""
    try:
        return load_episodes(spec.name, observation, home), ""
    except DatasetError as error:
        return [], str(error)


def add_missing_checksums(data_dir: Path) -> bool:
    """Gives a dataset written before checksums its Fletcher-32 checksums, in place, with
    the same arrays; returns whether it did. The checksums seal the arrays as they are now,
    the ones every result so far was computed from, so any later change is found; damage
    from before cannot be found by any checksum, and re-recording every old dataset to rule
    it out would cost the whole collection again."""
    if has_checksums(data_dir / "main_data.hdf5"):
        return False
    rewrite_with_checksums(data_dir)
    return True


def _starts_with(episodes: Sequence[dict], first: Sequence[dict]) -> bool:
    """Whether ``episodes`` begin with ``first`` (loaded ones: compared on the keys they have)."""
    return all(
        np.array_equal(np.asarray(new[key]), old[key])
        for new, old in zip(episodes, first, strict=False)
        for key in old
    )


def _staged_path(staging: Path, seed: int) -> Path:
    return staging / f"episode_seed{seed:04d}.npz"


def _is_demonstration(spec: TaskSpec, episode: dict[str, np.ndarray]) -> bool:
    if spec.metric.kind == "scaled_return":
        return True
    # success[0] is the reset's flag; the rule reads the steps'.
    score = episode_score(spec.metric, list(episode["rewards"]), list(episode["success"][1:]))
    return score == 100.0


def _record(task, seeds, observation, staging, workers, progress, make_expert) -> None:
    from tqdm import tqdm

    bar = tqdm(total=len(seeds), desc=task, unit="ep", disable=not progress or not seeds)
    if workers <= 1:
        for seed in seeds:
            _stage_episode(task, seed, observation, str(staging), make_expert)
            bar.update()
    else:
        # Each worker starts fresh: forked GL contexts are not safe to reuse.
        with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
            futures = [
                pool.submit(_stage_episode, task, s, observation, str(staging), make_expert)
                for s in seeds
            ]
            for future in futures:
                future.result()
                bar.update()
    bar.close()


#: The make-time option of the env a dataset's spaces are (``recover_environment()``): one
#: ``frame`` per step, as the dataset stores it, not the 3-frame stacks agents are scored on.
MINARI_LAYOUT = {"pixel_layout": "frame"}


def minari_description(spec: TaskSpec, observation: ObservationConfig) -> str:
    """What ``minari show`` prints of a dataset: what its arrays are, how they relate to the
    env agents are scored in, and where it comes from (it is on no Minari server)."""
    from cortexmt.catalogue import FRAME_STACK

    size = observation.image_size
    options = " ".join(observation.command_line())
    return (
        f"Expert demonstrations of {spec.env_id}, generated, not downloaded: "
        f"`cortexmt-collect --tasks {spec.name} {options}` rebuilds them bit for bit; no "
        "Minari server holds them, so `minari download` cannot fetch them. Each step stores "
        f"`frame` ({size}, {size}, 3) uint8 and `proprio` (30,) float32, exactly what "
        "`recover_environment()` emits (pixel_layout='frame'); agents are scored in "
        f"`gym.make('{spec.env_id}')`, whose `pixels` ({FRAME_STACK}, {size}, {size}, 3) at "
        "step t are frames t-2, t-1, t, the first repeated at the start: "
        "`cortexmt.datasets.stack_frames(frames)`. Infos: `success` and `is_success` (the "
        "same flags; row 0 is the reset's). Its facts as JSON follow, and are structured in "
        "`dataset.storage.metadata['cortexmt']`."
    )


def _write_minari(
    spec: TaskSpec,
    episodes: Sequence[dict],
    observation: ObservationConfig,
    target: Path,
    command: str,
) -> None:
    import gymnasium as gym
    import minari
    from minari.data_collector import EpisodeBuffer

    buffers = [
        EpisodeBuffer(
            id=i,
            seed=int(e["seed"]),
            observations={"frame": e["frames"], "proprio": e["proprio"]},
            actions=e["actions"],
            rewards=list(e["rewards"]),
            terminations=[False] * (len(e["rewards"]) - 1) + [bool(e["terminated"])],
            truncations=[False] * (len(e["rewards"]) - 1) + [not bool(e["terminated"])],
            # `is_success` too: the key Gymnasium and SB3 users read (the env's info has both)
            infos={"success": e["success"], "is_success": e["success"]},
        )
        for i, e in enumerate(episodes)
    ]
    commit = git_commit()
    record = {
        "task": spec.name,
        "env_id": spec.env_id,
        "expert": "expert (privileged)",
        "seeds": [int(e["seed"]) for e in episodes],
        # The first N of a dataset are its N-demo dataset; the protocol's N is the task's.
        "demos": len(episodes),
        "protocol_demos": spec.demos,
        "image_size": observation.image_size,
        "render_size": observation.render_size,
        "render": vars(spec.render),
        "action_mask": [bool(x) for x in spec.action_mask],
        "action_dim": spec.action_dim,
        "horizon": spec.horizon,
        "frames": "one frame per step, the newest of the stack agents see; "
        "cortexmt.datasets.stack_frames rebuilds the 3-frame stacks",
        "commit": commit,
        "command": command,
    }
    description = json.dumps(record, sort_keys=True)
    target.parent.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(prefix=".building-", dir=target.parent))
    try:
        with minari_datasets_path(scratch):
            # The env that emits what the dataset stores: one frame per step (MINARI_LAYOUT).
            kwargs = {"task": spec.name, **dataclasses.asdict(observation), **MINARI_LAYOUT}
            env_spec = dataclasses.replace(gym.spec(spec.env_id), kwargs=kwargs)
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message="`author_email` is set to None")
                minari.create_dataset_from_buffers(
                    dataset_id=dataset_id(spec.name, observation),
                    buffer=buffers,
                    env=env_spec,  # `dataset.recover_environment()` makes the CortexMT env
                    eval_env=env_spec,
                    author="CortexMT",
                    code_permalink=f"cortexmt@{commit}",
                    # None: Minari takes the spaces of the env it makes from `env_spec`, so a
                    # dataset's spaces are its recovered env's by construction.
                    observation_space=None,
                    action_space=None,
                    algorithm_name="CortexMT expert",
                    description=f"{minari_description(spec, observation)}\n\n{description}",
                    data_format="hdf5",
                    jpeg_encoding=False,  # lossless: agents train on the frames they are scored on
                )
        built = scratch / dataset_id(spec.name, observation)
        rewrite_with_checksums(built / "data", cortexmt_metadata=record)
        if target.exists():  # growing: the old dataset is set aside (and removed with scratch)
            os.replace(target, scratch / "replaced")
        os.replace(built, target)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def rewrite_with_checksums(
    data_dir: Path, level: int = 1, cortexmt_metadata: dict[str, Any] | None = None
) -> None:
    """Rewrites Minari's HDF5 file with a Fletcher-32 checksum on every array and
    gzip-compressed (lossless) frames, one chunk a frame, and adds ``cortexmt_metadata`` to
    Minari's metadata as a structured ``cortexmt`` entry (``dataset.storage.metadata
    ["cortexmt"]``: seeds, action mask, task spec fields).

    Minari writes no checksums and uncompressed frames. HDF5 verifies the checksums on every
    read, by any reader (Minari's included), so a damaged array raises instead of loading as
    wrong numbers; MetaWorld frames shrink ~2.5x at level 1 and decompress transparently.
    """
    import h5py

    source, packed = data_dir / "main_data.hdf5", data_dir / "main_data.packed.hdf5"
    with h5py.File(source, "r") as read, h5py.File(packed, "w", track_order=True) as write:
        _copy_with_checksums(read, write, level)
    os.replace(packed, source)
    metadata_file = data_dir / "metadata.json"
    metadata = json.loads(metadata_file.read_text())
    size = sum(p.stat().st_size for p in data_dir.glob("**/*") if p.is_file())
    metadata["dataset_size"] = round(size / 1e6, 1)  # Minari's own unit: MB
    if cortexmt_metadata is not None:
        metadata["cortexmt"] = cortexmt_metadata
    metadata_file.write_text(json.dumps(metadata))


def _copy_with_checksums(source, target, level: int) -> None:
    """Copies groups (in their order, with their attributes) and arrays, each array
    checksummed; h5py's own ``copy`` keeps an array's filters and cannot add one."""
    import h5py

    target.attrs.update(source.attrs)
    for key, member in source.items():
        if isinstance(member, h5py.Group):
            _copy_with_checksums(member, target.create_group(key, track_order=True), level)
        elif member.name.endswith("/observations/frame"):
            target.create_dataset(
                key,
                data=member[()],
                chunks=(1, *member.shape[1:]),
                compression="gzip",
                compression_opts=level,
                fletcher32=True,
            )
        else:
            copied = target.create_dataset(
                key,
                data=member[()],
                chunks=member.chunks or True,
                maxshape=member.maxshape,
                fletcher32=True,
            )
            copied.attrs.update(member.attrs)


def _report(spec, target, episodes, newly_recorded, **notes) -> CollectionReport:
    size = sum(p.stat().st_size for p in target.rglob("*") if p.is_file())
    score = float(
        np.mean([episode_score(spec.metric, e["rewards"], e["success"][1:]) for e in episodes])
    )
    return CollectionReport(spec.name, target, len(episodes), newly_recorded, score, size, **notes)
