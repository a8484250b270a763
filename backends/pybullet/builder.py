"""The pybullet proxy's builder: a design and a scene as a pybullet world.

:func:`build` makes, in one pybullet client, the floor, the objects and the design's
multibody (``createMultiBody``), and returns what the simulation
(:mod:`softproxy_bench.backends.pybullet.simulation`) needs to know of them
(:class:`_Model`). The world:

- The skeleton of the MuJoCo proxy: each beam a chain of ``n_segments`` capsules; a
  segment hangs from its start frame by two revolute joints, local z (bending toward
  +y) then local −y (toward +z), linked through a massless link. The base is a link on
  a prismatic joint along the design's axis; a floating design's first segment is the
  multibody's free base instead (no hinges). Child beams hang from their parent's tip
  or (``from_start``) its first segment. pybullet orders the links depth first: the
  builder maps its own order onto pybullet's. A multibody does not collide with itself.
- Joint stiffness, damping and pre-curvature gears by the proxies' shared rule, as on
  MuJoCo (:func:`softproxy_bench.hinges.segment_hinges`); the base slide's are the
  servo's gains ``base_kp``, ``base_kv``. The simulation applies them as torques.
- Contact armature: each link carries, as rotational inertia about its joint, that
  joint's implicit terms H = hC + θh²K (the base link carries the base's as mass), so
  that pybullet's contact solver meets the damped chain (why: the simulation's module
  docstring).
- Contact geometry as MuJoCo's: the floor meets one sphere per frame (at each segment's
  start, at a free tip's end) in the simulation's own solve, so the spheres are listed in
  the model, not made pybullet shapes; objects meet the capsules through pybullet.
- pybullet multiplies friction coefficients: floor and objects get √μ_o, the robot
  μ_robot / √μ_o (μ_o the smallest object coefficient), so robot–object is μ_robot,
  object–floor μ_o and robot–floor μ_robot (the larger, as MuJoCo takes it).
- The floor is a static slab whose top face is ``scene.floor``: a box resting on a
  GEOM_PLANE starts from one contact point and tips on its first step. The contact solver
  runs its iterations out (``SOLVER_RESIDUAL``).

pybullet is imported here, quietly (:func:`_quiet`): this is the backend's first module
to import it.
"""

from __future__ import annotations

import contextlib
import ctypes
import math
import os
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

from softproxy_bench.design import Beam, RobotDesign, Scene
from softproxy_bench.hinges import Hinge, segment_hinges
from softproxy_bench.skeleton import Skeleton, hinge_order


@contextlib.contextmanager
def _silenced(fd: int) -> Iterator[None]:
    """Point the C-level file descriptor ``fd`` at /dev/null, and back afterwards (also when
    the body raises); a descriptor that is not open is left alone."""
    try:
        saved = os.dup(fd)
    except OSError:  # nothing to silence (a daemon with fd 2 closed)
        yield
        return
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), fd)
            try:
                yield
            finally:
                _libc.fflush(None)  # what C buffered goes to /dev/null, not to the restored fd
    finally:
        os.dup2(saved, fd)
        os.close(saved)


@contextlib.contextmanager
def _quiet(*fds: int) -> Iterator[None]:
    """Keep C-level output off the descriptors ``fds`` (1: stdout, 2: stderr), flushing
    Python's own buffers first so that nothing written before is lost."""
    for stream in (sys.stdout, sys.stderr):
        if stream is not None:
            stream.flush()
    with contextlib.ExitStack() as stack:
        for fd in fds:
            stack.enter_context(_silenced(fd))
        yield


_libc = ctypes.CDLL(None)
# The build-date banner, printed by the C extension on import: to stderr (pybullet 3.2.7)
# or stdout (older builds, where it sat in C's buffer until exit); on every command that
# lists or makes an env. An import error still raises, after both are restored.
with _quiet(1, 2):
    import pybullet


__all__ = [
    "BASE_MASS",
    "FLOOR_HALF_WIDTH",
    "HINGE_INERTIA",
    "HINGE_MASS",
    "MAX_JOINT_VELOCITY",
    "SOLVER_RESIDUAL",
    "PybulletSettings",
    "armature",
    "build",
]

