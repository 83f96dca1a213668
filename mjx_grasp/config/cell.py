"""The conveyor cell: its camera, stream and dispatcher (the paper's section 5.2, SPEC 8)."""

from __future__ import annotations

from dataclasses import dataclass

from mjx_grasp.config.base import check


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

    def validate(self) -> None:
        check(0 < self.fovy < 120, f"camera.fovy must be in (0, 120) degrees, got {self.fovy}")
        check(self.width >= 16 and self.height >= 16, f"camera size must be >= 16 x 16, got {self.width} x {self.height}")
        check(self.fps > 0, f"camera.fps must be > 0, got {self.fps}")
        check(self.depth_noise >= 0, f"camera.depth_noise must be >= 0, got {self.depth_noise}")
        check(self.min_pixels >= 3, f"camera.min_pixels must be >= 3, got {self.min_pixels}")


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
    # the dispatcher's estimates (s), from the replay's measured cycles (docs/conveyor.md)
    # s an arm is taken by a pick, from its start until it is home again (the cell, 0.1 m/s,
    # 4 a minute, seed 6262, session 14: blocks median 9.9 s, 90 % within 12.5 s; rods 12.8 s,
    # 13.5 s, since their way home leaves the carry's path as soon as it can)
    block_busy: float = 11.0
    rod_busy: float = 13.0
    reach_lead: float = 4.0  # s from a block's pick start to its grip (replay: reach 2.8, approach 0.95)
    # s from a rod's pick start to its grip: both arms' reach and hold, then the align, descent
    # and grip (replay, 0.1 m/s, seed 2027: 4.0 + 1.4 s); a rod's window is the band of belt where
    # its whole sequence exists, so the grip must fall in it
    rod_reach_lead: float = 5.5
    camera: CameraConfig = CameraConfig()

    def validate(self) -> None:
        from mjx_grasp.objects import FOREIGN_KINDS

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
        for name in ("coal_clearance", "fence_wait", "block_busy", "rod_busy", "reach_lead", "rod_reach_lead"):
            check(getattr(self, name) >= 0, f"cell.{name} must be >= 0, got {getattr(self, name)}")
        self.camera.validate()

