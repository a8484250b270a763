"""Impossible physics, caught on the env step it happens: the robot's neutral fibre under
the floor or inside an object, an object sunk into the floor, bodies faster than the
robot's actuation can drive them.

Engine-independent: the checks read a :class:`~softproxy_bench.simulation.Simulation`
through its protocol only (state points, object poses), so one rule holds on every
backend. The env runs them after every step and truncates with the reason in ``info``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from softproxy_bench.design import RigidBox, RobotDesign, Scene
from softproxy_bench.simulation import Simulation, SimulationDiverged
from softproxy_bench.skeleton import Skeleton

__all__ = [
    "PENETRATION_TOLERANCE",
    "SPEED_MARGIN",
    "Watchdog",
    "actuation_speed_bound",
    "box_corners",
    "box_depth",
    "box_distances",
    "floor_heights",
    "state_point_radii",
]

# m: the deepest the robot's neutral fibre (the state points a proxy hands the FEM as
# targets) may be under the floor or inside an object, and an object's corner under the
# floor. The proxies' contacts are soft and their capsules only approximate the body (a
# free tip's end sits a radius beyond its last contact sphere), so the fibre itself
# reaches the floor under hard presses; a centimetre is far beyond that.
PENETRATION_TOLERANCE = 0.01
# The robot's points may exceed the actuation bound by this factor (dynamics overshoot a
# kinematic bound); objects may move at twice the bound (an elastic impact off an
# infinitely heavy pusher).
SPEED_MARGIN = 1.5


def actuation_speed_bound(design: RobotDesign, gravity: float) -> float:
    """The fastest a point of the robot can move, m/s: the base's rate, plus what every
    beam's bending at its curvature rate κ̇ (both planes) moves the free tips by, plus the
    speed of a fall through the robot's length under ``gravity`` (m/s²).

    A straight beam of length ℓ bending at κ̇ moves a point at arc s ≤ ℓ from its start at
    κ̇·s²/2 and one a distance d beyond its end at κ̇·ℓ·(d + ℓ/2), the fastest pose (a bent
    one's levers are chords, shorter). A kinematic bound: every DoF at its rate limit at
    once; a real motion lags it.
    """
    beams = {beam.name: beam for beam in design.beams}
    parents = {beam.parent for beam in design.beams}
    start: dict[str, float] = {}  # arc length from the root to each beam's start, m
    for beam in design.beams:  # parents come first in a design
        parent = beams.get(beam.parent)
        start[beam.name] = (
            0.0
            if parent is None
            else start[parent.name] + (0.0 if beam.from_start else parent.length)
        )
    fastest = 0.0
    for tip in (beam for beam in design.beams if beam.name not in parents):
        arc, speed, beam = start[tip.name] + tip.length, 0.0, tip
        while beam is not None:
            rate = math.hypot(*(dof.curvature_rate for dof in beam.dofs)) if beam.dofs else 0.0
            speed += rate * beam.length * (arc - start[beam.name] - beam.length / 2)
            beam = beams.get(beam.parent)
        fastest = max(fastest, speed)
    base = design.base.rate if design.base is not None else 0.0
    fall = math.sqrt(2.0 * gravity * sum(beam.length for beam in design.beams))
    return base + fastest + fall


@dataclass
class Watchdog:
    """Checks a simulation's state after each env step of ``control_dt`` s.

    Attributes:
        speed_limit: the fastest a state point may move over a step, m/s (the actuation
            bound × ``SPEED_MARGIN``).
        object_speed_limit: the fastest an object may move over a step, m/s: twice the
            actuation bound (an elastic impact off an infinitely heavy pusher).
    """

    scene: Scene
    control_dt: float
    speed_limit: float
    object_speed_limit: float

    @classmethod
    def for_model(cls, design: RobotDesign, scene: Scene, control_dt: float) -> Watchdog:
        g = float(np.linalg.norm(scene.gravity))
        bound = actuation_speed_bound(design, g)
        return cls(
            scene=scene,
            control_dt=control_dt,
            speed_limit=SPEED_MARGIN * bound,
            object_speed_limit=2.0 * bound,
        )

    def __post_init__(self) -> None:
        # The floor as arrays and as Python floats, and the boxes' half sizes, made once:
        # converting them at every step cost more than the checks' arithmetic.
        floor = self.scene.floor
        self._floor: tuple[np.ndarray, np.ndarray, list[float], list[float]] | None = None
        if floor is not None:
            point, normal = np.asarray(floor.point, float), np.asarray(floor.normal, float)
            self._floor = (point, normal, point.tolist(), normal.tolist())
        self._half_sizes = {obj.name: np.asarray(obj.size) / 2 for obj in self.scene.objects}

    def start(self, sim: Simulation) -> tuple[np.ndarray, dict[str, list[float]]]:
        """The positions the next step's speeds are measured from: the state points (N, 3)
        and each object's centre, m."""
        return sim.skeleton_points().copy(), {
            obj.name: sim.object_pose(obj.name)[:3].tolist() for obj in self.scene.objects
        }

    def check(self, sim: Simulation, before: tuple[np.ndarray, dict[str, list[float]]]) -> None:
        """Raise SimulationDiverged naming what is impossible in ``sim``'s state, given
        the positions ``before`` the step (:meth:`start`). Comparisons are written so that
        NaN fails them.

        Small arrays (16 state points, one box) cost numpy more in calls than in
        arithmetic, at every step: rows' squared lengths are sums of columns rather than an
        axis reduction, and an object's pose is checked in Python floats.
        """
        points = sim.skeleton_points()
        moved = points - before[0]
        moved *= moved
        squared = moved[:, 0] + moved[:, 1] + moved[:, 2]
        speed = math.sqrt(float(squared.max())) / self.control_dt
        if not math.isfinite(speed):
            raise SimulationDiverged("a state point became non-finite")
        if not speed <= self.speed_limit:
            raise SimulationDiverged(
                f"a state point moved at {speed:.2f} m/s over the step, beyond the robot's "
                f"actuation bound × {SPEED_MARGIN} = {self.speed_limit:.2f} m/s"
            )
        if self._floor is not None:
            point, normal, point_floats, normal_floats = self._floor
            depth = -float(floor_heights(points, point, normal).min())
            if not depth <= PENETRATION_TOLERANCE:
                raise SimulationDiverged(
                    f"the robot's neutral fibre is {1e3 * depth:.1f} mm under the floor "
                    f"(tolerance {1e3 * PENETRATION_TOLERANCE:.0f} mm)"
                )
        for obj in self.scene.objects:
            pose = sim.object_pose(obj.name)
            x, y, z, *quat = pose.tolist()
            x0, y0, z0 = before[1][obj.name]
            speed = math.sqrt((x - x0) ** 2 + (y - y0) ** 2 + (z - z0) ** 2) / self.control_dt
            if not math.isfinite(speed):
                raise SimulationDiverged(f"object {obj.name!r} became non-finite")
            if not speed <= self.object_speed_limit:
                raise SimulationDiverged(
                    f"object {obj.name!r} moved at {speed:.2f} m/s over the step, beyond "
                    f"twice the robot's actuation bound, {self.object_speed_limit:.2f} m/s"
                )
            rows = _rotation_rows(*quat)
            if self._floor is not None:
                depth = box_depth(obj, pose, point_floats, normal_floats, rows)
                if not depth <= PENETRATION_TOLERANCE:
                    raise SimulationDiverged(
                        f"object {obj.name!r} is {1e3 * depth:.1f} mm under the floor "
                        f"(tolerance {1e3 * PENETRATION_TOLERANCE:.0f} mm)"
                    )
            # The deepest point inside the box, -min(box_distances) wherever that is > 0:
            # inside, a point lies max over the axes of (|local| − h) from the surface, so
            # the distances outside, which this check never needs, are left out.
            local = np.abs((points - pose[:3]) @ np.array(rows)) - self._half_sizes[obj.name]
            depth = -float(local.max(axis=1).min())
            if not depth <= PENETRATION_TOLERANCE:
                raise SimulationDiverged(
                    f"the robot's neutral fibre is {1e3 * depth:.1f} mm inside object "
                    f"{obj.name!r} (tolerance {1e3 * PENETRATION_TOLERANCE:.0f} mm)"
                )


def state_point_radii(design: RobotDesign) -> np.ndarray:
    """(N,) the capsule radius at each state point (interpolated along its beam), m."""
    skeleton = Skeleton.from_design(design)
    j, k, w = skeleton.points_along(design.n_state_points)
    segment_of = {tuple(pair): s for s, pair in enumerate(skeleton.segments.tolist())}
    radii = np.empty(len(j))
    for n, (a, b, weight) in enumerate(zip(j.tolist(), k.tolist(), w.tolist(), strict=True)):
        s = segment_of[a, b]
        beam = design.beams[skeleton.segment_beam[s]]
        index = s - int(np.flatnonzero(skeleton.segment_beam == skeleton.segment_beam[s])[0])
        along = (index + weight) / beam.n_segments
        radii[n] = beam.radius_start + (beam.radius_end - beam.radius_start) * along
    return radii


def floor_heights(points: np.ndarray, point, normal) -> np.ndarray:
    """(N,) heights of ``points`` (N, 3) above the plane through ``point`` with unit
    ``normal``, m."""
    return (points - point) @ normal


def _rotation_rows(w: float, x: float, y: float, z: float) -> tuple[tuple[float, ...], ...]:
    """The rows of the (3, 3) rotation of the quaternion (w, x, y, z), normalized first, in
    Python floats (numpy scalars cost more than the arithmetic, at every step)."""
    scale = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w * scale, x * scale, y * scale, z * scale
    return (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )


def _rotation(quat: np.ndarray) -> np.ndarray:
    """(3, 3) rotation of the unit quaternion (w, x, y, z) ``quat``."""
    return np.array(_rotation_rows(*quat.tolist()))


def box_corners(box: RigidBox, pose: np.ndarray) -> np.ndarray:
    """(8, 3) corners of ``box`` at ``pose`` (position m, quaternion wxyz), m."""
    half = np.asarray(box.size) / 2
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    return pose[:3] + (signs * half) @ _rotation(pose[3:]).T


def box_depth(box: RigidBox, pose: np.ndarray, point, normal, axes=None) -> float:
    """How deep the lowest corner of ``box`` at ``pose`` lies under the plane through
    ``point`` with unit ``normal``, m (negative above it): the centre's height less the
    box's support Σ hᵢ·|aᵢ · n| along its axes aᵢ (the columns of ``axes``, the box's
    rotation as an array or its rows, computed from ``pose`` when not given).

    Element by element: given Python floats (as the watchdog does at every step), no numpy
    call, whose cost exceeds the arithmetic on 3-vectors.
    """
    x, y, z, *quat = pose.tolist()
    rows = _rotation_rows(*quat) if axes is None else axes
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = rows
    nx, ny, nz = normal
    px, py, pz = point
    hx, hy, hz = box.size
    support = (
        hx * abs(nx * r00 + ny * r10 + nz * r20)
        + hy * abs(nx * r01 + ny * r11 + nz * r21)
        + hz * abs(nx * r02 + ny * r12 + nz * r22)
    ) / 2
    return float(support - ((x - px) * nx + (y - py) * ny + (z - pz) * nz))


def box_distances(box: RigidBox, pose: np.ndarray, points: np.ndarray, axes=None) -> np.ndarray:
    """(N,) signed distances of ``points`` (N, 3) from the surface of ``box`` at ``pose``:
    positive outside, negative inside, m (``axes`` as for :func:`box_depth`)."""
    axes = _rotation(pose[3:]) if axes is None else axes
    local = np.abs((points - pose[:3]) @ axes) - np.asarray(box.size) / 2
    outside = np.maximum(local, 0.0)
    return np.sqrt((outside * outside).sum(axis=1)) + np.minimum(local.max(axis=1), 0.0)
