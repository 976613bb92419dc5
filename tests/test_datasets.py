import numpy as np
import pytest

from cortexmt.catalogue import ObservationConfig, get_task
from cortexmt.collection import _write_minari, collect
from cortexmt.datasets import (
    DatasetError,
    DemoWindows,
    check_demo_count,
    content_digest,
    dataset_dir,
    first_demonstrations,
    load_episodes,
)
from cortexmt.envs.experts import make_expert

TASK = "metaworld-drawer-open"
#: The tiny scale of these tests' datasets.
SMALL = ObservationConfig(8)


def fake_episode(seed: int, steps: int, size: int = 8) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "frames": np.arange(steps + 1, dtype=np.uint8)[:, None, None, None]
        * np.ones((1, size, size, 3), np.uint8),
        "proprio": rng.normal(size=(steps + 1, 30)).astype(np.float32),
        "actions": rng.uniform(-1, 1, (steps, 30)).astype(np.float32),
        "rewards": rng.normal(size=steps),
        "success": np.arange(steps + 1) > steps // 2,
        "terminated": np.asarray(False),
        "seed": np.asarray(seed),
    }


@pytest.fixture
def fake_dataset(tmp_path):
    episodes = [fake_episode(0, 5), fake_episode(1, 3)]
    _write_minari(get_task(TASK), episodes, SMALL, dataset_dir(TASK, SMALL, tmp_path), "test")
    return tmp_path, episodes


def test_round_trip_is_lossless(fake_dataset):
    home, written = fake_dataset
    read = load_episodes(TASK, SMALL, home)
    assert len(read) == 2
    for original, loaded in zip(written, read, strict=True):
        for key in ("frames", "proprio", "actions", "rewards", "success", "seed"):
            np.testing.assert_array_equal(loaded[key], original[key], err_msg=key)


def test_frames_are_stored_compressed_and_lossless(fake_dataset):
    import h5py

    home, _ = fake_dataset
    data_file = dataset_dir(TASK, SMALL, home) / "data" / "main_data.hdf5"
    with h5py.File(data_file, "r") as handle:
        frames = handle["episode_0/observations/frame"]
        assert frames.compression == "gzip" and frames.chunks == (1, 8, 8, 3)
        assert handle["episode_0"].attrs["seed"] == 0


def test_standard_minari_reader_opens_it(fake_dataset, monkeypatch):
    import minari  # a hard dependency: a broken install fails here, it does not skip

    home, _ = fake_dataset
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(home / "datasets"))
    dataset = minari.load_dataset(f"cortexmt/{TASK}/expert-8px-v0")
    assert dataset.total_episodes == 2 and dataset.total_steps == 8
    episode = next(dataset.iterate_episodes())
    assert episode.observations["frame"].shape == (6, 8, 8, 3)
    described = dataset.storage.metadata["cortexmt"]  # structured, not only a JSON string
    assert described["seeds"] == [0, 1] and described["task"] == TASK
    assert described["action_mask"] == [True] * 4 + [False] * 26


def test_minari_users_find_the_datasets_and_rebuild_the_stacks(fake_dataset, monkeypatch):
    from cortexmt.datasets import minari_dataset, stack_frames

    home, written = fake_dataset
    monkeypatch.delenv("MINARI_DATASETS_PATH", raising=False)
    dataset = minari_dataset(TASK, SMALL, home)  # nothing to set
    assert dataset.total_episodes == 2
    import os

    assert "MINARI_DATASETS_PATH" not in os.environ  # the caller's environment is left alone
    frames = next(dataset.iterate_episodes()).observations["frame"]
    stacks = stack_frames(frames)
    assert stacks.shape == (6, 3, 8, 8, 3)
    # frames hold their step index: the stack at step t is frames t-2, t-1, t
    assert stacks[:3, :, 0, 0, 0].tolist() == [[0, 0, 0], [0, 0, 1], [0, 1, 2]]
    assert stacks[5, :, 0, 0, 0].tolist() == [3, 4, 5]
    with pytest.raises(DatasetError, match="cortexmt-collect --tasks metaworld-hammer"):
        minari_dataset("metaworld-hammer", SMALL, home)