# Collision bits, as on MuJoCo: the floor meets the objects and the robot's frame spheres;
# objects meet everything but the spheres; the robot's capsules meet objects only.
_FLOOR, _OBJECT, _CAPSULE, _SPHERE = 1, 2, 4, 8
BASE_MASS = 0.01  # kg, the base plate (as on MuJoCo)
HINGE_MASS = 1e-6  # kg, the massless link between a segment's two hinges
HINGE_INERTIA = 1e-12  # kg·m², its inertia
# pybullet's default 1e-7 stops the contact solver early at gram-scale impulses (a cube
# resting on the floor then spins); run the iterations out instead.
SOLVER_RESIDUAL = 1e-12
FLOOR_HALF_WIDTH = 2 * 10.0  # m, the floor slab (beyond the divergence box)
MAX_JOINT_VELOCITY = 1e3  # rad/s, m/s: faster is divergence (pybullet would clamp at 100)
_IDENTITY = (0.0, 0.0, 0.0, 1.0)  # pybullet quaternion (x, y, z, w) of no rotation
_ORIGIN = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class PybulletSettings:
    """Engine settings of the pybullet backend: its servo gains, steps, solver and contact
    treatment (not the proxy's physical parameters, which are the design's).

    Attributes:
        base_kp: base slide position gain, N/m (MuJoCo's servo).
        base_kv: base slide velocity gain, N·s/m.
        substeps: engine steps per ``dt``, each with its own implicit spring solve.
        solver_iterations: pybullet's contact solver iterations per engine step.
        implicit_stiffness: θ; 1 integrates the joint springs by backward Euler
            (stable at any dt), 0 only the damping, as MuJoCo's ``implicitfast``; below
            1/2 the step is bounded (:func:`~softproxy_bench.hinges.damping_step_limit`).
        contact_armature: scale of the rotational inertia each link carries for the
            contact solver, in units of its joint's implicit terms hC + θh²K; 0 turns
            it off (and the shadow client with it). A floating design carries none
            (see :func:`armature`).
        contact_time: the floor contacts (solved with the springs, see the
            simulation's module docstring) remove a penetration at this time
            constant, s (MuJoCo's ``solref`` time constant, 0.02 s); at least one engine
            step.
        contact_softness: their regularization R = ρ · diag(W) of the contact problem,
            the ratio ρ, dimensionless (MuJoCo's (1 − d)/d of its impedance d: 0.1 for
            d ≈ 0.91). 0 gives hard contacts (ρ = 1e-6: the problem needs some); ρ > 0
            lets a loaded contact sink and creep at ρ W λ (m/s; W the contact's inverse
            inertia, λ its impulse) as MuJoCo's do.
        contact_margin: a sphere enters the contact problem once its gap to the floor,
            less its approach during the step, is under this, m.
    """

    base_kp: float = 2000.0
    base_kv: float = 100.0
    substeps: int = 1
    solver_iterations: int = 20
    implicit_stiffness: float = 1.0
    contact_armature: float = 1.0
    contact_time: float = 0.02
    contact_softness: float = 0.1
    contact_margin: float = 1e-4


def armature(design: RobotDesign, settings: PybulletSettings) -> float:
    """The contact armature scale the proxy uses: ``settings.contact_armature``, 0 for a
    floating design, whose free base would carry every link's armature as rotational
    inertia too, many times its own, which no joint term stands for."""
    return 0.0 if design.floating else settings.contact_armature


@dataclass
class _Model:
    """What the proxy needs to know about the multibody it built (indices, gains)."""

    body: int
    objects: dict[str, int]
    joints: list[int]  # the movable joints (revolute, prismatic), in dof order
    floating: bool  # the multibody base is free (its 6 dofs come first in M)
    base_com: np.ndarray  # (3,) the floating base's centre of mass in its frame, m
    base_joint: int | None  # dof index of the base slide joint, or None
    stiffness: np.ndarray  # (n,) N·m/rad (N/m for the base), per movable joint
    damping: np.ndarray  # (n,) N·m·s/rad (N·s/m for the base)
    gear: np.ndarray  # (n, n_bend) joint torque per unit pre-curvature, N·m²
    frame_links: np.ndarray  # (F,) link whose frame is the skeleton frame (-1: base)
    frame_offset: np.ndarray  # (F,) offset along that link's x axis, m
    joint_axes: np.ndarray  # (joints, 3) each movable joint's axis in its link's frame
    # The floor spheres (none without a floor): link (-1: a floating base), centre in
    # that link's frame (the base's: its frame origin's), radius, and which joints move it.
    sphere_links: np.ndarray  # (S,)
    sphere_centres: np.ndarray  # (S, 3) m
    sphere_radii: np.ndarray  # (S,) m
    sphere_moves: np.ndarray  # (S, joints) bool


