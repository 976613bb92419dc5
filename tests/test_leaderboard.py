import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from cortexmt.catalogue import CATALOGUE
from cortexmt.cli.leaderboard import main
from cortexmt.leaderboard import SubmissionError, check_all_submissions, check_submission
from cortexmt.metrics import aggregates, mean_and_standard_error

SCHEMA = Path(__file__).parents[1] / "leaderboard" / "schema.json"


def episode(task: str, seed: int, score: float) -> dict:
    """An episode record that ``task``'s metric could have scored ``score``: a DMC return of
    ``score`` times the divisor; a MetaWorld or Adroit success (at the last step, and on
    some step) exactly when the score is 100."""
    metric = CATALOGUE.get(task).metric
    if metric.kind == "scaled_return":
        return_, solved = score * metric.return_divisor, False
    else:
        return_, solved = 1.0, score == 100.0
    return {
        "seed": seed,
        "score": score,
        "return": return_,
        "success_last": solved,
        "success_any": solved,
    }


def task_entry(task: str, scores, first_seed=500) -> dict:
    """A task's results: its episodes on seeds ``first_seed``+i with their mean, std and
    success rate."""
    eps = [episode(task, first_seed + i, score) for i, score in enumerate(scores)]
    return {
        "episodes": eps,
        "mean": float(np.mean(scores)),
        "std": float(np.std(scores)),
        "success_any": 100.0 * float(np.mean([e["success_any"] for e in eps])),
    }


def results(agent="demo", tags=("known",), episodes=3, privileged=False) -> dict:
    rng = np.random.default_rng(0)
    tasks = {
        spec.name: task_entry(spec.name, [float(rng.choice([0.0, 100.0])) for _ in range(episodes)])
        for spec in [s for tag in tags for s in CATALOGUE.select(tag)]
    }
    return {
        "schema_version": 1,
        "agent": agent,
        "privileged": privileged,
        "needs_pixels": True,
        "config": {},
        "checkpoint": None,
        "commit": "abc",
        "command": "cortexmt-eval --agent demo",
        "split": "test",
        "first_seed": 500,
        "episodes_per_task": episodes,
        "image_size": 96,
        "tasks": tasks,
        "aggregates": aggregates({n: t["mean"] for n, t in tasks.items()}),
        "hardware": {"cpus": 2, "workers": 1},
        "wall_time_s": 1.0,
        "created": "2026-12-14",
    }


#: Two test episodes per known task, scored by hand so that every aggregate and its
#: standard error can be worked out on paper (below).
HAND_SCORES = {
    "adroit-pen": [100.0, 0.0],
    "adroit-relocate": [100.0, 100.0],
    "dmc-walker-stand": [90.0, 30.0],
    "dmc-walker-walk": [80.0, 80.0],
    "dmc-reacher-easy": [50.0, 30.0],
    "dmc-cheetah-run": [30.0, 10.0],
    "dmc-finger-spin": [20.0, 20.0],
    "metaworld-assembly": [100.0, 100.0],
    "metaworld-bin-picking": [100.0, 100.0],
    "metaworld-button-press-topdown": [0.0, 0.0],
    "metaworld-drawer-open": [0.0, 0.0],
    "metaworld-hammer": [0.0, 0.0],
}
#: Task means: pen 50, relocate 100; stand 60, walk 80, reacher 40, cheetah 20, finger 20;
#: assembly 100, bin-picking 100, the other three MetaWorld tasks 0.
HAND_AGGREGATES = {
    "adroit": 75.0,  # (50 + 100) / 2
    "dmc": 44.0,  # (60 + 80 + 40 + 20 + 20) / 5 = 220 / 5
    "metaworld": 40.0,  # (100 + 100 + 0 + 0 + 0) / 5
    "benchmarks_avg": 53.0,  # (75 + 44 + 40) / 3 = 159 / 3
    "tasks_avg": 47.5,  # (50 + 100 + 220 + 200) / 12 = 570 / 12
}
#: The standard error of a mean over tasks (cortexmt.metrics): sqrt(sum_t s_t^2 / n_t) / T,
#: s_t the sample (ddof=1) std of task t's n_t = 2 episodes. For two episodes a, b:
#: s_t^2 = (a - b)^2 / 2, so s_t^2 / n_t = ((a - b) / 2)^2.
#:   pen (100 - 0)/2 = 50 -> 2500; stand (90 - 30)/2 = 30 -> 900; reacher 10 -> 100;
#:   cheetah 10 -> 100; every other task 0.
#: Tasks avg: sqrt(2500 + 900 + 100 + 100) / 12 = sqrt(3600) / 12 = 60 / 12 = 5.0
#: Adroit: sqrt(2500) / 2 = 25.0; DMC: sqrt(900 + 100 + 100) / 5 = 33.17 / 5 = 6.63
#: MetaWorld: 0.0 (every MetaWorld task scored the same on both episodes).
HAND_TASKS_AVG_ERROR = 5.0