def test_a_datasets_spaces_are_what_it_stores_and_its_recovered_envs(fake_dataset):
    """The dataset's spaces say what its arrays are, and ``recover_environment()`` emits
    exactly that (one frame per step); ``is_success`` sits beside ``success``."""
    import gymnasium as gym

    from cortexmt.datasets import minari_dataset

    home, written = fake_dataset
    dataset = minari_dataset(TASK, SMALL, home)
    assert dataset.observation_space["frame"] == gym.spaces.Box(0, 255, (8, 8, 3), np.uint8)
    episode = next(dataset.iterate_episodes())
    assert dataset.observation_space["frame"].contains(episode.observations["frame"][0])
    np.testing.assert_array_equal(episode.infos["is_success"], written[0]["success"])
    np.testing.assert_array_equal(episode.infos["success"], written[0]["success"])
    evaluation = dataset.recover_environment(eval_env=True)
    assert evaluation.observation_space == dataset.observation_space
    evaluation.close()
    env = dataset.recover_environment()
    assert (env.observation_space, env.action_space) == (
        dataset.observation_space,
        dataset.action_space,
    )
    observation, info = env.reset(seed=0)
    env.close()
    assert observation["frame"].shape == (8, 8, 3) and info["is_success"] is False
    described = dataset.storage.metadata["description"]
    assert "stack_frames" in described and "`minari download` cannot fetch them" in described


def test_minari_finds_the_datasets_with_no_variable_once_the_printed_line_is_run(
    tmp_path, monkeypatch, capsys
):
    import subprocess

    import minari

    import cortexmt.collection as collection
    from cortexmt.cli.collect import main
    from cortexmt.datasets import minari_setup_line

    monkeypatch.setenv("CORTEXMT_HOME", str(tmp_path / "cortexmt"))
    monkeypatch.setenv("HOME", str(tmp_path / "user"))  # Minari's default: ~/.minari/datasets
    monkeypatch.delenv("MINARI_DATASETS_PATH", raising=False)
    monkeypatch.setattr(
        collection, "record_episode", lambda spec, seed, size, make_expert: fake_episode(seed, 4)
    )
    assert main(["--tasks", TASK, "--demos", "2", "--image-size", "8"]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    dataset_id = f"cortexmt/{TASK}/expert-8px-v0"
    with pytest.raises(FileNotFoundError):
        minari.load_dataset(dataset_id)  # before: found only with MINARI_DATASETS_PATH set
    prefix = "for minari.load_dataset(ID) with no variable set, once: "
    assert prefix in last
    subprocess.run(last.split(prefix)[1], shell=True, check=True)
    assert minari.load_dataset(dataset_id).total_episodes == 2
    assert dataset_id in minari.list_local_datasets()
    assert minari_setup_line().startswith("minari.load_dataset(ID) reads them")
    # Someone else's folder where the link would go: left alone, the variable is the way.
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "elsewhere"))
    (tmp_path / "elsewhere" / "cortexmt").mkdir(parents=True)
    assert "is another folder" in minari_setup_line()
    assert f"MINARI_DATASETS_PATH={tmp_path / 'cortexmt' / 'datasets'}" in minari_setup_line()


def test_windows_repeat_the_first_frame_and_share_storage(fake_dataset):
    home, _ = fake_dataset
    windows = DemoWindows([TASK], SMALL, home, demos=2)
    assert len(windows) == 5 + 3
    assert len(windows.frames) == 6 + 4  # each frame stored once
    # frames are filled with their step index, so a window shows which steps it holds
    steps = [windows[i]["pixels"][:, 0, 0, 0].tolist() for i in range(len(windows))]
    assert steps[:3] == [[0, 0, 0], [0, 0, 1], [0, 1, 2]]
    assert steps[5:] == [[0, 0, 0], [0, 0, 1], [0, 1, 2]]  # second episode restarts
    sample = windows[4]
    assert sample["action_mask"].sum() == 4 and sample["task_position"] == 0
    assert windows[np.array([0, 1])]["pixels"].shape == (2, 3, 8, 8, 3)


def test_training_reads_the_protocol_count_and_refuses_a_smaller_dataset(fake_dataset):
    home, _ = fake_dataset
    assert get_task(TASK).demos == 25  # MetaWorld's protocol (CortexBench's configurations)
    with pytest.raises(DatasetError, match=r"holds 2 demonstrations, 25 are asked for \(the prot"):
        DemoWindows([TASK], SMALL, home)  # the default: the task's protocol count
    with pytest.raises(DatasetError, match="3 are asked for; grow it with `cortexmt-collect"):
        first_demonstrations(TASK, 3, SMALL, home)


