"""The physics-step tap both FEM robots offer recordings
(:class:`~softproxy_bench.simulation.Simulation`'s optional ``tap_physics_steps``)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from softproxy_bench.simulation import override_attribute

__all__ = ["tap_substeps"]


def tap_substeps(robot: Any, fire: Callable[[float], None]) -> Callable[[], None]:
    """Call ``fire(t)`` after every physics step of ``robot`` (a :class:`CableRobot` or
    :class:`PneumaticRobot`): its ``step(n)`` and ``step_inverse`` run ``_substep`` once
    per physics step, which advances the clock to ``t`` (s). Returns the untap."""
    substep = robot._substep

    def tapped(*args: Any, **kwargs: Any) -> None:
        substep(*args, **kwargs)
        fire(robot.time)

    return override_attribute(robot, "_substep", tapped)
