"""What an episode ends as and what it leaves behind: the outcome names, the per-step log, the
result and its summary, and the judges of the grip (slip) and of the placement.

Success: the object ends at rest inside the placement area, was never dropped, and no arm
touched the other arm, the belt, the platform, the placement table or a coal lump.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from mjx_grasp import objects
from mjx_grasp.config import SequenceConfig
from mjx_grasp.pick_place.script import PHASES
from mjx_grasp.pick_place.world import PickPlaceWorld, site_pose

OUTCOMES = ("success", "reach_timeout", "missed", "grip_failed", "dropped", "collision", "fence", "missed_placement",
            "not_at_rest", "no_window")


@dataclass
class EpisodeLog:
    """Per control step: phase, simulated time at its end (s), measured joint angles (2, 6), TCP
    positions (2, 3), and the object's centre; what the plots and the tests read."""

    phase: list[int] = field(default_factory=list)
    time: list[float] = field(default_factory=list)
    q: list[np.ndarray] = field(default_factory=list)
    tcp: list[np.ndarray] = field(default_factory=list)
    object_pos: list[np.ndarray] = field(default_factory=list)

    def record(self, phase: str, world: PickPlaceWorld) -> None:
        """One control step of ``phase`` as the world's data has it at the step's end."""
        d = world.data
        self.phase.append(PHASES.index(phase))
        self.time.append(float(d.time))
        self.q.append(d.qpos[world.index.arm_qpos].copy())
        self.tcp.append(d.site_xpos[world.index.tcp_site].copy())
        self.object_pos.append(d.xpos[world.object_body].copy())

    def arrays(self) -> dict[str, np.ndarray]:
        return {"phase": np.array(self.phase), "time": np.array(self.time), "q": np.array(self.q), "tcp": np.array(self.tcp),
                "object_pos": np.array(self.object_pos)}


@dataclass
class EpisodeResult:
    kind: str
    grasp: str  # single | dual
    outcome: str  # one of OUTCOMES
    reach_steps: int
    total_steps: int
    detail: str = ""
    redraws: int = 0
    max_slip: float = 0.0  # m the object moved in the gripper while carried
    sim_time: float = 0.0  # simulated seconds
    phase_time: dict[str, float] = field(default_factory=dict)  # simulated seconds per phase
    meet_wait: float = 0.0  # s the arms held at the intercept point for the object (part of the reach)
    reach_end: str = ""  # how an intercept ended (``Episode.reach_end``)
    carry_search: float = 0.0  # s the grip rode the belt before a clear carry was found (``Episode._ride_to_a_carry``)
    log: EpisodeLog | None = None

    @property
    def cycle_time(self) -> float | None:
        """Simulated seconds of one pick, from the start of the reach to the end of the release
        (None unless the release was reached)."""
        if "release" not in self.phase_time:
            return None
        return sum(self.phase_time.get(p, 0.0) for p in PHASES[: PHASES.index("release") + 1])

    @property
    def success(self) -> bool:
        return self.outcome == "success"

    def summary(self) -> dict:
        return {"kind": self.kind, "grasp": self.grasp, "outcome": self.outcome, "success": self.success,
                "reach_steps": self.reach_steps, "total_steps": self.total_steps, "detail": self.detail,
                "redraws": self.redraws, "max_slip_mm": round(1000 * self.max_slip, 1), "sim_time_s": round(self.sim_time, 2),
                "phase_time_s": {p: round(t, 3) for p, t in self.phase_time.items()},
                "meet_wait_s": round(self.meet_wait, 3), "reach_end": self.reach_end,
                "carry_search_s": round(self.carry_search, 3),
                "cycle_time_s": None if self.cycle_time is None else round(self.cycle_time, 2)}


def object_in_grip(world: PickPlaceWorld, d: mujoco.MjData) -> np.ndarray:
    """The object's centre (3,) in the frame of the lead gripping arm's TCP: how far it has
    slipped is how far this moves while it is carried."""
    lead = world.task.arms[0]
    return np.linalg.inv(site_pose(d, world.index.tcp_site[lead]))[:3] @ np.r_[d.xpos[world.object_body], 1]


def placement_outcome(world: PickPlaceWorld, seq: SequenceConfig,
                      obj: objects.ForeignObject | None = None) -> tuple[str, str]:
    """Outcome and detail of a finished placement: inside the placement area's rim, resting on
    its table, and still (the hull of ``obj``, by default the task's object)."""
    d = world.data
    obj = obj if obj is not None else world.task.target.obj
    rot = d.xmat[world.object_body].reshape(3, 3)
    v = objects.posed(obj.mesh.vertices, rot, d.xpos[world.object_body])
    if not world.inside_placement(d, margin=-1e-3, obj=obj):
        return "missed_placement", f"object at {np.round(d.xpos[world.object_body], 3).tolist()}"
    floor = world.placement_floor()
    if abs(v[:, 2].min() - floor) > 0.01:
        return "missed_placement", f"object bottom {v[:, 2].min():.3f} m, floor {floor:.3f} m"
    speed = float(np.linalg.norm(d.cvel[world.object_body][3:]))
    if speed > seq.rest_speed:
        return "not_at_rest", f"object still moving at {speed:.3f} m/s"
    return "success", ""