def test_the_first_n_demos_are_the_n_demo_dataset(fake_dataset):
    home, written = fake_dataset
    windows = DemoWindows([TASK], SMALL, home, demos=1)
    assert windows.demo_counts == {TASK: 1} and len(windows) == 5  # episode 0's 5 steps
    (first,) = first_demonstrations(TASK, 1, SMALL, home)
    assert int(first["seed"]) == int(written[0]["seed"])


def test_the_dataset_records_its_count_and_the_protocols(fake_dataset):
    import json

    home, _ = fake_dataset
    metadata = json.loads((dataset_dir(TASK, SMALL, home) / "data" / "metadata.json").read_text())
    assert metadata["cortexmt"]["demos"] == 2 and metadata["cortexmt"]["protocol_demos"] == 25


@pytest.mark.parametrize("benchmark, demos", [("adroit", 100), ("dmc", 100), ("metaworld", 25)])
def test_protocol_demo_counts_by_benchmark(benchmark, demos):
    from cortexmt.catalogue import select_tasks

    assert {spec.demos for spec in select_tasks("known", benchmark)} == {demos}
    assert {spec.demos for spec in select_tasks("unknown")} == {5}


def test_truncated_file_gives_a_clear_error(fake_dataset):
    home, _ = fake_dataset
    data_file = dataset_dir(TASK, SMALL, home) / "data" / "main_data.hdf5"
    data_file.write_bytes(data_file.read_bytes()[:2000])
    with pytest.raises(DatasetError, match="main_data.hdf5 is corrupted or truncated"):
        load_episodes(TASK, SMALL, home)


def test_missing_dataset_says_how_to_build_it(tmp_path):
    with pytest.raises(DatasetError, match="cortexmt-collect --tasks metaworld-drawer-open"):
        load_episodes(TASK, SMALL, tmp_path)


def test_demo_seeds_stay_below_validation_and_test():
    check_demo_count(400)
    with pytest.raises(ValueError, match="below the validation seeds"):
        check_demo_count(401)


def test_unsolved_episodes_are_skipped_for_the_next_seeds(tmp_path, monkeypatch):
    """Seeds 1 and 3 'fail' (no success at the last step): demos are seeds 0, 2, 4."""
    import cortexmt.collection as collection

    def fake_record(spec, seed, image_size, make_expert):
        episode = fake_episode(seed, steps=4)
        episode["success"] = np.array([False, False, False, False, seed not in (1, 3)])
        return episode

    monkeypatch.setattr(collection, "record_episode", fake_record)
    report = collect(TASK, 3, make_expert, observation=SMALL, home=tmp_path, progress=False)
    assert (report.episodes, report.newly_recorded) == (3, 5)
    assert [int(e["seed"]) for e in load_episodes(TASK, SMALL, tmp_path)] == [0, 2, 4]
    assert report.mean_score == 100.0


def test_a_dataset_grows_keeping_its_demos_first(tmp_path, monkeypatch):
    """5 -> 25 demos for the few-shot sweep: the old demos stay the first ones, so runs on
    the first N stay reproducible; episodes that no longer match are refused."""
    import cortexmt.collection as collection

    monkeypatch.setattr(
        collection, "record_episode", lambda spec, seed, size, make_expert: fake_episode(seed, 4)
    )
    collect(TASK, 2, make_expert, observation=SMALL, home=tmp_path, progress=False)
    before = load_episodes(TASK, SMALL, tmp_path)
    report = collect(TASK, 4, make_expert, observation=SMALL, home=tmp_path, progress=False)
    after = load_episodes(TASK, SMALL, tmp_path)
    assert report.episodes == 4 and [int(e["seed"]) for e in after] == [0, 1, 2, 3]
    assert content_digest(after[:2]) == content_digest(before)
    assert sorted(p.name for p in dataset_dir(TASK, SMALL, tmp_path).parent.iterdir()) == [
        "expert-8px-v0"
    ]  # no scratch or set-aside copy left behind

    def changed(spec, seed, size, make_expert):
        episode = fake_episode(seed, 4)
        episode["actions"] = episode["actions"] + 0.5
        return episode

    monkeypatch.setattr(collection, "record_episode", changed)
    with pytest.raises(DatasetError, match="differ from the 4 it holds"):
        collect(TASK, 5, make_expert, observation=SMALL, home=tmp_path, progress=False)
    assert content_digest(load_episodes(TASK, SMALL, tmp_path)) == content_digest(after)


