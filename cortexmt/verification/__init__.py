"""Verification of results files: replayed on this machine, a claim is confirmed bit for bit
(``exact``: the run's CPU and torch build) or by an equivalence test (``reproduced``:
elsewhere), refuted, or found not verifiable here; ``cortexmt-leaderboard verify`` runs it
(:mod:`cortexmt.verify`), and verdict records keep what it concluded.

* :mod:`~cortexmt.verification.inputs`: what a results file may say before verify acts on it.
* :mod:`~cortexmt.verification.weights`: the run's weights, found by SHA-256.
* :mod:`~cortexmt.verification.recorded`: how the run was played, read back from its file.
* :mod:`~cortexmt.verification.machine`: the simulators and the CPU, against the run's.
* :mod:`~cortexmt.verification.adaptation`: a few-shot run's adaptations, made again.
* :mod:`~cortexmt.verification.equivalence`: the TOST and its designed margin.
* :mod:`~cortexmt.verification.records`: verdict records and :func:`latest_verdicts`.

Importing this package loads only the records' code (the standard library): the leaderboard
renderer calls :func:`latest_verdicts` without torch or simulators.
"""

from cortexmt.verification.records import latest_verdicts

__all__ = ["latest_verdicts"]
