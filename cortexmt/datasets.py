"""Demonstration datasets: where they live, how they are read, and the samples training sees.

One Minari dataset (HDF5 backend, frames stored losslessly) per task and observation scale
(:class:`~cortexmt.catalogue.ObservationConfig`: image size, and render size where frames are
cropped), under
``$CORTEXMT_HOME/datasets``; :mod:`cortexmt.collection` builds them. Each episode keeps one
uint8 frame per step (the newest of the stack agents see), the padded proprio, the padded
action, rewards, ``success`` and the reset seed; 3-frame windows are assembled when the data
is loaded (:class:`DemoWindows`), never stored.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterable, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from cortexmt.catalogue import DEFAULT_OBSERVATION, FRAME_STACK, ObservationConfig, get_task
from cortexmt.provenance import cortexmt_home

#: Reset seeds of demonstrations start here; validation (400+i) and test (500+i) lie above.
DEMO_FIRST_SEED = 0
DEMO_SEED_LIMIT = 400
#: Demonstrations per task of every dataset, and so of every training run, before the
#: protocol's per-benchmark counts (``TaskSpec.demos``): what a run that records none read.
LEGACY_DEMOS = 25


class DatasetError(RuntimeError):
    """A dataset file is missing, truncated or not what CortexMT wrote."""


def dataset_id(task: str, observation: ObservationConfig = DEFAULT_OBSERVATION) -> str:
    """``cortexmt/<task>/expert-96px-v0``; a cropped scale names its render size too
    (``expert-224px-from-256-v0``), so datasets at two scales never share a folder."""
    return f"cortexmt/{get_task(task).name}/expert-{observation.label.replace(' ', '-')}-v0"


def datasets_root(home: Path | None = None) -> Path:
    """Where the datasets live: ``$CORTEXMT_HOME/datasets``, Minari's layout below it
    (``cortexmt/<task>/expert-96px-v0``); :func:`minari_setup_line` says how
    ``minari.load_dataset`` finds them."""
    return (home or cortexmt_home()) / "datasets"


def dataset_dir(
    task: str, observation: ObservationConfig = DEFAULT_OBSERVATION, home: Path | None = None
) -> Path:
    return datasets_root(home) / dataset_id(task, observation)


def check_demo_count(count: int) -> None:
    if not 0 < count <= DEMO_SEED_LIMIT - DEMO_FIRST_SEED:
        raise ValueError(
            f"demo count must be in 1..{DEMO_SEED_LIMIT - DEMO_FIRST_SEED} (seeds {DEMO_FIRST_SEED}"
            f"..{DEMO_SEED_LIMIT - 1}, below the validation seeds), got {count}"
        )


def load_episodes(
    task: str, observation: ObservationConfig = DEFAULT_OBSERVATION, home: Path | None = None
) -> list[dict[str, np.ndarray]]:
    """Every episode of a task's dataset, as arrays; clear errors for broken files.

    Every array of every episode is read whole, those training never uses included, so
    HDF5 verifies each one's Fletcher-32 checksum and damage anywhere in the file is found
    here (files written before the checksums load unverified, as they always did)."""
    import h5py

    data_file = _existing_data_file(task, observation, home)
    try:
        with h5py.File(data_file, "r") as handle:
            names = sorted(handle, key=lambda n: int(n.split("_")[1]))
            episodes = [_read_episode(handle[name], data_file) for name in names]
    except (OSError, KeyError, ValueError, IndexError) as error:
        raise DatasetError(f"dataset file {data_file} is corrupted or truncated: {error}") from None
    for episode in episodes:
        steps = len(episode["actions"])
        if len(episode["frames"]) != steps + 1 or len(episode["proprio"]) != steps + 1:
            raise DatasetError(f"dataset file {data_file}: an episode's arrays disagree in length")
    return episodes


def first_demonstrations(
    task: str,
    count: int | None = None,
    observation: ObservationConfig = DEFAULT_OBSERVATION,
    home: Path | None = None,
) -> list[dict[str, np.ndarray]]:
    """The first ``count`` episodes of a task's dataset (default: the protocol's count,
    :attr:`~cortexmt.catalogue.TaskSpec.demos`).

    A dataset holds the demonstrations of seeds in order, so its first N are the N-demo
    dataset whatever it grew to; a dataset with fewer than ``count`` is refused, never read
    as if it were the protocol's."""
    spec = get_task(task)
    count = spec.demos if count is None else count
    check_demo_count(count)
    episodes = load_episodes(spec.name, observation, home)
    if len(episodes) < count:
        options = " ".join(observation.command_line())
        protocol = " (the protocol's count)" if count == spec.demos else ""
        raise DatasetError(
            f"{spec.name}: the dataset holds {len(episodes)} demonstrations, {count} are "
            f"asked for{protocol}; grow it with `cortexmt-collect --tasks {spec.name} "
            f"--demos {count} {options}`, or ask for {len(episodes)} (--demos), another protocol"
        )
    return episodes[:count]