@pytest.mark.slow
def test_collection_resumes_and_is_deterministic(tmp_path):
    first, second = tmp_path / "a", tmp_path / "b"
    scale = ObservationConfig(16)
    # An interrupted run: one episode staged, nothing assembled yet.
    from cortexmt.collection import _stage_episode
    from cortexmt.datasets import dataset_id

    staging = first / "staging" / dataset_id(TASK, scale)
    _stage_episode(TASK, 0, scale, str(staging), make_expert)
    report = collect(TASK, 2, make_expert, observation=scale, home=first, progress=False)
    assert (report.episodes, report.newly_recorded) == (2, 1)
    assert not staging.exists()
    assert report.mean_score == 100.0
    again = collect(TASK, 2, make_expert, observation=scale, home=first, progress=False)
    assert again.newly_recorded == 0
    collect(TASK, 2, make_expert, observation=scale, home=second, progress=False, workers=2)
    assert content_digest(load_episodes(TASK, scale, first)) == content_digest(
        load_episodes(TASK, scale, second)
    )
    with pytest.raises(DatasetError, match="holds 2 demonstrations, more than 1"):
        collect(TASK, 1, make_expert, observation=scale, home=first, progress=False)


# Damage: every array of an episode, found in the file by the byte offset HDF5 gives its first
# chunk, so a test damages the data itself, never padding or metadata.
ARRAYS = [
    "actions",
    "observations/proprio",
    "rewards",
    "observations/frame",
    "infos/success",
    "infos/is_success",
    "terminations",
    "truncations",
]


def data_file_of(home):
    return dataset_dir(TASK, SMALL, home) / "data" / "main_data.hdf5"


def flip_bytes(data_file, array: str, episode: int = 1, count: int = 8) -> None:
    """Inverts the first ``count`` bytes of the array's first chunk on disk (fewer if the
    chunk is smaller), and checks they really changed. Only the data is damaged, never the
    4-byte Fletcher-32 sum after it: inverting a chunk and its sum together (as zeroing both)
    gives a matching sum, a blind spot of Fletcher's checksums."""
    import h5py

    with h5py.File(data_file, "r") as handle:
        stored = handle[f"episode_{episode}/{array}"]
        if stored.chunks:
            chunk = stored.id.get_chunk_info(0)
            offset, size = chunk.byte_offset, chunk.size - (4 if stored.fletcher32 else 0)
        else:
            offset, size = stored.id.get_offset(), stored.id.get_storage_size()
    count = min(count, size)
    with open(data_file, "r+b") as handle:
        handle.seek(offset)
        original = handle.read(count)
        handle.seek(offset)
        handle.write(bytes(b ^ 0xFF for b in original))
    with open(data_file, "rb") as handle:
        handle.seek(offset)
        assert handle.read(count) != original


def strip_checksums(data_file) -> None:
    """Rewrites the file as CortexMT wrote it before checksums: same arrays, chunks and
    compression, no Fletcher-32 filter (the datasets already on users' machines)."""
    import h5py

    old = data_file.with_suffix(".old.hdf5")

    def copy(source, target):
        target.attrs.update(source.attrs)
        for key, member in source.items():
            if isinstance(member, h5py.Group):
                copy(member, target.create_group(key, track_order=True))
            else:
                target.create_dataset(
                    key,
                    data=member[()],
                    chunks=member.chunks,
                    maxshape=member.maxshape,
                    compression=member.compression,
                    compression_opts=member.compression_opts,
                )

    with h5py.File(data_file, "r") as read, h5py.File(old, "w", track_order=True) as write:
        copy(read, write)
    old.replace(data_file)


def every_array(data_file):
    import h5py

    found = {}
    with h5py.File(data_file, "r") as handle:
        handle.visititems(
            lambda name, item: (
                found.update({name: item.fletcher32}) if isinstance(item, h5py.Dataset) else None
            )
        )
    return found


def test_every_array_carries_a_checksum(fake_dataset):
    home, _ = fake_dataset
    checksummed = every_array(data_file_of(home))
    assert len(checksummed) == 2 * len(ARRAYS)
    assert all(checksummed.values()), [name for name, on in checksummed.items() if not on]


@pytest.mark.parametrize("array", ARRAYS)
def test_a_damaged_array_is_refused_by_demo_windows(fake_dataset, array):
    home, _ = fake_dataset
    flip_bytes(data_file_of(home), array)
    with pytest.raises(DatasetError, match=rf"main_data\.hdf5.*episode_1.*{array}"):
        DemoWindows([TASK], SMALL, home, demos=2)


