"""What a conveyor run records: each foreign object's story (``ObjectRecord``: seen, classed,
tried, removed or missed and why) and each pick of it (``Attempt``). The run's summary
(``report.summarize``) and its JSON lines (``ObjectRecord.line``) are read off these."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class Attempt:
    """One pick of an object: its arms, when it ran, and how it ended (the episode's outcome)."""

    arms: tuple[int, ...]
    start: float
    end: float | None = None
    outcome: str = ""
    detail: str = ""
    cycle_time: float | None = None
    phase_time: dict[str, float] = field(default_factory=dict)
    from_bin: bool = False  # it set off from over its arm's chute, not from home (``CellConfig.chain_picks``)


@dataclass
class ObjectRecord:
    """What happened to one foreign object of the stream."""

    index: int
    kind: str
    true_mode: str  # single | dual, from its true minimum bounding box
    true_shape: str
    arrival: float
    first_seen: float | None = None
    detected_mode: str | None = None  # from the first complete view
    detected_shape: str | None = None
    centre_error: float | None = None  # m, the first complete view's footprint centre against the truth
    yaw_error: float | None = None  # rad, elongated objects only
    height_error: float | None = None  # m
    had_window: bool = False  # a pick of it could have started at some moment (its arms aside)
    had_window_in_service: bool = False  # ... at a moment when none of that pick's arms was out of service
    attempts: list[Attempt] = field(default_factory=list)
    outcome: str = "pending"  # removed | missed
    reason: str = ""  # why it was missed
    left: float | None = None  # s: when it was removed or left the belt

    def line(self) -> dict:
        """The object's JSON line (``eval.py conveyor``): arms counted from 1, times rounded."""
        a = self.attempts[-1] if self.attempts else None
        return {"object": self.index, "kind": self.kind, "true_class": self.true_mode,
                "detected_class": self.detected_mode, "arms": [x + 1 for x in a.arms] if a else [],
                "outcome": self.outcome, "reason": self.reason, "attempts": len(self.attempts),
                "arrival_s": round(self.arrival, 2), "first_seen_s": _r(self.first_seen),
                "pick_start_s": _r(a.start) if a else None, "pick_end_s": _r(a.end) if a else None,
                "cycle_time_s": _r(a.cycle_time) if a else None, "left_s": _r(self.left),
                "centre_error_mm": _r(None if self.centre_error is None else 1000 * self.centre_error, 1),
                "picks": [{"arms": [x + 1 for x in t.arms], "start_s": _r(t.start), "outcome": t.outcome,
                           "detail": t.detail, "from_bin": t.from_bin} for t in self.attempts]}


def _r(x: float | None, n: int = 2) -> float | None:
    return None if x is None else round(float(x), n)


def why_missed(rec: ObjectRecord, how: str) -> str:
    """Why an object the arms never removed was missed, ``how`` it went ("passed", "run
    ended"): the first that holds of never seen, never seen whole, its pick failed, no pick
    window, its arms out of service, the arms busy."""
    if rec.first_seen is None:
        return f"{how}: never seen"
    if rec.detected_mode is None:
        return f"{how}: never seen whole"
    if rec.attempts:
        return f"{how}: pick failed ({rec.attempts[-1].outcome})"
    if not rec.had_window:
        return f"{how}: no pick window (no feasible sequence while in reach)"
    if not rec.had_window_in_service:
        return f"{how}: its arms were out of service through its window"
    return f"{how}: the arms were busy through its window"