def hand_scored(agent="demo", scores=None, aggregates_field=None) -> dict:
    """A known-tasks results file with the given per-episode scores (two per task) and the
    given aggregates field (the hand-computed one by default), nothing recomputed by the
    code under test."""
    scores = HAND_SCORES if scores is None else scores
    data = results(agent=agent, episodes=2)
    for name, (a, b) in scores.items():
        eps = [episode(name, 500 + i, score) for i, score in enumerate((a, b))]
        data["tasks"][name] = {
            "episodes": eps,
            "mean": (a + b) / 2,
            "std": abs(a - b) / 2,  # np.std (ddof=0) of two values
            "success_any": 50.0 * sum(e["success_any"] for e in eps),
        }
    data["aggregates"] = dict(HAND_AGGREGATES if aggregates_field is None else aggregates_field)
    return data


@pytest.fixture
def board(tmp_path):
    root = tmp_path / "leaderboard"
    (root / "submissions").mkdir(parents=True)
    shutil.copy(SCHEMA, root / "schema.json")
    return root


def write(root, data, agent="demo", run="run", text=None) -> Path:
    path = root / "submissions" / agent / f"{run}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text if text is not None else json.dumps(data))
    return path


def schema():
    return json.loads(SCHEMA.read_text())


def test_a_real_shaped_submission_is_valid(board):
    path = write(board, hand_scored())
    submission = check_submission(
        path, schema()
    )  # recomputes the aggregates: they are the hand ones
    assert submission.run == "run"
    means = {name: (a + b) / 2 for name, (a, b) in HAND_SCORES.items()}
    computed = aggregates(means)
    assert list(computed) == list(HAND_AGGREGATES)  # the keys, in results-file order
    assert computed == pytest.approx(HAND_AGGREGATES, abs=1e-12)
    mean, error = mean_and_standard_error(HAND_SCORES)
    assert mean == pytest.approx(47.5, abs=1e-12)
    assert error == pytest.approx(HAND_TASKS_AVG_ERROR, abs=1e-12)
    wrong = hand_scored(aggregates_field={**HAND_AGGREGATES, "benchmarks_avg": 47.5})
    with pytest.raises(SubmissionError, match="benchmarks_avg: 47.5 does not recompute"):
        check_submission(
            write(board, wrong), schema()
        )  # the mean of tasks is not that of benchmarks


def _broken(change):
    data = results()
    change(data)
    return data


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda d: d.pop("commit"), "'commit' is a required property"),
        (lambda d: d.update(split="train"), "field split"),
        (lambda d: d["tasks"].pop("adroit-pen"), r"missing \['adroit-pen'\]"),
        (lambda d: d["tasks"].update({"atari-pong": d["tasks"]["adroit-pen"]}), "not CortexMT"),
        (
            lambda d: d["tasks"]["dmc-walker-walk"]["episodes"].pop(),
            "2 episodes, episodes_per_task",
        ),
        (lambda d: d["tasks"]["dmc-walker-walk"]["episodes"][0].update(seed=400), "seeds must be"),
        (
            lambda d: d["tasks"]["dmc-walker-walk"].update(mean=99.0),
            "mean: 99.0 does not recompute",
        ),
        (lambda d: d["aggregates"].update(tasks_avg=99.0), "tasks_avg: 99.0 does not recompute"),
        (lambda d: d["aggregates"].pop("dmc"), "field aggregates: expected keys"),
        (
            lambda d: d["tasks"]["adroit-pen"]["episodes"][0].update(score=101.0),
            "field tasks/adroit-pen",
        ),
        (lambda d: d.update(agent="other"), "must match its folder"),
    ],
)
def test_rejections_name_file_and_field(board, change, message):
    path = write(board, _broken(change))
    with pytest.raises(SubmissionError, match=message) as caught:
        check_submission(path, schema())
    assert str(path) in str(caught.value)