def _capsule_inertia(mass: float, radius: float, length: float) -> tuple[float, float, float]:
    """Principal inertia (axial, transverse, transverse) of a solid capsule about its
    centre, kg·m²; ``length`` is the cylinder's (between the sphere centres)."""
    r, h = radius, length
    v_cyl, v_sph = math.pi * r * r * h, 4.0 / 3.0 * math.pi * r**3
    m_cyl = mass * v_cyl / (v_cyl + v_sph)
    m_sph = mass - m_cyl
    axial = m_cyl * r * r / 2 + m_sph * 2 * r * r / 5
    transverse = m_cyl * (h * h / 12 + r * r / 4) + m_sph * (
        2 * r * r / 5 + h * h / 4 + 3 * h * r / 8
    )
    return axial, transverse, transverse


def _quat_xyzw(rotation: np.ndarray) -> list[float]:
    """pybullet quaternion (x, y, z, w) of a rotation matrix."""
    m = rotation
    w = math.sqrt(max(0.0, 1.0 + m[0, 0] + m[1, 1] + m[2, 2])) / 2
    x = math.copysign(math.sqrt(max(0.0, 1.0 + m[0, 0] - m[1, 1] - m[2, 2])) / 2, m[2, 1] - m[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1.0 - m[0, 0] + m[1, 1] - m[2, 2])) / 2, m[0, 2] - m[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1.0 - m[0, 0] - m[1, 1] + m[2, 2])) / 2, m[1, 0] - m[0, 1])
    q = np.array([x, y, z, w])
    return list(q / np.linalg.norm(q))


def _quat_z_to(normal: Sequence[float]) -> list[float]:
    """pybullet quaternion rotating +z onto ``normal``."""
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    axis = np.cross([0.0, 0.0, 1.0], n)
    s, c = np.linalg.norm(axis), n[2]
    if s < 1e-12:
        return [0.0, 0.0, 0.0, 1.0] if c > 0 else [1.0, 0.0, 0.0, 0.0]
    half = math.atan2(s, c) / 2
    return [*(axis / s * math.sin(half)), math.cos(half)]


def _floor_friction(design: RobotDesign, scene: Scene) -> float:
    """The floor's pybullet friction F, with the robot's μ_rf / F and each object's μ_o / F.

    pybullet combines two bodies' coefficients by their product, so these give each pair
    its own: robot–floor μ_rf, object–floor μ_o and robot–object μ_rf·μ_o / F² = μ_ro for
    F = √(μ_rf·μ_o / μ_ro) (with μ_o the smallest object coefficient, as MuJoCo's floor
    has it; other objects meet the robot at μ_ro·μ / μ_o).
    """
    if not scene.objects:
        return 1.0
    mu_o = min(o.friction for o in scene.objects)
    mu_rf, mu_ro = design.friction, design.friction_with_objects
    if mu_rf == mu_ro:
        return math.sqrt(mu_o)
    if mu_rf <= 0 or mu_ro <= 0:
        raise ValueError(
            f"pybullet multiplies friction coefficients: a robot–floor coefficient of "
            f"{mu_rf} and a robot–object one of {mu_ro} cannot both be met; give both > 0 "
            "or the same"
        )
    return math.sqrt(mu_rf * mu_o / mu_ro)


# World ------------------------------------------------------------------------------------
def _configure_engine(
    kw: dict[str, int], scene: Scene, dt: float, settings: PybulletSettings
) -> None:
    """The engine step dt / substeps (s), the scene's gravity (m/s²) and the contact
    solver's settings."""
    pybullet.setTimeStep(dt / settings.substeps, **kw)
    pybullet.setGravity(*scene.gravity, **kw)
    pybullet.setPhysicsEngineParameter(
        numSolverIterations=settings.solver_iterations,
        solverResidualThreshold=SOLVER_RESIDUAL,
        deterministicOverlappingPairs=1,
        **kw,
    )


