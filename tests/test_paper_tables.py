"""The tables beside the paper: which runs stand for which row, the mean ± std over training
seeds, the claims' paired differences and verdicts, the project README's generated block."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from test_leaderboard import board, results, task_entry, write  # noqa: F401 (fixture)

from cortexmt.catalogue import CATALOGUE
from cortexmt.leaderboard import check_all_submissions
from cortexmt.leaderboard_readme import render
from cortexmt.metrics import aggregates
from cortexmt.policies.paper.numbers import (
    TABLE1_EPISODES,
    appendix_row,
    few_shot_method,
    table1_row,
)
from cortexmt.policies.paper.recipes import recipe_groups
from cortexmt.policies.paper.tables import paper_tables, verdict

EPISODES = TABLE1_EPISODES


def trained(
    seed,
    solved,
    preset="c-middle-c-top-last4",
    agent="adapters",
    tags=("known",),
    episodes=EPISODES,
    epochs=1,
    kept_epoch=1,
    **options,
):
    """A test run of weights trained at ``seed`` in which every task scores 100 on its first
    ``solved`` episodes and 0 on the others: its headline is ``100 * solved / episodes``."""
    data = results(agent=agent, tags=tags, episodes=episodes)
    for task in data["tasks"]:
        data["tasks"][task] = task_entry(task, [100.0] * solved + [0.0] * (episodes - solved))
    data["aggregates"] = aggregates({n: t["mean"] for n, t in data["tasks"].items()})
    train = {"preset": preset, "seed": seed, "epochs": epochs, "lr": 1e-4, "init_from": f"w{seed}"}
    data["config"] = {
        "checkpoint": f"s{seed}.safetensors",
        "training": {"train": train, "epoch": kept_epoch},
    }
    data["agent_options"] = options
    return data


def few_shot(seed, solved_tasks, method):
    data = trained(seed, 0, tags=("unknown",), episodes=20)
    for i, task in enumerate(data["tasks"]):
        data["tasks"][task] = task_entry(task, [100.0 if i < solved_tasks else 0.0] * 20)
    data["aggregates"] = aggregates({n: t["mean"] for n, t in data["tasks"].items()})
    records = {
        t: {"seconds": 1.0, "demo_seeds": [0, 1, 2, 3, 4], "sha256": "0" * 64}
        for t in data["tasks"]
    }
    data["adaptation"] = {"method": method, "demos": 5, "tasks": records}
    return data


@pytest.mark.parametrize(
    "preset, options, row",
    [
        ("no-adapters", {}, "b"),
        ("nc-middle-last4", {}, "c"),
        ("c-middle", {}, "d"),
        ("c-middle-nc-top-last4", {}, "e"),
        ("c-middle-c-top", {}, "f"),
        ("c-middle-c-top-last4", {"task_embedding": "learned"}, "f"),
        ("c-middle-c-top-last4", {"task_embedding": "random"}, "g"),
        ("c-middle-c-top-last4", {"task_embedding": "random-learned"}, "h"),
        ("c-middle-last4", {"task_embedding": "random"}, None),  # (g) is of the method only
        ("c-middle-c-top-last4", {"device": "cpu"}, None),  # other options: not the row
        ("policy-without-e-last4", {}, None),  # appendix ablations stand for no row
        ("c-top-only", {}, None),
    ],
)
def test_runs_stand_for_the_row_their_preset_and_options_are(preset, options, row):
    assert table1_row(trained(0, 1, preset=preset, **options)) == row


@pytest.mark.parametrize(
    "preset, options, ablation",
    [
        ("policy-without-e-last4", {}, "policy-without-e"),
        ("cls-last8", {"task_embedding": "learned"}, "cls"),
        ("c-top-only", {}, "c-top-only"),
        ("c-top-only", {"task_embedding": "random"}, None),  # not the ablation as trained
        ("c-middle-c-top-last4", {}, None),  # the method is a Table 1 row
    ],
)
def test_appendix_runs_stand_for_their_ablation(preset, options, ablation):
    assert appendix_row(trained(0, 1, preset=preset, **options)) == ablation
    assert (
        appendix_row({**trained(0, 1, preset=preset), "adaptation": {"method": "te-search"}})
        is None
    )


def test_single_task_runs_are_row_a_and_few_shot_runs_no_row():
    assert table1_row(trained(0, 1, preset=None, agent="single-task-cls")) == "a"
    adapted = few_shot(0, 3, "te-search")
    assert table1_row(adapted) is None and few_shot_method(adapted) == "te-search"
    assert few_shot_method(few_shot(0, 3, "finetune")) == "finetune"
    assert (
        few_shot_method({**adapted, "config": trained(0, 1, preset="no-adapters")["config"]})
        is None
    )


def table_row(text, row):
    return next(line for line in text.splitlines() if line.startswith(f"| ({row}) |"))


def claim_row(text, start):
    return next(line for line in text.splitlines() if line.startswith(f"| {start}"))


def test_rows_are_the_mean_and_std_over_seeds_and_claims_pair_by_seed(board):  # noqa: F811
    # (f) solves 18, 15, 12 of 30 episodes per task at seeds 0-2: 60, 50, 40; (b) 12, 12, 9:
    # 40, 40, 30. Paired differences 20, 10, 10: each task's episodes differ by 100 on 6 (3)
    # of its 30 and by 0 on the others, whose spread gives the paired errors below.
    for seed, (f, b) in enumerate([(18, 12), (15, 12), (12, 9)]):
        write(board, trained(seed, f), agent="adapters", run=f"f-s{seed}")
        write(board, trained(seed, b, preset="no-adapters"), agent="adapters", run=f"b-s{seed}")
    write(board, trained(0, 10, episodes=10), agent="adapters", run="f-10ep")  # too few episodes
    text = "\n".join(paper_tables(check_all_submissions(board)))
    row_f = table_row(text, "f")
    assert "| 54.8 | **50.0** ± 10.0 (3 seeds) |" in row_f  # std of 60, 50, 40 (n - 1)
    assert "[s0](submissions/adapters/f-s0.json) 60.0" in row_f and "f-10ep" not in text
    assert "| c-middle-c-top-last4, 30 eps |" in row_f
    assert "| (a) | single-task policies on CLS features | 46.3 | not run yet |" in text
    claim = claim_row(text, "the method beats multi-task without adapters")
    errors = [paired_error(k) for k in (6, 3, 3)]
    assert f"| s0 +20.0 ± {errors[0]:.1f}, s1 +10.0 ± {errors[1]:.1f}, s2 +10.0 ± 1.6 |" in claim
    assert (f"{errors[0]:.1f}", f"{errors[1]:.1f}") == ("2.1", "1.6")
    assert "| +13.3 |" in claim
    # mean 13.33, std 5.77, t(0.975, 2) = 4.303: half-width 4.303 * 5.77 / sqrt(3) = 14.3
    assert "[-1.0, +27.7] over seeds (t) | **not separated** |" in claim
    # a run of 10 episodes is paired with one of 30 on the 10 seeds both played: on seeds
    # 500-509 both solve every task, so the difference is 0 however many more (b) played
    entries = {s.path.stem: s for s in check_all_submissions(board)}
    found = verdict([entries["f-10ep"]], [entries["b-s0"]], _known())
    assert (found.mean, found.per_seed) == (0.0, [(0, 0.0, 0.0)])


def test_appendix_ablations_are_set_beside_the_method_at_their_seeds(board):  # noqa: F811
    # (f) at seeds 0-2 solves 18, 15, 12 of 30 episodes; the CLS ablation at seed 0 solves 12
    # (40.0), 6 fewer than (f) at seed 0: its claim rests on seed 0's episodes alone
    for seed, solved in enumerate([18, 15, 12]):
        write(board, trained(seed, solved), agent="adapters", run=f"f-s{seed}")
    write(board, trained(0, 12, preset="cls-last4"), agent="adapters", run="cls-s0")
    text = "\n".join(paper_tables(check_all_submissions(board)))
    row = claim_row(text, "cls |")
    assert row.startswith("| cls | (f) on the CLS token instead of the aggregated tokens | — |")
    assert (
        "| 40.0 (1 seed) | [s0](submissions/adapters/cls-s0.json) 40.0 | cls-last4, 30 eps |" in row
    )
    assert (
        "| policy-without-e | (f) with the policy blind to the task embedding | — | not run yet |"
        in text
    )
    claim = claim_row(text, "aggregated tokens beat the CLS token")
    assert f"| s0 +20.0 ± {paired_error(6):.1f} | +20.0 |" in claim
    assert "one seed: over episodes only | **holds** |" in claim
    assert "| middle adapters add to a top one: (f) > c-top-only | not run yet |" in text
    assert table_row(text, "f").count("[s") == 3  # the ablation is no run of row (f)


def paired_error(differing, tasks=12):
    """The paired standard error of runs whose every task's episodes differ by 100 on
    ``differing`` of them: ``sqrt(sum_t s_t^2 / n) / T`` with one sample std for all tasks."""
    differences = np.array([100.0] * differing + [0.0] * (EPISODES - differing))
    return float(np.sqrt(tasks * differences.var(ddof=1) / EPISODES) / tasks)


def _known():
    return [spec.name for spec in CATALOGUE.select("known")]


def test_one_seed_is_judged_on_its_episodes_alone(board):  # noqa: F811
    write(board, trained(0, 20), agent="adapters", run="f")
    data = trained(0, 10, preset="no-adapters")
    # one task of (b) wins 2 more episodes: the paired difference now varies over episodes
    data["tasks"]["adroit-pen"] = task_entry("adroit-pen", [100.0] * 12 + [0.0] * 18)
    data["aggregates"] = aggregates({n: t["mean"] for n, t in data["tasks"].items()})
    write(board, data, agent="adapters", run="b")
    claim = claim_row(
        "\n".join(paper_tables(check_all_submissions(board))), "the method beats multi"
    )
    others, pen = (np.array([100.0] * k + [0.0] * (EPISODES - k)) for k in (10, 8))
    mean = (11 * others.mean() + pen.mean()) / 12
    error = np.sqrt((11 * others.var(ddof=1) + pen.var(ddof=1)) / EPISODES) / 12
    assert f"| s0 +{mean:.1f} ± {error:.1f} |" in claim and f"{mean:.1f}" == "32.8"
    assert "one seed: over episodes only | **holds** |" in claim


def test_the_few_shot_claim_weighs_finetune_by_three_quarters(board):  # noqa: F811
    write(board, few_shot(0, 12, "te-search"), agent="adapters", run="te")
    write(board, few_shot(0, 12, "finetune"), agent="adapters", run="ft")
    text = "\n".join(paper_tables(check_all_submissions(board)))
    assert "| te-search | 5 | 33 ± 2 | 80.0 (1 seed) |" in text
    assert (
        "te-search / finetune from 5 demos: 100 % (mean over training seeds 0; paper 75 %)." in text
    )
    claim = claim_row(text, "te-search reaches ~75 % of finetune")
    assert "| s0 +20.0 ± 0.0 | +20.0 |" in claim  # 80 - 0.75 x 80
    row = next(
        line for line in text.splitlines() if line.startswith("| metaworld-button-press-wall |")
    )
    assert row == "| metaworld-button-press-wall | 2 | 100.0 |"


def test_runs_kept_at_the_same_epoch_are_one_recipe_whatever_their_epochs_option(board):  # noqa: F811
    write(board, trained(0, 12, epochs=2, kept_epoch=1), agent="adapters", run="s0")
    write(board, trained(1, 12, epochs=1, kept_epoch=1), agent="adapters", run="s1")
    write(board, trained(2, 12, epochs=2, kept_epoch=2), agent="adapters", run="s2-epoch2")
    groups = recipe_groups(check_all_submissions(board))
    assert sorted(len(g) for g in groups) == [1, 2]


def test_a_run_recorded_before_a_training_field_existed_groups_with_runs_at_its_default(
    board,  # noqa: F811
):
    old = trained(0, 12)  # its record has no freeze_norm, no prefix_dtype
    write(board, old, agent="adapters", run="s0")
    at_defaults = trained(1, 12)
    at_defaults["config"]["training"]["train"].update(freeze_norm=False, prefix_dtype="float32")
    write(board, at_defaults, agent="adapters", run="s1")
    frozen = trained(2, 12)
    frozen["config"]["training"]["train"]["freeze_norm"] = True
    write(board, frozen, agent="adapters", run="s2-freeze-norm")
    groups = recipe_groups(check_all_submissions(board))
    assert sorted([s.run for s in g] for g in groups) == [["s0", "s1"], ["s2-freeze-norm"]]


def test_a_row_a_record_without_its_kept_epoch_or_its_tasks_groups_with_a_full_one(board):  # noqa: F811
    from cortexmt.catalogue import known_task_names

    old = trained(0, 12, agent="single-task-cls")
    old["config"]["training"] = {"train": {"epochs": 20, "lr": 1e-3, "seed": 0}, "epoch": None}
    write(board, old, agent="single-task-cls", run="s0")
    full = {"tasks": list(known_task_names()), "epochs": 20, "lr": 1e-3, "seed": 1}
    new = trained(1, 12, agent="single-task-cls")
    new["config"]["training"] = {"train": {**full, "val_episodes": 3}, "epoch": 20}
    write(board, new, agent="single-task-cls", run="s1")
    fewer_epochs = trained(2, 12, agent="single-task-cls")
    fewer_epochs["config"]["training"] = {"train": {**full, "epochs": 10, "seed": 2}, "epoch": 10}
    write(board, fewer_epochs, agent="single-task-cls", run="s2-10-epochs")
    groups = recipe_groups(check_all_submissions(board))
    assert sorted([s.run for s in g] for g in groups) == [["s0", "s1"], ["s2-10-epochs"]]


def test_training_configurations_are_read_without_torch():
    code = (
        "import sys; from cortexmt.policies import TRAIN_CONFIGS, train_config_class;"
        "[train_config_class(agent)() for agent in TRAIN_CONFIGS];"
        "import cortexmt.policies.paper.recipes; print('torch' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_the_page_command_writes_and_checks_docs_paper_md(board):  # noqa: F811
    from cortexmt.policies.paper.__main__ import main as page_main

    page = board.parent / "docs" / "paper.md"
    write(board, trained(0, 15), agent="adapters", run="f")
    assert page_main(["--check", "--root", str(board)]) == 1  # not written yet
    assert page_main(["--root", str(board)]) == 0
    text = page.read_text()
    assert "[s0](../leaderboard/submissions/adapters/f.json) 50.0" in text
    assert page_main(["--check", "--root", str(board)]) == 0
    write(board, trained(1, 30), agent="adapters", run="f-s1")
    assert page_main(["--check", "--root", str(board)]) == 1  # a new run: stale


def test_the_leaderboard_render_leaves_the_project_readme_alone(board):  # noqa: F811
    readme = board.parent / "README.md"
    readme.write_text("# Project\n\nno generated block\n")
    write(board, trained(0, 15), agent="adapters", run="f")
    render(board, charts=False)
    assert readme.read_text() == "# Project\n\nno generated block\n"
