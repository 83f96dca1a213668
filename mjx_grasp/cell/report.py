"""What a conveyor run reports: the summary a mine operator asks for, a timeline and a
throughput curve (PNG), and a video of the overhead and side views (MP4)."""

from __future__ import annotations

import contextlib
import pathlib
from collections import Counter
from typing import Any

import numpy as np

from mjx_grasp.cell import capacity
from mjx_grasp.cell.pick import Return
from mjx_grasp.evaluation import rate
from mjx_grasp.files import atomic_path
from mjx_grasp.observation import N_AGENTS
from mjx_grasp.pick_place.plan import PHASES

# the timeline's activities, from the pick and place's phases; "return" is the move home after a pick
ACTIVITY = {"reach": "reach", "align": "grasp", "descend": "grasp", "grip": "grasp", "lift": "transfer",
            "transfer": "transfer", "place": "place", "release": "place", "retreat": "place", "settle": "place"}
ACTIVITIES = ("reach", "grasp", "transfer", "place", "return")
ACTIVITY_COLOURS = {"reach": "#6baed6", "grasp": "#fd8d3c", "transfer": "#74c476", "place": "#9e9ac8",
                    "return": "#bdbdbd"}
INDUSTRIAL_PICKS_PER_MINUTE = 23  # heavy-object recycling pickers (about 1,400 picks an hour)


def _stats(values: list[float], scale: float = 1.0, digits: int = 1) -> dict[str, Any] | None:
    if not values:
        return None
    v = np.asarray(values, float) * scale
    return {"n": len(v), "mean": round(float(v.mean()), digits), "median": round(float(np.median(v)), digits),
            "p95": round(float(np.percentile(v, 95)), digits), "max": round(float(v.max()), digits)}


def pick_times(cell) -> dict[str, Any]:
    """Each successful pick's time from its start until its arms are free for the next (the way
    home included, or, for an arm that stays over its bin, ``CellConfig.chain_picks``, the
    release), less the wait at the meeting point for the object, which is reported apart;
    by one arm and two: the distribution, each phase's median (``home`` the way back, ``other``
    fence waits and what no phase holds), how many set off from over a bin and how many ended
    there (an idle arm's way home from there is not a pick's: ``returns_from_bin_s``)."""
    out: dict[str, Any] = {}
    for label, n_arms in (("single", 1), ("dual", 2)):
        picks = [p for p in cell.finished_jobs if len(p.arms) == n_arms and p.result is not None and p.result.success
                 and p.finished is not None]
        if not picks:
            out[label] = None
            continue
        totals, waits, phases = [], [], {name: [] for name in (*PHASES, "home", "other")}
        for p in picks:
            wait = p.result.meet_wait
            total = p.finished - p.started - wait
            spent = {name: p.result.phase_time.get(name, 0.0) for name in PHASES}
            spent["reach"] -= wait
            spent["home"] = p.return_time
            spent["other"] = total - sum(spent.values())
            for name, value in spent.items():
                phases[name].append(value)
            totals.append(total)
            waits.append(wait)
        t = np.asarray(totals)
        out[label] = {"n": len(picks), "median": round(float(np.median(t)), 2), "p90": round(float(np.percentile(t, 90)), 2),
                      "max": round(float(t.max()), 2), "meeting_wait_median": round(float(np.median(waits)), 2),
                      "met_again": int(sum(p.met_again > 0 for p in picks)),  # picks whose object came before the arms held
                      "from_bin": int(sum(p.from_bin for p in picks)), "ended_at_bin": int(sum(p.at_bin for p in picks)),
                      "phases_median": {k: round(float(np.median(v)), 2) for k, v in phases.items()
                                        if np.any(np.asarray(v) > 1e-9)}}
    return out