def _add_floor(kw: dict[str, int], scene: Scene, friction: float) -> int | None:
    """The scene's floor as a static slab of friction ``friction``; None without a floor."""
    if scene.floor is None:
        return None
    # A thick box, not a GEOM_PLANE: box–plane contacts start from a single point
    # (a resting cube tips on its first step); box–box gives the full face.
    slab = pybullet.createCollisionShape(
        pybullet.GEOM_BOX, halfExtents=[FLOOR_HALF_WIDTH, FLOOR_HALF_WIDTH, 1.0], **kw
    )
    orientation = _quat_z_to(scene.floor.normal)
    # The slab's centre, half its thickness (1 m) below the floor's point.
    below = np.asarray(scene.floor.point) - np.asarray(scene.floor.normal) / np.linalg.norm(
        scene.floor.normal
    )
    floor = pybullet.createMultiBody(0.0, slab, -1, below.tolist(), orientation, **kw)
    pybullet.changeDynamics(floor, -1, lateralFriction=friction, **kw)
    return floor


def _add_objects(kw: dict[str, int], scene: Scene, floor_friction: float) -> dict[str, int]:
    """The scene's objects as free boxes, by name (pybullet body ids), undamped."""
    objects = {}
    for obj in scene.objects:
        box = pybullet.createCollisionShape(
            pybullet.GEOM_BOX, halfExtents=list(np.asarray(obj.size) / 2), **kw
        )
        uid = pybullet.createMultiBody(obj.mass, box, -1, obj.position, [0, 0, 0, 1], **kw)
        pybullet.changeDynamics(uid, -1, lateralFriction=obj.friction / floor_friction, **kw)
        pybullet.changeDynamics(uid, -1, linearDamping=0.0, angularDamping=0.0, **kw)
        objects[obj.name] = uid
    return objects


# The multibody's links ------------------------------------------------------------------
@dataclass
class _Links:
    """The multibody's links as ``createMultiBody`` takes them, in the order they are
    created (pybullet reorders them depth first), with each movable joint's spring and
    the floor spheres."""

    masses: list[float] = field(default_factory=list)  # kg
    shapes: list[int] = field(default_factory=list)  # collision shape, -1: none
    positions: list[list[float]] = field(default_factory=list)  # in the parent's frame, m
    orientations: list[list[float]] = field(default_factory=list)  # (x, y, z, w)
    coms: list[list[float]] = field(default_factory=list)  # centre of mass, own frame, m
    parents: list[int] = field(default_factory=list)  # the parent's index + 1 (0: base)
    types: list[int] = field(default_factory=list)  # pybullet joint type
    axes: list[list[float]] = field(default_factory=list)  # joint axis, own frame
    inertias: list[list[float]] = field(default_factory=list)  # principal, kg·m²
    groups: list[int] = field(default_factory=list)  # collision group bit, 0: none
    joints: list[int] = field(default_factory=list)  # each movable joint's link
    # Per movable joint: N·m/rad (N/m for the base), N·m·s/rad (N·s/m), (n_bend,) N·m².
    stiffness: list[float] = field(default_factory=list)
    damping: list[float] = field(default_factory=list)
    gear: list[np.ndarray] = field(default_factory=list)
    # The floor spheres: (link, -1 for a floating base; centre in its frame, m;
    # radius, m).
    spheres: list[tuple[int, tuple[float, ...], float]] = field(default_factory=list)

    def add(
        self,
        mass: float,
        shape: int,
        position: Sequence[float],
        orientation: Sequence[float],
        com: Sequence[float],
        parent: int,
        joint_type: int,
        axis: Sequence[float],
        inertia: Sequence[float],
        group: int,
    ) -> int:
        """A link on a joint to link ``parent`` (-1: the base); returns its index."""
        self.masses.append(mass)
        self.shapes.append(shape)
        self.positions.append(list(position))
        self.orientations.append(list(orientation))
        self.coms.append(list(com))
        self.parents.append(parent + 1)
        self.types.append(joint_type)
        self.axes.append(list(axis))
        self.inertias.append(list(inertia))
        self.groups.append(group)
        if joint_type != pybullet.JOINT_FIXED:
            self.joints.append(len(self.masses) - 1)
        return len(self.masses) - 1

    def add_fixed(self, shape: int, position: Sequence[float], parent: int, group: int) -> int:
        """A massless link welded to ``parent``, carrying a shape with its own filter."""
        return self.add(
            HINGE_MASS,
            shape,
            position,
            _IDENTITY,
            _ORIGIN,
            parent,
            pybullet.JOINT_FIXED,
            [0, 0, 1],
            [HINGE_INERTIA] * 3,
            group,
        )

    def add_spring(self, stiffness: float, damping: float, gear: np.ndarray) -> None:
        """The spring of the movable joint added last."""
        self.stiffness.append(stiffness)
        self.damping.append(damping)
        self.gear.append(gear)


