"""Task modes: one arm takes the object (a block) or both do (a rod).

One name for the idea everywhere: the reaching tasks, the object classifier, the pick and place and
every report. The value is an int so that JAX arrays can carry it; ``label`` is how files and
command lines spell it.
"""

from __future__ import annotations

import enum


class Mode(enum.IntEnum):
    SINGLE = 0
    DUAL = 1

    @property
    def label(self) -> str:
        return self.name.lower()

    @classmethod
    def parse(cls, text: str) -> Mode:
        """``"single"`` or ``"dual"`` (as the command lines and files spell it)."""
        try:
            return cls[text.upper()]
        except KeyError:
            raise ValueError(f"unknown mode {text!r}; choose single or dual") from None


MODE_LABELS = tuple(m.label for m in Mode)