@pytest.mark.parametrize("array", ARRAYS)
def test_a_damaged_array_is_refused_through_minari(fake_dataset, monkeypatch, array):
    import minari

    from cortexmt.datasets import minari_dataset

    home, _ = fake_dataset
    flip_bytes(data_file_of(home), array)
    with pytest.raises(DatasetError, match=r"main_data\.hdf5.*episode_1"):
        list(minari_dataset(TASK, SMALL, home).iterate_episodes())
    # Minari's own reader: HDF5 verifies the checksum and h5py raises (no silent NaNs).
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(home / "datasets"))
    dataset = minari.load_dataset(f"cortexmt/{TASK}/expert-8px-v0")
    next(dataset.iterate_episodes([0]))  # the undamaged episode still reads
    with pytest.raises(OSError):
        next(dataset.iterate_episodes([1]))


def test_collect_records_a_damaged_dataset_again(tmp_path, monkeypatch):
    import cortexmt.collection as collection

    monkeypatch.setattr(
        collection, "record_episode", lambda spec, seed, size, make_expert: fake_episode(seed, 4)
    )
    collect(TASK, 2, make_expert, observation=SMALL, home=tmp_path, progress=False)
    intact = content_digest(load_episodes(TASK, SMALL, tmp_path))
    flip_bytes(data_file_of(tmp_path), "actions")
    report = collect(TASK, 2, make_expert, observation=SMALL, home=tmp_path, progress=False)
    assert (report.episodes, report.newly_recorded) == (2, 2)
    assert "episode_1" in report.replaced_damaged
    assert content_digest(load_episodes(TASK, SMALL, tmp_path)) == intact


def test_datasets_written_before_checksums_load_and_get_them(fake_dataset, monkeypatch):
    """Old files (no checksums) still load; collect seals their arrays as they are, in place,
    without recording anything again."""
    import cortexmt.collection as collection

    home, written = fake_dataset
    data_file = data_file_of(home)
    strip_checksums(data_file)
    assert not any(every_array(data_file).values())
    before = load_episodes(TASK, SMALL, home)
    assert content_digest(before) == content_digest(load_episodes(TASK, SMALL, home))
    np.testing.assert_array_equal(before[1]["actions"], written[1]["actions"])

    def must_not_record(*args):
        raise AssertionError("an intact dataset is never recorded again")

    monkeypatch.setattr(collection, "record_episode", must_not_record)
    report = collect(TASK, 2, make_expert, observation=SMALL, home=home, progress=False)
    assert (report.episodes, report.newly_recorded, report.checksums_added) == (2, 0, True)
    assert all(every_array(data_file).values())
    assert content_digest(load_episodes(TASK, SMALL, home)) == content_digest(before)
    again = collect(TASK, 2, make_expert, observation=SMALL, home=home, progress=False)
    assert not again.checksums_added


def test_the_collect_command_says_it_recorded_a_damaged_dataset_again(
    tmp_path, monkeypatch, capsys
):
    import cortexmt.collection as collection
    from cortexmt.cli.collect import main

    monkeypatch.setenv("CORTEXMT_HOME", str(tmp_path))
    monkeypatch.setattr(
        collection, "record_episode", lambda spec, seed, size, make_expert: fake_episode(seed, 4)
    )
    command = ["--tasks", TASK, "--demos", "2", "--image-size", "8"]
    assert main(command) == 0
    flip_bytes(data_file_of(tmp_path), "observations/proprio", episode=0)
    capsys.readouterr()
    assert main(command) == 0
    out, err = capsys.readouterr()
    assert f"| {TASK} | cortexmt/{TASK}/expert-8px-v0 | 2 | 2 |" in out  # 2 recorded again
    assert "recorded again" in err and "episode_0: array observations/proprio" in err


def test_collect_refuses_zero_demos_and_defaults_to_the_protocol(tmp_path, monkeypatch, capsys):
    from cortexmt.cli.collect import main

    monkeypatch.setenv("CORTEXMT_HOME", str(tmp_path))
    asked = []

    def fake_collect(task, demos, *args, **kwargs):
        asked.append((task, demos))
        raise DatasetError("stop here")

    monkeypatch.setattr("cortexmt.cli.collect.collect", fake_collect)
    with pytest.raises(SystemExit):  # before: 0 meant the default 25 and grew a dataset
        main(["--tasks", TASK, "--demos", "0"])
    assert "--demos: demo count must be in 1..400" in capsys.readouterr().err and not asked
    assert main(["--tasks", "dmc-reacher-easy", TASK]) == 1
    assert asked == [("dmc-reacher-easy", 100)]  # the protocol's count, stopped at its error