@dataclass
class _Base:
    """The multibody's base: mass (kg), collision shape, frame position (m) and rotation,
    centre of mass in its frame (m), principal inertia (kg·m²). A clamped design's is an
    empty, fixed base."""

    mass: float = 0.0
    shape: int = -1
    position: Sequence[float] = _ORIGIN
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    com: Sequence[float] = _ORIGIN
    inertia: Sequence[float] = _ORIGIN


@dataclass(frozen=True)
class _Segment:
    """One segment's body: radius (m), capsule length (m, the cylinder's), mass (kg),
    principal inertia about its centre (kg·m²) and collision shape (-1: none)."""

    radius: float
    length: float
    mass: float
    inertia: tuple[float, float, float]
    capsule: int


class _Chain:
    """Lays out a design's links (:class:`_Links`) beam by beam, parents first."""

    def __init__(
        self,
        kw: dict[str, int],
        design: RobotDesign,
        scene: Scene,
        dt: float,
        settings: PybulletSettings,
    ) -> None:
        self.kw, self.design, self.settings = kw, design, settings
        self.skeleton = Skeleton.from_design(design)
        self.h, self.theta = dt / settings.substeps, settings.implicit_stiffness
        self.scale = armature(design, settings)
        self.tip_children = {beam.parent for beam in design.beams if not beam.from_start}
        # Collision shapes as on MuJoCo: the floor meets one sphere per frame, the objects
        # the capsules; capsules only where there are objects to meet them.
        self.with_capsules = bool(scene.objects)
        # The frame spheres meet the floor in the proxy's own implicit solve (the
        # simulation's module docstring), not in pybullet's.
        self.with_spheres = scene.floor is not None
        self.links = _Links()
        self.base = _Base()
        self.root_link, self.base_joint = -1, None
        self.origin = np.zeros(3)
        n_frames = len(self.skeleton.positions)
        self.frame_links = np.full(n_frames, -2)  # -2: not yet laid out
        self.frame_offset = np.zeros(n_frames)
        self.first_link: dict[str, int] = {}
        self.tip_link: dict[str, int] = {}

    def sphere(self, link: int, radius: float, centre: Sequence[float] = _ORIGIN) -> int:
        """Record a floor sphere of ``radius`` (m) at ``centre`` in ``link``'s frame (m)
        where spheres meet the floor; returns the pybullet shape it takes: none (-1)."""
        if self.with_spheres:
            self.links.spheres.append((link, tuple(centre), radius))
        return -1

    def add_base_slide(self) -> None:
        """The design's base, if any: a link on a prismatic joint along its axis, driven by
        the servo's gains and carrying its implicit terms as armature mass."""
        design, settings, h, theta = self.design, self.settings, self.h, self.theta
        if design.base is None:
            return
        self.origin = self.skeleton.positions[0]
        base_armature = self.scale * (h * settings.base_kv + theta * h * h * settings.base_kp)
        self.root_link = self.links.add(
            BASE_MASS + base_armature,
            -1,
            self.origin,
            _IDENTITY,
            _ORIGIN,
            -1,
            pybullet.JOINT_PRISMATIC,
            design.base.axis,
            [1e-6] * 3,
            0,
        )
        self.base_joint = len(self.links.joints) - 1
        self.links.add_spring(
            settings.base_kp, settings.base_kv, np.zeros(len(design.bending_dofs))
        )

    def add_beam(self, b: int) -> None:
        """Beam ``b``'s segments, hung from its parent (laid out before it)."""
        beam = self.design.beams[b]
        frames = self.skeleton.beam_frames[b]
        ds = beam.length / beam.n_segments
        parent_link, position, orientation = self._attachment(b)
        for i in range(beam.n_segments):
            link = self._add_segment(b, i, parent_link, position, orientation)
            if i == 0:
                self.first_link[beam.name] = link
            if self.frame_links[frames[i]] == -2:
                self.frame_links[frames[i]] = link
            parent_link, position, orientation = link, [ds, 0.0, 0.0], _IDENTITY
        self.tip_link[beam.name] = parent_link
        self.frame_links[frames[-1]] = parent_link
        self.frame_offset[frames[-1]] = ds

    def _attachment(self, b: int) -> tuple[int, Sequence[float], list[float]]:
        """Where beam ``b``'s first segment hangs: the parent link, and the beam's start
        frame in that link's frame (position, m; quaternion)."""
        design, skeleton = self.design, self.skeleton
        beam = design.beams[b]
        frames = skeleton.beam_frames[b]
        rotation = skeleton.rotations[frames[0]]
        if beam.parent is None:
            position = skeleton.positions[frames[0]] - self.origin
            return self.root_link, position, _quat_xyzw(rotation)
        parent_beam = next(x for x in design.beams if x.name == beam.parent)
        parent_rotation = skeleton.rotations[
            skeleton.beam_frames[design.beams.index(parent_beam)][0]
        ]
        if beam.from_start:
            parent_link, position = self.first_link[parent_beam.name], [0.0, 0.0, 0.0]
        else:
            dsp = parent_beam.length / parent_beam.n_segments
            parent_link, position = self.tip_link[parent_beam.name], [dsp, 0.0, 0.0]
        return parent_link, position, _quat_xyzw(parent_rotation.T @ rotation)

    def _add_segment(
        self,
        b: int,
        i: int,
        parent: int,
        position: Sequence[float],
        orientation: Sequence[float],
    ) -> int:
        """Segment ``i`` of beam ``b``, its start frame at ``position`` (m), ``orientation``
        in link ``parent``'s frame; returns the link that carries its capsule (-1: base)."""
        beam = self.design.beams[b]
        hinges = segment_hinges(self.design, self.skeleton, b, i)[:: hinge_order(i)]
        segment = self._segment(beam, i)
        if hinges:
            link = self._add_hinges(beam, hinges, segment, parent, position, orientation)
        else:
            link = self._add_floating_root(self.skeleton.beam_frames[b][0], segment)
        if self._free_tip(beam, i):
            self.sphere(link, segment.radius, (segment.length, 0.0, 0.0))
        return link

    def _free_tip(self, beam: Beam, i: int) -> bool:
        """Segment ``i`` ends a beam from whose tip nothing hangs."""
        return beam.name not in self.tip_children and i == beam.n_segments - 1

    def _segment(self, beam: Beam, i: int) -> _Segment:
        """Segment ``i``'s body: its radius tapers linearly along the beam; a free tip's
        capsule stops at the body's end instead of overhanging it."""
        ds = beam.length / beam.n_segments
        mass = beam.mass / beam.n_segments
        radius = beam.radius_start + (beam.radius_end - beam.radius_start) * (i + 0.5) / (
            beam.n_segments
        )
        end = max(ds - radius, ds / 2) if self._free_tip(beam, i) else ds
        capsule = self._capsule(radius, end) if self.with_capsules else -1
        return _Segment(radius, end, mass, _capsule_inertia(mass, radius, end), capsule)

    def _capsule(self, radius: float, length: float) -> int:
        """A capsule shape of ``radius`` (m) along the link's x axis, its cylinder from the
        link's origin to ``length`` (m)."""
        return pybullet.createCollisionShape(
            pybullet.GEOM_CAPSULE,
            radius=radius,
            height=length,
            collisionFramePosition=[length / 2, 0.0, 0.0],
            collisionFrameOrientation=[0.0, math.sqrt(0.5), 0.0, math.sqrt(0.5)],
            **self.kw,
        )

    def _add_floating_root(self, frame: int, segment: _Segment) -> int:
        """The floating root's first segment as the multibody's base, at skeleton frame
        ``frame``; its capsule rides on a welded link so that it can have the capsules'
        filter. Returns the base's link index, -1."""
        skeleton = self.skeleton
        self.base = _Base(
            segment.mass,
            self.sphere(-1, segment.radius),
            skeleton.positions[frame],
            skeleton.rotations[frame],
            [segment.length / 2, 0.0, 0.0],
            list(segment.inertia),
        )
        self.links.add_fixed(segment.capsule, [0.0, 0.0, 0.0], -1, _CAPSULE)
        return -1

    def _add_hinges(
        self,
        beam: Beam,
        hinges: list[Hinge],
        segment: _Segment,
        parent: int,
        position: Sequence[float],
        orientation: Sequence[float],
    ) -> int:
        """The segment's two revolute joints in series: the first on a massless link that
        carries the frame's floor sphere (turning leaves it in place), the second on the
        segment's capsule. Returns the capsule's link."""
        h, theta, scale = self.h, self.theta, self.scale
        # Contact armature: each joint's implicit terms H = hC + θh²K as rotational inertia
        # of the link behind it (see the simulation's module docstring).
        arm = [scale * (h * beam.damping_time + theta * h * h) * x.stiffness for x in hinges]
        # Each link's armature: its hinge's about that axis, half of it about the other two.
        link_arm = [a / 2 * (1 + np.abs(x.axis)) for a, x in zip(arm, hinges, strict=True)]
        bodies = (
            (
                HINGE_MASS,
                self.sphere(len(self.links.masses), segment.radius),
                _SPHERE,
                _ORIGIN,
                list(HINGE_INERTIA + link_arm[0]),
            ),
            (
                segment.mass,
                segment.capsule,
                _CAPSULE,
                [segment.length / 2, 0, 0],
                list(np.array(segment.inertia) + link_arm[1]),
            ),
        )
        link = parent
        for hinge, (mass, shape, group, com, inertia) in zip(hinges, bodies, strict=True):
            joint = pybullet.JOINT_REVOLUTE
            link = self.links.add(
                mass, shape, position, orientation, com, link, joint, hinge.axis, inertia, group
            )
            position, orientation = _ORIGIN, _IDENTITY
            self.links.add_spring(hinge.stiffness, hinge.damping, hinge.drive)
        return link