def _existing_data_file(task: str, observation: ObservationConfig, home: Path | None) -> Path:
    """The task's HDF5 file; a missing one is an error that says how to build it."""
    data_file = dataset_dir(task, observation, home) / "data" / "main_data.hdf5"
    if not data_file.exists():
        options = " ".join(observation.command_line())
        raise DatasetError(
            f"no dataset for {task} at {observation} ({data_file} is missing); build it with "
            f"`cortexmt-collect --tasks {get_task(task).name} {options}`"
        )
    return data_file


def _read_episode(group, data_file: Path) -> dict[str, np.ndarray]:
    """One episode's arrays; each is read, so each is verified, and a damaged one is named."""
    arrays = {}
    for name, stored in _arrays_under(group):
        try:
            arrays[name] = stored[()]
        except OSError as error:  # HDF5: "filter returned failure during read"
            raise _damaged(data_file, group.name.strip("/"), f"array {name}", error) from None
    return {
        "frames": arrays["observations/frame"],
        "proprio": arrays["observations/proprio"],
        "actions": arrays["actions"],
        "rewards": arrays["rewards"],
        "success": arrays["infos/success"].astype(bool),
        "seed": np.asarray(group.attrs["seed"]),
    }


def _arrays_under(group) -> list:
    """``(path, dataset)`` for every HDF5 dataset below ``group``, nested groups included."""
    import h5py

    found = []

    def keep_datasets(name, member):
        if isinstance(member, h5py.Dataset):
            found.append((name, member))

    group.visititems(keep_datasets)
    return found


def _damaged(data_file: Path, episode: str, what: str, error: Exception) -> DatasetError:
    """The error for data whose checksum (or compressed stream) no longer matches: it names
    the file and episode, since HDF5's own message names neither."""
    return DatasetError(
        f"dataset file {data_file}, {episode}: {what} is damaged ({error}); "
        "re-run `cortexmt-collect` to record it again"
    )


def has_checksums(data_file: Path) -> bool:
    """Whether every array of the file carries HDF5's Fletcher-32 checksum (files written
    before CortexMT added them do not, and load unverified)."""
    import h5py

    with h5py.File(data_file, "r") as handle:
        return all(stored.fletcher32 for _, stored in _arrays_under(handle))


def frame_windows(steps: int) -> np.ndarray:
    """``(steps, 3)``: the frames (rows of an episode's ``frames``) of the stack an agent
    sees before its action at each step, oldest first, the first frame repeated at the start."""
    t = np.arange(steps)
    return np.maximum(t[:, None] + np.arange(1 - FRAME_STACK, 1)[None, :], 0)


def stack_frames(frames: np.ndarray) -> np.ndarray:
    """An episode's stored frames ``(T + 1, H, W, 3)`` -> the observations' 3-frame stacks
    ``(T + 1, 3, H, W, 3)`` (step t: frames t-2, t-1, t; the first repeated at the start),
    e.g. for episodes read with ``minari``."""
    return frames[frame_windows(len(frames))]


def minari_dataset(
    task: str, observation: ObservationConfig = DEFAULT_OBSERVATION, home: Path | None = None
):
    """The task's dataset as a ``minari.MinariDataset``, found where CortexMT keeps it with
    nothing set (``minari.load_dataset`` itself looks in :func:`minari_root`; see
    :func:`minari_setup_line`). Its episodes are read lazily; a damaged one raises
    :class:`DatasetError` when it is read.

    Its spaces are those of ``dataset.recover_environment()``, the task's env made with
    ``pixel_layout="frame"``: ``frame (H, W, 3)`` and ``proprio (30,)`` per step, what the
    dataset stores. Agents are scored on 3-frame stacks, ``pixels (3, H, W, 3)``, which
    :func:`stack_frames` rebuilds from an episode's frames. Episode infos carry ``success``
    and ``is_success`` (the same flags)."""
    import minari

    data_file = _existing_data_file(task, observation, home)
    with minari_datasets_path(datasets_root(home)):
        dataset = minari.load_dataset(dataset_id(task, observation))
    _name_damaged_episodes(dataset.storage, data_file)
    return dataset


def _name_damaged_episodes(storage, data_file: Path) -> None:
    """Minari lets h5py's checksum error through bare ("filter returned failure during
    read"), naming neither file nor episode: the storage's reads (which every way of reading
    episodes goes through) are wrapped, one episode at a time, to say which."""
    read = storage.get_episodes

    def get_episodes(episode_indices):
        for index in episode_indices:
            try:
                yield from read([index])
            except OSError as error:
                raise _damaged(data_file, f"episode_{index}", "an array", error) from None

    storage.get_episodes = get_episodes


def minari_root() -> Path:
    """The folder ``minari.load_dataset`` reads now: ``$MINARI_DATASETS_PATH``, else
    Minari's default, ``~/.minari/datasets``."""
    folder = os.environ.get("MINARI_DATASETS_PATH")
    return Path(folder) if folder is not None else Path.home() / ".minari" / "datasets"


