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
    written = []
    if video is not None:
        path = video.close()
        if path is not None:
            written.append(str(path))
    if plots_dir is not None:
        written.append(str(report.plot_timeline(cell, plots_dir / "conveyor_timeline.png")))
        written.append(str(report.plot_throughput(cell, plots_dir / "conveyor_throughput.png")))
    if on_object is not None:
        for rec in records:
            on_object(rec.line())
    return {**report.summarize(cell), "seed": seed, "reach": reach, "noise": noise}, written