# The multibody ------------------------------------------------------------------------
def _create_body(kw: dict[str, int], base: _Base, links: _Links) -> int:
    """The multibody of ``base`` and ``links`` (no visual shapes); returns its body id."""
    n = len(links.masses)
    return pybullet.createMultiBody(
        baseMass=base.mass,
        baseCollisionShapeIndex=base.shape,
        baseVisualShapeIndex=-1,
        basePosition=list(base.position),
        baseOrientation=_quat_xyzw(base.rotation),
        baseInertialFramePosition=list(base.com),
        baseInertialFrameOrientation=list(_IDENTITY),
        linkMasses=links.masses,
        linkCollisionShapeIndices=links.shapes,
        linkVisualShapeIndices=[-1] * n,
        linkPositions=links.positions,
        linkOrientations=links.orientations,
        linkInertialFramePositions=links.coms,
        linkInertialFrameOrientations=[list(_IDENTITY)] * n,
        linkParentIndices=links.parents,
        linkJointTypes=links.types,
        linkJointAxis=links.axes,
        **kw,
    )


def _pybullet_index(kw: dict[str, int], body: int, n: int) -> np.ndarray:
    """(n,) pybullet's index of each of the ``n`` links in the order they were given:
    pybullet orders them depth first, naming its joint k + 1 after the link given k-th."""
    index = np.empty(n, dtype=np.int64)
    for j in range(n):
        index[int(pybullet.getJointInfo(body, j, **kw)[1][len("joint") :]) - 1] = j
    return index


