"""Which leaderboard runs are one recipe on several training seeds: the rows the paper
prints as mean ± std over training runs (the leaderboard's seed table, the tables beside
the paper)."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterable

from cortexmt.leaderboard import Submission
from cortexmt.policies import TRAIN_CONFIGS, train_config_class

#: Fields of a training run's configuration that differ between the runs of one recipe:
#: the seed, and the checkpoint a run started from (each seed's own warm-up); and those
#: that only chose which epoch to keep (the kept epoch stands for them: the learning rate
#: is constant, so epoch k's weights do not depend on how many epochs the run was asked for).
PER_SEED_FIELDS = ("seed", "init_from")
SELECTION_FIELDS = ("epochs", "val_every", "val_episodes")


def recipe(s: Submission) -> str | None:
    """What a run shares with the other training seeds of its recipe: agent, evaluation
    (split, episodes, options, adaptation) and the agent's and training run's configuration
    without :data:`PER_SEED_FIELDS`, with the epoch its weights were kept at in place of
    :data:`SELECTION_FIELDS`. ``None`` for a run whose agent records no training."""
    config = dict(s.data["config"])
    training = config.pop("training", None)
    if not training or "seed" not in training.get("train", {}):
        return None
    config.pop("checkpoint", None)
    train = recorded_with_defaults(s.data["agent"], training["train"])
    adaptation = s.data.get("adaptation") or {}
    shared = {
        "agent": s.data["agent"],
        "evaluation": [
            s.data[k]
            for k in ("split", "first_seed", "episodes_per_task", "image_size", "render_size")
        ],
        "options": s.data.get("agent_options") or {},
        "adaptation": [adaptation.get("method"), adaptation.get("demos")],
        "config": config,
        "train": {k: v for k, v in train.items() if k not in PER_SEED_FIELDS + SELECTION_FIELDS},
        "epoch": kept_epoch(s.data["agent"], training, train),
        # demonstrations read per task: none recorded means the legacy 25 of each
        "demos": training.get("demos"),
    }
    return json.dumps(shared, sort_keys=True)


def recorded_with_defaults(agent: str, train: dict) -> dict:
    """A training run's recorded configuration with the fields it predates at their
    defaults: a field is added with the behaviour before it as its default, so a run
    recorded before ``freeze_norm`` existed, say, trained as one at ``freeze_norm=False``.
    Agents without a built-in training configuration are taken as recorded."""
    if agent not in TRAIN_CONFIGS:
        return train
    defaults = {}
    for f in dataclasses.fields(train_config_class(agent)):
        if f.default is not dataclasses.MISSING:
            defaults[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            defaults[f.name] = f.default_factory()
    return json.loads(json.dumps({**defaults, **train}))  # tuples as the records' lists


def kept_epoch(agent: str, training: dict, train: dict) -> int | None:
    """The epoch a run's weights were kept at; for an agent that keeps its last epoch, a
    record without it kept ``epochs``."""
    epoch = training.get("epoch")
    keeps_last = agent in TRAIN_CONFIGS and train_config_class(agent).keeps_last_epoch
    return train.get("epochs") if epoch is None and keeps_last else epoch


def training_seed(s: Submission) -> int:
    return s.data["config"]["training"]["train"]["seed"]


def recipe_groups(rows: Iterable[Submission]) -> list[list[Submission]]:
    """The runs of each recipe, one per training seed (the first in ``rows``' order), by
    seed; groups in the order of their first run. Runs that record no training are left out."""
    groups: dict[str, dict[int, Submission]] = {}
    for s in rows:
        key = recipe(s)
        if key is not None:
            groups.setdefault(key, {}).setdefault(training_seed(s), s)
    return [[runs[seed] for seed in sorted(runs)] for runs in groups.values()]


def seed_groups(rows: Iterable[Submission]) -> list[list[Submission]]:
    """Recipes run on two or more training seeds: the rows the paper prints as mean ± std
    over training runs."""
    return [runs for runs in recipe_groups(rows) if len(runs) >= 2]