def activity_intervals(cell) -> dict[int, list[tuple[float, float, str]]]:
    """Per arm, (start, end, activity) of every pick, from each pick's own log."""
    out: dict[int, list[tuple[float, float, str]]] = {a: [] for a in range(N_AGENTS)}
    for pick in cell.finished_jobs + cell.homings + [p for p in {id(p): p for p in cell.jobs.values()}.values()]:
        log = pick.log
        t0 = pick.started
        for phase, t1 in zip(log.phase, log.time):
            act = ACTIVITY[PHASES[phase]]
            for a in pick.arms:
                seq = out[a]
                if seq and seq[-1][2] == act and abs(seq[-1][1] - t0) < 1e-6:
                    seq[-1] = (seq[-1][0], t1, act)
                else:
                    seq.append((t0, t1, act))
            t0 = t1
        if pick.finished is not None and pick.finished > t0:
            for a in pick.arms:
                out[a].append((t0, pick.finished, "return"))
    return out


def summarize(cell) -> dict[str, Any]:
    """The run's summary: removal rate overall and per kind, misses and why, throughput, arm
    utilisation, cycle times, the camera's localisation error and classification accuracy,
    collisions, and the wall time it took."""
    cfg, recs = cell.cfg, cell.records
    sim = float(cell.world.data.time)
    minutes = sim / 60.0
    removed = [r for r in recs if r.outcome == "removed"]
    per_kind = {}
    for kind in sorted({r.kind for r in recs}):
        rs = [r for r in recs if r.kind == kind]
        k = sum(r.outcome == "removed" for r in rs)
        per_kind[kind] = {"arrived": len(rs), "removed": k, **{x: y for x, y in rate(k, len(rs)).items()
                                                                if x in ("success_rate", "ci95")}}
    overall = rate(len(removed), len(recs))
    picks_by_arm = Counter(a for p in cell.finished_jobs if p.result is not None and p.result.success for a in p.arms)
    busy = {a: sum(e - s for s, e, _ in iv) for a, iv in activity_intervals(cell).items()}
    cycles = {"single": [], "dual": []}
    for p in cell.finished_jobs:
        if p.result is not None and p.result.success and p.result.cycle_time is not None:
            cycles["dual" if len(p.arms) == 2 else "single"].append(p.result.cycle_time)
    outcomes = Counter(p.result.outcome for p in cell.finished_jobs if p.result is not None)
    seen = [r for r in recs if r.detected_mode is not None]
    return {
        "belt_speed": cfg.belt_speed, "belt_reach": cell.seq.belt_reach, "placement": cfg.placement,
        "reach_hold_steps": cfg.reach_hold_steps, "rate_per_minute": cfg.rate,
        "arrival_minutes": cfg.minutes,
        "mix": dict(cfg.mix), "simulated_s": round(sim, 1),
        "objects": len(recs), "removed": len(removed),
        "removal_rate": overall["success_rate"], "ci95": overall["ci95"], "per_kind": per_kind,
        "missed": dict(Counter(r.reason for r in recs if r.outcome == "missed").most_common()),
        "picks": {"attempts": len(cell.finished_jobs), "outcomes": dict(outcomes.most_common())},
        "picks_per_minute": round(len(removed) / minutes, 2) if minutes else None,
        "picks_per_minute_per_arm": {f"arm{a + 1}": round(picks_by_arm.get(a, 0) / minutes, 2) for a in range(N_AGENTS)},
        "industrial_picks_per_minute": INDUSTRIAL_PICKS_PER_MINUTE,
        "arm_utilisation": {f"arm{a + 1}": round(busy[a] / sim, 3) if sim else None for a in range(N_AGENTS)},
        "cycle_time_s": {k: _stats(v, digits=2) for k, v in cycles.items()},
        "pick_time_s": pick_times(cell),
        # the ways home of arms left idle over their bin (no job to set off on from there)
        "returns_from_bin_s": _stats([p.finished - p.started for p in cell.homings
                                      if isinstance(p, Return) and p.finished is not None], digits=2),
        "localisation_error_mm": _stats([r.centre_error for r in seen], 1000.0),
        "height_error_mm": _stats([r.height_error for r in seen], 1000.0),
        "yaw_error_deg": _stats([r.yaw_error for r in seen if r.yaw_error is not None], 180.0 / np.pi),
        "classification": {
            "seen_whole": len(seen),
            "accuracy": round(sum(r.detected_mode == r.true_mode for r in seen) / len(seen), 4) if seen else None,
            "shape_accuracy": round(sum(r.detected_shape == r.true_shape for r in seen) / len(seen), 4) if seen else None,
            "confusion": dict(Counter(f"{r.true_mode}->{r.detected_mode}" for r in seen)),
        },
        "capacity": capacity_summary(cell, len(removed)),
        "arm_arm_contacts": len(cell.arm_contacts),
        "fence_wait_s": round(sum(p.wait_time for p in cell.finished_jobs), 2),
        "arms_out_of_service": {f"arm{a + 1}": why for a, why in cell.out_of_service.items()},  # at the end
        # each time an arm could not get home after a pick: when, why, and when a later try brought it back
        "out_of_service": [{"arm": a + 1, "from_s": round(t0, 2), "until_s": None if t1 is None else round(t1, 2),
                            "why": why} for a, t0, t1, why in cell.service_log],
        "out_of_service_s": {f"arm{a + 1}": round(sum((sim if t1 is None else t1) - t0
                                                      for b, t0, t1, _ in cell.service_log if b == a), 1)
                             for a in range(N_AGENTS)},
        "camera_frames": cell.camera.frames,
        "camera_frames_skipped": cell.frames_skipped,
        "wall_s": round(cell.wall_time, 1),
        "wall_s_per_simulated_minute": round(cell.wall_time / minutes, 1) if minutes else None,
    }


