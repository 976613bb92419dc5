"""``cortexmt-collect``: build the expert demonstration datasets (resumable)."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

from cortexmt.cli import (
    add_observation_arguments,
    add_tasks_argument,
    observation_from,
    resolve_tasks,
)
from cortexmt.collection import CollectionReport, collect
from cortexmt.datasets import DatasetError, check_demo_count, dataset_id, datasets_root
from cortexmt.envs.experts import make_expert
from cortexmt.runfolder import recorded_command


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cortexmt-collect", description=__doc__)
    add_tasks_argument(parser)
    parser.add_argument(
        "--demos",
        type=int,
        help="demonstrations per task (default: the protocol's, `cortexmt-tasks` column "
        "demos: 100 per Adroit and DMC task, 25 per known MetaWorld task, 5 per unseen task)",
    )
    add_observation_arguments(parser)
    parser.add_argument("--workers", type=int, default=1, help="parallel rollout processes")
    args = parser.parse_args(argv)
    specs = resolve_tasks(parser, args.tasks)
    observation = observation_from(parser, args)
    if args.workers < 1:
        parser.error(f"--workers must be >= 1, got {args.workers}")
    if args.demos is not None:
        try:
            check_demo_count(args.demos)
        except ValueError as error:
            parser.error(f"--demos: {error}")
    command = recorded_command("cortexmt-collect", argv)
    print("| task | dataset id | episodes | new | mean score | collection s | size MiB |")
    print("|---|---|---|---|---|---|---|")
    for spec in specs:
        demos = spec.demos if args.demos is None else args.demos
        start = time.perf_counter()
        try:
            report = collect(
                spec.name, demos, make_expert, observation, args.workers, command=command
            )
        except (DatasetError, ValueError, FileNotFoundError) as error:
            print(f"{spec.name}: {error}", file=sys.stderr)
            return 1
        print(
            f"| {spec.name} | {dataset_id(spec.name, observation)} | {report.episodes} | "
            f"{report.newly_recorded} | "
            f"{report.mean_score:.1f} | {time.perf_counter() - start:.0f} "
            f"| {report.size_bytes / 2**20:.1f} |",
            flush=True,
        )
        print_notes(report)
    from cortexmt.datasets import minari_setup_line

    print(
        f"\ndatasets in {datasets_root()}, read by cortexmt.datasets.minari_dataset(task); "
        f"{minari_setup_line()}"
    )
    return 0


def print_notes(report: CollectionReport) -> None:
    """Says (on stderr, beside the table) when a dataset on disk was not kept as it was."""
    if report.replaced_damaged:
        print(
            f"{report.task}: recorded again, the old dataset was damaged: "
            f"{report.replaced_damaged}",
            file=sys.stderr,
        )
    if report.checksums_added:
        print(
            f"{report.task}: written before checksums; a Fletcher-32 checksum was added to "
            "every array in place (arrays unchanged)",
            file=sys.stderr,
        )


if __name__ == "__main__":
    raise SystemExit(main())
