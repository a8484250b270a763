"""Robot designs and scenes: the one description every backend builds from.

All quantities are SI (m, kg, s, Pa, rad). Designs are frozen dataclasses: a variant (a
calibrated or noise-degraded proxy) is made with :func:`dataclasses.replace`, never by
mutating a shared default.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "BaseSlide",
    "Beam",
    "BendingDoF",
    "Cable",
    "Cavity",
    "Floor",
    "Limb",
    "Material",
    "RigidBox",
    "RobotDesign",
    "Scene",
    "SlabBody",
    "SurfaceMesh",
    "TaperedCylinderBody",
]


def _frozen_array(values, dtype=float, shape: tuple[int | None, ...] | None = None) -> np.ndarray:
    array = np.array(values, dtype=dtype)
    if shape is not None and (
        array.ndim != len(shape)
        or any(s is not None and s != n for s, n in zip(shape, array.shape, strict=True))
    ):
        raise ValueError(f"expected an array of shape {shape}, got {array.shape}")
    array.setflags(write=False)
    return array


@dataclass(frozen=True)
class Material:
    """Isotropic linear-elastic material.

    Attributes:
        young: Young's modulus E, Pa (> 0).
        poisson: Poisson's ratio ν, in (-1, 0.5).
        density: mass density ρ, kg/m³ (> 0).
    """

    young: float
    poisson: float
    density: float

    def __post_init__(self) -> None:
        if not self.young > 0:
            raise ValueError(f"young must be > 0 Pa, got {self.young}")
        if not -1.0 < self.poisson < 0.5:
            raise ValueError(f"poisson must be in (-1, 0.5), got {self.poisson}")
        if not self.density > 0:
            raise ValueError(f"density must be > 0 kg/m³, got {self.density}")


@dataclass(frozen=True)
class BendingDoF:
    """One actuated bending direction of a beam.

    Attributes:
        toward: unit vector (3,), in the beam's rest frame, toward which a positive
            curvature bends the beam (perpendicular to the beam axis).
        curvature_max: largest pre-curvature magnitude κ_max, 1/m; an action of ±1 asks
            for ±κ_max.
        curvature_rate: rate limit of the commanded pre-curvature, 1/(m·s).
    """

    toward: tuple[float, float, float]
    curvature_max: float
    curvature_rate: float


@dataclass(frozen=True)
class Beam:
    """An inextensible Euler–Bernoulli beam of the proxy skeleton.

    A root beam starts at ``start``; a child beam starts at the tip of ``parent`` (or at
    its start, with ``from_start``). It runs along ``axis`` in its rest configuration; a
    child with no ``axis`` continues its parent's direction. The beam's local frame has
    x along the axis and z as close to world +z as possible (y for a vertical beam).

    The section is a circle of radius ``section_radius`` (I = π r⁴/4 about any axis) or a
    rectangle ``section_size`` = (width along local y, height along local z), m, whose
    second moments are h w³/12 for bending toward local y and w h³/12 toward local z.

    Attributes:
        name: unique name in the design.
        length: arc length L, m.
        n_segments: number of rigid segments the beam is discretized into.
        young: effective Young's modulus of the beam, Pa.
        mass: total mass of the beam, kg, uniformly distributed.
        radius_start, radius_end: collision radius of the capsules at both ends, m.
        section_radius: radius of a circular section, m (or None).
        section_size: (width, height) of a rectangular section, m (or None).
        dofs: the actuated bending directions (0, 1 or 2).
        damping_time: joint damping as a time constant τ = c / k, s (c damping, k stiffness).
        parent: name of the beam this beam starts from, or None for a root beam.
        from_start: start at the parent's start frame instead of its tip.
        start: rest position of a root beam's first frame, m.
        axis: rest direction (unit vector); None: +x for a root, the parent's for a child.
    """

    name: str
    length: float
    n_segments: int
    young: float
    mass: float
    radius_start: float
    radius_end: float
    section_radius: float | None = None
    section_size: tuple[float, float] | None = None
    dofs: tuple[BendingDoF, ...] = ()
    damping_time: float = 0.05
    parent: str | None = None
    from_start: bool = False
    start: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        for name in ("length", "young", "mass", "damping_time", "radius_start", "radius_end"):
            if not getattr(self, name) > 0:
                raise ValueError(
                    f"beam {self.name!r}: {name} must be > 0, got {getattr(self, name)}"
                )
        if self.n_segments < 1:
            raise ValueError(f"beam {self.name!r}: n_segments must be >= 1, got {self.n_segments}")
        if (self.section_radius is None) == (self.section_size is None):
            raise ValueError(
                f"beam {self.name!r}: give exactly one of section_radius and section_size"
            )
        sizes = (self.section_radius,) if self.section_size is None else self.section_size
        if not all(size > 0 for size in sizes):
            raise ValueError(f"beam {self.name!r}: section dimensions must be > 0 m, got {sizes}")
        if self.from_start and self.parent is None:
            raise ValueError(f"beam {self.name!r}: from_start needs a parent")

    @property
    def second_moments(self) -> tuple[float, float]:
        """(I_y, I_z): second moments of area for bending toward local y and z, m⁴."""
        if self.section_size is None:
            i = np.pi * self.section_radius**4 / 4.0
            return i, i
        w, h = self.section_size
        return h * w**3 / 12.0, w * h**3 / 12.0

    @property
    def bending_stiffnesses(self) -> tuple[float, float]:
        """(E·I_y, E·I_z), N·m²."""
        i_y, i_z = self.second_moments
        return self.young * i_y, self.young * i_z

    def stiffness_about(self, rotation: np.ndarray, axis: np.ndarray) -> float:
        """E·I (N·m²) for bending about world ``axis`` with the beam's rest frame at
        ``rotation`` (3, 3): about local z it bends toward y (E·I_y), about local y toward
        z (E·I_z)."""
        ei_y, ei_z = self.bending_stiffnesses
        return ei_y * float(axis @ rotation[:, 2]) ** 2 + ei_z * float(axis @ rotation[:, 1]) ** 2

    @property
    def bending_stiffness(self) -> float:
        """E·I of a circular section, N·m² (a rectangle has two: ``bending_stiffnesses``)."""
        if self.section_size is not None:
            raise ValueError(
                f"beam {self.name!r} has a rectangular section: use bending_stiffnesses"
            )
        return self.bending_stiffnesses[0]


@dataclass(frozen=True)
class Cable:
    """A pull-only cable embedded in the body (FEM actuation).

    Attributes:
        name: unique name.
        path: (K, 3) points the cable runs through, from its entry to its anchored end, m.
        stroke_max: largest pulled length, m; a command may pay the cable out as far
            (the command layout: :class:`~softproxy_bench.simulation.Simulation`).
        rate: rate limit of the commanded stroke, m/s.
    """

    name: str
    path: np.ndarray
    stroke_max: float
    rate: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "path", _frozen_array(self.path, shape=(None, 3)))


@dataclass(frozen=True)
class BaseSlide:
    """A prescribed translation of the robot's base along an axis.

    Attributes:
        axis: unit direction (3,).
        range: (low, high) position along the axis, m.
        rate: rate limit, m/s.
    """

    axis: tuple[float, float, float]
    range: tuple[float, float]
    rate: float


@dataclass(frozen=True)
class SurfaceMesh:
    """The robot's outer surface, shared by every backend vertex for vertex.

    Attributes:
        vertices: (M, 3) rest positions, m.
        faces: (F, 3) vertex indices of triangles, counter-clockwise seen from outside.
    """

    vertices: np.ndarray
    faces: np.ndarray

    def __post_init__(self) -> None:
        vertices = _frozen_array(self.vertices, shape=(None, 3))
        faces = _frozen_array(self.faces, dtype=np.int64, shape=(None, 3))
        if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
            raise ValueError(f"faces index vertices outside [0, {len(vertices) - 1}]")
        object.__setattr__(self, "vertices", vertices)
        object.__setattr__(self, "faces", faces)


@dataclass(frozen=True)
class TaperedCylinderBody:
    """A solid tapered cylinder along +x from x = 0 (the FEM body's geometry).

    Attributes:
        length: m.
        radius_start, radius_end: radii at x = 0 and x = length, m.
    """

    length: float
    radius_start: float
    radius_end: float


@dataclass(frozen=True)
class Limb:
    """A straight bar of a flat body: a rectangle in the x–y plane.

    Attributes:
        name: unique name in the body.
        start, end: (x, y) of the bar's centreline ends, m.
        width: full width across the centreline, m.
    """

    name: str
    start: tuple[float, float]
    end: tuple[float, float]
    width: float

    def local(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(s, t) of points (..., 2): s the distance along the centreline from ``start``,
        t the signed distance across it, m."""
        start, end = np.asarray(self.start, dtype=float), np.asarray(self.end, dtype=float)
        along = (end - start) / np.linalg.norm(end - start)
        d = np.asarray(xy, dtype=float) - start
        return d @ along, d @ np.array([-along[1], along[0]])

    @property
    def length(self) -> float:
        """Centreline length, m."""
        return float(np.linalg.norm(np.subtract(self.end, self.start)))

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """Whether points (..., 2) lie in the rectangle (boundary included)."""
        s, t = self.local(xy)
        eps = 1e-12
        return (s >= -eps) & (s <= self.length + eps) & (np.abs(t) <= self.width / 2 + eps)


@dataclass(frozen=True)
class SlabBody:
    """A flat body: the union of ``limbs`` extruded from z = 0 to ``thickness``, with a
    stiff bottom layer z ∈ [0, ``bottom_thickness``] of ``bottom_material`` (the rest is
    the design's ``material``). Pneumatic cavities are the design's ``cavities``.

    Attributes:
        limbs: the bars whose union is the footprint.
        thickness: m.
        bottom_thickness: m (< thickness).
        bottom_material: the bottom layer's material.
    """

    limbs: tuple[Limb, ...]
    thickness: float
    bottom_thickness: float
    bottom_material: Material

    def __post_init__(self) -> None:
        if not 0 < self.bottom_thickness < self.thickness:
            raise ValueError(
                f"bottom_thickness must be in (0, thickness = {self.thickness}) m, "
                f"got {self.bottom_thickness}"
            )

    def limb(self, name: str) -> Limb:
        """The limb called ``name``; raises KeyError listing the names there are."""
        for limb in self.limbs:
            if limb.name == name:
                return limb
        raise KeyError(f"no limb {name!r}; limbs: {[limb.name for limb in self.limbs]}")

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """Whether points (..., 2) lie in the footprint."""
        return np.any([limb.contains(xy) for limb in self.limbs], axis=0)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) (x, y) corners of the footprint's bounding box, m."""
        corners = []
        for limb in self.limbs:
            start, end = np.asarray(limb.start), np.asarray(limb.end)
            along = (end - start) / limb.length
            across = np.array([-along[1], along[0]]) * limb.width / 2
            corners += [start + across, start - across, end + across, end - across]
        return np.min(corners, axis=0), np.max(corners, axis=0)