def test_nan_malformed_and_duplicate_tasks_are_rejected(board):
    text = json.dumps(results())
    cases = {
        "nan": text.replace('"wall_time_s": 1.0', '"wall_time_s": NaN'),
        "malformed": text[:-10],
        "duplicate": text.replace('"adroit-relocate":', '"adroit-pen":', 1),
    }
    messages = {
        "nan": "NaN is not a number",
        "malformed": "not valid JSON",
        "duplicate": r"duplicate keys \['adroit-pen'\]",
    }
    for name, broken in cases.items():
        path = write(board, None, run=name, text=broken)
        with pytest.raises(SubmissionError, match=messages[name]):
            check_submission(path, schema())


HAND_IQM = 45.0


def test_compare_pairs_two_runs_on_their_seeds(board, capsys):
    a = hand_scored()
    b = hand_scored(  # b scores 0 on every episode
        scores={name: (0.0, 0.0) for name in HAND_SCORES},
        aggregates_field=dict.fromkeys(HAND_AGGREGATES, 0.0),
    )
    path_a, path_b = write(board, a, run="a"), write(board, b, run="b")
    assert main(["compare", str(path_a), str(path_b), "--root", str(board)]) == 0
    table = capsys.readouterr().out
    # b has no spread, so a - b is a; the errors are those worked out under HAND_SCORES.
    for row in (
        "| Adroit | 75.0 ± 25.0 | 0.0 ± 0.0 | 75.0 ± 25.0 |",
        "| DMC | 44.0 ± 6.6 | 0.0 ± 0.0 | 44.0 ± 6.6 |",
        "| MetaWorld | 40.0 ± 0.0 | 0.0 ± 0.0 | 40.0 ± 0.0 |",
        "| Tasks avg | 47.5 ± 5.0 | 0.0 ± 0.0 | 47.5 ± 5.0 |",
        # task by task: the mean of its two episodes, their standard error
        "| adroit-pen | 50.0 ± 50.0 | 0.0 ± 0.0 | 50.0 ± 50.0 |",
        "| dmc-walker-stand | 60.0 ± 30.0 | 0.0 ± 0.0 | 60.0 ± 30.0 |",
        "| metaworld-hammer | 0.0 ± 0.0 | 0.0 ± 0.0 | 0.0 ± 0.0 |",
    ):
        assert row in table.splitlines()
    assert (
        sum(line.startswith(("| adroit-", "| dmc-", "| metaworld-")) for line in table.splitlines())
        == 12
    )
    assert "few-shot mean" not in table  # neither ran the unseen tasks
    b["split"], b["first_seed"] = "val", 400  # b on validation seeds: nothing to pair
    for task in b["tasks"].values():
        for i, episode in enumerate(task["episodes"]):
            episode["seed"] = 400 + i
    write(board, b, run="b")
    assert main(["compare", str(path_a), str(path_b), "--root", str(board)]) == 1
    assert "needs the same seeds" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["compare", str(path_a), "--root", str(board)])


def few_shot_results(demos: int, method="te-search", solved=None) -> dict:
    """A few-shot run; with ``solved``, that many unseen tasks score 100 on every episode
    and the others 0, so the few-shot mean is ``100 * solved / 15``."""
    data = results(agent="adapters", tags=("unknown",))
    if solved is not None:
        for i, task in enumerate(list(data["tasks"])):
            score = 100.0 if i < solved else 0.0
            data["tasks"][task] = task_entry(task, [score] * data["episodes_per_task"])
        data["aggregates"] = aggregates({n: t["mean"] for n, t in data["tasks"].items()})
    records = {
        task: {"seconds": 1.0 + i, "demo_seeds": list(range(demos)), "sha256": "0" * 64}
        for i, task in enumerate(data["tasks"])
    }
    data["adaptation"] = {"method": method, "demos": demos, "tasks": records}
    return data


