"""Pictures of what an agent does and sees (``cortexmt-viz``; issue 22).

The paper argues with pictures as much as with tables; these make the same views of any
checkpoint, from one command each, so that a committed picture regenerates from the
command recorded beside it:

- :mod:`cortexmt.viz.frames`: held-out frames (the expert on validation seeds) and, for each,
  the mask of the task's objects from MuJoCo's segmentation, pixel-aligned with the frame.
- :mod:`cortexmt.viz.measures`: attention maps and the share of attention mass on those
  masks; PCA, cosine similarity and nearest known task of task embeddings.
- :mod:`cortexmt.viz.embeddings`: the learned and the few-shot-searched task embeddings.
- :mod:`cortexmt.viz.rollouts`: one success and one failure per benchmark, as mp4 and a
  contact sheet.
- :mod:`cortexmt.viz.figures`: the drawing (matplotlib, as the leaderboard's charts).

The attention of the adapters agent's encoder is read in
:mod:`cortexmt.policies.adapters.attention`: the core names no agent.
"""

from __future__ import annotations


class VizError(ValueError):
    """Input a picture cannot be made from (a task with no object table, a results file
    that is not a few-shot run, ...); the message says which and why, in one line."""


def write_text(path, text: str):
    """Writes ``text`` to ``path`` atomically (every output of a view is written so)."""
    from pathlib import Path

    from cortexmt.atomic import write_atomically

    return write_atomically(path, lambda temporary: Path(temporary).write_text(text))


def write_json(path, data) -> None:
    import json

    write_text(path, json.dumps(data, indent=1) + "\n")


def provenance(command: str) -> dict:
    """What a view's JSON records of how it was made: the command line and the commit."""
    from cortexmt.provenance import git_commit

    return {"command": command, "commit": git_commit()}
