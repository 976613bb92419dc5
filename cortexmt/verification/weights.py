"""The weights a run played, found by their SHA-256, never by the path it recorded.

A results file records its weights' path as the machine that played it saw it: often a user
cache or a temporary worktree (``/root/.cache/cortexmt/train/...``, ``/tmp/wt-v/...``) that
exists nowhere else, and a file that does exist at that path may since be other weights. The
hash is what identifies them, so a replay looks for a ``*.safetensors`` of that hash where
weights are published: the checkout's ``policies/weights/``, ``$CORTEXMT_HOME/weights/`` and
any folder the verifier names. The recorded path only says, in the message, what is missing.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from cortexmt.provenance import cortexmt_home
from cortexmt.verification.inputs import NotVerifiable, VerifyError

#: The checkout this package runs from.
PROJECT = Path(__file__).resolve().parents[2]
#: Hashes already computed in this process, by (path, size, modification time).
_HASHES: dict[tuple[str, int, int], str] = {}


def weight_folders(extra: Sequence[Path] = ()) -> list[Path]:
    """Where published weights are looked for, in this order."""
    return [*map(Path, extra), PROJECT / "policies" / "weights", cortexmt_home() / "weights"]


def sha256_of(path: Path) -> str:
    """The file's SHA-256, read in blocks (weights files run to hundreds of MB)."""
    status = path.stat()
    key = (str(path.resolve()), status.st_size, status.st_mtime_ns)
    if key not in _HASHES:
        digest = hashlib.sha256()
        with path.open("rb") as handle:
            for block in iter(lambda: handle.read(2**20), b""):
                digest.update(block)
        _HASHES[key] = digest.hexdigest()
    return _HASHES[key]


def find_weights(sha256: str, folders: Sequence[Path]) -> Path | None:
    """The first ``*.safetensors`` directly in ``folders`` whose SHA-256 is ``sha256``."""
    for folder in folders:
        if not folder.is_dir():
            continue
        for candidate in sorted(folder.glob("*.safetensors")):
            if candidate.is_file() and sha256_of(candidate) == sha256:
                return candidate
    return None


def weights_to_play(
    recorded: dict[str, Any], given: Path | None, folders: Sequence[Path]
) -> tuple[Path, str]:
    """The file of the recorded weights and a note on where it was found: ``given``
    (``--checkpoint``) when its hash is the recorded one (refused otherwise), else the first
    file of that hash in ``folders``; not verifiable when there is none."""
    expected = recorded["sha256"]
    if given is not None:
        if not given.is_file():
            raise VerifyError(f"--checkpoint {given}: no such file")
        found = sha256_of(given)
        if found != expected:
            raise VerifyError(
                f"checkpoint {given}: its SHA-256 is {found}, the results were played with "
                f"{expected}"
            )
        return given, f"weights {expected[:8]}: {given} (--checkpoint, its hash as recorded)"
    path = find_weights(expected, folders)
    if path is None:
        searched = ", ".join(str(f) for f in folders)
        raise NotVerifiable(
            f"weights {expected[:8]} not published: no *.safetensors with SHA-256 {expected} in "
            f"{searched} (the run recorded {recorded['path']}); publish them or pass "
            "--weights-dir DIR"
        )
    return path, f"weights {expected[:8]}: {path} (found by hash; recorded {recorded['path']})"
