import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from cortexmt.catalogue import CATALOGUE
from cortexmt.cli.leaderboard import main
from cortexmt.leaderboard import SubmissionError, render, validate, validate_all
from cortexmt.metrics import aggregates

SCHEMA = Path(__file__).parents[1] / "leaderboard" / "schema.json"


def results(agent="demo", tags=("known",), episodes=3, privileged=False) -> dict:
    rng = np.random.default_rng(0)
    tasks = {}
    for spec in [s for tag in tags for s in CATALOGUE.select(tag)]:
        eps = [
            {
                "seed": 500 + i,
                "score": float(rng.choice([0.0, 100.0])),
                "return": 1.0,
                "success_last": False,
                "success_any": bool(i % 2),
            }
            for i in range(episodes)
        ]
        scores = [e["score"] for e in eps]
        tasks[spec.name] = {
            "episodes": eps,
            "mean": float(np.mean(scores)),
            "std": float(np.std(scores)),
            "success_any": 100.0 * float(np.mean([e["success_any"] for e in eps])),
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
    path = write(board, results())
    submission = validate(path, schema())
    assert submission.run == "run" and submission.data["aggregates"]["tasks_avg"] >= 0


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
        validate(path, schema())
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
            validate(path, schema())


def test_render_writes_tables_and_detects_a_stale_readme(board):
    write(board, results())
    write(
        board, results(agent="oracle", tags=("known", "unknown"), privileged=True), agent="oracle"
    )
    assert render(board, check=True) is False  # nothing rendered yet
    render(board)
    text = (board / "README.md").read_text()
    assert "| demo | [run](submissions/demo/run.json) | test | 3 |" in text
    assert "oracle †" in text and "few-shot mean" in text
    assert (board / "per_task.png").stat().st_size > 1000
    assert render(board, check=True) is True
    write(board, results(agent="late"), agent="late")
    assert main(["render", "--check", "--root", str(board)]) == 1
    assert len(validate_all(board)) == 3


def test_rows_of_one_agent_are_told_apart_by_checkpoint_and_options(board):
    def trained(name, sha="0" * 64, **options):
        data = results(agent="adapters")
        data["checkpoint"] = {"path": f"policies/weights/{name}.safetensors", "sha256": sha}
        data["agent_options"] = options
        return data

    write(board, trained("adapters-cpu"), agent="adapters", run="f")
    write(board, trained("adapters-no-adapters-cpu"), agent="adapters", run="b")
    write(board, trained("adapters-cpu", task_embedding="random"), agent="adapters", run="g")
    write(board, trained("adapters-cpu", sha="ab" * 32), agent="adapters", run="f-retrained")
    data = trained("unused")
    data["checkpoint"]["path"] = "runs/adapters-no-adapters-s0/epoch030.safetensors"
    write(board, data, agent="adapters", run="b-epoch30")
    render(board)
    text = (board / "README.md").read_text()
    assert "| adapters (adapters-cpu@00000000) | [f](submissions/adapters/f.json) |" in text
    assert "| adapters (adapters-no-adapters-cpu@00000000) | [b](" in text
    assert "| adapters (adapters-cpu@00000000, task_embedding=random) | [g](" in text
    assert "| adapters (adapters-cpu@abababab) | [f-retrained](" in text
    assert "| adapters (adapters-no-adapters-s0/epoch030@00000000) | [b-epoch30](" in text


def test_headline_scores_carry_their_standard_error(board):
    from cortexmt.metrics import mean_and_standard_error

    data = results(episodes=4)
    write(board, data)
    render(board)
    scores = {n: [e["score"] for e in t["episodes"]] for n, t in data["tasks"].items()}
    mean, error = mean_and_standard_error(scores)
    assert error > 0
    row = next(line for line in (board / "README.md").read_text().splitlines() if "[run]" in line)
    assert f"| **{mean:.1f}** ± {error:.1f} |" in row


def test_compare_pairs_two_runs_on_their_seeds(board, capsys):
    a, b = results(episodes=4), results(episodes=4)
    for task in b["tasks"].values():  # b scores 0 on every episode
        for episode in task["episodes"]:
            episode["score"] = 0.0
        scores = [e["score"] for e in task["episodes"]]
        task["mean"], task["std"] = float(np.mean(scores)), float(np.std(scores))
    b["aggregates"] = aggregates({n: t["mean"] for n, t in b["tasks"].items()})
    path_a, path_b = write(board, a, run="a"), write(board, b, run="b")
    assert main(["compare", str(path_a), str(path_b), "--root", str(board)]) == 0
    table = capsys.readouterr().out
    row = next(line for line in table.splitlines() if line.startswith("| Tasks avg |"))
    tasks_avg = a["aggregates"]["tasks_avg"]
    assert row.startswith(f"| Tasks avg | {tasks_avg:.1f} ± ")
    assert f"| 0.0 ± 0.0 | {tasks_avg:.1f} ± " in row  # b has no spread; a - b is a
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


def few_shot_results(demos: int, method="te-search") -> dict:
    data = results(agent="adapters", tags=("unknown",))
    records = {
        task: {"seconds": 1.0 + i, "demo_seeds": list(range(demos)), "sha256": "0" * 64}
        for i, task in enumerate(data["tasks"])
    }
    data["adaptation"] = {"method": method, "demos": demos, "tasks": records}
    return data


def test_few_shot_runs_get_per_task_scores_and_a_demos_count_chart(board):
    write(board, few_shot_results(5), agent="adapters", run="te-5")
    render(board)
    text = (board / "README.md").read_text()
    assert "| te-search, 5 demos | 8 (1-15) | test | 3 |" in text  # seconds 1..15
    row = next(line for line in text.splitlines() if line.startswith("| metaworld-door-open |"))
    expected = few_shot_results(5)["tasks"]["metaworld-door-open"]["mean"]
    assert row == f"| metaworld-door-open | {expected:.1f} |"
    assert not (board / "fewshot_demos.png").exists()  # one count is not a sweep
    write(board, few_shot_results(5, method="finetune"), agent="adapters", run="ft-5")
    render(board)
    assert not (board / "fewshot_demos.png").exists()  # nor are two methods at one count
    write(board, few_shot_results(1), agent="adapters", run="zz-te-1")
    render(board)
    assert (board / "fewshot_demos.png").stat().st_size > 1000
    text = (board / "README.md").read_text()
    assert "(fewshot_demos.png)" in text
    # rows by method, then demos: finetune, te-search 1, te-search 5 (not by run name)
    assert text.index("[ft-5]") < text.index("[zz-te-1]") < text.index("[te-5]")


def test_cli_validate_reports_the_broken_file(board, capsys):
    write(board, _broken(lambda d: d.pop("tasks")))
    assert main(["validate", "--root", str(board)]) == 1
    assert "run.json" in capsys.readouterr().err


def test_committed_leaderboard_is_valid_and_fresh():
    root = Path(__file__).parents[1] / "leaderboard"
    validate_all(root)
    assert render(root, check=True), (
        "leaderboard/README.md is stale: run cortexmt-leaderboard render"
    )