def _set_dynamics(
    kw: dict[str, int],
    body: int,
    design: RobotDesign,
    chain: _Chain,
    index: np.ndarray,
    floor_friction: float,
) -> None:
    """No damping but the springs', the divergence speed limit, the links' (and a free
    base's) inertia, and the robot's friction (see :func:`_floor_friction`)."""
    # Body-wide settings in a call of their own: pybullet 3.2.7 given a link's mass together
    # with linearDamping, angularDamping or maxJointVelocity also sets the fixed base's mass
    # (it then becomes a floating base).
    pybullet.changeDynamics(
        body,
        -1,
        linearDamping=0.0,
        angularDamping=0.0,
        maxJointVelocity=MAX_JOINT_VELOCITY,
        **kw,
    )
    robot_friction = design.friction / floor_friction
    if design.floating:
        pybullet.changeDynamics(
            body,
            -1,
            localInertiaDiagonal=list(chain.base.inertia),
            lateralFriction=robot_friction,
            **kw,
        )
    for link, inertia in enumerate(chain.links.inertias):
        pybullet.changeDynamics(
            body,
            int(index[link]),
            localInertiaDiagonal=inertia,
            lateralFriction=robot_friction,
            jointDamping=0.0,
            **kw,
        )


def _set_collision_filters(
    kw: dict[str, int],
    body: int,
    groups: list[int],
    index: np.ndarray,
    objects: dict[str, int],
    floor: int | None,
) -> None:
    """Collision groups, as on MuJoCo: capsules meet the objects, objects meet everything,
    the robot never itself (pybullet would skip its self-pairs anyway, after the
    broadphase: filtering them saves time a step). The frame spheres are not pybullet
    shapes: they meet the floor in the proxy's own solve. ``groups`` are the links' in the
    order given, ``index`` pybullet's index of each."""
    masks = {0: 0, _SPHERE: 0, _CAPSULE: _OBJECT}
    for link, group in [(-1, 0), *zip(index, groups, strict=True)]:
        pybullet.setCollisionFilterGroupMask(body, int(link), group, masks[group], **kw)
    for uid in objects.values():
        pybullet.setCollisionFilterGroupMask(uid, -1, _OBJECT, _FLOOR | _OBJECT | _CAPSULE, **kw)
    if floor is not None:
        pybullet.setCollisionFilterGroupMask(floor, -1, _FLOOR, _OBJECT, **kw)


