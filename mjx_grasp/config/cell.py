"""The conveyor cell: its camera, stream and dispatcher (the paper's section 5.2, SPEC 8)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from mjx_grasp.config.base import FOREIGN_KINDS, check


@dataclass(frozen=True)
class CameraConfig:
    """The cell's overhead camera (the paper's section 5.2: top centre of the cell, looking
    straight down). The image's width runs along the belt (y), its height across it (x)."""

    pos: tuple[float, float, float] = (0.65, 0.0, 1.8)  # m: above the belt's centre line, 2 m over its top
    fovy: float = 23.0  # deg across the belt: x from 0.24 to 1.06 m at the belt top
    width: int = 640  # pixels along the belt: y within +-1.32 m, about 4 mm a pixel
    height: int = 200
    fps: float = 5.0  # frames per simulated second
    depth_noise: float = 0.002  # m: sigma of each depth pixel's error (an industrial depth camera at 2 m)
    min_pixels: int = 40  # an object with fewer pixels in a frame is not seen in it
    top_percentile: float = 95.0  # the box's top: this percentile of its points' heights (robust to depth noise)
    occlusion_pixels: int = 2  # an object's pixels this close to an arm's pixels make the view incomplete

    def validate(self) -> None:
        check(0 < self.fovy < 120, f"camera.fovy must be in (0, 120) degrees, got {self.fovy}")
        check(self.width >= 16 and self.height >= 16, f"camera size must be >= 16 x 16, got {self.width} x {self.height}")
        check(self.fps > 0, f"camera.fps must be > 0, got {self.fps}")
        check(self.depth_noise >= 0, f"camera.depth_noise must be >= 0, got {self.depth_noise}")
        check(self.min_pixels >= 3, f"camera.min_pixels must be >= 3, got {self.min_pixels}")
        check(0 <= self.top_percentile <= 100, f"camera.top_percentile must be in [0, 100], got {self.top_percentile}")
        check(self.occlusion_pixels >= 0, f"camera.occlusion_pixels must be >= 0, got {self.occlusion_pixels}")


PLACEMENTS = ("table", "chute")