def uniform(agent: str, dmc_score: float, solved=False, privileged=False) -> dict:
    """A known-tasks run that scores ``dmc_score`` on every DMC episode and 100 (``solved``)
    or 0 on every other one (the success metrics score nothing in between)."""
    other = 100.0 if solved else 0.0
    scores = {
        n: (dmc_score, dmc_score) if n.startswith("dmc-") else (other, other) for n in HAND_SCORES
    }
    field = {
        "adroit": other,
        "dmc": dmc_score,
        "metaworld": other,
        "benchmarks_avg": (2 * other + dmc_score) / 3,
        "tasks_avg": (7 * other + 5 * dmc_score) / 12,  # 2 Adroit + 5 MetaWorld, 5 DMC
    }
    return hand_scored(agent=agent, scores=scores, aggregates_field=field) | {
        "privileged": privileged
    }


def test_commands_find_the_checkouts_leaderboard_from_any_folder(
    board, tmp_path, monkeypatch, capsys
):
    import cortexmt.leaderboard as leaderboard

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)  # no ./leaderboard here
    monkeypatch.setattr(leaderboard, "PACKAGE_LEADERBOARD", board)
    write(board, hand_scored(), run="a")
    assert main(["validate"]) == 0
    assert f"1 submissions and 0 entries valid in {board}" in capsys.readouterr().out
    assert main(["render"]) == 0 and (board / "README.md").exists()
    assert main(["render", "--check"]) == 0
    capsys.readouterr()
    # compare: two plain files anywhere, the schema found the same way
    a, b = elsewhere / "a.json", elsewhere / "b.json"
    a.write_text(json.dumps(hand_scored()))
    b.write_text(json.dumps(uniform("other", 0.0)))
    assert main(["compare", str(a), str(b)]) == 0
    assert "| Tasks avg | 47.5 ± 5.0 | 0.0 ± 0.0 | 47.5 ± 5.0 |" in capsys.readouterr().out
    # no leaderboard folder next to the package: a clear error, not a traceback
    monkeypatch.setattr(leaderboard, "PACKAGE_LEADERBOARD", tmp_path / "missing")
    for argv in (["validate"], ["render", "--check"], ["compare", str(a), str(b)]):
        assert main(argv) == 2
        error = capsys.readouterr().err
        assert "no leaderboard folder next to the cortexmt package" in error
        assert "--root" in error
    assert main(["validate", "--root", str(elsewhere)]) == 2
    assert f"{elsewhere} is not a leaderboard folder" in capsys.readouterr().err
    assert main(["validate", "--root", str(board)]) == 0


def test_the_package_finds_the_checkouts_own_leaderboard():
    from cortexmt.leaderboard import PACKAGE_LEADERBOARD, find_root

    assert find_root() == PACKAGE_LEADERBOARD == SCHEMA.parent.resolve()


def test_cli_validate_reports_the_broken_file(board, capsys):
    write(board, _broken(lambda d: d.pop("tasks")))
    assert main(["validate", "--root", str(board)]) == 1
    assert "run.json" in capsys.readouterr().err


# --- issue 16, item 4: what a results file can claim ------------------------------------

#: Stand-ins for registrations: the agents these tests' files name, with the privileged flag
#: each is registered with. Other names (``expert``, ``random``, ``adapters``) go to the real
#: registry.
TEST_AGENTS = {
    "demo": False,
    "oracle": True,
    "other": False,
    "late": False,
    "low": False,
    "high": False,
    "tied": False,
    "mid": False,
}


@pytest.fixture(autouse=True)
def registered_test_agents(monkeypatch):
    import cortexmt.leaderboard as leaderboard

    real = getattr(leaderboard, "registered_privileged", None)
    monkeypatch.setattr(
        leaderboard,
        "registered_privileged",
        lambda name: TEST_AGENTS[name] if name in TEST_AGENTS else real(name),
        raising=False,
    )


