"""Pictures of what happened: PNG plots with matplotlib, MP4 videos with MuJoCo's renderer.

Rendering needs an OpenGL context without a screen: ``MUJOCO_GL=egl`` (Mesa's software EGL on
a CPU machine: Debian packages ``libegl1 libgl1-mesa-dri``) or ``MUJOCO_GL=osmesa``.
``eval.py`` sets ``egl`` unless the variable is already set.
"""

from __future__ import annotations

import csv
import math
import pathlib
from typing import Any

import numpy as np

from mjx_grasp.files import atomic_path

PHASE_COLOURS = ("#dddddd", "#c6dbef", "#9ecae1", "#fdd0a2", "#c7e9c0", "#a1d99b", "#fcbba1", "#fee391",
                 "#e5f5e0", "#f2f2f2")


def plot_episode(log: dict[str, np.ndarray], phases: tuple[str, ...], title: str, out_dir: pathlib.Path,
                 stem: str, arms: tuple[int, ...] = (0, 1)) -> list[pathlib.Path]:
    """Joint angles over the control steps (phases shaded) and the TCP paths, one panel per arm
    (the paper's Fig. 9-10). Returns the PNGs written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = pathlib.Path(out_dir)
    steps = np.arange(len(log["phase"]))
    written = []

    fig, axes = plt.subplots(len(arms), 1, figsize=(10, 3.2 * len(arms)), sharex=True, squeeze=False)
    for ax, a in zip(axes[:, 0], arms):
        _shade_phases(ax, log["phase"], phases)
        for j in range(6):
            ax.plot(steps, log["q"][:, a, j], label=f"r{j}")
        ax.set_ylabel(f"arm {a + 1} joint angle (rad)")
        ax.legend(loc="upper right", ncol=6, fontsize=8)
    axes[-1, 0].set_xlabel("control step")
    fig.suptitle(f"{title}: joint angles")
    fig.tight_layout()
    written.append(save_figure(fig, out_dir / f"{stem}_joints.png"))
    plt.close(fig)

    fig = plt.figure(figsize=(6 * len(arms), 5))
    for i, a in enumerate(arms):
        ax = fig.add_subplot(1, len(arms), i + 1, projection="3d")
        tcp = log["tcp"][:, a]
        for p, name in enumerate(phases):
            sel = log["phase"] == p
            if sel.any():
                ax.plot(tcp[sel, 0], tcp[sel, 1], tcp[sel, 2], ".", ms=2, label=name, color=f"C{p % 10}")
        if "object_pos" in log:
            obj = log["object_pos"]
            ax.plot(obj[:, 0], obj[:, 1], obj[:, 2], "k-", lw=0.6, label="object")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
        ax.set_title(f"arm {a + 1} TCP")
        if i == 0:
            ax.legend(fontsize=7, loc="upper left")
    fig.suptitle(f"{title}: TCP paths")
    fig.tight_layout()
    written.append(save_figure(fig, out_dir / f"{stem}_tcp.png"))
    plt.close(fig)
    return written


def _shade_phases(ax: Any, phase: np.ndarray, names: tuple[str, ...]) -> None:
    if len(phase) == 0:
        return
    edges = np.flatnonzero(np.diff(phase)) + 1
    starts = np.r_[0, edges]
    ends = np.r_[edges, len(phase)]
    for s, e in zip(starts, ends):
        p = int(phase[s])
        ax.axvspan(s, e, color=PHASE_COLOURS[p % len(PHASE_COLOURS)], alpha=0.6, lw=0)
        ax.text((s + e) / 2, 1.0, names[p], transform=ax.get_xaxis_transform(), ha="center", va="bottom", fontsize=7)


def save_figure(fig: Any, path: pathlib.Path) -> pathlib.Path:
    """Write a matplotlib figure as PNG atomically (a temporary file, then a rename)."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    return path


class MediaError(RuntimeError):
    """A video cannot be rendered or encoded; the message is one line."""


def _first_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return text[0] if text else type(e).__name__


