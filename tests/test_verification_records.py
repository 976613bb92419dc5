"""Verdict records and the latest verdict of each results file (files built here)."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest

from cortexmt.verification import latest_verdicts
from cortexmt.verification.records import SCHEMA, results_name, write_record

RESULTS = "submissions/random/test-100ep.json"


def board(tmp_path: Path, content: bytes = b'{"a results file": 1}') -> Path:
    (tmp_path / "submissions" / "random").mkdir(parents=True)
    (tmp_path / RESULTS).write_bytes(content)
    return tmp_path


def record(root: Path, verdict: str = "reproduced", created: datetime | None = None) -> dict:
    return {
        "schema": SCHEMA,
        "results_file": RESULTS,
        "results_sha256": hashlib.sha256((root / RESULTS).read_bytes()).hexdigest(),
        "verdict": verdict,
        "reason": "test",
        "episodes_per_task": 20,
        "episodes_replayed": 240,
        "bit_equal": 200,
        "created": (created or datetime.now(UTC)).isoformat(),
    }


def test_a_record_never_replaces_another(tmp_path):
    root = board(tmp_path)
    now = datetime(2026, 12, 22, 13, 5, 9, tzinfo=UTC)
    first = write_record(root, record(root), now)
    second = write_record(root, record(root, "exact"), now)
    assert first.name == "test-100ep--20261222T130509Z.json"
    assert second.name == "test-100ep--20261222T130509Z-1.json"
    assert json.loads(first.read_text())["verdict"] == "reproduced"
    assert first.parent == root / "verification" / "records" / "random"


def test_the_newest_record_of_the_current_bytes_counts(tmp_path):
    root = board(tmp_path)
    start = datetime(2026, 12, 22, tzinfo=UTC)
    write_record(root, record(root, "not-reproduced", start), start)
    newest = record(root, "reproduced", start + timedelta(hours=1))
    write_record(root, newest, start + timedelta(hours=1))
    assert latest_verdicts(root) == {RESULTS: newest}
    (root / RESULTS).write_bytes(b'{"a results file": 2}')  # changed since: none counts
    assert latest_verdicts(root) == {}
    (root / RESULTS).unlink()
    assert latest_verdicts(root) == {}
    assert latest_verdicts(tmp_path / "no-board") == {}


def test_a_broken_record_is_named(tmp_path):
    root = board(tmp_path)
    folder = root / "verification" / "records" / "random"
    folder.mkdir(parents=True)
    (folder / "bad.json").write_text("{")
    with pytest.raises(ValueError, match="bad.json: not a verification record"):
        latest_verdicts(root)
    (folder / "bad.json").write_text(json.dumps({**record(root), "results_file": "../x.json"}))
    with pytest.raises(ValueError, match="field results_file: expected submissions/<agent>/"):
        latest_verdicts(root)
    (folder / "bad.json").write_text(json.dumps({**record(root), "verdict": "verified"}))
    with pytest.raises(ValueError, match="field verdict: expected one of"):
        latest_verdicts(root)


def test_only_a_leaderboard_results_file_gets_a_record(tmp_path):
    root = board(tmp_path)
    assert results_name(root, root / RESULTS) == RESULTS
    for outside in (tmp_path.parent / "x.json", root / "submissions" / "x.json"):
        with pytest.raises(ValueError, match="is not a results file of the leaderboard"):
            results_name(root, outside)


def test_reading_verdicts_loads_no_torch_and_no_simulator(tmp_path):
    root = board(tmp_path)
    write_record(root, record(root))
    code = (
        "import sys; from pathlib import Path; from cortexmt.verification import latest_verdicts;"
        f"assert len(latest_verdicts(Path({str(root)!r}))) == 1;"
        "loaded = {'torch', 'mujoco', 'metaworld', 'dm_control', 'scipy'} & set(sys.modules);"
        "assert not loaded, loaded"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