def minari_setup_line(home: Path | None = None) -> str:
    """One line on how ``minari.load_dataset(id)`` finds the datasets of ``home``, which
    ``cortexmt-collect`` prints: they do, or the command that makes them found.

    The command links CortexMT's namespace folder into Minari's (``ln -s``): Minari then
    finds them with no variable set (``minari list local`` and ``minari show`` too), the
    user's other Minari datasets stay visible (pointing ``MINARI_DATASETS_PATH`` at
    CortexMT's folder would hide them), and the data stay under ``$CORTEXMT_HOME``.
    Nothing is linked unasked: it is a folder of the user's that Minari owns."""
    from shlex import quote

    namespace = datasets_root(home) / "cortexmt"
    link = minari_root() / "cortexmt"
    if link.exists() and link.resolve() == namespace.resolve():
        return f"minari.load_dataset(ID) reads them ({link} is {namespace})"
    if link.exists() or link.is_symlink():
        folder = quote(str(datasets_root(home)))
        return (
            f"{link} is another folder, so Minari reads those: run with "
            f"MINARI_DATASETS_PATH={folder} for minari.load_dataset(ID)"
        )
    return (
        "for minari.load_dataset(ID) with no variable set, once: "
        f"mkdir -p {quote(str(link.parent))} && ln -s {quote(str(namespace))} {quote(str(link))}"
    )


@contextmanager
def minari_datasets_path(folder: Path):
    """Minari reads and writes datasets under ``$MINARI_DATASETS_PATH``: pointed at
    ``folder`` for the block, then given back as the caller had it."""
    previous = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(folder)
    try:
        yield
    finally:
        if previous is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = previous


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
    frame is copied three times. :attr:`observation` is the scale of the datasets read, which
    training records in its checkpoints and validates at; :attr:`demo_counts` the
    demonstrations read per task (``demos``: the first N of each dataset, default each task's
    protocol count), which training records too.
    """

    def __init__(
        self,
        tasks: Sequence[str],
        observation: ObservationConfig = DEFAULT_OBSERVATION,
        home: Path | None = None,
        demos: int | None = None,
    ) -> None:
        loaded = {
            get_task(task).name: first_demonstrations(task, demos, observation, home)
            for task in tasks
        }
        self.observation = observation
        self._build(loaded, release_frames=True)

    @classmethod
    def from_episodes(
        cls,
        episodes: Mapping[str, list[dict[str, np.ndarray]]],
        observation: ObservationConfig = DEFAULT_OBSERVATION,
    ) -> DemoWindows:
        """Samples from episodes already in memory, by task (tests, benchmarks), recorded at
        ``observation``; the caller's arrays are copied, never changed."""
        windows = cls.__new__(cls)
        windows.observation = observation
        windows._build(episodes, release_frames=False)
        return windows

    def _build(
        self, episodes: Mapping[str, list[dict[str, np.ndarray]]], release_frames: bool
    ) -> None:
        proprio, actions, masks, windows, task_positions = [], [], [], [], []
        offset = 0
        for position, (task, task_episodes) in enumerate(episodes.items()):
            spec = get_task(task)
            for episode in task_episodes:
                steps = len(episode["actions"])
                windows.append(offset + frame_windows(steps))
                proprio.append(episode["proprio"][:steps])
                actions.append(episode["actions"])
                masks.append(np.tile(np.asarray(spec.action_mask), (steps, 1)))
                task_positions.append(np.full(steps, position))
                offset += len(episode["frames"])
        if not windows:
            raise DatasetError(f"no episodes for {list(episodes)}")
        self.demo_counts = {get_task(task).name: len(e) for task, e in episodes.items()}
        self.frames = self._gather_frames(episodes, offset, release_frames)
        self.windows = np.concatenate(windows)
        self.proprio = np.concatenate(proprio)
        self.actions = np.concatenate(actions)
        self.action_masks = np.concatenate(masks)
        #: Each sample's task as its position in the ``tasks`` given (not a catalogue index).
        self.task_positions = np.concatenate(task_positions)

    @staticmethod
    def _gather_frames(episodes, total: int, release: bool) -> np.ndarray:
        """One array of every frame. With ``release`` each episode's own frames are dropped
        once copied, and the new array's pages are touched only as they fill, so the peak
        stays about one copy of the frames (plus one episode), not two."""
        first = next(e for task in episodes.values() for e in task)["frames"]
        frames = np.empty((total, *first.shape[1:]), dtype=first.dtype)
        row = 0
        for task_episodes in episodes.values():
            for episode in task_episodes:
                count = len(episode["frames"])
                frames[row : row + count] = episode["frames"]
                row += count
                if release:
                    del episode["frames"]
        return frames

    def __len__(self) -> int:
        return len(self.windows)

    def __getitem__(self, index) -> dict[str, np.ndarray]:
        return {
            "pixels": self.frames[self.windows[index]],
            "proprio": self.proprio[index],
            "action": self.actions[index],
            "action_mask": self.action_masks[index],
            "task_position": self.task_positions[index],
        }
