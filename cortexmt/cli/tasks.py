"""``cortexmt-tasks``: the task table, and a contact sheet of every task's first frame."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence

import numpy as np

from cortexmt.atomic import write_atomically
from cortexmt.catalogue import BENCHMARKS, CATALOGUE, SETTINGS, TaskSpec

_COLUMNS = ("id", "benchmark", "setting", "action dim", "horizon", "demos", "camera", "metric")


def task_rows(specs: Sequence[TaskSpec]) -> list[tuple[str, ...]]:
    return [
        (
            spec.env_id,
            spec.benchmark,
            spec.setting,
            str(spec.action_dim),
            str(spec.horizon),
            str(spec.demos),
            spec.camera.describe(),
            spec.metric.describe(),
        )
        for spec in specs
    ]


def format_table(rows: Sequence[tuple[str, ...]]) -> str:
    widths = [max(len(row[i]) for row in (_COLUMNS, *rows)) for i in range(len(_COLUMNS))]
    lines = [
        "  ".join(cell.ljust(width) for cell, width in zip(row, widths, strict=True))
        for row in (_COLUMNS, *rows)
    ]
    lines.insert(1, "  ".join("-" * width for width in widths))
    return "\n".join(line.rstrip() for line in lines)


def first_frame(spec: TaskSpec, size: int, seed: int) -> np.ndarray:
    import gymnasium as gym

    env = gym.make(spec.env_id, image_size=size)
    try:
        observation, _ = env.reset(seed=seed)
    finally:
        env.close()
    return observation["pixels"][-1]


def contact_sheet(specs: Sequence[TaskSpec], size: int, seed: int, columns: int = 7):
    """A labelled grid of each task's first frame, like the paper's task figure.

    Known tasks are labelled in black, unseen (few-shot) tasks in red.
    """
    from PIL import Image, ImageDraw

    label_height = 24
    rows = math.ceil(len(specs) / columns)
    sheet = Image.new("RGB", (columns * size, rows * (size + label_height)), "white")
    draw = ImageDraw.Draw(sheet)
    for i, spec in enumerate(specs):
        print(f"[{i + 1}/{len(specs)}] rendering {spec.env_id}", file=sys.stderr, flush=True)
        x, y = (i % columns) * size, (i // columns) * (size + label_height)
        sheet.paste(Image.fromarray(first_frame(spec, size, seed)), (x, y))
        colour = "black" if spec.setting == "known" else "firebrick"
        label = "\n".join(wrap_label(draw, spec.name, size - 4))
        draw.multiline_text((x + 2, y + size + 1), label, fill=colour, spacing=1)
    return sheet


def wrap_label(draw, name: str, width: int, max_lines: int = 2) -> list[str]:
    """Splits a task name at hyphens into at most ``max_lines`` lines that fit ``width``."""
    lines = [""]
    for word in name.split("-"):
        candidate = f"{lines[-1]}-{word}" if lines[-1] else word
        if draw.textlength(candidate) <= width or not lines[-1]:
            lines[-1] = candidate
        elif len(lines) < max_lines:
            lines.append(word)
        else:
            lines[-1] = candidate
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="cortexmt-tasks", description="List the CortexMT tasks, or render a contact sheet."
    )
    parser.add_argument(
        "--setting",
        choices=SETTINGS,
        help="only the known (multi-task) or unknown (few-shot) tasks",
    )
    parser.add_argument("--benchmark", choices=BENCHMARKS, help="only one benchmark's tasks")
    parser.add_argument(
        "--render", metavar="FILE.png", help="write a contact sheet of first frames"
    )
    parser.add_argument("--size", type=int, default=128, help="tile size in pixels (default 128)")
    parser.add_argument("--seed", type=int, default=0, help="reset seed of every task (default 0)")
    args = parser.parse_args(argv)
    if args.render is not None and not args.render.lower().endswith(".png"):
        parser.error(f"--render expects a .png path, got {args.render!r}")
    if args.size < 8:
        parser.error(f"--size must be >= 8, got {args.size}")

    tags = [tag for tag in (args.setting, args.benchmark) if tag is not None]
    specs = CATALOGUE.select(*tags)
    print(format_table(task_rows(specs)))
    print(f"\n{len(specs)} tasks")
    if args.render is not None:
        sheet = contact_sheet(specs, args.size, args.seed)
        write_atomically(args.render, lambda temporary: sheet.save(temporary, format="PNG"))
        print(f"contact sheet written to {args.render}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