def on_seeds(data: dict, split: str, first_seed: int) -> dict:
    """The same results, claiming ``split`` and run on seeds ``first_seed``+i."""
    data["split"], data["first_seed"] = split, first_seed
    for task in data["tasks"].values():
        for i, episode in enumerate(task["episodes"]):
            episode["seed"] = first_seed + i
    return data


@pytest.mark.parametrize(
    "split, first_seed, message",
    [
        ("test", 400, "field first_seed: 400, but split 'test' starts at seed 500"),
        ("test", 0, "field first_seed: 0, but split 'test' starts at seed 500"),  # demo seeds
        ("val", 500, "field first_seed: 500, but split 'val' starts at seed 400"),
    ],
)
def test_seeds_must_be_those_of_the_split(board, split, first_seed, message):
    path = write(board, on_seeds(results(), split, first_seed))
    with pytest.raises(SubmissionError, match=message) as caught:
        check_submission(path, schema())
    assert str(path) in str(caught.value)
    check_submission(write(board, on_seeds(results(), "val", 400), run="val"), schema())


def rescored(task: str, **fields) -> dict:
    """A known-tasks file whose first ``task`` episode has ``fields``; its task's mean, std
    and success rate and the aggregates recomputed, so only the metric can tell."""
    data = results()
    entry = data["tasks"][task]
    entry["episodes"][0].update(fields)
    scores = [e["score"] for e in entry["episodes"]]
    entry["mean"], entry["std"] = float(np.mean(scores)), float(np.std(scores))
    entry["success_any"] = 100.0 * float(np.mean([e["success_any"] for e in entry["episodes"]]))
    data["aggregates"] = aggregates({n: t["mean"] for n, t in data["tasks"].items()})
    return data


@pytest.mark.parametrize(
    "task, fields, message",
    [
        (
            "metaworld-hammer",
            {"score": 37.5, "success_last": False, "success_any": False},
            r"score 37.5, but the metric \(100 x success at last step\) gives 0.0",
        ),
        (
            "metaworld-hammer",
            {"score": 0.0, "success_last": True, "success_any": True},
            r"score 0.0, but the metric \(100 x success at last step\) gives 100.0",
        ),
        (
            "dmc-walker-walk",
            {"score": 100.0, "return": 0.0},
            r"score 100.0, but the metric \(return / 10\) gives 0.0",
        ),
        (
            "adroit-pen",
            {"score": 100.0, "success_last": False, "success_any": False},
            r"score 100.0, but the metric \(100 if success on > 20 steps\) gives 0.0",
        ),
        (
            "adroit-pen",
            {"score": 50.0, "success_last": True, "success_any": True},
            r"score 50.0, but the metric \(100 if success on > 20 steps\) gives 0.0 or 100.0",
        ),
        ("dmc-cheetah-run", {"success_last": True, "success_any": False}, "success_last"),
    ],
)
def test_scores_the_metric_cannot_produce_are_refused(board, task, fields, message):
    path = write(board, rescored(task, **fields))
    with pytest.raises(SubmissionError, match=message) as caught:
        check_submission(path, schema())
    assert f"{path}: field tasks/{task}/episodes/0" in str(caught.value)


@pytest.mark.parametrize(
    "old, new",
    [
        ('"return": 1.0', '"return": 1e400'),  # parses as inf
        ('"wall_time_s": 1.0', '"wall_time_s": -1e400'),
        ('"return": 1.0', '"return": 1' + "0" * 400),  # an integer no float holds
    ],
)
def test_non_finite_numbers_are_refused(board, old, new):
    text = json.dumps(results())
    path = write(board, None, text=text.replace(old, new, 1))
    with pytest.raises(SubmissionError, match="not a finite number") as caught:
        check_submission(path, schema())
    assert str(path) in str(caught.value)


