"""Error types that a command catches and reports in one line, kept free of heavy imports so that
a command which never trains (``eval.py export``) need not import JAX to catch them."""

from __future__ import annotations


class TrainingError(RuntimeError):
    """Training cannot go on (NaN loss, bad run directory); the message is one line."""
