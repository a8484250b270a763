"""The FEM backend plugin: one entry point for every body the FEM core can mesh."""

from __future__ import annotations

from typing import Any

from softproxy_bench.design import RobotDesign, Scene

from .cable_robot import CableRobot
from .pneumatic_robot import PneumaticRobot

__all__ = ["FEMBackend"]

# Which FEM model builds which design, in order of preference, and the body it takes
# (each model's ``supports`` decides; the words are for the error).
_MODELS = (
    (CableRobot, "a TaperedCylinderBody (cables)"),
    (PneumaticRobot, "a floating SlabBody (cavities)"),
)


class FEMBackend:
    """Builds the faithful FEM model of a design: :class:`.cable_robot.CableRobot` for a
    cable-driven tapered cylinder (the Trunk), :class:`.pneumatic_robot.PneumaticRobot` for a
    floating slab body with cavities (the Multigait). Keywords go to that model's constructor
    (``resolution``, ``solver``, ``rayleigh``, …; see each one's docstring)."""

    fidelity = "fem"

    @staticmethod
    def supports(design: RobotDesign) -> bool:
        """Whether one of the FEM models meshes the design's body."""
        return any(model.supports(design) for model, _ in _MODELS)

    @staticmethod
    def supports_inverse(design: RobotDesign) -> bool:
        """Whether the design's FEM model has an inverse model (``step_inverse``)."""
        return hasattr(_model(design), "step_inverse")

    @staticmethod
    def max_dt(design: RobotDesign, scene: Scene) -> float:
        """The largest time step the design's FEM model takes, s (its ``time_step_limit``)."""
        return _model(design).time_step_limit(design)[0]

    def __new__(cls, design: RobotDesign, scene: Scene, dt: float = 0.01, **options: Any):
        return _model(design)(design, scene, dt, **options)


def _model(design: RobotDesign) -> type:
    """The FEM model class that meshes ``design``."""
    for model, _ in _MODELS:
        if model.supports(design):
            return model
    takes = "; ".join(f"{model.__name__} takes {body}" for model, body in _MODELS)
    floating = "floating" if design.floating else "clamped"
    raise ValueError(
        f"design {design.name!r}: no FEM model meshes it ({takes}), "
        f"got a {floating} {type(design.body).__name__}"
    )
