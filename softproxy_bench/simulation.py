"""The Simulation protocol every backend implements, and the Backend plugin contract."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, ClassVar, Literal, Protocol, runtime_checkable

import numpy as np

from softproxy_bench.design import RobotDesign, Scene

__all__ = [
    "Backend",
    "Fidelity",
    "Simulation",
    "SimulationDiverged",
    "check_time_step",
    "override_attribute",
]

Fidelity = Literal["proxy", "fem"]


class SimulationDiverged(RuntimeError):
    """Raised by a backend when its state became non-finite or left any plausible range."""


def check_time_step(dt: float, max_dt: float, limit: str) -> None:
    """Refuse a time step ``dt`` (s) that is not finite and positive or exceeds ``max_dt``
    (s), the largest a backend can take; ``limit`` says what sets it."""
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a finite time step > 0 s, got {dt!r}")
    if dt > max_dt:
        raise ValueError(
            f"dt = {dt} s exceeds this model's largest time step, {max_dt:.4g} s: {limit}"
        )


def override_attribute(obj: Any, name: str, value: Any) -> Callable[[], None]:
    """Set an instance attribute over its class's (a tap's wrapper of a method); return
    what restores the instance as it was."""
    own = vars(obj)
    had, old = name in own, own.get(name)
    setattr(obj, name, value)

    def restore() -> None:
        if had:
            setattr(obj, name, old)
        else:
            delattr(obj, name)

    return restore


@runtime_checkable
class Simulation(Protocol):
    """A running simulation of one robot in one scene.

    The command layout, stated here for every backend:

    - a proxy's command is configuration: one pre-curvature per bending DoF, 1/m, in
      ``design.bending_dofs`` order, within ±``curvature_max`` at ``curvature_rate``
      (1/(m·s)) (:meth:`~softproxy_bench.design.RobotDesign.configuration_limits`);
    - a cable-driven FEM's is actuation: one stroke per cable, m, in ``design.cables``
      order, within ±``stroke_max`` at the cable's ``rate`` (m/s). A positive stroke s
      pulls the cable in (its length ℓ(x) ≤ ℓ₀ − s), a negative one pays it out: the
      cable may lengthen by |s| before it pulls;
    - a pneumatic FEM's is actuation: one volume growth ΔV per cavity, m³, in
      ``design.cavities`` order, within [0, ``volume_max``] at the cavity's ``rate``
      (m³/s);
    - then, where the design has a base (a floating design has none), the base position
      along its axis, m, within ``base.range`` at ``base.rate`` (m/s).

    ``actuate`` sets the target, clipped to those ranges; ``step`` moves the commanded
    values toward it at those rate limits (:class:`~softproxy_bench.ramp.CommandRamp`).

    A backend may also offer ``tap_physics_steps(fire) -> untap``: until ``untap()``, call
    ``fire(t)`` after every physics step inside ``step(n)``, with the simulation showing its
    state at sim time ``t`` (s), and change nothing else. Recordings use it to log frames
    between the backend's own steps (:func:`~softproxy_bench.viz.substep_tap`); without it
    they log once per call.
    """

    design: RobotDesign
    scene: Scene

    @property
    def dt(self) -> float:
        """Simulation time step, s."""

    @property
    def time(self) -> float:
        """Simulated time since reset, s."""

    def reset(self) -> None:
        """Return to the rest configuration with objects at their initial poses."""

    def actuate(self, command: np.ndarray) -> None:
        """Set the target command (see class docstring for the layout)."""

    def step(self, n: int = 1) -> None:
        """Advance ``n`` steps of ``dt``; raises SimulationDiverged on divergence."""

    def skeleton_points(self) -> np.ndarray:
        """(N, 3) state points along the skeleton (neutral fibre), m."""

    def surface_vertices(self) -> np.ndarray:
        """(M, 3) shared outer surface mesh, same vertex order on every backend, m."""

    def mass_centre(self) -> np.ndarray:
        """(3,) the robot's centre of mass (objects excluded), m."""

    def object_pose(self, name: str) -> np.ndarray:
        """(7,) position (m) and unit quaternion (w, x, y, z) of a scene object."""

    def set_object_pose(self, name: str, pose: np.ndarray) -> None:
        """Place a scene object at ``pose`` (7,) with zero velocity."""

    def close(self) -> None:
        """Release engine resources."""


class Backend(Protocol):
    """What an entry point of group ``softproxy_bench.backends`` must point to.

    A class (or factory) with a ``fidelity`` of ``"proxy"`` or ``"fem"`` that builds a
    :class:`Simulation` from a design and a scene; backend-specific keywords (a mesh
    resolution, solver settings) follow as keyword arguments. An optional
    ``supports(design) -> bool`` says which designs it can build (all when absent); a
    task's ID of that fidelity is registered only if some backend supports its design.
    """

    fidelity: ClassVar[Fidelity]

    def __call__(
        self, design: RobotDesign, scene: Scene, dt: float, **options: Any
    ) -> Simulation: ...
