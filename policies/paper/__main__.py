"""``python -m cortexmt.policies.paper [--check] [--root DIR]``: writes ``docs/paper.md``,
the paper's tables from the leaderboard's submissions (``--check``: fails when stale)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from cortexmt.leaderboard import SubmissionError, check_all_submissions, find_root
from cortexmt.policies.paper.tables import PAGE, render_page


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cortexmt.policies.paper", description=__doc__)
    parser.add_argument("--check", action="store_true", help="fail if the page is stale")
    parser.add_argument("--root", type=Path, default=None, help="the leaderboard folder")
    args = parser.parse_args(argv)
    try:
        root = find_root(args.root)
        text = render_page(check_all_submissions(root))
    except (FileNotFoundError, SubmissionError) as error:
        print(f"paper tables: {error}", file=sys.stderr)
        return 1
    page = root.parent / PAGE
    if args.check:
        if page.is_file() and page.read_text() == text:
            print(f"{page} is up to date")
            return 0
        print(f"{page} is stale: run `python -m cortexmt.policies.paper`", file=sys.stderr)
        return 1
    from cortexmt.atomic import write_atomically

    page.parent.mkdir(parents=True, exist_ok=True)
    write_atomically(page, lambda temporary: Path(temporary).write_text(text))
    print(f"wrote {page}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