def capacity_summary(cell, removed: int) -> dict[str, Any]:
    """The most objects any dispatcher could have removed with the run's windows (each job's
    first) and the dispatcher's busy times (``capacity.best_schedule``), against what this one did."""
    bound = capacity.best_schedule({k: list(v.values()) for k, v in cell.windows.items()}, cell.cfg)
    n = len(cell.records)
    return {"objects_with_a_window": bound.jobs, "most_removable": bound.most,
            "most_removable_rate": round(bound.most / n, 4) if bound.most is not None and n else None,
            "removed_of_most": round(removed / bound.most, 4) if bound.most else None,
            # the dispatcher's busy times: predicted from each pick's planned motion where it
            # drops into a bin (``dispatch.free_at``), else these constants
            "busy_predicted": cell.cfg.predicted_busy and cell.cfg.placement == "chute",
            "busy_s": {"block": cell.cfg.block_busy_s, "rod": cell.cfg.rod_busy_s},
            "lead_s": {"block": round(cell.cfg.reach_lead, 3), "rod": round(cell.cfg.rod_reach_lead, 3)}}


def plot_timeline(cell, path: pathlib.Path, row_seconds: float = 150.0) -> pathlib.Path:
    """Per arm: what it did when (idle is blank), with each object's arrival and departure; one
    row of ``row_seconds`` simulated seconds under the other."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    from mjx_grasp.media import save_figure

    sim = float(cell.world.data.time)
    rows = max(1, int(np.ceil(sim / row_seconds)))
    fig, axes = plt.subplots(rows, 1, figsize=(14, 0.4 + 1.5 * rows), squeeze=False)
    intervals = activity_intervals(cell)
    for r, ax in enumerate(axes[:, 0]):
        t0, t1 = r * row_seconds, min(sim, (r + 1) * row_seconds)
        for a, iv in intervals.items():
            for s, e, act in iv:
                if e > t0 and s < t1:
                    ax.broken_barh([(s, e - s)], (N_AGENTS - a - 0.4, 0.8), color=ACTIVITY_COLOURS[act], lw=0)
        for rec in cell.records:
            if t0 <= rec.arrival < t1:
                ax.plot([rec.arrival], [0.1], marker="v", color="k", ms=4, ls="")
            if rec.left is not None and t0 <= rec.left < t1:
                removed = rec.outcome == "removed"
                ax.plot([rec.left], [0.1], marker="o" if removed else "x", color="#2ca02c" if removed else "#d62728",
                        ms=5, ls="")
        ax.set_yticks([2, 1, 0.1], ["arm 1", "arm 2", "objects"])
        ax.set_ylim(-0.3, 2.6)
        ax.set_xlim(t0, t0 + row_seconds)
    axes[-1, 0].set_xlabel("simulated time (s)")
    axes[0, 0].set_title(f"belt {cell.cfg.belt_speed} m/s, {cell.cfg.rate:g} objects/min: arrivals (v), "
                         "removed (o), missed (x)", loc="left")
    handles = [Patch(color=ACTIVITY_COLOURS[k], label=k) for k in ACTIVITIES]
    fig.legend(handles=handles, loc="upper right", ncol=len(ACTIVITIES), fontsize=8)
    fig.tight_layout()
    out = save_figure(fig, path)
    plt.close(fig)
    return out


def plot_throughput(cell, path: pathlib.Path) -> pathlib.Path:
    """Objects arrived and removed, cumulative, against simulated time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mjx_grasp.media import save_figure

    sim = float(cell.world.data.time)
    arrived = np.sort([r.arrival for r in cell.records])
    removed = np.sort([r.left for r in cell.records if r.outcome == "removed"])
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.step(np.r_[0, arrived, sim], np.r_[0, np.arange(1, len(arrived) + 1), len(arrived)], where="post", label="arrived")
    ax.step(np.r_[0, removed, sim], np.r_[0, np.arange(1, len(removed) + 1), len(removed)], where="post", label="removed")
    ax.set_xlabel("simulated time (s)")
    ax.set_ylabel("objects (cumulative)")
    ax.set_title(f"throughput: {len(removed)} of {len(arrived)} removed")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    out = save_figure(fig, path)
    plt.close(fig)
    return out


