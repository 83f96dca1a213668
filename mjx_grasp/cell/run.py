"""One conveyor run end to end (``eval.py conveyor``): the cell (``cell.Cell``) run with a
progress bar, then its summary (``report.summarize``), its plots and its video written."""

from __future__ import annotations

from mjx_grasp.cell.cell import Cell
from mjx_grasp.config import CellConfig, EnvConfig, SequenceConfig


def run_conveyor(policy, cfg: CellConfig, seed: int, env: EnvConfig, seq: SequenceConfig = SequenceConfig(),
                 noise: float = 0.0, reach: str = "policy", plots_dir=None, video=None, on_object=None,
                 progress: bool = False) -> tuple[dict, list[str]]:
    """One conveyor run, end to end: the summary (``report.summarize``) and the files written
    (``--plots``: timeline and throughput PNGs; ``video``: a ``report.CellVideo``, closed here).
    ``on_object(line)`` gets each object's line once the run is over, in arrival order."""
    from mjx_grasp.cell import report
    from mjx_grasp.media import MediaError

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=0, desc="conveyor", unit="sim s", bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} sim s [{elapsed}]")

    def tick(t: float, horizon: float) -> None:
        bar.total = round(horizon)
        bar.n = round(t)
        bar.refresh()

    cell = Cell(policy, cfg, seed, env, seq, noise=noise, reach=reach, frame_callback=video,
                progress=tick if bar is not None else None)
    try:
        records = cell.run()
    except BaseException:
        if video is not None:
            video.discard()
        raise
    finally:
        if bar is not None:
            bar.close()
    if on_object is not None:
        for rec in records:
            on_object(rec.line())
    summary = {**report.summarize(cell), "seed": seed, "reach": reach, "noise": noise}
    written = []
    try:  # the results are in hand before any file is written: a failed write loses none of them
        if video is not None:
            path = video.close()
            if path is not None:
                written.append(str(path))
        if plots_dir is not None:
            written.append(str(report.plot_timeline(cell, plots_dir / "conveyor_timeline.png")))
            written.append(str(report.plot_throughput(cell, plots_dir / "conveyor_throughput.png")))
    except (OSError, MediaError) as e:
        from mjx_grasp.cli import write_error

        message = write_error(e) if isinstance(e, OSError) else str(e)
        raise OutputError(message, {**summary, "written": written}) from None
    return summary, written


class OutputError(Exception):
    """A file of the run could not be written; ``summary`` holds the run's results all the same."""

    def __init__(self, message: str, summary: dict) -> None:
        super().__init__(message)
        self.summary = summary