@pytest.mark.parametrize(
    "agent, claimed, message",
    [
        ("expert", False, "privileged: false, but agent 'expert' is registered as privileged"),
        ("random", True, "privileged: true, but agent 'random' is registered as not privileged"),
        ("nobody", False, "agent: 'nobody' is not a registered agent"),
    ],
)
def test_privileged_must_match_the_registration(board, agent, claimed, message):
    path = write(board, results(agent=agent, privileged=claimed), agent=agent)
    with pytest.raises(SubmissionError, match=message) as caught:
        check_submission(path, schema())
    assert str(path) in str(caught.value)
    check_submission(
        write(board, results(agent=agent, privileged=claimed), run="x"), schema(), False
    )


def test_a_submission_is_a_regular_file_of_at_most_4_mib(board, tmp_path):
    outside = tmp_path / "outside.json"
    outside.write_text(json.dumps(results()))
    link = board / "submissions" / "demo" / "link.json"
    link.parent.mkdir(parents=True)
    link.symlink_to(outside)
    with pytest.raises(SubmissionError, match="link.json: a symbolic link"):
        check_submission(link, schema())
    padded = json.dumps(results()).ljust(4 * 2**20 + 1)  # valid JSON, one byte too many
    big = write(board, None, run="big", text=padded)
    with pytest.raises(SubmissionError, match=r"big.json: larger than 4 MiB \(4194305 bytes\)"):
        check_submission(big, schema())
    (board / "submissions" / "demo" / "folder.json").mkdir()
    with pytest.raises(SubmissionError, match="folder.json: a folder, not a results file"):
        check_submission(board / "submissions" / "demo" / "folder.json", schema())


def test_a_fifo_is_refused_without_opening_it(board):
    import contextlib
    import os
    import threading

    fifo = board / "submissions" / "demo" / "fifo.json"
    fifo.parent.mkdir(parents=True)
    os.mkfifo(fifo)

    def release_a_blocked_reader():
        """Code that opened the FIFO would wait for a writer for ever: open one after a
        while so that such code ends (and the test fails) instead of hanging."""
        with contextlib.suppress(OSError):  # no reader waiting: nothing to release
            os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))

    timer = threading.Timer(5.0, release_a_blocked_reader)
    timer.daemon = True
    timer.start()
    try:
        with pytest.raises(SubmissionError, match="fifo.json: not a regular file"):
            check_submission(fifo, schema())
    finally:
        timer.cancel()


def test_dev_zero_and_deep_nesting_end_in_clear_errors(board, capsys):
    with pytest.raises(SubmissionError, match="/dev/zero: not a regular file"):
        check_submission(Path("/dev/zero"), schema(), in_board=False)
    other = write(board, results())
    assert main(["compare", "/dev/zero", str(other), "--root", str(board)]) == 1
    assert "/dev/zero: not a regular file" in capsys.readouterr().err
    for run, text in (("lists", "[" * 100_000), ("objects", '{"a": ' * 100_000)):
        path = write(board, None, run=run, text=text)
        with pytest.raises(SubmissionError, match=f"{run}.json: not valid JSON .*nested too deep"):
            check_submission(path, schema())


@pytest.mark.parametrize(
    "place, message",
    [
        ("demo/run.JSON", "a results file is named <run>.json"),
        ("demo/notes.txt", "a results file is named <run>.json"),
        ("demo/a|b.json", "a results file is named <run>.json"),
        ("demo/nested/run.json", "a folder, not a results file"),
        ("run.json", "not in an agent's folder"),
    ],
)
def test_every_file_under_submissions_is_validated_or_refused(board, place, message):
    write(board, results(), run="good")
    path = board / "submissions" / place
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(results()))
    refused = path.parent if place.count("/") == 2 else path  # a nested folder: the folder
    with pytest.raises(SubmissionError, match=re.escape(f"{refused}: ") + ".*" + message):
        check_all_submissions(board)
    assert main(["validate", "--root", str(board)]) == 1


