"""The leaderboard as entries: ``submit`` writes manifests, ``validate`` holds them to the
files they pin, ``render`` draws one row per entry (pooled seeds, mean ± std over seeds),
ablations and the archive on pages of their own, stable colours, escaped text."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from test_leaderboard import (  # noqa: F401 (fixtures)
    board,
    registered_test_agents,
    results,
    schema,
    task_entry,
    write,
)

from cortexmt.catalogue import CATALOGUE
from cortexmt.cli.leaderboard import main
from cortexmt.leaderboard import check_all_submissions
from cortexmt.leaderboard_entries import EntryError, check_entries, read_entries, submit
from cortexmt.leaderboard_readme import entry_rows, pooled, render
from cortexmt.metrics import aggregates, interval_estimates


def scored(agent="demo", solved=15, episodes=30, tags=("known",), seed=None, demos=None):
    """A test run whose every task scores 100 on its first ``solved`` episodes: headline
    ``100 * solved / episodes``; ``seed`` records a training run of that seed."""
    data = results(agent=agent, tags=tags, episodes=episodes)
    for task in data["tasks"]:
        data["tasks"][task] = task_entry(task, [100.0] * solved + [0.0] * (episodes - solved))
    data["aggregates"] = aggregates({n: t["mean"] for n, t in data["tasks"].items()})
    if seed is not None:
        training = {"train": {"seed": seed}, "epoch": 1}
        data["config"] = {"training": training | ({"demos": demos} if demos else {})}
    return data


def outside(tmp_path: Path, data: dict, name: str) -> Path:
    tmp_path.mkdir(parents=True, exist_ok=True)
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps(data))
    return path


def test_submit_makes_an_entry_and_its_seeds_become_one_row(board, tmp_path):  # noqa: F811
    s0 = outside(tmp_path, scored(solved=15, seed=0), "demo-s0")
    s1 = outside(tmp_path, scored(solved=21, seed=1), "demo-s1")
    with pytest.raises(EntryError, match="is new: give it --description"):
        submit(board, schema(), s0, "demo")
    entry, target = submit(board, schema(), s0, "demo", description="a demo", link="https://x")
    assert target == board / "submissions" / "demo" / "demo-s0.json" and target.is_file()
    submit(board, schema(), s1, "demo")
    (entry,) = read_entries(board)
    assert [r.training_seed for r in entry.runs] == [0, 1] and entry.role == "headline"
    render(board, charts=False)
    text = (board / "README.md").read_text()
    rows = [line for line in text.splitlines() if "| [demo](https://x) |" in line]
    assert len(rows) == 1  # one row per entry, not per file
    assert "| 2 (0, 1) | 30 at 96px |" in rows[0] and "**60.0** ± 14.1" in rows[0]  # (50, 70)
    assert "[s0](submissions/demo/demo-s0.json) [s1](submissions/demo/demo-s1.json)" in rows[0]


def test_an_entry_holds_test_runs_with_enough_episodes_each_once(board, tmp_path):  # noqa: F811
    args = {"description": "d"}
    val = scored(seed=0)
    val.update(split="val", first_seed=400)
    val["tasks"] = {t: task_entry(t, [0.0] * 30, first_seed=400) for t in val["tasks"]}
    val["aggregates"] = aggregates({t: 0.0 for t in val["tasks"]})
    with pytest.raises(EntryError, match="a val run; entries hold test runs only"):
        submit(board, schema(), outside(tmp_path, val, "val"), "demo", **args)
    short = outside(tmp_path, scored(solved=5, episodes=10), "short")
    with pytest.raises(EntryError, match="10 episodes per task, an entry's runs need >= 30"):
        submit(board, schema(), short, "demo", **args)
    submit(board, schema(), short, "demo-ref", role="reference", **args)  # references may
    with pytest.raises(EntryError, match="already holds submissions/demo/short.json"):
        submit(board, schema(), short, "demo-ref")
    other = outside(tmp_path / "other", scored(solved=7, episodes=10), "short")  # same name
    with pytest.raises(EntryError, match="exists with other bytes"):
        submit(board, schema(), other, "demo-ref")


def test_validate_holds_an_entry_to_the_bytes_it_pinned(board, tmp_path):  # noqa: F811
    path = outside(tmp_path, scored(seed=0), "s0")
    _, target = submit(board, schema(), path, "demo", description="d")
    assert main(["validate", "--root", str(board)]) == 0
    data = json.loads(target.read_text())
    target.write_text(json.dumps(data, indent=2))  # the same numbers, other bytes
    with pytest.raises(EntryError, match="not those the entry pinned"):
        check_entries(board, check_all_submissions(board))
    assert main(["validate", "--root", str(board)]) == 1
    target.write_text(json.dumps(data))
    manifest = board / "entries" / "demo.json"
    second = json.loads(manifest.read_text()) | {"name": "twice"}
    (board / "entries" / "twice.json").write_text(json.dumps(second))
    with pytest.raises(EntryError, match="already a run of entry demo"):
        check_entries(board, check_all_submissions(board))


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda m: m.update(schema="other"), "field schema"),
        (lambda m: m.update(name="Other"), "an entry <name>"),
        (lambda m: m.update(role="winner"), "role one of"),
        (lambda m: m.update(color=99), "field color"),
        (lambda m: m.update(description="two\nlines"), "field description"),
        (lambda m: m["runs"][0].update(file="../../etc/passwd"), "runs/file"),
        (lambda m: m["runs"][0].update(sha256="--output=x"), "runs/sha256"),
        (lambda m: m.update(runs=[]), "field runs"),
    ],
)
def test_a_manifest_is_checked_like_a_submission(board, tmp_path, change, message):  # noqa: F811
    submit(board, schema(), outside(tmp_path, scored(seed=0), "s0"), "demo", description="d")
    manifest = board / "entries" / "demo.json"
    data = json.loads(manifest.read_text())
    change(data)
    manifest.write_text(json.dumps(data))
    with pytest.raises(EntryError, match=message):
        read_entries(board)


def test_ablations_and_unnamed_files_get_pages_of_their_own(board, tmp_path):  # noqa: F811
    submit(board, schema(), outside(tmp_path, scored(seed=0), "f"), "method", description="m")
    ablation = outside(tmp_path, scored(solved=25, seed=0), "f-without-x")
    submit(board, schema(), ablation, "without-x", description="ablation", role="ablation")
    write(board, scored(solved=3, episodes=10), run="old-10ep")
    render(board, charts=False)
    readme = (board / "README.md").read_text()
    ablations = (board / "ablations.md").read_text()
    archive = (board / "archive.md").read_text()
    assert "without-x" not in readme and "| 1 | without-x |" in ablations  # not ranked above
    assert "| 1 | method |" in readme
    assert "[submissions/demo/old-10ep.json](submissions/demo/old-10ep.json)" in archive
    assert "f-without-x" not in archive  # named by an entry
    assert render(board, check=True)
    write(board, scored(solved=4, episodes=10), run="another")
    assert not render(board, check=True)  # the archive is stale


def test_references_come_after_the_ranked_entries(board, tmp_path):  # noqa: F811
    expert = results(agent="oracle", episodes=30, privileged=True)
    write(board, expert, agent="oracle", run="expert")
    submit(board, schema(), outside(tmp_path, scored(solved=9), "low"), "low", description="d")
    submit(board, schema(), outside(tmp_path, scored(solved=20), "hi"), "high", description="d")
    path = board / "submissions" / "oracle" / "expert.json"
    submit(board, schema(), path, "oracle", description="reads state", role="reference")
    floor = outside(tmp_path, scored(solved=29), "floor")  # a reference above every entry
    submit(board, schema(), floor, "floor", description="d", role="reference")
    render(board, charts=False)
    ranks = [
        line.split("|")[1:3]
        for line in (board / "README.md").read_text().splitlines()
        if line.startswith("| ")
        and any(f"| {n}" in line for n in ("high", "low", "oracle", "floor"))
    ]
    assert [[c.strip() for c in r] for r in ranks[:4]] == [
        ["1", "high"],
        ["2", "low"],
        ["ref", "floor"],
        ["†", "oracle †"],
    ]


def test_pooled_statistics_are_those_of_every_seeds_episodes(board, tmp_path):  # noqa: F811
    for seed, solved in ((0, 6), (1, 12), (2, 27)):
        submit(
            board,
            schema(),
            outside(tmp_path, scored(solved=solved, seed=seed), f"s{seed}"),
            "demo",
            description="d",
        )
    (row,) = entry_rows(board, check_all_submissions(board))
    assert row.per_seed("tasks_avg") == pytest.approx([20.0, 40.0, 90.0])
    task = "dmc-walker-walk"
    scores = row.pooled.data["tasks"][task]["episodes"]
    assert len(scores) == 90 and row.pooled.data["tasks"][task]["mean"] == pytest.approx(50.0)
    by_task = {t: [e["score"] for e in v["episodes"]] for t, v in row.pooled.data["tasks"].items()}
    expected = interval_estimates(by_task)["mean"]
    render(board, charts=False)
    line = next(x for x in (board / "README.md").read_text().splitlines() if "| demo |" in x)
    assert f"**50.0** ± {np.std([20, 40, 90], ddof=1):.1f}" in line
    assert f"[{expected.low:.1f}, {expected.high:.1f}]" in line
    assert pooled(row.entry, row.runs).data["aggregates"]["tasks_avg"] == pytest.approx(50.0)


def test_the_demos_column_says_which_protocol_each_entry_trained_on(board, tmp_path):  # noqa: F811
    counts = {
        spec.name: 100 if spec.benchmark != "metaworld" else 25
        for spec in CATALOGUE.select("known")
    }
    submit(board, schema(), outside(tmp_path, scored(seed=0), "old"), "old", description="d")
    new = outside(tmp_path, scored(seed=0, demos=counts), "new")
    submit(board, schema(), new, "new", description="d")
    submit(board, schema(), outside(tmp_path, scored(), "untrained"), "untrained", description="d")
    render(board, charts=False)
    lines = (board / "README.md").read_text().splitlines()
    cell = {name: next(x for x in lines if f"| {name} |" in x) for name in ("old", "new")}
    assert "| 25 each |" in cell["old"] and "| 100 / 100 / 25 (A/D/M) |" in cell["new"]
    assert "| — |" in next(x for x in lines if "| untrained |" in x)


def test_colours_stay_with_their_entries(board, tmp_path):  # noqa: F811
    for name in ("b-entry", "c-entry"):
        submit(board, schema(), outside(tmp_path, scored(), name), name, description="d")
    colors = {e.name: e.color for e in read_entries(board)}
    submit(board, schema(), outside(tmp_path, scored(), "a-entry"), "a-entry", description="d")
    after = {e.name: e.color for e in read_entries(board)}
    assert {k: after[k] for k in colors} == colors and after["a-entry"] not in colors.values()


def test_text_from_a_manifest_is_escaped(board, tmp_path):  # noqa: F811
    path = outside(tmp_path, scored(), "x")
    submit(board, schema(), path, "x", description="<img src=x>|[a](b)", link="javascript:x")
    render(board, charts=False)
    text = (board / "README.md").read_text()
    assert "&lt;img src=x&gt;&#124;\\[a\\](b)" in text and "javascript" not in text


def test_submit_through_the_command_line_renders(board, tmp_path, capsys):  # noqa: F811
    path = outside(tmp_path, scored(seed=3), "mine")
    argv = ["submit", str(path), "--entry", "mine", "--description", "d", "--root", str(board)]
    assert main(argv) == 0
    assert "open a pull request" in capsys.readouterr().out.lower()
    assert (board / "entries" / "mine.json").is_file() and render(board, check=True)
    assert main(["submit", str(path), "--root", str(board)]) == 2  # no --entry


def test_committed_leaderboard_entries_are_valid_and_every_page_fresh():
    root = Path(__file__).parents[1] / "leaderboard"
    checked = check_all_submissions(root)
    entries = check_entries(root, checked)
    assert {e.setting for e in entries if e.role == "headline"} == {"known", "unknown"}
    assert render(root, check=True), "leaderboard pages are stale: cortexmt-leaderboard render"


def test_a_hand_scored_entry_prints_its_interval_and_iqm(board, tmp_path):  # noqa: F811
    from test_leaderboard import HAND_IQM, HAND_SCORES, hand_scored

    path = outside(tmp_path, hand_scored(), "hand")  # 2 episodes a task: a reference's run
    submit(board, schema(), path, "hand", description="d", role="reference")
    render(board, charts=False)
    row = next(x for x in (board / "README.md").read_text().splitlines() if "| hand |" in x)
    estimates = interval_estimates(HAND_SCORES)
    mean, iqm = estimates["mean"], estimates["iqm"]
    assert iqm.point == HAND_IQM and mean.point == pytest.approx(47.5)
    cells = (
        f"| **47.5** | [{mean.low:.1f}, {mean.high:.1f}] | "
        f"{HAND_IQM:.1f} [{iqm.low:.1f}, {iqm.high:.1f}] |"
    )
    assert cells in row and "| 75.0 | 44.0 | 40.0 |" in row  # Adroit, DMC, MetaWorld
    assert mean.high - mean.low > 2 * 5.0  # tasks resampled too: wider than the episodes' error


def test_render_is_reproducible_and_the_charts_fit_a_laptop_screen(board, tmp_path):  # noqa: F811
    from PIL import Image

    submit(board, schema(), outside(tmp_path, scored(seed=0), "k"), "k", description="d")
    unseen = scored(tags=("unknown",), episodes=20, solved=5)
    submit(board, schema(), outside(tmp_path, unseen, "u"), "u", description="d")
    render(board)
    first = [(board / page).read_text() for page in ("README.md", "ablations.md", "archive.md")]
    render(board)
    again = [(board / page).read_text() for page in ("README.md", "ablations.md", "archive.md")]
    assert again == first and render(board, check=True)  # the bootstrap is seeded
    for name in ("per_task.png", "performance_profile.png"):
        width, height = Image.open(board / name).size
        assert 800 <= width <= 2000 and height <= 1400, (name, width, height)
    assert "| metaworld-door-open | 25.0 |" in first[0]  # the unseen per-task table


def test_how_to_submit_says_where_a_submission_goes(board, tmp_path):  # noqa: F811
    submit(board, schema(), outside(tmp_path, scored(), "k"), "k", description="d")
    render(board, charts=False)
    text = (board / "README.md").read_text()
    section = text[text.index("## How to submit") :]
    for needle in (
        "cortexmt-eval --agent my_agent:MyAgent --agent-path",
        "cortexmt-leaderboard submit my-agent-s0.json --entry my-agent",
        "open a pull request",
        "cortexmt-leaderboard verify",
        "cortexmt-leaderboard compare A.json B.json",
    ):
        assert needle in section, needle


def test_each_row_says_at_which_scale_it_was_measured(board, tmp_path):  # noqa: F811
    paper = scored() | {"schema_version": 2, "image_size": 224, "render_size": 256}
    submit(board, schema(), outside(tmp_path, paper, "paper"), "paper", description="d")
    render(board, charts=False)
    row = next(x for x in (board / "README.md").read_text().splitlines() if "| paper |" in x)
    assert "| 30 at 224px from 256 |" in row


def test_a_demo_sweep_gets_its_chart_on_the_ablations_page(board, tmp_path):  # noqa: F811
    def few_shot(demos, solved):
        data = scored(tags=("unknown",), episodes=20, solved=solved)
        data["adaptation"] = {
            "method": "te|search <b>",
            "demos": demos,
            "tasks": {
                t: {"seconds": 1.0, "demo_seeds": [0], "sha256": "0" * 64} for t in data["tasks"]
            },
        }
        return data

    for demos, solved in ((5, 4), (1, 2)):
        path = outside(tmp_path, few_shot(demos, solved), f"te-{demos}")
        submit(board, schema(), path, f"te-{demos}", description="d", role="ablation")
    render(board)
    assert (board / "fewshot_demos.png").stat().st_size > 1000
    ablations = (board / "ablations.md").read_text()
    assert "(fewshot_demos.png)" in ablations and "te&#124;search &lt;b&gt;, 5 demos" in ablations


def test_a_subset_file_written_before_the_subset_averages_still_reads(board, tmp_path):  # noqa: F811
    from cortexmt.leaderboard import SubmissionError, check_submission

    data = scored()
    data["tasks"] = {t: v for t, v in data["tasks"].items() if t.startswith("dmc-")}
    data["aggregates"] = {"dmc": 50.0}  # what files of a subset recorded before `_subset` keys
    assert check_submission(outside(tmp_path, data, "old"), schema(), in_board=False)
    data["aggregates"] = {"dmc": 50.0, "tasks_avg_subset": 49.0}  # one, and wrong: refused
    with pytest.raises(SubmissionError, match="tasks_avg_subset: 49.0 does not recompute"):
        check_submission(outside(tmp_path, data, "new"), schema(), in_board=False)