@dataclass(frozen=True)
class Cavity:
    """A pneumatic actuator inside a limb of a :class:`SlabBody`: one box chamber, or a
    row of ``chambers`` box chambers along the limb separated by walls of ``wall`` m
    (pneu-nets: the chambers are connected, so they share one pressure and their
    volumes add up).

    In the limb's (s, t) coordinates the row spans s ∈ ``span`` (m from the limb's start),
    |t| ≤ ``width``/2, and z ∈ ``height``. Actuation is its total volume growth.

    Attributes:
        name: unique name.
        limb: name of the limb it lies in.
        span: (s0, s1) along the limb, m.
        width: full width, m.
        height: (z0, z1), m.
        volume_max: largest volume growth, m³ (the range is [0, volume_max]).
        rate: rate limit of the commanded volume growth, m³/s.
        chambers: number of chambers in the row (≥ 1).
        wall: thickness of the walls between chambers, m.
    """

    name: str
    limb: str
    span: tuple[float, float]
    width: float
    height: tuple[float, float]
    volume_max: float
    rate: float
    chambers: int = 1
    wall: float = 0.0

    def __post_init__(self) -> None:
        if self.chambers < 1:
            raise ValueError(f"cavity {self.name!r}: chambers must be >= 1, got {self.chambers}")
        if not self.chamber_length > 0:
            raise ValueError(
                f"cavity {self.name!r}: {self.chambers} chambers with {self.wall} m walls "
                f"do not fit in the span {self.span}"
            )

    @property
    def chamber_length(self) -> float:
        """Length of one chamber along the limb, m."""
        total = self.span[1] - self.span[0] - (self.chambers - 1) * self.wall
        return total / self.chambers

    def chamber_spans(self) -> tuple[tuple[float, float], ...]:
        """(s0, s1) of each chamber along the limb, m."""
        step = self.chamber_length + self.wall
        s0 = self.span[0] + step * np.arange(self.chambers)
        return tuple((float(a), float(a + self.chamber_length)) for a in s0)

    @property
    def volume(self) -> float:
        """Rest volume of the chambers together, m³."""
        return self.chambers * self.chamber_length * self.width * (self.height[1] - self.height[0])

    def contains(self, body: SlabBody, points: np.ndarray) -> np.ndarray:
        """Whether points (..., 3) lie inside a chamber."""
        points = np.asarray(points, dtype=float)
        s, t = body.limb(self.limb).local(points[..., :2])
        z = points[..., 2]
        across = (np.abs(t) <= self.width / 2) & (z >= self.height[0]) & (z <= self.height[1])
        along = np.any([(s >= a) & (s <= b) for a, b in self.chamber_spans()], axis=0)
        return across & along