@dataclass(frozen=True)
class CellConfig:
    """Conveyor operation (the paper's section 5.2): a stream of foreign objects among coal on
    the running belt, the overhead camera, the two-arm dispatcher."""

    belt_speed: float = 0.1  # m/s
    rate: float = 4.0  # foreign objects per minute, arriving at random (a Poisson stream)
    minutes: float = 10.0  # simulated minutes of arrivals; the run then lets the last one pass
    mix: tuple[tuple[str, float], ...] = (("gangue", 1.0), ("wood", 1.0), ("long_wood", 1.0), ("rod", 1.0))
    feed_y: float = -1.2  # m: where objects come onto the belt, in the camera's view, upstream of the arms
    exit_y: float = 1.2  # m: an object past here has left the cell
    coal_per_metre: float = 3.0  # lumps per metre of belt
    coal_clearance: float = 0.1  # m: coal lies at least this far from a foreign object's footprint
    fence_wait: float = 3.0  # s an arm waits for the virtual fence before its pick is given up
    # steps the reach must hold the done radius before the approach starts (None: the policy's own
    # rule, the paper's 50); in operation a few steps show the arm has settled on its point
    reach_hold_steps: int | None = 5
    # s each step of that hold adds to a block's / a rod's lead (the leads below are for the
    # policy's own hold), so that with a shorter hold the arms meet the object with no wait at the
    # meeting point (measured: docs/conveyor_cell.md, "The dispatcher")
    held_step_s: tuple[float, float] = (0.02, 0.05)
    # s: an object that reaches its meeting points before the arms hold them is met again this
    # much belt travel further on, the arms holding still points again (None: they track its
    # moving points, the pick and place's rule) ...
    meet_again: float | None = 0.5
    # ... where the belt carries it no farther than this (m) in that time: on a faster belt the
    # arms could not settle on points that far on before it comes, and track it
    meet_again_reach: float = 0.05
    # m: arms this near their points when the object reaches the meeting points start the approach
    # from there, planned from the reached pose (None: the reach's done radius, the pick and place's)
    arrival_radius: float | None = 0.03
    # the dispatcher's estimates (s), from the measured cycles (docs/conveyor_cell.md)
    # s an arm is taken by a block's / a rod's pick, from its start until it is home again
    block_busy: float = 11.0
    rod_busy: float = 13.0
    reach_lead: float = 4.0  # s from a block's pick start to its grip (the reach, then the approach)
    # s from a rod's pick start to its grip: both arms' reach and hold, then the align, descent
    # and grip; a rod's window is the band of belt where its whole sequence exists, so the grip must fall in it
    rod_reach_lead: float = 5.5
    # where objects go: "table", the placement area behind the arms (the paper's), or "chute": a
    # bin beside the belt for each arm, a quarter turn from its pick area, for blocks, and a
    # trough between the platform and the belt for slender objects, which both arms reach by a
    # short move towards their bases (no crossing of the bases' line)
    placement: str = "chute"
    chute_centres: tuple[tuple[float, float], ...] = ((0.15, -0.97), (0.15, 0.97))  # m, x y of arm 1's and arm 2's
    chute_inner: tuple[float, float] = (0.34, 0.3)  # m inside the walls, x and y (the longest block, wood, is 0.18 m)
    # m: the chutes' and the trough's floors below the belt top; their rims are at the belt top's
    # level, so nothing of them stands in an arm's way or in that of an object riding the belt
    chute_depth: float = 0.1
    drop_height: float = 0.06  # m: an object is let go with its bottom this far above its bin's rim (the belt top)
    # m above the grasp: the lifts a carry into a bin tries first (the low one carries the object
    # at its drop height, the next clears the platform's end), before the pick and place's lifts
    drop_lifts: tuple[float, ...] = (0.06, 0.16)
    chute_rest_wait: float = 1.0  # s after a drop, at most, until the object rests in its bin (then it is judged)
    # s: block_busy and rod_busy with the chutes and the trough where the busy times are not
    # predicted (``predicted_busy``): the 90th percentiles of version 0.7's picks at 4 a minute
    # (docs/conveyor_cell.md, "Measured: the cell at pace (version 0.7)")
    chute_block_busy: float = 6.0
    chute_rod_busy: float = 7.0
    # the dispatcher's busy times from each pick's planned motion where it drops its object into a
    # bin (``dispatch.free_at``: its grip, then the planned carry and the joint move home); False,
    # or a placement on the table: the constants above
    predicted_busy: bool = True
    # after dropping a block into its bin the arm sets off on its next job from over the bin, with
    # no way home between, where the dispatcher starts one within a dispatch period; else it goes
    # home (the reach's start) to wait. The way there is a joint move to the pose the policy's
    # reach from home ends in (``pick.CellPick._transit``). Only with predicted busy times
    chain_picks: bool = True
    belt_clear: float = 1.0  # s after a block's grip until its arm has lifted it clear of the belt (the lift: 0.8 s)
    # the approach turns the fingers to the grasp yaw on the way down (``plan.make_plan``), not
    # by a joint move at the pre-grasp point first (the pick and place's, the paper's)
    turn_descending: bool = True
    # the reach's steps stream into each other: each command of the policy takes over from the
    # last at speed (``servo.Streamed``), where the pick and place's reach stops at every step
    stream_reach: bool = True
    # s a streamed reach takes off a block's / a rod's lead: with the 5-step hold and the
    # unstreamed leads its arms waited 0.9-1.4 s at the meeting point; these leave 0.3-0.5 s of
    # that as a margin (measured: docs/conveyor_cell.md, "The dispatcher")
    streamed_reach_s: tuple[float, float] = (0.8, 0.75)
    # the fingers close on the way down to a finger gap about the detected box, so the grip
    # closes only that gap (the pick and place's descend fully open)
    pre_close: bool = True
    # a carry into a bin lifts and swings as one move (``plan._carry``'s blend), else it lifts,
    # stops, and swings, as the pick and place's carry does ...
    blend_carry: bool = True
    # ... on a belt no faster than this (m/s): at 0.3 m/s blended carries let 2 of 30 objects slip
    # out of the fingers in the swing, carries lifted first none (docs/conveyor_cell.md, "The picks")
    blend_belt_speed: float = 0.1
    plan_jobs: int = 5  # the most urgent waiting jobs whose orders the dispatcher tries (5! = 120 schedules)
    # the loop
    dispatch_period: float = 0.1  # s between the dispatcher's decisions
    retire_period: float = 0.1  # s between checks for objects that left the belt
    contact_check: int = 5  # physics steps between arm-arm contact checks
    fell_below: float = 0.05  # m below the belt top: an object this low has fallen off
    home_retry: float = 1.0  # s between tries to bring home an arm that could not get there after a pick
    # pick windows and the clash rule
    window_step: float = 0.01  # m of belt between the positions a window is judged at
    rod_band_step: float = 0.05  # m of belt between the positions a rod's carry is tried at
    # m: two blocks clash when their arms, posed at the blocks' pre-grasp or grasp points, come
    # this close (the fence's margin and room for the align's wrist turn)
    clash_clearance: float = 0.06
    clash_step: float = 0.1  # m of belt between the common positions two blocks are judged at
    capacity_states: int = 200_000  # the capacity search's budget of states: beyond it the bound is None
    # a pick's fence and its way home
    wait_step: float = 0.02  # s: an arm waiting for the fence asks it again this often
    return_raise: float = 0.1  # m the TCP rises before the joint move home, if it is below return_safe_height
    return_safe_height: float = 0.15  # m above the belt top
    return_steps: int = 20  # waypoints of each stretch of the way home, at least
    # ... and at most this far apart (rad, the largest joint's move): the fence and the sweep judge
    # the waypoints, and an arm's links 1 m out move 2 cm between two (the fence's margin is 3 cm)
    return_step_rad: float = 0.02
    shortcut_stride: int = 5  # waypoints of a rod's transfer, backwards, between the places a straight way home is tried from
    # the feeder and the coal
    feed_tries: int = 20  # poses drawn for an arrival before it waits for the belt to clear
    feed_wait: float = 0.5  # s an arrival waits each time no pose was clear
    coal_meshes: int = 12  # distinct lump meshes, reused along the belt
    edge_margin: float = 0.01  # m: a footprint stays this far inside the belt's edges
    camera: CameraConfig = CameraConfig()

    @property
    def block_busy_s(self) -> float:
        """The dispatcher's estimate of a block's pick, start to home, for this placement."""
        return self.chute_block_busy if self.placement == "chute" else self.block_busy

    def with_busy(self, block: float, rod: float) -> CellConfig:
        """This config with the dispatcher's busy estimates of its placement set to ``block`` / ``rod`` s
        (constants: not predicted from the planned motion)."""
        if self.placement == "chute":
            return dataclasses.replace(self, chute_block_busy=block, chute_rod_busy=rod, predicted_busy=False)
        return dataclasses.replace(self, block_busy=block, rod_busy=rod, predicted_busy=False)

    @property
    def blends(self) -> bool:
        """Whether carries into the bins are blended on this belt (``blend_carry``, ``blend_belt_speed``)."""
        return self.blend_carry and self.belt_speed <= self.blend_belt_speed + 1e-9

    @property
    def late_meeting_s(self) -> float | None:
        """s after which a late object is met again (``meet_again``), or None where the arms
        track it instead (off, or the belt too fast for ``meet_again_reach``)."""
        if self.meet_again is None or self.belt_speed * self.meet_again > self.meet_again_reach + 1e-9:
            return None
        return self.meet_again

    @property
    def rod_busy_s(self) -> float:
        """The dispatcher's estimate of a two-arm pick, start to home, for this placement."""
        return self.chute_rod_busy if self.placement == "chute" else self.rod_busy

    def validate(self) -> None:
        check(self.belt_speed > 0, f"cell.belt_speed must be > 0 m/s, got {self.belt_speed}")
        check(self.rate > 0, f"cell.rate must be > 0 objects per minute, got {self.rate}")
        check(self.minutes > 0, f"cell.minutes must be > 0, got {self.minutes}")
        check(len(self.mix) > 0, "cell.mix must name at least one kind")
        kinds = [k for k, _ in self.mix]
        check(len(set(kinds)) == len(kinds), f"cell.mix names a kind twice: {kinds}")
        for kind, weight in self.mix:
            check(kind in FOREIGN_KINDS, f"cell.mix: unknown kind {kind!r}; choose from {FOREIGN_KINDS}")
            check(weight >= 0, f"cell.mix: the weight of {kind} must be >= 0, got {weight}")
        check(sum(w for _, w in self.mix) > 0, "cell.mix: the weights must not all be 0")
        check(self.feed_y < self.exit_y, f"cell.feed_y ({self.feed_y}) must lie upstream of cell.exit_y ({self.exit_y})")
        check(self.coal_per_metre >= 0, f"cell.coal_per_metre must be >= 0, got {self.coal_per_metre}")
        for name in ("blend_belt_speed", "coal_clearance", "fence_wait", "block_busy", "rod_busy", "reach_lead",
                     "rod_reach_lead", "belt_clear", "fell_below", "clash_clearance", "return_raise", "return_safe_height",
                     "edge_margin"):
            check(getattr(self, name) >= 0, f"cell.{name} must be >= 0, got {getattr(self, name)}")
        for name in ("dispatch_period", "retire_period", "home_retry", "window_step", "rod_band_step", "clash_step",
                     "wait_step", "return_step_rad", "feed_wait"):
            check(getattr(self, name) > 0, f"cell.{name} must be > 0, got {getattr(self, name)}")
        for name in ("contact_check", "capacity_states", "return_steps", "shortcut_stride", "feed_tries", "coal_meshes"):
            check(getattr(self, name) >= 1, f"cell.{name} must be >= 1, got {getattr(self, name)}")
        check(self.placement in PLACEMENTS, f"cell.placement must be one of {PLACEMENTS}, got {self.placement!r}")
        check(len(self.chute_centres) == 2 and all(len(c) == 2 for c in self.chute_centres),
              f"cell.chute_centres must give x, y for each of the two arms, got {self.chute_centres}")
        check(len(self.chute_inner) == 2 and min(self.chute_inner) > 0,
              f"cell.chute_inner must be two sizes > 0 m, got {self.chute_inner}")
        for name in ("chute_depth", "drop_height", "chute_rest_wait", "chute_block_busy", "chute_rod_busy"):
            check(getattr(self, name) > 0, f"cell.{name} must be > 0, got {getattr(self, name)}")
        for name in ("held_step_s", "streamed_reach_s"):
            value = getattr(self, name)
            check(len(value) == 2 and min(value) >= 0, f"cell.{name} must be two seconds >= 0 (block, rod), got {value}")
        check(len(self.drop_lifts) >= 1 and min(self.drop_lifts) >= self.drop_height,
              f"cell.drop_lifts must be heights >= drop_height ({self.drop_height} m), got {self.drop_lifts}")
        check(self.meet_again is None or self.meet_again > 0,
              f"cell.meet_again must be > 0 s (or None), got {self.meet_again}")
        check(self.meet_again_reach > 0, f"cell.meet_again_reach must be > 0 m, got {self.meet_again_reach}")
        check(self.arrival_radius is None or self.arrival_radius > 0,
              f"cell.arrival_radius must be > 0 m (or None), got {self.arrival_radius}")
        check(self.reach_hold_steps is None or self.reach_hold_steps >= 1,
              f"cell.reach_hold_steps must be >= 1 (or None), got {self.reach_hold_steps}")
        check(1 <= self.plan_jobs <= 8, f"cell.plan_jobs must be in [1, 8] (it tries plan_jobs! orders), got {self.plan_jobs}")
        self.camera.validate()