def test_a_few_shot_runs_own_adaptation_folder_is_part_of_it(board):
    """``cortexmt-eval --out`` into submissions/ leaves ``<run>.json.adapted/`` beside the
    results file: accepted there, refused where its results file is missing."""
    write(board, few_shot_results(5), agent="adapters", run="fs")
    adapted = board / "submissions" / "adapters" / "fs.json.adapted"
    adapted.mkdir()
    (adapted / "metaworld-door-open.safetensors").write_bytes(b"weights")
    assert [s.run for s in check_all_submissions(board)] == ["fs"]
    orphan = board / "submissions" / "adapters" / "gone.json.adapted"
    orphan.mkdir()
    with pytest.raises(SubmissionError, match=re.escape(f"{orphan}: ") + ".*a folder"):
        check_all_submissions(board)


def test_a_few_shot_file_must_record_its_adapted_tasks(board):
    data = few_shot_results(5)
    data["adaptation"]["tasks"] = {}
    path = write(board, data, agent="adapters")
    with pytest.raises(SubmissionError, match="field adaptation/tasks: no adapted task") as caught:
        check_submission(path, schema())
    assert str(path) in str(caught.value)
    data = few_shot_results(5)
    data["adaptation"]["tasks"].pop("metaworld-door-open")
    path = write(board, data, agent="adapters")
    with pytest.raises(SubmissionError, match=r"missing \['metaworld-door-open'\]"):
        check_submission(path, schema())


def test_a_linked_submissions_folder_is_refused(board, tmp_path):
    elsewhere = tmp_path / "elsewhere"
    (board / "submissions").rename(elsewhere)
    write(elsewhere.parent / "leaderboard-copy", results())  # a valid file behind the link
    (board / "submissions").symlink_to(elsewhere.parent / "leaderboard-copy" / "submissions")
    with pytest.raises(SubmissionError, match="submissions: a symbolic link"):
        check_all_submissions(board)


# --- issue 21, item 1: the observation scale in results files ----------------------------


def at_scale(data: dict, image_size: int, render_size: int) -> dict:
    """``data`` as a schema version 2 file measured at ``image_size`` cropped from
    ``render_size``."""
    return {**data, "schema_version": 2, "image_size": image_size, "render_size": render_size}


def test_a_version_1_file_is_migrated_when_read_and_never_rewritten(board):
    from cortexmt.leaderboard import migrated

    path = write(board, results())  # schema_version 1, no render_size: what is committed
    before = path.read_bytes()
    submission = check_submission(path, schema())
    assert (submission.data["schema_version"], submission.data["render_size"]) == (2, 96)
    assert path.read_bytes() == before
    assert migrated(path, at_scale(results(), 64, 72))["render_size"] == 72  # v2: as it is
    with pytest.raises(SubmissionError, match="schema version 1 has no render_size"):
        check_submission(write(board, {**results(), "render_size": 96}, run="odd"), schema())


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda d: d.pop("render_size"), "'render_size' is a required property"),
        (lambda d: d.update(render_size=32), r"render_size \(32\) must be >= image_size \(64\)"),
        (lambda d: d.update(schema_version=3), "field schema_version: 2 was expected"),
    ],
)
def test_a_version_2_file_records_its_render_size(board, change, message):
    data = at_scale(results(), 64, 72)
    assert check_submission(write(board, data), schema()).data["render_size"] == 72
    change(data)
    with pytest.raises(SubmissionError, match=message):
        check_submission(write(board, data, run="broken"), schema())


