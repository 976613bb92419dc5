"""The task-embedding space: the checkpoint's learned embeddings (one per known task) and
those few-shot search found for the unseen tasks, as recorded by the harness.

A te-search run's results file holds each unseen task's embedding inline
(``adaptation.tasks[<task>].state.embedding``, :func:`cortexmt.fewshot.record`), and the
checkpoint it searched through (``checkpoint.sha256``). Embeddings only mean something in
the space of the checkpoint that learned them, so a file searched through another
checkpoint is refused rather than drawn beside it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cortexmt.catalogue import CATALOGUE
from cortexmt.viz import VizError
from cortexmt.viz.measures import cosine_similarity, nearest, pca_2d


@dataclass
class SearchedEmbeddings:
    run: str
    tasks: list[str]
    #: ``(len(tasks), d_e)``
    vectors: np.ndarray
    #: Each task's mean score in the run.
    scores: dict[str, float]


def searched_embeddings(
    path: Path, data: dict[str, Any], checkpoint_sha256: str
) -> SearchedEmbeddings:
    """The unseen tasks' searched embeddings of the results file ``data`` (read from
    ``path``), which must be a te-search run through the checkpoint ``checkpoint_sha256``."""
    adaptation = data.get("adaptation")
    if adaptation is None:
        raise VizError(f"{path}: not a few-shot run (no adaptation recorded)")
    if adaptation.get("method") != "te-search":
        raise VizError(
            f"{path}: a {adaptation.get('method')!r} few-shot run; only te-search runs record "
            "searched task embeddings"
        )
    recorded = (data.get("checkpoint") or {}).get("sha256")
    if recorded != checkpoint_sha256:
        raise VizError(
            f"{path}: searched through checkpoint {str(recorded)[:12]}…, not the one given "
            f"({checkpoint_sha256[:12]}…): its embeddings live in another space"
        )
    order = [s.name for s in CATALOGUE.select("unknown")]
    tasks = [t for t in order if t in adaptation["tasks"]]
    missing = [t for t in tasks if "embedding" not in adaptation["tasks"][t].get("state", {})]
    if missing:
        raise VizError(f"{path}: no embedding recorded inline for {missing[0]}")
    vectors = np.asarray([adaptation["tasks"][t]["state"]["embedding"] for t in tasks])
    scores = {t: float(data["tasks"][t]["mean"]) for t in tasks if t in data["tasks"]}
    return SearchedEmbeddings(path.stem, tasks, vectors, scores)


def short(task: str) -> str:
    """A task without its benchmark (the known tasks' short names are unique)."""
    return task.split("-", 1)[1]


@dataclass
class EmbeddingSpace:
    labels: list[str]
    groups: list[str]
    coords: np.ndarray
    explained: np.ndarray
    similarity: np.ndarray
    #: One row per (run, unseen task): nearest known task by cosine, and the run's score.
    nearest: list[dict[str, Any]]


def embedding_space(learned: np.ndarray, runs: list[SearchedEmbeddings]) -> EmbeddingSpace:
    """PCA (fitted on every point shown), cosine similarities and nearest known tasks of the
    learned table ``(12, d_e)`` and the runs' searched embeddings."""
    known = [s.name for s in CATALOGUE.select("known")]
    if learned.shape[0] != len(known):
        raise VizError(f"expected {len(known)} learned embeddings, got {learned.shape[0]}")
    for run in runs:
        if run.vectors.shape[1] != learned.shape[1]:
            raise VizError(
                f"{run.run}: embeddings of {run.vectors.shape[1]} numbers, the checkpoint's "
                f"have {learned.shape[1]}"
            )
    points = np.vstack([learned, *(r.vectors for r in runs)])
    labels = [short(t) for t in known] + [short(t) for r in runs for t in r.tasks]
    groups = ["learned (known tasks)"] * len(known) + [
        f"searched: {r.run}" for r in runs for _ in r.tasks
    ]
    coords, explained = pca_2d(points)
    rows = []
    for run in runs:
        index, cosine = nearest(run.vectors, learned)
        second = np.sort(cosine_similarity(run.vectors, learned), axis=1)[:, -2]
        for task, i, c, s in zip(run.tasks, index, cosine, second, strict=True):
            rows.append(
                {
                    "run": run.run,
                    "task": task,
                    "nearest_known": known[i],
                    "cosine": float(c),
                    "second_cosine": float(s),
                    "score": run.scores.get(task),
                }
            )
    return EmbeddingSpace(labels, groups, coords, explained, cosine_similarity(points), rows)


def nearest_table(space: EmbeddingSpace) -> str:
    """The nearest-known-task rows as a markdown table."""
    lines = [
        "| run | unseen task | nearest known task | cosine | next cosine | few-shot score |",
        "|---|---|---|---|---|---|",
    ]
    for row in space.nearest:
        score = "" if row["score"] is None else f"{row['score']:.1f}"
        lines.append(
            f"| {row['run']} | {row['task']} | {row['nearest_known']} | {row['cosine']:.3f} | "
            f"{row['second_cosine']:.3f} | {score} |"
        )
    return "\n".join(lines) + "\n"


def write_embedding_views(
    learned: np.ndarray,
    checkpoint: dict[str, str],
    runs: list[SearchedEmbeddings],
    out: Path,
    command: str,
) -> str:
    """``embeddings-pca.png``, ``embeddings-cosine.png``, ``embeddings.json`` and
    ``nearest-known-task.md`` under ``out``; returns the markdown table."""
    from cortexmt.viz import provenance, write_json, write_text
    from cortexmt.viz.figures import embedding_scatter, similarity_heatmap

    space = embedding_space(learned, runs)
    name = f"{Path(checkpoint['path']).stem} ({checkpoint['sha256'][:8]})"
    title = f"task embeddings of {name}: PCA of every point shown"
    pca = out / "embeddings-pca.png"
    embedding_scatter(space.coords, space.labels, space.groups, space.explained, title, pca)
    ticks = [f"{g[0]}:{label}" for g, label in zip(space.groups, space.labels, strict=True)]
    title = f"cosine similarity of {name}'s task embeddings (l: learned, s: searched)"
    similarity_heatmap(space.similarity, ticks, title, out / "embeddings-cosine.png")
    table = nearest_table(space) if runs else "(no te-search results files given)\n"
    points = zip(space.labels, space.groups, space.coords, strict=True)
    record = {
        **provenance(command),
        "checkpoint": checkpoint,
        "explained_variance": space.explained.tolist(),
        "points": [{"label": lab, "group": g, "pca": c.tolist()} for lab, g, c in points],
        "nearest_known": space.nearest,
    }
    write_json(out / "embeddings.json", record)
    write_text(out / "nearest-known-task.md", table)
    return table
