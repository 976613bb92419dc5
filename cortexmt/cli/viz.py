"""``cortexmt-viz attention|embeddings|rollouts|bars``: pictures of what an agent sees and
does, written under ``--out`` with the command that made them (``command.txt``), so that a
committed picture regenerates from it.

- ``attention``: the last ViT block's attention of adapters checkpoints on held-out frames
  (the expert on validation seeds), a row per checkpoint, and the share of attention mass
  on the task's objects (MuJoCo segmentation), per checkpoint, in JSON and markdown.
- ``embeddings``: a checkpoint's learned task embeddings and te-search runs' searched ones:
  PCA to 2-D, cosine similarities, each unseen task's nearest known task.
- ``rollouts``: one success and one failure per benchmark of any registered agent, as mp4s
  and a contact sheet.
- ``bars``: per-task bars with standard errors of any results files (the leaderboard's chart).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from cortexmt.cli import (
    add_observation_arguments,
    add_tasks_argument,
    agent_options,
    observation_from,
    resolve_tasks,
)
from cortexmt.runfolder import recorded_command
from cortexmt.viz import provenance, write_json, write_text

PROG = "cortexmt-viz"


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)

    attention = commands.add_parser("attention", help="last-block attention on held-out frames")
    attention.add_argument(
        "--checkpoints",
        nargs="+",
        type=Path,
        required=True,
        help="adapters checkpoints, one row each",
    )
    attention.add_argument(
        "--labels", nargs="+", help="a row label per checkpoint (default: the file names)"
    )
    attention.add_argument(
        "--tasks",
        nargs="+",
        default=["metaworld-assembly", "adroit-relocate"],
        help="known tasks with objects in cortexmt.viz.frames.TASK_OBJECTS",
    )
    attention.add_argument(
        "--episodes",
        type=int,
        default=3,
        help="held-out expert episodes per task (validation seeds 400+i)",
    )
    attention.add_argument(
        "--steps",
        nargs="+",
        type=int,
        help="steps of each episode to look at (default: 4 spread over the expert's episode "
        "up to its first success); the first episode's are drawn, all are measured",
    )

    embeddings = commands.add_parser("embeddings", help="the task-embedding space")
    embeddings.add_argument(
        "--checkpoint", type=Path, help="an adapters checkpoint (default: the shipped one)"
    )
    embeddings.add_argument(
        "--results",
        nargs="*",
        type=Path,
        default=[],
        help="te-search results files made with that checkpoint",
    )

    rollouts = commands.add_parser("rollouts", help="a success and a failure per benchmark")
    rollouts.add_argument("--agent", default="adapters", help="a registered agent")
    rollouts.add_argument("--checkpoint", help="the agent's checkpoint file, if it takes one")
    rollouts.add_argument("--agent-option", action="append", default=[], metavar="KEY=VALUE")
    add_tasks_argument(rollouts)
    rollouts.add_argument("--split", choices=["val", "test"], default="val")
    rollouts.add_argument(
        "--episodes", type=int, default=6, help="most episodes played per benchmark (default 6)"
    )
    rollouts.add_argument(
        "--success-score",
        type=float,
        default=50.0,
        help="an episode scoring at least this is a success (default 50: "
        "MetaWorld's and Adroit's own rule, half the return on DMC)",
    )
    rollouts.add_argument(
        "--sheet-frames",
        type=int,
        default=6,
        help="frames per episode on the contact sheet (default 6)",
    )
    add_observation_arguments(rollouts)

    bars = commands.add_parser("bars", help="per-task bars of results files")
    bars.add_argument("results", nargs="+", type=Path, help="cortexmt-eval results files")

    for sub in (attention, embeddings, rollouts, bars):
        sub.add_argument("--out", type=Path, required=True, help="folder of the pictures")
        if sub is not bars:
            sub.add_argument(
                "--threads", type=int, default=None, help="torch threads (default: torch's own)"
            )
    for sub in (embeddings, bars):
        sub.add_argument(
            "--root",
            type=Path,
            default=None,
            help="the leaderboard folder whose schema.json checks results files",
        )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    from cortexmt.agents import AgentError
    from cortexmt.evaluation import EvaluationError
    from cortexmt.leaderboard import LeaderboardNotFound, SubmissionError
    from cortexmt.policies.encoders import CheckpointError
    from cortexmt.viz import VizError

    parser = _parser()
    args = parser.parse_args(argv)
    for name in ("episodes", "sheet_frames"):
        if getattr(args, name, 1) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if getattr(args, "threads", None):
        import torch

        torch.set_num_threads(args.threads)
    command = recorded_command(PROG, argv)
    views = {
        "attention": _attention,
        "embeddings": _embeddings,
        "rollouts": _rollouts,
        "bars": _bars,
    }
    try:
        views[args.command](parser, args, command)
    except KeyError as error:
        print(f"{PROG} {args.command}: {error.args[0]}", file=sys.stderr)
        return 1
    except (
        VizError,
        SubmissionError,
        CheckpointError,
        EvaluationError,
        AgentError,
        LeaderboardNotFound,
        FileNotFoundError,
        ValueError,
    ) as error:
        print(f"{PROG} {args.command}: {error}", file=sys.stderr)
        return 1
    write_text(args.out / "command.txt", command + "\n")
    print(f"wrote {args.out}")
    return 0


def _adapters_policy(path: Path | None):
    """An adapters checkpoint (the shipped one for ``None``): policy, path, file SHA-256."""
    from cortexmt.policies.adapters.agent import DEFAULT_CHECKPOINT
    from cortexmt.policies.adapters.modeling_adapters import AdaptersPolicy
    from cortexmt.policies.encoders.checkpoints import file_sha256
    from cortexmt.policies.imitation.policy_files import load_agent_checkpoint

    found, policy, _ = load_agent_checkpoint(path, DEFAULT_CHECKPOINT, AdaptersPolicy)
    return policy, found, file_sha256(found)


def _attention(parser, args, command: str) -> None:
    from cortexmt.policies.adapters.attention import attention_report

    if args.labels is not None and len(args.labels) != len(args.checkpoints):
        parser.error(f"--labels: {len(args.labels)} labels for {len(args.checkpoints)} checkpoints")
    specs = resolve_tasks(parser, args.tasks)
    labels = args.labels or [path.stem for path in args.checkpoints]
    models = [
        (label, *_adapters_policy(path))
        for label, path in zip(labels, args.checkpoints, strict=True)
    ]
    report, markdown = attention_report(models, specs, args.episodes, args.steps, args.out)
    write_json(args.out / "attention-mass.json", {**provenance(command), **report})
    write_text(args.out / "attention-mass.md", markdown)
    print(markdown, end="")


def _embeddings(parser, args, command: str) -> None:
    from cortexmt.leaderboard import check_submission, find_root, read_json
    from cortexmt.viz.embeddings import searched_embeddings, write_embedding_views

    policy, path, sha256 = _adapters_policy(args.checkpoint)
    learned = policy.task_embedding.weight.detach().double().numpy()
    schema = read_json(find_root(args.root) / "schema.json") if args.results else None
    runs = []
    for results in args.results:
        submission = check_submission(results, schema, in_board=False)
        runs.append(searched_embeddings(results, submission.data, sha256))
    checkpoint = {"path": str(path), "sha256": sha256}
    print(write_embedding_views(learned, checkpoint, runs, args.out, command), end="")


def _rollouts(parser, args, command: str) -> None:
    from cortexmt.viz.rollouts import write_rollouts

    options = agent_options(parser, args.agent_option)
    specs = resolve_tasks(parser, args.tasks)
    observation = observation_from(parser, args)
    write_rollouts(
        args.agent,
        args.checkpoint,
        specs,
        args.split,
        args.episodes,
        observation,
        args.out,
        args.success_score,
        options,
        args.sheet_frames,
        command,
    )


def _bars(parser, args, command: str) -> None:
    from cortexmt.leaderboard import check_submission, find_root, read_json
    from cortexmt.leaderboard_charts import render_chart
    from cortexmt.metrics import task_groups

    schema = read_json(find_root(args.root) / "schema.json")
    runs = [check_submission(path, schema, in_board=False) for path in args.results]
    groups = task_groups()
    known = [s for s in runs if set(groups["tasks_avg"]) <= set(s.data["tasks"])]
    few_shot = [s for s in runs if set(groups["few_shot_mean"]) <= set(s.data["tasks"])]
    render_chart(known, few_shot, args.out / "per-task.png", per_run=True)


if __name__ == "__main__":
    raise SystemExit(main())
