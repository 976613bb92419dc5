"""``cortexmt-eval``: score a registered agent on the CortexMT tasks."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from cortexmt.agents import list_agents
from cortexmt.cli import (
    add_observation_arguments,
    add_tasks_argument,
    agent_options,
    observation_from,
    resolve_tasks,
)
from cortexmt.evaluation import EvalConfig, EvaluationError, evaluate
from cortexmt.journal import JournalError
from cortexmt.runfolder import recorded_command


def results_table(results: dict) -> str:
    lines = ["| task | score | std | any-step success |", "|---|---|---|---|"]
    for task, entry in results["tasks"].items():
        lines.append(
            f"| {task} | {entry['mean']:.1f} | {entry['std']:.1f} | {entry['success_any']:.0f}% |"
        )
    for name, value in results["aggregates"].items():
        lines.append(f"| **{name}** | **{value:.1f}** | | |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cortexmt-eval", description=__doc__)
    parser.add_argument("--list-agents", action="store_true", help="list registered agents")
    parser.add_argument("--agent", help="a registered agent name")
    parser.add_argument("--checkpoint", help="the agent's checkpoint file, if it takes one")
    parser.add_argument(
        "--agent-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="an option for the agent's constructor (repeatable), e.g. task_embedding=random",
    )
    add_tasks_argument(parser)
    parser.add_argument(
        "--split",
        choices=["val", "test"],
        default="test",
        help="val: seeds 400+i, test: seeds 500+i (default: test)",
    )
    parser.add_argument("--episodes", type=int, default=100, help="episodes per task (default 100)")
    parser.add_argument("--workers", type=int, default=1, help="parallel worker processes")
    parser.add_argument("--batch-size", type=int, default=10, help="episodes per lockstep batch")
    parser.add_argument(
        "--threads",
        type=int,
        default=None,
        help="math threads per worker (default: the cores shared among the workers); the "
        "same --threads gives a torch agent the same episodes whatever --workers",
    )
    parser.add_argument(
        "--step-timeout",
        type=float,
        default=None,
        metavar="SECONDS",
        help="stop the run, naming agent, task and step, if one call of the agent's act (or "
        "reset) takes longer (default: no limit)",
    )
    add_observation_arguments(parser)
    parser.add_argument("--out", help="results JSON (default: results/<agent>-<split>.json)")
    parser.add_argument("--video", metavar="DIR", help="write each task's first episode as mp4")
    parser.add_argument(
        "--fewshot-demos",
        type=int,
        default=0,
        metavar="N",
        help="few-shot setting: adapt to each unseen task from its first N demos first",
    )
    parser.add_argument(
        "--adapt", default="te-search", help="the agent's adaptation method (default te-search)"
    )
    args = parser.parse_args(argv)
    if args.list_agents:
        print("\n".join(list_agents()))
        return 0
    if args.agent is None:
        parser.error("--agent is required (see --list-agents)")
    options = agent_options(parser, args.agent_option)
    tasks = tuple(spec.name for spec in resolve_tasks(parser, args.tasks))
    observation = observation_from(parser, args)
    try:
        config = EvalConfig(
            agent=args.agent,
            tasks=tasks,
            split=args.split,
            episodes=args.episodes,
            checkpoint=args.checkpoint,
            agent_options=options,
            workers=args.workers,
            batch_size=args.batch_size,
            threads=args.threads,
            step_timeout=args.step_timeout,
            observation=observation,
            video_dir=args.video,
            fewshot_demos=args.fewshot_demos,
            adapt=args.adapt,
            command=recorded_command("cortexmt-eval", argv),
        )
    except (KeyError, ValueError) as error:
        parser.error(str(error))
    out = args.out or f"results/{args.agent}-{args.split}.json"
    try:
        results = evaluate(config, out)
    except (EvaluationError, JournalError, KeyError, ValueError) as error:
        print(f"cortexmt-eval: {error}", file=sys.stderr)
        return 1
    print(results_table(results))
    print(f"\nresults written to {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