def test_compare_pairs_runs_of_different_lengths_on_the_seeds_both_played(board, capsys):
    a = hand_scored()  # seeds 500 and 501 of every task
    b = results(agent="demo", episodes=1)  # seed 500 only, every score 0
    for name in HAND_SCORES:
        eps = [episode(name, 500, 0.0)]
        b["tasks"][name] = {"episodes": eps, "mean": 0.0, "std": 0.0, "success_any": 0.0}
    b["aggregates"] = dict.fromkeys(HAND_AGGREGATES, 0.0)
    path_a, path_b = write(board, a, run="a"), write(board, b, run="b")
    assert main(["compare", str(path_a), str(path_b), "--root", str(board)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert "On the 12 episodes (task, seed) both played: A played 24, B 12" in lines[2]
    # A on seed 500 alone: Adroit (100 + 100) / 2, MetaWorld (100 + 100 + 0 + 0 + 0) / 5
    assert any(line.startswith("| Adroit | 100.0") for line in lines)
    assert any(line.startswith("| MetaWorld | 40.0") for line in lines)
    assert any(line.startswith("| DMC | 54.0") for line in lines)  # 90, 80, 50, 30, 20


def runs_of(scores: dict[str, tuple[float, float]], agent="demo") -> dict:
    """A results file of the tasks in ``scores`` alone (two test episodes each), as
    ``cortexmt.evaluate`` on a subset writes it."""
    data = at_scale(results(agent=agent, tags=(), episodes=2), 96, 96)
    data["tasks"] = {name: task_entry(name, pair) for name, pair in scores.items()}
    data["aggregates"] = aggregates({n: t["mean"] for n, t in data["tasks"].items()})
    return data


def test_compare_pairs_any_tasks_both_ran_and_says_which(tmp_path):
    from cortexmt.leaderboard import Submission, compare

    def submission(name, scores):
        return Submission(tmp_path / f"{name}.json", name, runs_of(scores))

    # A quick A/B on one task each: the task's row, no aggregate table.
    a = submission("a", {"dmc-reacher-easy": (50.0, 30.0)})
    b = submission("b", {"dmc-reacher-easy": (20.0, 20.0)})
    lines = compare(a, b).splitlines()
    assert "Compared on the tasks both ran: dmc-reacher-easy." in lines
    assert "| dmc-reacher-easy | 40.0 ± 10.0 | 20.0 ± 0.0 | 20.0 ± 10.0 |" in lines
    assert not any(line.startswith("| aggregate") for line in lines)
    # Some of two benchmarks, and a task only A ran: subsets titled with how many ran.
    a = submission(
        "a",
        {
            "dmc-walker-stand": (90.0, 30.0),
            "dmc-walker-walk": (80.0, 80.0),
            "metaworld-hammer": (100.0, 0.0),
            "adroit-pen": (100.0, 100.0),
        },
    )
    b = submission(
        "b",
        {
            "dmc-walker-stand": (0.0, 0.0),
            "dmc-walker-walk": (0.0, 0.0),
            "metaworld-hammer": (0.0, 0.0),
        },
    )
    lines = compare(a, b).splitlines()
    assert (
        "Compared on the tasks both ran: dmc-walker-stand, dmc-walker-walk, metaworld-hammer "
        "(left out, run by one only: A 1, B 0)." in lines
    )
    assert "| DMC (2 of 5) | 70.0 ± 15.0 | 0.0 ± 0.0 | 70.0 ± 15.0 |" in lines  # (60 + 80) / 2
    assert any(line.startswith("| Tasks avg (3 of 12) | 63.3 ± ") for line in lines)
    assert not any(line.startswith(("| MetaWorld", "| adroit-pen")) for line in lines)
    with pytest.raises(SubmissionError, match="share no task: A ran .*adroit-pen"):
        compare(submission("c", {"adroit-pen": (0.0, 0.0)}), b)


def test_cli_compare_takes_two_files_of_one_task_each(board, capsys):
    a = write(board, runs_of({"dmc-reacher-easy": (50.0, 30.0)}), run="a")
    b = write(board, runs_of({"dmc-reacher-easy": (20.0, 20.0)}), run="b")
    assert main(["compare", str(a), str(b), "--root", str(board)]) == 0
    assert "Compared on the tasks both ran: dmc-reacher-easy." in capsys.readouterr().out


def test_compare_refuses_runs_at_different_scales(board, capsys):
    a = write(board, results(), run="a")  # version 1: 96 px, rendered at 96
    b = write(board, at_scale(results(), 96, 112), run="b")
    assert main(["compare", str(a), str(b), "--root", str(board)]) == 1
    error = capsys.readouterr().err
    assert f"{a} was measured at 96px, {b} at 96px from 112" in error
    assert "different observation scales" in error
    same = write(board, at_scale(results(), 96, 96), run="same")  # v2, the same scale as a
    assert main(["compare", str(a), str(same), "--root", str(board)]) == 0