def check_video_output(width: int, height: int) -> None:
    """Fail now, not after the episodes, if a video of this size cannot be made here: an
    OpenGL context for MuJoCo's renderer, a frame of this size, and ffmpeg for the encoder."""
    from mjx_grasp import scene as scene_lib

    try:
        import imageio_ffmpeg

        imageio_ffmpeg.get_ffmpeg_exe()
    except Exception as e:  # noqa: BLE001 - any failure means no encoder
        raise MediaError(f"no video encoder: {_first_line(e)} (pip install imageio-ffmpeg)") from None
    model = scene_lib.load_model()
    limit = (model.vis.global_.offwidth, model.vis.global_.offheight)
    if width > limit[0] or height > limit[1]:
        raise MediaError(f"--video-size {width} {height} exceeds the scene's offscreen buffer {limit[0]} x {limit[1]}")
    check_rendering("a video", model, width, height)


def check_rendering(what: str, model: Any = None, width: int = 16, height: int = 16) -> None:
    """Fail now if MuJoCo's offscreen renderer cannot make a frame here (``what`` names who needs it)."""
    import mujoco

    from mjx_grasp import scene as scene_lib

    try:
        mujoco.Renderer(model if model is not None else scene_lib.load_model(), height, width).close()
    except Exception as e:  # noqa: BLE001 - any failure here means no rendering
        raise MediaError(f"cannot render {what} here: {_first_line(e)} (README, 'Videos': MUJOCO_GL=egl needs "
                         "libegl1 and libgl1-mesa-dri)") from None


def open_video_writer(path: pathlib.Path, fps: int) -> Any:
    """The MP4 encoder every video of the project uses (H.264, even frame sides)."""
    import imageio.v2 as imageio

    return imageio.get_writer(path, fps=fps, codec="libx264", quality=7, macro_block_size=8, ffmpeg_log_level="error")


class VideoRecorder:
    """Collects frames from a ``frame_callback(model, data)`` and writes an MP4 on ``close``
    (atomically: a temporary file, then a rename). A frame is rendered once simulated time has
    reached the next ``1 / fps`` mark, so the video plays in real time (a software renderer
    spends ~50 ms a frame: rendering every control step cost most of a short run's time)."""

    def __init__(self, path: str | pathlib.Path, width: int = 640, height: int = 480, fps: int = 25,
                 camera: str = "overview") -> None:
        self.path = pathlib.Path(path)
        self.width, self.height, self.fps, self.camera = width, height, fps, camera
        self.frames: list[np.ndarray] = []
        self._renderer = None
        self._model = None
        self._next = -math.inf  # simulated time of the next frame

    def __call__(self, model: Any, data: Any) -> None:
        import mujoco

        if data.time < self._next:
            return
        self._next = (math.floor(data.time * self.fps + 1e-9) + 1) / self.fps
        if self._renderer is None or self._model is not model:
            if self._renderer is not None:
                self._renderer.close()
            self._renderer = mujoco.Renderer(model, self.height, self.width)
            self._model = model
            # the arms' links and fingers are their collision capsules and boxes, kept in geom
            # group 3 (hidden by default) so the visual-only cylinders stay apart
            self._option = mujoco.MjvOption()
            self._option.geomgroup[:4] = 1
        self._renderer.update_scene(data, camera=self.camera, scene_option=self._option)
        self.frames.append(self._renderer.render().copy())

    def close(self) -> pathlib.Path | None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if not self.frames:
            return None

        try:
            with atomic_path(self.path) as tmp, open_video_writer(tmp, self.fps) as w:
                for frame in self.frames:
                    w.append_data(frame)
        except Exception as e:  # noqa: BLE001 - a failed encoder is one problem to the user
            raise MediaError(f"could not write the video {self.path}: {_first_line(e)}") from None
        finally:
            self.frames = []
        return self.path