@dataclass(frozen=True)
class RobotDesign:
    """Everything a backend needs to build one robot.

    Attributes:
        name: robot name ("Trunk").
        material: the body's material (FEM).
        mass: total mass of the body, kg.
        beams: the proxy skeleton, parents before children.
        body: the FEM body's geometry (a TaperedCylinderBody or a SlabBody).
        cables: the FEM cable actuators.
        cavities: the FEM pneumatic actuators (in a SlabBody).
        base: the prescribed base translation, or None.
        surface: the shared outer surface mesh.
        floating: the root is a free body (a walking robot) instead of being clamped to
            the world or the base; the proxy's first beam carries the free joint.
        friction: Coulomb friction coefficient of the body with the floor (and with
            objects, unless ``object_friction`` says otherwise).
        object_friction: Coulomb coefficient of the body with objects; None: ``friction``.
            A calibration fits the proxy's floor contact (its scene has no objects), so a
            design whose objects' coefficient is known states it here and keeps it.
        n_state_points: number of skeleton state points, spread uniformly by rest arc
            length over the beams (``Simulation.skeleton_points``).
    """

    name: str
    material: Material
    mass: float
    beams: tuple[Beam, ...]
    surface: SurfaceMesh
    body: TaperedCylinderBody | SlabBody | None = None
    cables: tuple[Cable, ...] = ()
    cavities: tuple[Cavity, ...] = ()
    base: BaseSlide | None = None
    floating: bool = False
    friction: float = 0.9
    object_friction: float | None = None
    n_state_points: int = 16

    def __post_init__(self) -> None:
        names = [beam.name for beam in self.beams]
        if len(set(names)) != len(names):
            raise ValueError(f"beam names must be unique, got {names}")
        for beam in self.beams:
            if beam.parent is not None and beam.parent not in names[: names.index(beam.name)]:
                raise ValueError(f"beam {beam.name!r}: parent {beam.parent!r} must come before it")
        if self.floating and (
            self.base is not None or sum(b.parent is None for b in self.beams) != 1
        ):
            raise ValueError("a floating design has one root beam and no base")
        if self.cavities and not isinstance(self.body, SlabBody):
            raise ValueError("cavities need a SlabBody")
        for cavity in self.cavities:
            self.body.limb(cavity.limb)
        if not self.friction >= 0:
            raise ValueError(f"friction must be >= 0, got {self.friction}")
        if self.object_friction is not None and not self.object_friction >= 0:
            raise ValueError(f"object_friction must be >= 0 or None, got {self.object_friction}")

    @property
    def friction_with_objects(self) -> float:
        """The body's Coulomb coefficient with objects."""
        return self.friction if self.object_friction is None else self.object_friction

    @property
    def bending_dofs(self) -> tuple[tuple[Beam, BendingDoF], ...]:
        """(beam, dof) pairs in command order."""
        return tuple((beam, dof) for beam in self.beams for dof in beam.dofs)

    @property
    def n_configuration(self) -> int:
        """Length of a proxy command (layout: :class:`~softproxy_bench.simulation.Simulation`)."""
        return len(self.bending_dofs) + (self.base is not None)

    def actuator_ramp_time(self) -> float:
        """The shortest time an FEM actuator (cable stroke, cavity volume, base travel)
        takes over its full range at its rate limit, s. A time step beyond it turns the
        rate-limited command into a jump over the whole range."""
        times = [cable.stroke_max / cable.rate for cable in self.cables]
        times += [cavity.volume_max / cavity.rate for cavity in self.cavities]
        if self.base is not None:
            times.append((self.base.range[1] - self.base.range[0]) / self.base.rate)
        return min(times, default=math.inf)

    def configuration_limits(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(low, high, rate) of each entry of a proxy command, in its layout and units
        (:class:`~softproxy_bench.simulation.Simulation`)."""
        kappa = np.array([dof.curvature_max for _, dof in self.bending_dofs])
        rate = np.array([dof.curvature_rate for _, dof in self.bending_dofs])
        low, high = -kappa, kappa
        if self.base is not None:
            low = np.append(low, self.base.range[0])
            high = np.append(high, self.base.range[1])
            rate = np.append(rate, self.base.rate)
        return low, high, rate


@dataclass(frozen=True)
class RigidBox:
    """A rigid box-shaped object.

    Attributes:
        name: name used by ``Simulation.object_pose``.
        size: full edge lengths (x, y, z), m.
        mass: kg.
        position: initial centre, m.
        friction: Coulomb coefficient with the floor (the robot meets it with its own).
    """

    name: str
    size: tuple[float, float, float]
    mass: float
    position: tuple[float, float, float]
    friction: float = 0.9


@dataclass(frozen=True)
class Floor:
    """A rigid infinite plane through ``point`` with upward unit ``normal``."""

    point: tuple[float, float, float]
    normal: tuple[float, float, float]


@dataclass(frozen=True)
class Scene:
    """The world around the robot.

    Attributes:
        gravity: (3,) m/s².
        floor: the ground plane, or None.
        objects: rigid objects.
    """

    gravity: tuple[float, float, float]
    floor: Floor | None = None
    objects: tuple[RigidBox, ...] = field(default_factory=tuple)

    def object(self, name: str) -> RigidBox:
        """The object called ``name``; raises KeyError listing the names there are."""
        for obj in self.objects:
            if obj.name == name:
                return obj
        raise KeyError(
            f"no object {name!r} in the scene; objects: {[o.name for o in self.objects]}"
        )
