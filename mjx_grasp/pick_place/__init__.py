"""Pick and place in classic MuJoCo with real contacts (SPEC 5, the paper's Algorithms 1-2).

One episode: a foreign object from the trimesh generator lies on the belt among coal lumps
(``tasks``). Its minimum bounding box decides one arm (block-like) or two (rod-like). In the
replay world (``world``) the exported policy (numpy runtime) drives the arm(s) to the pre-grasp
point(s) through the position actuators, a done agent holding still; then a scripted sequence,
planned and checked in full beforehand (``plan``), grips the object, carries it to the
placement area and lets go, under a safety fence (``episode``). Poses whose plan fails are
redrawn (the count is reported).
"""

from mjx_grasp.pick_place.episode import OUTCOMES, Episode, EpisodeLog, EpisodeResult, run_episode
from mjx_grasp.pick_place.plan import (
    PHASES,
    Plan,
    Unreachable,
    lerp,
    make_plan,
    plan_is_clear,
    sample_pick_place_task,
    wrist3_branches,
)
from mjx_grasp.pick_place.servo import FenceStop, Setpoints
from mjx_grasp.pick_place.task import PickPlaceTask, Placed, grasp_height, grip_centre, propose_task
from mjx_grasp.pick_place.world import FINGERS_CLOSED, FINGERS_OPEN, PickPlaceWorld

__all__ = [
    "FINGERS_CLOSED", "FINGERS_OPEN", "OUTCOMES", "PHASES",
    "Episode", "EpisodeLog", "EpisodeResult", "FenceStop", "Setpoints", "Placed", "Plan", "PickPlaceTask", "PickPlaceWorld",
    "Unreachable",
    "grasp_height", "grip_centre", "lerp", "make_plan", "plan_is_clear", "propose_task", "run_episode",
    "sample_pick_place_task", "wrist3_branches",
]
