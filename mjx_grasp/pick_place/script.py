"""The scripted part of an episode as data: its phases, the ``Plan`` (per control step joint and
finger targets, phase, TCP and duration) and ``Script``, the builder that the planner adds
segments to (``plan``, ``transfer``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mjx_grasp import kinematics
from mjx_grasp.config import SequenceConfig
from mjx_grasp.observation import N_AGENTS
from mjx_grasp.pick_place.trajectory import ik_path, lerp, step_durations
from mjx_grasp.pick_place.world import FINGERS_OPEN, PickPlaceWorld

PHASES = ("reach", "align", "descend", "grip", "lift", "transfer", "place", "release", "retreat", "settle")
CARRY_PHASES = ("lift", "transfer", "place")  # the object rides in the fingers (the carry speed limits)


@dataclass
class Plan:
    """Joint targets (K, 2, 6), finger targets (K, 2) and the phase of every control step of
    the scripted part, starting at the reached pre-grasp pose."""

    q: np.ndarray
    fingers: np.ndarray
    phase: np.ndarray  # (K,) index into PHASES
    tcp: np.ndarray  # (K, 2, 3) planned TCP positions
    attached_from: int  # first step with the object in the gripper (the lift's start)
    attached_until: int  # first step after the release
    duration: np.ndarray  # (K,) s: each step's share of its segment's time law (``step_durations``)


class Script:
    """A plan under construction: segments of joint and finger targets, one phase each.

    A segment moves the gripping arms; the others hold their last targets with the fingers open."""

    def __init__(self, world: PickPlaceWorld, q_start: np.ndarray, seq: SequenceConfig,
                 fingers_start: float = FINGERS_OPEN) -> None:
        self.world, self.arms, self.q_start, self.seq = world, world.task.arms, q_start, seq
        self.fingers_start = np.full(N_AGENTS, FINGERS_OPEN)
        self.fingers_start[list(self.arms)] = fingers_start
        self.q: list[np.ndarray] = []
        self.fingers: list[np.ndarray] = []
        self.phase: list[int] = []
        self.duration: list[np.ndarray] = []
        self.tcp: list[np.ndarray] = []  # (K, 2, 3) per segment, by forward kinematics

    @property
    def steps(self) -> int:
        return sum(len(s) for s in self.q)

    def last(self, a: int) -> np.ndarray:
        """Arm ``a``'s last joint targets (6,)."""
        return self.q[-1][-1, a] if self.q else self.q_start[a]

    def add(self, phase: str, q_arms: dict[int, np.ndarray], fingers: float | np.ndarray,
            fingers_from: float | None = None) -> None:
        """A segment: joint targets (K, 6) per moving arm; fingers, one value or one per step.
        ``fingers_from``: where the gripping fingers stand at its start when that is not their
        last target (closed on an object, they stand at its width)."""
        k = len(next(iter(q_arms.values())))
        q = np.repeat((self.q[-1][-1] if self.q else self.q_start)[None], k, 0).copy()
        for a, qa in q_arms.items():
            q[:, a] = qa
        f = np.full((k, N_AGENTS), FINGERS_OPEN)
        f[:, list(self.arms)] = np.broadcast_to(np.asarray(fingers, float).reshape(-1), (k,))[:, None]
        f_before = (self.fingers[-1][-1] if self.fingers else self.fingers_start).copy()
        if fingers_from is not None:
            f_before[list(self.arms)] = fingers_from
        q_before = self.q[-1][-1] if self.q else self.q_start
        tcp = kinematics.chain_points(q)[1] + self.world.bases[None]  # (K, 2, 3), every step at once
        carried = None
        if phase in CARRY_PHASES:  # the segment's TCP path, its start first, for the carry law
            tcp_before = self.tcp[-1][-1] if self.tcp else self.world.tcp_points(q_before)
            carried = np.concatenate([tcp_before[None], tcp])[:, list(self.arms)]
        self.duration.append(step_durations(q, f, q_before, f_before, self.seq, carried))
        self.tcp.append(tcp)
        self.q.append(q)
        self.fingers.append(f)
        self.phase.extend([PHASES.index(phase)] * k)

    def line(self, phase: str, start: np.ndarray, end: np.ndarray, n: int, fingers: float | np.ndarray,
             yaw: dict[int, float]) -> None:
        """Each gripping arm's TCP in n steps along a straight line from its row of ``start``
        (2, 3) to that of ``end``, the fingers along ``yaw[arm]`` (one target, or one per step)."""
        self.add(phase, {a: ik_path(lerp(start[a], end[a], n), self.world.bases[a], self.last(a), yaw[a])
                         for a in self.arms}, fingers)

    def hold(self, phase: str, n: int, fingers: float | np.ndarray, fingers_from: float | None = None) -> None:
        """n steps in place (the fingers may move)."""
        self.add(phase, {a: np.repeat(self.last(a)[None], n, 0) for a in self.arms}, fingers, fingers_from)

    def mark(self) -> tuple[int, int]:
        """Where the script stands: ``undo`` back to it drops what was added since."""
        return len(self.q), len(self.phase)

    def undo(self, mark: tuple[int, int]) -> None:
        segments, steps = mark
        for part in (self.q, self.fingers, self.duration, self.tcp):
            del part[segments:]
        del self.phase[steps:]

    def finish(self, attached_from: int, attached_until: int) -> Plan:
        q = np.concatenate(self.q)
        phase = np.array(self.phase)
        return Plan(q=q, fingers=np.concatenate(self.fingers), phase=phase, tcp=np.concatenate(self.tcp),
                    attached_from=attached_from, attached_until=attached_until,
                    duration=np.concatenate(self.duration))
