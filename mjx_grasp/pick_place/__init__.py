"""Pick and place in classic MuJoCo with real contacts (SPEC 5, the paper's Algorithms 1-2).

One episode: a foreign object from the trimesh generator lies on the belt among coal lumps.
Its minimum bounding box decides one arm (block-like) or two (rod-like). In the pick-and-place world
the exported policy (numpy runtime) drives the arm(s) to the pre-grasp point(s) through the
position actuators, a done agent holding still; then a scripted sequence, planned and checked
in full beforehand, grips the object, carries it to the placement area and lets go, under a
safety fence. Poses whose plan fails are redrawn (the count is reported).

The modules, lowest first (each imports only from those above it):

  task         the object and coal on the belt, its grasp and pre-grasp points
  world        the pick-and-place world: the MuJoCo model of one task, its contact queries
  trajectory   tool-down IK along TCP waypoints, interpolation, the scripted steps' time law
  script       the phases, the ``Plan`` and the ``Script`` builder it is made with
  transfer     the carry from above the belt to above the placement area (base turn or lock step)
  landing      where a carry lands the object, and the carries a grip tries in turn
  sweep        the plan's kinematic collision sweep with the object attached
  plan         the scripted sequence: ``make_plan`` (from the reach) and ``make_carry_plan`` (from a grip)
  sampling     drawing a task whose pick is feasible and clear (``sample_pick_place_task``)
  servo        the joint controller: set-points, servo law, integral action, the fence's joint limits
  outcome      the outcome names, the episode's log and result, the slip and placement judges
  belt         a running belt: where a task starts, the plan following the object, the grasp re-planned
  reach_phase  the reach: policy, ceiling or IK, and the intercept on a running belt
  episode      one episode (``Episode``, ``run_episode``): the reach, the plan, the fence
  suite        many episodes and their summary (``eval.py pick-place``)
  belt_sweep   success and cycle time against belt speed (``eval.py belt``)
"""

from mjx_grasp.pick_place.belt import BeltStart, belt_start, grasp_as_settled, track
from mjx_grasp.pick_place.episode import REACHES, Episode, run_episode
from mjx_grasp.pick_place.landing import carry_options, landing_shift
from mjx_grasp.pick_place.outcome import OUTCOMES, EpisodeLog, EpisodeResult, object_in_grip, placement_outcome
from mjx_grasp.pick_place.plan import (
    finger_openings,
    grasp_wrist3_options,
    make_carry_plan,
    make_plan,
    release_fingers,
)
from mjx_grasp.pick_place.reach_phase import ReachPhase
from mjx_grasp.pick_place.sampling import NoFeasibleTask, pickable_downstream, sample_pick_place_task
from mjx_grasp.pick_place.script import CARRY_PHASES, PHASES, Plan, Script
from mjx_grasp.pick_place.servo import FenceStop, Setpoints, check_joint_limits, integrate, servo_command
from mjx_grasp.pick_place.sweep import plan_is_clear
from mjx_grasp.pick_place.task import (
    ROD_CENTRE_Y,
    PickPlaceTask,
    Placed,
    grasp_height,
    grasp_task,
    grip_centre,
    grip_width,
    lay_on_belt,
    propose_task,
    rod_separations,
    shift_task,
)
from mjx_grasp.pick_place.trajectory import Unreachable, ik_path, lerp, ramp, step_durations, time_law, wrist3_branches
from mjx_grasp.pick_place.transfer import TURNS, transfer_turns
from mjx_grasp.pick_place.world import FINGERS_CLOSED, FINGERS_OPEN, PickPlaceWorld, site_pose

__all__ = [
    "CARRY_PHASES", "FINGERS_CLOSED", "FINGERS_OPEN", "OUTCOMES", "PHASES", "REACHES", "ROD_CENTRE_Y", "TURNS",
    "BeltStart", "Episode", "EpisodeLog", "EpisodeResult", "FenceStop", "NoFeasibleTask", "PickPlaceTask",
    "PickPlaceWorld", "Placed", "Plan", "ReachPhase", "Script", "Setpoints", "Unreachable",
    "belt_start", "carry_options", "check_joint_limits", "finger_openings", "grasp_as_settled", "grasp_height",
    "grasp_task", "grasp_wrist3_options", "grip_centre", "grip_width", "ik_path", "integrate", "landing_shift",
    "lay_on_belt", "lerp", "make_carry_plan", "make_plan", "object_in_grip", "pickable_downstream",
    "placement_outcome", "plan_is_clear", "propose_task", "ramp", "release_fingers", "rod_separations",
    "run_episode", "sample_pick_place_task", "servo_command", "shift_task", "site_pose", "step_durations",
    "time_law", "track", "transfer_turns", "wrist3_branches",
]
