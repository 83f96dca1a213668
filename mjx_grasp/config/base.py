"""What every config module shares: the error type, the range check, and the names of
the choices a config field may take."""

from __future__ import annotations

COMPLETION_RULES = ("hold", "count")
SERVO_CYCLE = 0.006  # s: the controller's shortest joint move (3 physics steps of the pick and place)
EVAL_ACTORS = ("online", "target")
BELT_REACHES = ("intercept", "track")  # how the pick and place's reach meets an object on a moving belt
FOREIGN_KINDS = ("gangue", "wood", "long_wood", "rod")  # what the cell picks off the belt
ROBUSTNESS_NOISES = (0.01, 0.05, 0.1)  # the action-noise sigmas of the paper's Table 3


class ConfigError(ValueError):
    """A configuration value out of range; the message names the field."""


def check(cond: bool, msg: str) -> None:
    if not cond:
        raise ConfigError(msg)