def _moved_by(parents: list[int], links: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """(len(links), len(joints)) bool: which of ``joints`` (links, in the order given) move
    each of ``links`` (-1: the base), that is its own and its ancestors'; ``parents`` as
    :attr:`_Links.parents`."""
    n = len(parents)
    ancestry = np.zeros((n + 1, n), dtype=bool)  # row c + 1: link c, row 0: base
    for link in range(n):
        ancestry[link + 1] = ancestry[parents[link]]
        ancestry[link + 1, link] = True
    return ancestry[links + 1][:, joints]


def _model(
    body: int, objects: dict[str, int], design: RobotDesign, chain: _Chain, index: np.ndarray
) -> _Model:
    """The built world's :class:`_Model`, the links' arrays put in pybullet's order
    (``index``: pybullet's index of each link given) and the joints in the dofs' order."""
    links = chain.links
    order = np.argsort(index[links.joints])
    created_joints = np.asarray(links.joints)[order]  # each dof's link, in the order given
    gear = np.array(links.gear).reshape(len(order), len(design.bending_dofs))[order]
    base_joint = chain.base_joint
    if base_joint is not None:
        base_joint = int(np.flatnonzero(order == base_joint)[0])
    sphere_links = np.array([c for c, _, _ in links.spheres], dtype=np.int64)
    return _Model(
        body=body,
        objects=objects,
        joints=index[links.joints][order].tolist(),
        floating=design.floating,
        base_com=np.asarray(chain.base.com, dtype=float),
        base_joint=base_joint,
        stiffness=np.array(links.stiffness)[order],
        damping=np.array(links.damping)[order],
        gear=gear,
        frame_links=np.where(chain.frame_links >= 0, index[np.maximum(chain.frame_links, 0)], -1),
        frame_offset=chain.frame_offset,
        joint_axes=np.array(links.axes, dtype=float)[created_joints].reshape(-1, 3),
        sphere_links=np.where(sphere_links >= 0, index[np.maximum(sphere_links, 0)], -1),
        sphere_centres=np.array([c for _, c, _ in links.spheres], dtype=float).reshape(-1, 3),
        sphere_radii=np.array([r for _, _, r in links.spheres], dtype=float),
        sphere_moves=_moved_by(links.parents, sphere_links, created_joints),
    )


def build(
    client: int, design: RobotDesign, scene: Scene, dt: float, settings: PybulletSettings
) -> _Model:
    """Build the design's proxy and the scene in pybullet client ``client`` for the time
    step ``dt``, s (``settings.substeps`` engine steps each)."""
    kw = {"physicsClientId": client}
    _configure_engine(kw, scene, dt, settings)
    floor_friction = _floor_friction(design, scene)
    floor = _add_floor(kw, scene, floor_friction)
    objects = _add_objects(kw, scene, floor_friction)
    chain = _Chain(kw, design, scene, dt, settings)
    chain.add_base_slide()
    for b in range(len(design.beams)):
        chain.add_beam(b)
    body = _create_body(kw, chain.base, chain.links)
    index = _pybullet_index(kw, body, len(chain.links.masses))
    _set_dynamics(kw, body, design, chain, index, floor_friction)
    _set_collision_filters(kw, body, chain.links.groups, index, objects, floor)
    model = _model(body, objects, design, chain, index)
    # Free the joints of pybullet's default velocity motors: the springs are torques.
    pybullet.setJointMotorControlArray(
        body, model.joints, pybullet.VELOCITY_CONTROL, forces=[0.0] * len(model.joints), **kw
    )
    return model
