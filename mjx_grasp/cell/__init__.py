"""Conveyor operation (the paper's section 5.2): a stream of foreign objects on the running
belt, an overhead camera that finds them, a dispatcher that gives each to one arm or both, and
the pick and place's picks driven concurrently in one MuJoCo world (``eval.py conveyor``).

  stream      Poisson arrivals of the four kinds among coal lumps
  camera      depth and segmentation, back-projected to boxes and classes
  perception  what the detections become: tracks, the first view scored, the box to plan from
  windows     pick windows and candidates per arm option, the clash rule between two blocks
  dispatch    which job starts when: earliest deadline first, rods reserve both arms
  cell_world  the long driven belt, the camera, the stream's bodies
  pick        the pick and place's episode as one concurrent pick (``CellPick``, ``Homing``, ``Return``)
  records     what happened to each object and each of its picks
  cell        ``Cell``: the loop that runs all of the above, physics step by physics step
  run         ``run_conveyor``: one run end to end, with its summary, plots and video
  report      the summary, the timeline and throughput plots, the video
  capacity    the most objects any dispatcher could remove, for a run's windows
  sweep       removal rate against arrival rate (``eval.py conveyor-sweep``)
"""

from mjx_grasp.cell.cell import Cell
from mjx_grasp.cell.records import Attempt, ObjectRecord
from mjx_grasp.cell.run import run_conveyor

__all__ = ["Attempt", "Cell", "ObjectRecord", "run_conveyor"]
