"""Demonstration datasets: expert rollouts rendered through the CortexMT envs, stored as Minari.

One Minari dataset (HDF5 backend, frames stored losslessly) per task and image size, under
``$CORTEXMT_HOME/datasets``. Each episode keeps one uint8 frame per step (the newest of the
stack agents see), the padded proprio, the padded action, rewards, ``success`` and the reset
seed; 3-frame windows are assembled when the data is loaded, never stored.

Collection is resumable: every finished episode is staged as its own ``.npz`` (no pickle),
written atomically; a re-run skips staged episodes, and the dataset is assembled only
when all are present, then moved into place in one rename.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import tempfile
import warnings
from collections.abc import Iterable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from cortexmt.atomic import write_atomically
from cortexmt.catalogue import ACTION_SIZE, DEFAULT_IMAGE_SIZE, FRAME_STACK, TaskSpec, get_task
from cortexmt.metrics import episode_score
from cortexmt.provenance import cortexmt_home, git_commit

#: Reset seeds of demonstrations start here; validation (400+i) and test (500+i) lie above.
DEMO_FIRST_SEED = 0
DEMO_SEED_LIMIT = 400
DEFAULT_DEMOS = {"known": 25, "unknown": 5}


class DatasetError(RuntimeError):
    """A dataset file is missing, truncated or not what CortexMT wrote."""


def dataset_id(task: str, image_size: int = DEFAULT_IMAGE_SIZE) -> str:
    return f"cortexmt/{get_task(task).name}/expert-{image_size}px-v0"


def dataset_dir(task: str, image_size: int = DEFAULT_IMAGE_SIZE, home: Path | None = None) -> Path:
    return (home or cortexmt_home()) / "datasets" / dataset_id(task, image_size)


def check_demo_count(count: int) -> None:
    if not 0 < count <= DEMO_SEED_LIMIT - DEMO_FIRST_SEED:
        raise ValueError(
            f"demo count must be in 1..{DEMO_SEED_LIMIT - DEMO_FIRST_SEED} (seeds {DEMO_FIRST_SEED}"
            f"..{DEMO_SEED_LIMIT - 1}, below the validation seeds), got {count}"
        )


# --- collection -----------------------------------------------------------------------


def record_episode(
    spec: TaskSpec, seed: int, image_size: int, action_noise: float = 0.0
) -> dict[str, np.ndarray]:
    """One expert episode from reset seed ``seed``, through the env agents see.

    ``action_noise`` adds Gaussian noise (drawn from ``seed``) to every expert action before
    clipping: off-distribution states for encoder pretraining, never for demonstrations.
    """
    import gymnasium as gym

    from cortexmt.envs.experts import make_expert

    env = gym.make(spec.env_id, image_size=image_size)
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


def _stage_episode(task: str, seed: int, image_size: int, staging: str) -> str:
    path = _staged_path(Path(staging), seed)
    if not path.exists():
        episode = record_episode(get_task(task), seed, image_size)
        write_atomically(path, lambda temporary: _save_npz(temporary, episode))
    return str(path)


def _save_npz(path: str, arrays: dict[str, np.ndarray]) -> None:
    with open(path, "wb") as handle:  # a file object: numpy must not append ".npz"
        np.savez(handle, **arrays)


def _load_npz(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as data:
            return {key: data[key] for key in data.files}
    except (OSError, ValueError, EOFError) as error:
        raise DatasetError(
            f"staged episode {path} is unreadable ({error}); delete it to redo it"
        ) from None


@dataclass(frozen=True)
class CollectionReport:
    task: str
    path: Path
    episodes: int
    newly_recorded: int
    #: Mean score of the kept episodes under the task's metric (DESIGN.md), 0-100.
    mean_score: float
    size_bytes: int


def collect(
    task: str,
    demos: int,
    image_size: int = DEFAULT_IMAGE_SIZE,
    workers: int = 1,
    home: Path | None = None,
    command: str = "",
    progress: bool = True,
) -> CollectionReport:
    """Builds (or finishes, or grows) the dataset of ``task``; returns what is on disk.

    A demonstration is an episode the expert solves (score 100 under the task's rule;
    every DMC episode counts): seeds are tried in order from ``DEMO_FIRST_SEED`` and the
    first ``demos`` solved ones are kept, so the same command always keeps the same seeds.
    Hence a dataset of fewer demos is the start of a larger one: asked for more, collection
    records the larger one (the expert is deterministic) and replaces the dataset only if its
    first episodes equal the old ones, so results computed from the old demos still hold.
    """
    spec = get_task(task)
    check_demo_count(demos)
    target = dataset_dir(spec.name, image_size, home)
    previous: list[dict[str, np.ndarray]] = []
    if target.exists():
        previous = load_episodes(spec.name, image_size, home)
        if len(previous) == demos:
            return _report(spec, target, previous, 0)
        if len(previous) > demos:
            raise DatasetError(
                f"{target} holds {len(previous)} demonstrations, more than {demos}; the "
                "few-shot harness reads a dataset's first N (--fewshot-demos N), or delete it "
                "to rebuild with fewer"
            )
    staging = (home or cortexmt_home()) / "staging" / dataset_id(spec.name, image_size)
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
        missing = [s for s in seeds if not _staged_path(staging, s).exists()]
        _record(spec.name, missing, image_size, staging, workers, progress)
        newly_recorded += len(missing)
        episodes = [_load_npz(_staged_path(staging, s)) for s in seeds]
        kept.extend(e for e in episodes if _is_demonstration(spec, e))
        next_seed = seeds[-1] + 1
    if not _starts_with(kept, previous):
        raise DatasetError(
            f"{target}: the episodes recorded now differ from the {len(previous)} it holds (has "
            f"the expert or the simulator changed?); delete it to rebuild with {demos}"
        )
    _write_minari(spec, kept, image_size, target, command)
    shutil.rmtree(staging)
    return _report(spec, target, load_episodes(spec.name, image_size, home), newly_recorded)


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


def _record(task, seeds, image_size, staging, workers, progress) -> None:
    from tqdm import tqdm

    bar = tqdm(total=len(seeds), desc=task, unit="ep", disable=not progress or not seeds)
    if workers <= 1:
        for seed in seeds:
            _stage_episode(task, seed, image_size, str(staging))
            bar.update()
    else:
        # Each worker starts fresh: forked GL contexts are not safe to reuse.
        with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
            futures = [
                pool.submit(_stage_episode, task, s, image_size, str(staging)) for s in seeds
            ]
            for future in futures:
                future.result()
                bar.update()
    bar.close()


def _write_minari(
    spec: TaskSpec, episodes: Sequence[dict], image_size: int, target: Path, command: str
) -> None:
    import gymnasium as gym
    import minari
    from minari.data_collector import EpisodeBuffer

    frame_space = gym.spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)
    observation_space = gym.spaces.Dict(
        {"frame": frame_space, "proprio": gym.spaces.Box(-np.inf, np.inf, (30,), np.float32)}
    )
    action_space = gym.spaces.Box(-1.0, 1.0, (ACTION_SIZE,), np.float32)
    buffers = [
        EpisodeBuffer(
            id=i,
            seed=int(e["seed"]),
            observations={"frame": e["frames"], "proprio": e["proprio"]},
            actions=e["actions"],
            rewards=list(e["rewards"]),
            terminations=[False] * (len(e["rewards"]) - 1) + [bool(e["terminated"])],
            truncations=[False] * (len(e["rewards"]) - 1) + [not bool(e["terminated"])],
            infos={"success": e["success"]},
        )
        for i, e in enumerate(episodes)
    ]
    commit = git_commit()
    description = json.dumps(
        {
            "task": spec.name,
            "env_id": spec.env_id,
            "expert": "expert (privileged)",
            "seeds": [int(e["seed"]) for e in episodes],
            "image_size": image_size,
            "render": vars(spec.render),
            "action_mask": list(spec.action_mask),
            "commit": commit,
            "command": command,
        },
        sort_keys=True,
    )
    target.parent.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(prefix=".building-", dir=target.parent))
    previous = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(scratch)
    try:
        env_spec = dataclasses.replace(
            gym.spec(spec.env_id), kwargs={"task": spec.name, "image_size": image_size}
        )
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="`author_email` is set to None")
            minari.create_dataset_from_buffers(
                dataset_id=dataset_id(spec.name, image_size),
                buffer=buffers,
                env=env_spec,  # `dataset.recover_environment()` makes the CortexMT env
                eval_env=env_spec,
                author="CortexMT",
                code_permalink=f"cortexmt@{commit}",
                observation_space=observation_space,
                action_space=action_space,
                algorithm_name="CortexMT expert",
                description=description,
                data_format="hdf5",
                jpeg_encoding=False,  # lossless: agents train on the frames they are scored on
            )
        built = scratch / dataset_id(spec.name, image_size)
        compress_frames(built / "data")
        if target.exists():  # growing: the old dataset is set aside (and removed with scratch)
            os.replace(target, scratch / "replaced")
        os.replace(built, target)
    finally:
        if previous is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = previous
        shutil.rmtree(scratch, ignore_errors=True)


def compress_frames(data_dir: Path, level: int = 1) -> None:
    """Rewrites Minari's HDF5 file with gzip-compressed (lossless) frames, one chunk a frame.

    Minari writes frames uncompressed; MetaWorld frames shrink ~2.5x at level 1 and any
    HDF5 reader, Minari's included, decompresses them transparently.
    """
    import h5py

    source, packed = data_dir / "main_data.hdf5", data_dir / "main_data.packed.hdf5"
    with h5py.File(source, "r") as read, h5py.File(packed, "w", track_order=True) as write:
        for name, episode in read.items():
            group = write.create_group(name, track_order=True)
            group.attrs.update(episode.attrs)
            for key, member in episode.items():
                if key != "observations":
                    read.copy(member, group, name=key)
            observations = group.create_group("observations")
            for key, member in episode["observations"].items():
                if key != "frame":
                    read.copy(member, observations, name=key)
            frames = episode["observations/frame"]
            observations.create_dataset(
                "frame",
                data=frames[()],
                chunks=(1, *frames.shape[1:]),
                compression="gzip",
                compression_opts=level,
            )
    os.replace(packed, source)
    metadata_file = data_dir / "metadata.json"
    metadata = json.loads(metadata_file.read_text())
    size = sum(p.stat().st_size for p in data_dir.glob("**/*") if p.is_file())
    metadata["dataset_size"] = round(size / 1e6, 1)  # Minari's own unit: MB
    metadata_file.write_text(json.dumps(metadata))


def _report(spec, target, episodes, newly_recorded) -> CollectionReport:
    size = sum(p.stat().st_size for p in target.rglob("*") if p.is_file())
    score = float(
        np.mean([episode_score(spec.metric, e["rewards"], e["success"][1:]) for e in episodes])
    )
    return CollectionReport(spec.name, target, len(episodes), newly_recorded, score, size)


# --- loading --------------------------------------------------------------------------


def load_episodes(
    task: str, image_size: int = DEFAULT_IMAGE_SIZE, home: Path | None = None
) -> list[dict[str, np.ndarray]]:
    """Every episode of a task's dataset, as arrays; clear errors for broken files."""
    import h5py

    target = dataset_dir(task, image_size, home)
    data_file = target / "data" / "main_data.hdf5"
    if not data_file.exists():
        raise DatasetError(
            f"no dataset for {task} at {image_size}px ({data_file} is missing); build it with "
            f"`cortexmt-collect --tasks {get_task(task).name} --image-size {image_size}`"
        )
    episodes = []
    try:
        with h5py.File(data_file, "r") as handle:
            for name in sorted(handle, key=lambda n: int(n.split("_")[1])):
                group = handle[name]
                episodes.append(
                    {
                        "frames": group["observations/frame"][()],
                        "proprio": group["observations/proprio"][()],
                        "actions": group["actions"][()],
                        "rewards": group["rewards"][()],
                        "success": group["infos/success"][()].astype(bool),
                        "seed": np.asarray(group.attrs["seed"]),
                    }
                )
    except (OSError, KeyError, ValueError, IndexError) as error:
        raise DatasetError(f"dataset file {data_file} is corrupted or truncated: {error}") from None
    for episode in episodes:
        steps = len(episode["actions"])
        if len(episode["frames"]) != steps + 1 or len(episode["proprio"]) != steps + 1:
            raise DatasetError(f"dataset file {data_file}: an episode's arrays disagree in length")
    return episodes


