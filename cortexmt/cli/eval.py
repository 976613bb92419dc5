"""``cortexmt-eval``: score an agent, registered or given by import path, on the CortexMT tasks."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from cortexmt.agents import AgentError, add_search_path, list_agents, path_safe_name
from cortexmt.cli import (
    add_observation_arguments,
    add_tasks_argument,
    agent_options,
    observation_from,
    resolve_tasks,
)
from cortexmt.devices import DEVICES_HELP, DeviceError
from cortexmt.evaluation import BACKENDS, EvalConfig, EvaluationError, evaluate, evaluate_many
from cortexmt.journal import Journal, JournalError
from cortexmt.runfolder import recorded_command
from cortexmt.sweep import SweepError, read_sweep

#: What stops a run with a one-line message and exit code 1.
RUN_ERRORS = (EvaluationError, AgentError, JournalError, DeviceError, KeyError, ValueError)


def results_table(results: dict) -> str:
    lines = ["| task | score | std | any-step success |", "|---|---|---|---|"]
    for task, entry in results["tasks"].items():
        lines.append(
            f"| {task} | {entry['mean']:.1f} | {entry['std']:.1f} | {entry['success_any']:.0f}% |"
        )
    for name, value in results["aggregates"].items():
        lines.append(f"| **{name}** | **{value:.1f}** | | |")
    return "\n".join(lines)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cortexmt-eval", description=__doc__)
    parser.add_argument("--list-agents", action="store_true", help="list registered agents")
    parser.add_argument(
        "--agent",
        help="a registered agent name (see --list-agents), or an Agent class by import path, "
        "package.module:ClassName, found in --agent-path or on sys.path",
    )
    parser.add_argument(
        "--agent-path",
        action="append",
        default=[],
        metavar="DIR",
        help="a folder to look for an import-path agent's module in, before sys.path "
        "(repeatable); worker processes and Ray actors started here look there too",
    )
    parser.add_argument("--checkpoint", help="the agent's checkpoint file, if it takes one")
    parser.add_argument(
        "--agent-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="an option for the agent's constructor (repeatable), e.g. task_embedding=random",
    )
    parser.add_argument(
        "--sweep",
        metavar="FILE",
        help="several runs in one call (.toml or .json: each an agent, checkpoint, options and "
        "--out), their batches played together; the other options are shared",
    )
    add_tasks_argument(parser)
    parser.add_argument(
        "--split",
        choices=["val", "test"],
        default=EvalConfig.split,  # one set of defaults with cortexmt.evaluate
        help=f"val: seeds 400+i, test: seeds 500+i (default: {EvalConfig.split})",
    )
    parser.add_argument(
        "--episodes",
        type=int,
        default=EvalConfig.episodes,
        help=f"episodes per task (default {EvalConfig.episodes})",
    )
    parser.add_argument(
        "--backend",
        choices=BACKENDS,
        default="local",
        help="local: worker processes on this machine (default); ray: Ray actors",
    )
    parser.add_argument(
        "--address",
        help="with --backend ray: the cluster's head node, HOST:PORT (or auto: the cluster this "
        "machine is in; default: a Ray instance started on this machine for the run)",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=None,
        help="parallel worker processes, or Ray actors (default: 1 locally; with Ray, as many "
        "as the cluster's CPUs hold at --threads each)",
    )
    parser.add_argument("--batch-size", type=int, default=10, help="episodes per lockstep batch")
    parser.add_argument(
        "--threads",
        type=int,
        default=None,
        help="math threads per worker (default: the cores shared among the workers; a Ray "
        "actor's 1, the CPUs it reserves); the same --threads gives a torch agent the same "
        "episodes whatever --workers and --backend",
    )
    parser.add_argument(
        "--device",
        default="cpu",
        help=f"where agents that run torch models put them: {DEVICES_HELP} (default cpu)",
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
    parser.add_argument(
        "--out",
        help="results JSON (default: results/<agent>-<split>.json, an import path's ':' made "
        "'.'); an existing file is refused (its journal, <out>.partial.sqlite, resumes)",
    )
    parser.add_argument(
        "--overwrite", action="store_true", help="replace an existing --out results file"
    )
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
    return parser


def _config(
    parser: argparse.ArgumentParser, args: argparse.Namespace, argv: Sequence[str] | None
) -> tuple[EvalConfig, str]:
    """The run the options describe, and its results file; ``argv`` is recorded with it."""
    options = agent_options(parser, args.agent_option)
    tasks = tuple(spec.name for spec in resolve_tasks(parser, args.tasks))
    observation = observation_from(parser, args)
    workers = args.workers if args.workers is not None or args.backend == "ray" else 1
    try:
        config = EvalConfig(
            agent=args.agent,
            tasks=tasks,
            split=args.split,
            episodes=args.episodes,
            checkpoint=args.checkpoint,
            agent_options=options,
            workers=workers,
            batch_size=args.batch_size,
            threads=args.threads,
            step_timeout=args.step_timeout,
            backend=args.backend,
            address=args.address,
            device=args.device,
            observation=observation,
            video_dir=args.video,
            fewshot_demos=args.fewshot_demos,
            adapt=args.adapt,
            command=recorded_command("cortexmt-eval", argv),
        )
    except (KeyError, ValueError) as error:
        parser.error(str(error))
    return config, args.out or f"results/{path_safe_name(args.agent)}-{args.split}.json"


def main(argv: Sequence[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        add_search_path(args.agent_path)
    except ValueError as error:
        parser.error(f"--agent-path: {error}")
    if args.list_agents:
        print("\n".join(list_agents()))
        return 0
    if args.sweep is not None:
        return _sweep(parser, args, list(sys.argv[1:] if argv is None else argv))
    if args.agent is None:
        parser.error("--agent is required (see --list-agents)")
    config, out = _config(parser, args, argv)
    try:
        results = evaluate(config, out, overwrite=args.overwrite)
    except RUN_ERRORS as error:
        print(f"cortexmt-eval: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return _interrupted([out])
    print(results_table(results))
    print(f"\nresults written to {out}")
    return 0


def _sweep(parser: argparse.ArgumentParser, args: argparse.Namespace, argv: list[str]) -> int:
    """Every run of the sweep file, each configured (and recorded) as the command line that
    makes it alone: the shared options, then its own."""
    for option in ("agent", "checkpoint", "agent_option", "out", "video"):
        if getattr(args, option):
            flag = "--" + option.replace("_", "-")
            parser.error(f"{flag} belongs to a single run: with --sweep, each entry gives its own")
    try:
        runs = read_sweep(args.sweep)
    except SweepError as error:
        print(f"cortexmt-eval: {error}", file=sys.stderr)
        return 1
    shared = _without_option(argv, "--sweep")
    configs, outs = [], []
    for run in runs:
        own = shared + run.arguments()
        config, out = _config(parser, parser.parse_args(own), own)
        configs.append(config)
        outs.append(out)
    try:
        everything = evaluate_many(configs, outs, overwrite=args.overwrite)
    except RUN_ERRORS as error:
        print(f"cortexmt-eval: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return _interrupted(outs)
    for out, results in zip(outs, everything, strict=True):
        print(f"{results['agent']} -> {out}\n{results_table(results)}\n")
    return 0


def _interrupted(outs: Sequence[str | Path]) -> int:
    """Ctrl-C: one line saying where the finished batches are, not a traceback; 130, as a
    shell reports a command stopped by SIGINT."""
    kept = [str(path) for path in map(Journal.path_of, outs) if path.exists()]
    where = f"the finished batches are kept in {', '.join(kept)}" if kept else "no batch finished"
    print(f"cortexmt-eval: interrupted; {where}: rerun the same command to go on", file=sys.stderr)
    return 130


def _without_option(argv: list[str], option: str) -> list[str]:
    """``argv`` without ``option`` and its value, however argparse accepted it (``--opt V``,
    ``--opt=V`` or an abbreviation)."""
    kept, skip = [], False
    for token in argv:
        if skip:
            skip = False
            continue
        name, equals, _ = token.partition("=")
        if name.startswith("--") and len(name) > 2 and option.startswith(name):
            skip = not equals
            continue
        kept.append(token)
    return kept


if __name__ == "__main__":
    raise SystemExit(main())
