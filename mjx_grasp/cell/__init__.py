"""Conveyor operation (the paper's section 5.2): a stream of foreign objects on the running
belt, an overhead camera that finds them, a dispatcher that gives each to one arm or both, and
the replay's picks driven concurrently in one MuJoCo world (``eval.py conveyor``).

  stream    Poisson arrivals of the four kinds among coal lumps             ``stream``
  camera    depth and segmentation, back-projected to boxes and classes     ``camera``
  dispatch  pick windows, earliest deadline first, rods reserve both arms   ``dispatch``
  world     the long driven belt, the camera, the stream's bodies           ``world``
  pick      the replay's episode as one concurrent pick                     ``pick``
  run       the loop and its records; ``report``: summary, plots, video
"""

from mjx_grasp.cell.run import Cell, ObjectRecord, run_conveyor

__all__ = ["Cell", "ObjectRecord", "run_conveyor"]