def content_digest(episodes: Iterable[dict[str, np.ndarray]]) -> str:
    """A hash of every array of every episode: equal digests, identical datasets."""
    digest = hashlib.sha256()
    for episode in episodes:
        for key in sorted(episode):
            digest.update(key.encode())
            digest.update(np.ascontiguousarray(episode[key]).tobytes())
    return digest.hexdigest()


class DemoWindows:
    """Training samples from demonstrations: frames ``t-2, t-1, t`` (the first frame
    repeated at an episode's start), proprio and the masked action at step ``t``.

    Frames are held once, in one array; a sample is a triple of indices into it, so no
    frame is copied three times.
    """

    def __init__(
        self, tasks: Sequence[str], image_size: int = DEFAULT_IMAGE_SIZE, home: Path | None = None
    ) -> None:
        self._build({task: load_episodes(get_task(task).name, image_size, home) for task in tasks})

    @classmethod
    def from_episodes(cls, episodes: Mapping[str, list[dict[str, np.ndarray]]]) -> DemoWindows:
        """Samples from episodes already in memory, by task (tests, benchmarks)."""
        windows = cls.__new__(cls)
        windows._build(episodes)
        return windows

    def _build(self, episodes: Mapping[str, list[dict[str, np.ndarray]]]) -> None:
        proprio, actions, masks, windows, task_ids, frame_counts = [], [], [], [], [], []
        offset = 0
        for task_id, (task, task_episodes) in enumerate(episodes.items()):
            spec = get_task(task)
            for episode in task_episodes:
                steps = len(episode["actions"])
                t = np.arange(steps)
                offsets = np.arange(1 - FRAME_STACK, 1)
                windows.append(offset + np.maximum(t[:, None] + offsets[None, :], 0))
                proprio.append(episode["proprio"][:steps])
                actions.append(episode["actions"])
                masks.append(np.tile(np.asarray(spec.action_mask), (steps, 1)))
                task_ids.append(np.full(steps, task_id))
                frame_counts.append(len(episode["frames"]))
                offset += len(episode["frames"])
        if not windows:
            raise DatasetError(f"no episodes for {list(episodes)}")
        self.frames = self._gather_frames(episodes, offset)
        self.windows = np.concatenate(windows)
        self.proprio = np.concatenate(proprio)
        self.actions = np.concatenate(actions)
        self.action_masks = np.concatenate(masks)
        self.task_ids = np.concatenate(task_ids)

    @staticmethod
    def _gather_frames(episodes, total: int) -> np.ndarray:
        """One array of every frame; the pages fill as the episodes' own arrays are read,
        so the peak is about one copy of the frames, not two."""
        first = next(e for task in episodes.values() for e in task)["frames"]
        frames = np.empty((total, *first.shape[1:]), dtype=first.dtype)
        row = 0
        for task_episodes in episodes.values():
            for episode in task_episodes:
                count = len(episode["frames"])
                frames[row : row + count] = episode["frames"]
                row += count
        return frames

    def __len__(self) -> int:
        return len(self.windows)

    def __getitem__(self, index) -> dict[str, np.ndarray]:
        return {
            "pixels": self.frames[self.windows[index]],
            "proprio": self.proprio[index],
            "action": self.actions[index],
            "action_mask": self.action_masks[index],
            "task_id": self.task_ids[index],
        }
