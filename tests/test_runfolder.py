"""The run-folder records every long job leaves: command, CSV log, model card."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from cortexmt.runfolder import CsvLog, model_card, recorded_command, write_model_card


def test_the_recorded_command_quotes_what_a_shell_would_split():
    command = recorded_command("cortexmt-eval", ["--out", "val epoch 2.json", "--episodes", "3"])
    assert command == "cortexmt-eval --out 'val epoch 2.json' --episodes 3"


def test_a_log_row_redone_after_a_resume_replaces_the_old_one(tmp_path):
    log = CsvLog(tmp_path / "log.csv", ("step", "loss"), "step")
    assert log.rows() == []
    for step, loss in ((2, 0.5), (4, 0.4), (6, 0.3)):
        log.add({"step": step, "loss": loss})
    log.add({"step": 4, "loss": 0.35})  # the interrupted stretch, done again
    log.add({"step": 1, "loss": 0.9})
    assert [(r["step"], r["loss"]) for r in log.rows()] == [
        ("1", "0.9"),
        ("2", "0.5"),
        ("4", "0.35"),
        ("6", "0.3"),
    ]
    assert log.row(4) == {"step": "4", "loss": "0.35"} and log.row(5) is None
    assert (tmp_path / "log.csv").read_text().splitlines()[0] == "step,loss"
    with pytest.raises(ValueError, match="no column for"):
        log.add({"step": 8, "lr": 1e-3})


def test_model_cards_share_one_schema(tmp_path):
    card = model_card("encoder", "tiny.safetensors", "cortexmt-pretrain --steps 2", steps=2)
    assert list(card)[:5] == ["kind", "name", "command", "commit", "machine"]
    assert (card["kind"], card["steps"]) == ("encoder", 2)
    path = write_model_card(tmp_path / "tiny.json", card)
    assert json.loads(path.read_text()) == card
    with pytest.raises(ValueError, match="card kind must be one of"):
        model_card("dataset", "x", "")
    typed = f"cortexmt-train --init-from {Path.home()}/.cache/cortexmt/w --workdir /data/run"
    card = model_card("agent", "a.safetensors", typed)
    assert card["command"] == "cortexmt-train --init-from ~/.cache/cortexmt/w --workdir /data/run"


SHIPPED_WEIGHTS = Path(__file__).resolve().parent.parent / "policies" / "weights"


def shipped_cards():
    return sorted(p for p in SHIPPED_WEIGHTS.glob("*.json") if not p.name.endswith("-eval.json"))


@pytest.mark.parametrize("card_path", shipped_cards(), ids=lambda p: p.name)
def test_every_shipped_model_card_describes_its_file(card_path):
    import hashlib

    from cortexmt.runfolder import CARD_KINDS

    card = json.loads(card_path.read_text())
    assert list(card)[:5] == ["kind", "name", "command", "commit", "machine"]
    assert card["kind"] in CARD_KINDS
    shipped = card_path.with_name(card["name"])
    assert shipped.is_file() and shipped.suffix == ".safetensors"
    if "sha256" in card:
        assert hashlib.sha256(shipped.read_bytes()).hexdigest() == card["sha256"]
    assert card["command"].startswith("cortexmt-")
    assert "/root/" not in card["command"] and "/work/" not in card["command"]  # portable


def test_every_shipped_weights_file_has_one_model_card():
    """A decoder ships beside its encoder, whose card describes the pair."""
    named = [json.loads(p.read_text())["name"] for p in shipped_cards()]
    weights = SHIPPED_WEIGHTS.glob("*.safetensors")
    shipped = sorted(p.name for p in weights if not p.name.endswith("-decoder.safetensors"))
    assert sorted(named) == shipped
