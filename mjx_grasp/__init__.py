"""mjx-grasp: cooperative dual-arm grasping on a mine conveyor with MuJoCo, MJX and JAX.

Importing the package imports nothing heavy: ``mjx_grasp.policy`` runs exported policies with
numpy alone, in processes where JAX is not installed.
"""

__version__ = "0.10.0"