def plot_learning_curve(metrics_csv: pathlib.Path, out: pathlib.Path) -> pathlib.Path | None:
    """A run's learning curve: evaluation success per mode and per-arm training return."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(metrics_csv, newline="") as f:
        rows = list(csv.DictReader(f))
    ev = [r for r in rows if r["eval_single_success"] != ""]
    if not ev:
        return None
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    x = [int(r["env_steps"]) for r in ev]
    a1.plot(x, [100 * float(r["eval_single_success"]) for r in ev], marker="o", label="single arm")
    a1.plot(x, [100 * float(r["eval_dual_success"]) for r in ev], marker="s", label="dual arm")
    a1.set(xlabel="env steps", ylabel="evaluation success (%)", ylim=(-2, 102), title="Reaching success")
    a1.legend()
    xs = [int(r["env_steps"]) for r in rows if float(r["episodes"]) > 0]
    for arm in ("return_arm1", "return_arm2"):
        a2.plot(xs, [float(r[arm]) for r in rows if float(r["episodes"]) > 0], lw=0.8, label=arm.replace("_", " "))
    a2.set(xlabel="env steps", ylabel="episode return (training)", title="Reward per arm")
    a2.legend()
    from matplotlib.ticker import EngFormatter

    for ax in (a1, a2):  # 100k, 1.2M: long step counts would run into each other
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))
    fig.tight_layout()
    save_figure(fig, out)
    plt.close(fig)
    return out


# ------------------------------------------------------------- the suites' plots -----
def _read_returns(run_dir: str) -> dict[str, np.ndarray]:
    """Env steps and per-arm mean episode return of the iterations in which episodes ended
    (the others log no return)."""
    with open(pathlib.Path(run_dir) / "metrics.csv") as f:
        rows = [r for r in csv.DictReader(f) if r["episodes"] not in ("", None) and float(r["episodes"]) > 0]
    return {k: np.array([float(r[k]) for r in rows]) for k in ("env_steps", "return_arm1", "return_arm2")}


def _smooth(y: np.ndarray, k: int = 5) -> np.ndarray:
    """Trailing mean over the last ``k`` points."""
    c = np.cumsum(np.r_[0.0, y])
    n = np.minimum(np.arange(1, len(y) + 1), k)
    return (c[1:] - c[np.arange(1, len(y) + 1) - n]) / n


def plot_reward_curves(runs: list[dict], path: pathlib.Path) -> pathlib.Path:
    """Mean episode return per arm against env steps, mean over seeds with a min-max band
    (the paper's Fig. 5 / 11). Each seed's curve is smoothed and put on a common grid of env
    steps, since episodes end at different iterations in different runs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2), sharey=True)
    names = list(dict.fromkeys(r["variant"] for r in runs))
    for c, name in enumerate(names):
        curves = [m for m in (_read_returns(r["run_dir"]) for r in runs if r["variant"] == name) if len(m["env_steps"])]
        if not curves:
            continue
        grid = np.linspace(max(m["env_steps"][0] for m in curves), min(m["env_steps"][-1] for m in curves), 200)
        for ax, arm in zip(axes, ("return_arm1", "return_arm2")):
            ys = np.stack([np.interp(grid, m["env_steps"], _smooth(m[arm])) for m in curves])
            ax.plot(grid, ys.mean(0), color=f"C{c}", label=f"{name} ({len(curves)} seeds)")
            if len(curves) > 1:
                ax.fill_between(grid, ys.min(0), ys.max(0), color=f"C{c}", alpha=0.2, lw=0)
    for ax, title in zip(axes, ("arm 1", "arm 2")):
        ax.set_title(f"{title}: mean episode return")
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("return")
    axes[0].legend()
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
    return path


def plot_success_steps(agg: dict, path: pathlib.Path) -> pathlib.Path:
    """Test success and completion steps per variant and mode, with 95 % intervals over seeds
    (the paper's Fig. 6 / 7)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(agg["variants"])
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    width = 0.38
    for ax, metric, label in ((axes[0], "success_pct", "test success (%)"), (axes[1], "steps", "completion steps")):
        for j, mode in enumerate(("single", "dual")):
            means, errs = [], [[], []]
            for name in names:
                s = agg["variants"][name][f"{mode}_{metric}"]
                m = s["mean"] if s["mean"] is not None else np.nan
                means.append(m)
                lo, hi = (s["ci95"] if s["ci95"] else (m, m))
                errs[0].append(max(0.0, m - lo) if np.isfinite(m) else 0)
                errs[1].append(max(0.0, hi - m) if np.isfinite(m) else 0)
            pos = np.arange(len(names)) + (j - 0.5) * width
            ax.bar(pos, means, width, yerr=errs, capsize=3, label=f"{mode}-arm", color=f"C{j}")
        ax.set_xticks(np.arange(len(names)), names)
        ax.set_ylabel(label)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend()
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
    return path
