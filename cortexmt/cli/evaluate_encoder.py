"""``cortexmt-evaluate-encoder``: what a shipped encoder (or a pretraining checkpoint) learned."""

from __future__ import annotations

import argparse
import json
import tempfile
from collections.abc import Sequence
from pathlib import Path

from cortexmt.atomic import write_atomically
from cortexmt.policies.encoders import WEIGHTS_DIR, get_encoder_spec, probe, shipped_encoders
from cortexmt.policies.encoders.checkpoints import file_sha256
from cortexmt.policies.encoders.pretrain import ENCODER
from cortexmt.policies.encoders.probe import (
    PROBE_FEATURES,
    PROBE_RUNS,
    PROBE_SEEDS,
    encoder_report,
    unpack_pretraining_state,
)
from cortexmt.runfolder import recorded_command


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="cortexmt-evaluate-encoder",
        description=probe.__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--encoder", default=ENCODER, choices=shipped_encoders())
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--weights-dir", type=Path, default=WEIGHTS_DIR)
    source.add_argument(
        "--pretraining-state",
        type=Path,
        default=None,
        help="measure a cortexmt-pretrain checkpoint (a work folder's state.pt) of --encoder's "
        "architecture instead of its exported files, e.g. a run part-way; needs --out",
    )
    parser.add_argument(
        "--pictures",
        type=Path,
        default=None,
        help="default docs/encoder/<encoder>, or <out without .json>-pictures for a checkpoint",
    )
    parser.add_argument(
        "--out", type=Path, default=None, help="default <weights-dir>/<encoder>-eval.json"
    )
    parser.add_argument(
        "--probe-seeds", type=int, default=PROBE_SEEDS, help="probe seeds 0, 1, ..."
    )
    args = parser.parse_args(argv)
    if args.probe_seeds < 2:
        parser.error(
            f"--probe-seeds must be >= 2 (a standard error needs two), got {args.probe_seeds}"
        )
    spec = get_encoder_spec(args.encoder)
    command = recorded_command("cortexmt-evaluate-encoder", argv)
    if args.pretraining_state is None:
        out = args.out or args.weights_dir / spec.companion("-eval.json")
        pictures = args.pictures or Path("docs/encoder") / spec.name
        report = encoder_report(spec, args.weights_dir, pictures, args.probe_seeds, command)
        report["weights"] = {"sha256": file_sha256(args.weights_dir / spec.shipped_weights)}
    else:
        if args.out is None:
            parser.error("--pretraining-state needs --out (the shipped report is not replaced)")
        if not args.pretraining_state.is_file():
            parser.error(f"--pretraining-state: no file at {args.pretraining_state}")
        out = args.out
        pictures = args.pictures or out.with_name(f"{out.stem}-pictures")
        with tempfile.TemporaryDirectory() as unpacked:
            try:
                step = unpack_pretraining_state(args.pretraining_state, spec, Path(unpacked))
            except ValueError as error:
                parser.error(f"--pretraining-state: {error}")
            report = encoder_report(spec, Path(unpacked), pictures, args.probe_seeds, command)
        report["weights"] = {
            "pretraining_state": str(args.pretraining_state),
            "step": step,
            "sha256": file_sha256(args.pretraining_state),
        }
    write_atomically(out, lambda tmp: Path(tmp).write_text(json.dumps(report, indent=2) + "\n"))
    print(json.dumps(report["reconstruction"]["all"]))
    for kind in PROBE_FEATURES:
        scores = report["probe_r2"][kind]
        print(kind, {k: (scores[k]["mean"], scores[k]["se"]) for k in (*PROBE_RUNS, "difference")})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