class CellVideo:
    """The overhead camera and the side view side by side, a frame every ``speedup / fps``
    simulated seconds (so the video runs ``speedup`` times faster than the cell), streamed to
    the encoder as they come and renamed into place on ``close`` (atomically)."""

    def __init__(self, path: pathlib.Path, fps: int = 10, height: int = 360, speedup: float = 4.0) -> None:
        self.path, self.fps, self.height, self.speedup = pathlib.Path(path), fps, height, speedup
        self.frames = 0
        self._next = 0.0
        self._renderers = None
        self._writer = None
        self._stack = contextlib.ExitStack()

    def __call__(self, model, data) -> None:
        import mujoco

        if data.time < self._next:
            return
        self._next += self.speedup / self.fps
        if self._renderers is None:
            from mjx_grasp.cell.camera import CAMERA
            from mjx_grasp.media import open_video_writer

            limit = model.vis.global_.offwidth, model.vis.global_.offheight
            h = min(self.height, limit[1]) // 8 * 8
            sizes = [(h, min(int(h * 3.2), limit[0]) // 8 * 8), (h, min(int(h * 4 / 3), limit[0]) // 8 * 8)]
            self._renderers = [mujoco.Renderer(model, hh, ww) for hh, ww in sizes]
            self._cams = [model.cam(CAMERA).id, "overview"]
            self._option = mujoco.MjvOption()
            self._option.geomgroup[:4] = 1  # the arms' collision shapes, as the pick and place's videos show them
            tmp = self._stack.enter_context(atomic_path(self.path))
            self._writer = open_video_writer(tmp, self.fps)
        images = []
        for r, c in zip(self._renderers, self._cams):
            r.update_scene(data, camera=c, scene_option=self._option)
            images.append(r.render())
        self._writer.append_data(np.concatenate(images, axis=1))
        self.frames += 1

    def close(self) -> pathlib.Path | None:
        """Finish the file; None if no frame was rendered."""
        from mjx_grasp.media import MediaError, _first_line

        for r in self._renderers or []:
            r.close()
        self._renderers = None
        if self._writer is None:
            return None
        try:
            self._writer.close()
        except Exception as e:  # noqa: BLE001 - a failed encoder is one problem to the user
            self._stack.__exit__(type(e), e, None)  # the partial file goes
            raise MediaError(f"could not write the video {self.path}: {_first_line(e)}") from None
        finally:
            self._writer = None
        self._stack.close()
        return self.path

    def discard(self) -> None:
        """Drop a video that will not be finished (the run failed): no partial file is left."""
        for r in self._renderers or []:
            r.close()
        self._renderers = None
        if self._writer is not None:
            try:
                self._writer.close()
            finally:
                self._writer = None
                self._stack.__exit__(RuntimeError, RuntimeError("discarded"), None)
