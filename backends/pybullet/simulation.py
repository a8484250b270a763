"""The beam proxy on pybullet.

Model (built by :func:`build` with ``createMultiBody``; every proxy owns its DIRECT
clients, so two proxies in one process never share state):

- The skeleton of the MuJoCo proxy: each beam a chain of ``n_segments`` capsules; a
  segment hangs from its start frame by two revolute joints, local z (bending toward
  +y) then local −y (toward +z), linked through a massless link. The base is a link on
  a prismatic joint along the design's axis; a floating design's first segment is the
  multibody's free base instead (no hinges). Child beams hang from their parent's tip
  or (``from_start``) its first segment. pybullet orders the links depth first: the
  builder maps its own order onto pybullet's. A multibody does not collide with itself.
- Joint stiffness, damping and pre-curvature torques by the proxies' shared rule, as on
  MuJoCo (:func:`softproxy_bench.hinges.segment_hinges`). The base follows the
  rate-limited ramp with the same servo (``base_kp``, ``base_kv``, velocity feed-forward).
- Contact geometry as MuJoCo's for a floating design: the floor meets one sphere per
  frame (at each segment's start, at a free tip's end), solved with the springs (below);
  objects meet the capsules through pybullet. The Trunk's capsules meet floor and objects
  in pybullet, as calibrated.
- pybullet multiplies friction coefficients: floor and objects get √μ_o, the robot
  μ_robot / √μ_o (μ_o the smallest object coefficient), so robot–object is μ_robot,
  object–floor μ_o and robot–floor μ_robot (the larger, as MuJoCo takes it).
- The floor is a static slab whose top face is ``scene.floor``: a box resting on a
  GEOM_PLANE starts from one contact point and tips by 0.5° on its first step. The
  contact solver runs its iterations out (``SOLVER_RESIDUAL``).

Why the springs are implicit torques. pybullet has no joint springs; measured on the
Trunk (33 joints) at dt = 0.01 s:

- An explicit spring-damper in TORQUE_CONTROL diverges within three steps with 1, 10,
  100 and even 1000 substeps per dt: 0.05 s of damping on 1.5 g segments needs
  h < 2·I/c ≈ 5 µs, and 1000 substeps already cost 0.3 s of wall time per 0.01 s.
- POSITION_CONTROL motors (targets the rest angles, position gain dt/τ, velocity gain 1)
  are velocity constraints of the contact solver. They miss their targets by 0.85 rad
  at 20 solver iterations and by 0.06–0.3 rad at 200 (2.1 ms a step), 1–14 cm from
  MuJoCo's shape, and have no physical compliance (their stiffness scales as M/dt²).
- Chosen: linearly implicit Euler, (M + hC + θh²K) Δv = h(Gκ − Kq − Cv − b) − θh²Kv with
  the mass matrix M and bias b from pybullet, applied as the torque τ = M Δv/h + b that
  makes pybullet's own step give that Δv. Stable at any dt, it settles exactly on
  Kq = Gκ (arcs to round-off on the discrete circle) and matches MuJoCo's sag under
  gravity to 1e-6 m, for one mass matrix, two inverse-dynamics calls and a 33 × 33
  Cholesky solve a step.

Contact armature. pybullet's contact solver sees the chain's inertia (grams), not its
joint damping: a contact impulse of physical size kicked the distal joints to
100–300 rad/s and let the trunk sink 23 mm into the floor. Each link therefore carries,
as rotational inertia about its joint, that joint's implicit terms H = hC + θh²K (the
base link carries the base's as mass), so contacts meet the damped chain as MuJoCo's do.
The springs are still integrated with the physical M and b, read from a copy of the
chain without the armature in a second, never-stepped client, and the torque that makes
the armed body take that Δv is one inverse-dynamics call on it: free motion is
unchanged to round-off. With it the same floor presses and drags stay under 6 mm of
penetration and 8 rad/s.

Floating designs (the Multigait): floor contacts in the spring solve. The free base's six
dofs enter the same implicit solve (pybullet's mass matrix is [ω, v, joints] in the base
frame, its inverse dynamics returns [F, M, τ]; in free flight pybullet then gives the
joints' Δv to 1e-13). On the floor, pybullet's contact solver cannot take part: it sees
M, not A = M + hC + θh²K, so it cancels the spring torques (a curled leg stayed flat), and
the link armature that fixes this for the clamped Trunk loads the free base's rotation
30–300× (the gait ended 22 % of the length from MuJoCo's). The frame spheres are
therefore no pybullet shapes; each engine step (:meth:`PybulletProxy._floor_contacts`)
takes the spheres near the floor, their contact points' Jacobian J (one link-state
call: joint axes and origins, the base's [ω, v]) and solves, with the step's Cholesky
factor of A, the contact problem on W = J A⁻¹ Jᵀ — the springs, dampers and free base
are in the inertia the contacts meet, as in MuJoCo, where the contacts see the joints'
armature c·dt. The impulses are MuJoCo's pyramidal cone (edges n ± μ t, nonnegative
weights; μ = 0 normal only) regularized as MuJoCo's soft contacts (``contact_softness``,
``contact_time``), one NNLS solve. pybullet then steps with the contact forces applied
at their points and joint torques M Δv/h + b − Jᵀλ/h, which gives that Δv (the base's
share of the contact term is exactly Jᵀλ, since A and M differ in the joints only).
Why not the alternatives, measured on the Multigait at dt = 0.01 s:

- pybullet's POSITION_CONTROL motors are hard velocity constraints (btMultiBodyJointMotor:
  target joint velocity kp·(q* − q)/dt + v + kd·(v* − v), no constraint mixing): a hinge
  under 1e-3 N·m deflects < 1e-13 rad whatever kp (1e-3 … 0.1) — no gain stands for a
  stiffness E·I/ℓ, and the Multigait's legs must yield to its weight.
- Explicit spring–dampers need h < 2/λmax(M⁻¹C) = 1.1 µs (the connectors' in-plane
  damping on gram links; h < 0.33 ms for the stiffness alone): 9 000 substeps per 0.01 s.

Agreement with MuJoCo on the gait (12 env steps, 20 state points): 0.13 % of the length
mean, 0.36 % worst (dt = 0.01 s); walked 1.20 mm against MuJoCo's 1.48 mm, the reversed
gait −0.94 mm (MuJoCo −1.41), μ = 0: −0.013 mm (−0.012). Objects touching a floating
design's capsules meet it through pybullet's solver, which sees M alone (the Multigait
has none).

Known differences from MuJoCo: its contacts are soft and these are not, so dragging the
trunk over the floor at full base speed differs most (random actions: 0.7–2.2 % of the
length, mean over 10 steps); a cube flung by a fast sweep lands elsewhere.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import itertools
import math
import os
import sys
import tempfile
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_triangular as _solve_triangular
from scipy.linalg.lapack import dpotrf as _dpotrf
from scipy.linalg.lapack import dpotrs as _dpotrs
from scipy.optimize import nnls as _nnls

from softproxy_bench.design import RobotDesign, Scene
from softproxy_bench.hinges import segment_hinges
from softproxy_bench.simulation import SimulationDiverged, check_time_step
from softproxy_bench.skeleton import Skeleton, SkinnedProxy, hinge_order, orthonormal_frame
from softproxy_bench.vectors import cross


@contextlib.contextmanager
def _silenced(fd: int):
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
def _quiet(*fds: int):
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


def _connect() -> int:
    """A new DIRECT physics client, quietly (older builds print the banner again on
    stdout; stderr is kept, for pybullet's own error messages)."""
    with _quiet(1):
        return pybullet.connect(pybullet.DIRECT)


__all__ = ["PybulletParams", "PybulletProxy", "build", "time_step_limit"]

# Bound once: the step loop calls these 30 times per env step.
_joint_states = pybullet.getJointStates
_mass_matrix = pybullet.calculateMassMatrix
_inverse_dynamics = pybullet.calculateInverseDynamics
_motor_array = pybullet.setJointMotorControlArray
_step = pybullet.stepSimulation
_base_pose = pybullet.getBasePositionAndOrientation
_base_velocity = pybullet.getBaseVelocity
_link_states = pybullet.getLinkStates
_external_force = pybullet.applyExternalForce

# Collision bits, as on MuJoCo: the floor meets the objects and the robot's frame spheres;
# objects meet everything but the spheres; the robot's capsules meet objects only.
_FLOOR, _OBJECT, _CAPSULE, _SPHERE = 1, 2, 4, 8
BASE_MASS = 0.01  # kg, the base plate (as on MuJoCo)
HINGE_MASS = 1e-6  # kg, the massless link between a segment's two hinges
HINGE_INERTIA = 1e-12  # kg·m², its inertia
# pybullet's default 1e-7 stops the contact solver early at gram-scale impulses (a 4 g
# cube resting on the floor then spins at 0.1°/s); run the iterations out instead.
SOLVER_RESIDUAL = 1e-12
FLOOR_HALF_WIDTH = 2 * 10.0  # m, the floor slab (beyond the divergence box)
MAX_POSITION = 10.0  # m: a state point farther than this from the origin has diverged
# The floor contacts' regularization is at least this (relative): resting on 30 spheres the
# body is statically indeterminate and the contact problem otherwise singular.
MIN_SOFTNESS = 1e-6
MAX_JOINT_VELOCITY = 1e3  # rad/s, m/s: faster is divergence (pybullet would clamp at 100)
CLOSED = "this pybullet simulation was closed: make a new env"


@dataclass(frozen=True)
class PybulletParams:
    """Proxy parameters of the pybullet backend (calibration may tune them).

    Attributes:
        base_kp: base slide position gain, N/m (MuJoCo's servo).
        base_kv: base slide velocity gain, N·s/m.
        substeps: engine steps per ``dt``, each with its own implicit spring solve.
        solver_iterations: pybullet's contact solver iterations per engine step.
        implicit_stiffness: θ; 1 integrates the joint springs by backward Euler
            (stable at any dt), 0 only the damping, as MuJoCo's ``implicitfast``
            (stable while damping_time > dt / 2).
        contact_armature: scale of the rotational inertia each link carries for the
            contact solver, in units of its joint's implicit terms hC + θh²K; 0 turns
            it off (and the shadow client with it). A floating design carries none
            (see :func:`armature`).
        contact_time: a floating design's floor contacts (solved with the springs, see
            the module docstring) remove a penetration at this time constant, s (MuJoCo's
            ``solref`` time constant, 0.02 s); at least one engine step.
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


def armature(design: RobotDesign, params: PybulletParams) -> float:
    """The contact armature scale the proxy uses: ``params.contact_armature``, 0 for a
    floating design, whose free base would carry every link's armature as rotational
    inertia too (the Multigait's: 30–300× its own), which no joint term stands for."""
    return 0.0 if design.floating else params.contact_armature


def time_step_limit(
    design: RobotDesign, scene: Scene, params: PybulletParams | None = None
) -> tuple[float, str]:
    """The largest time step dt the proxy takes, s, and what sets it: the tightest of

    - the fastest ramp (a DoF's full range over its rate, 2κ_max/κ̇, or the base's range
      over its speed): the command is rate-limited per step, a longer step makes it a jump;
    - a floating design's soft floor contacts (solved with the springs, ρ > 0): the engine
      step h at which the sink ρ·g·h·max(contact_time, h) under the body's own weight
      reaches the smallest frame radius (the neutral fibre at the floor);
    - with θ < 1, twice the shortest hinge damping time (the stiffness explicit, as
      MuJoCo's ``implicitfast``); θ = 1 is stable at any step.

    pybullet's own contact solver (a clamped design's capsules) has no time constant to
    derive a limit from; the env's watchdog flags the penetration it lets through.
    """
    params = PybulletParams() if params is None else params
    low, high, rate = design.configuration_limits()
    ramp = float(np.min((high - low) / rate, initial=math.inf))  # inf: nothing to ramp
    limits = [(ramp, f"the fastest ramp, a DoF's full range at its rate ({ramp:.3g} s)")]
    steps, rho = params.substeps, params.contact_softness
    g = float(np.linalg.norm(scene.gravity))
    if design.floating and scene.floor is not None and rho > 0 and g > 0:
        radii = [r for beam in design.beams for r in (beam.radius_start, beam.radius_end)]
        r, tau = min(radii), params.contact_time
        # ρ g h max(τ, h) = r: h = r / (ρ g τ) while that is under τ, else √(r / (ρ g)).
        h = r / (rho * g * tau) if r / (rho * g * tau) <= tau else math.sqrt(r / (rho * g))
        limits.append(
            (
                steps * h,
                f"a soft contact's sink ρ·g·h·max(contact_time, h) under the body's weight "
                f"(ρ = {rho:.3g}) reaching the smallest radius, {r * 1e3:.3g} mm",
            )
        )
    if params.implicit_stiffness < 1:
        tau = min(beam.damping_time for beam in design.beams)
        limits.append((2 * steps * tau, "twice the shortest hinge damping time (θ < 1)"))
    return min(limits)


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


def _quat_z_to(normal) -> list[float]:
    """pybullet quaternion rotating +z onto ``normal``."""
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    axis = np.cross([0.0, 0.0, 1.0], n)
    s, c = np.linalg.norm(axis), n[2]
    if s < 1e-12:
        return [0.0, 0.0, 0.0, 1.0] if c > 0 else [1.0, 0.0, 0.0, 0.0]
    half = math.atan2(s, c) / 2
    return [*(axis / s * math.sin(half)), math.cos(half)]


def _matrices(quats: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotation matrices of (n, 4) unit quaternions (x, y, z, w)."""
    x, y, z, w = quats.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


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
    # A floating design's floor spheres (none otherwise): link (-1: the base), centre in
    # that link's frame (the base's: its frame origin's), radius, and which joints move it.
    sphere_links: np.ndarray  # (S,)
    sphere_centres: np.ndarray  # (S, 3) m
    sphere_radii: np.ndarray  # (S,) m
    sphere_moves: np.ndarray  # (S, joints) bool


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


def build(
    client: int, design: RobotDesign, scene: Scene, dt: float, params: PybulletParams
) -> _Model:
    """Build the design's proxy and the scene in pybullet client ``client``."""
    kw = {"physicsClientId": client}
    pybullet.setTimeStep(dt / params.substeps, **kw)
    pybullet.setGravity(*scene.gravity, **kw)
    pybullet.setPhysicsEngineParameter(
        numSolverIterations=params.solver_iterations,
        solverResidualThreshold=SOLVER_RESIDUAL,
        deterministicOverlappingPairs=1,
        **kw,
    )
    floor_friction = _floor_friction(design, scene)
    if scene.floor is not None:
        # A thick box, not a GEOM_PLANE: box–plane contacts start from a single point
        # (the resting cube tips by 0.5° on its first step); box–box gives the full face.
        slab = pybullet.createCollisionShape(
            pybullet.GEOM_BOX, halfExtents=[FLOOR_HALF_WIDTH, FLOOR_HALF_WIDTH, 1.0], **kw
        )
        orientation = _quat_z_to(scene.floor.normal)
        below = np.asarray(scene.floor.point) - np.asarray(scene.floor.normal) / np.linalg.norm(
            scene.floor.normal
        )
        floor = pybullet.createMultiBody(0.0, slab, -1, below.tolist(), orientation, **kw)
        pybullet.changeDynamics(floor, -1, lateralFriction=floor_friction, **kw)
    objects = {}
    for obj in scene.objects:
        box = pybullet.createCollisionShape(
            pybullet.GEOM_BOX, halfExtents=list(np.asarray(obj.size) / 2), **kw
        )
        uid = pybullet.createMultiBody(obj.mass, box, -1, obj.position, [0, 0, 0, 1], **kw)
        pybullet.changeDynamics(
            uid,
            -1,
            lateralFriction=obj.friction / floor_friction,
            **kw,
        )
        pybullet.changeDynamics(uid, -1, linearDamping=0.0, angularDamping=0.0, **kw)
        objects[obj.name] = uid

    skeleton = Skeleton.from_design(design)
    h, theta = dt / params.substeps, params.implicit_stiffness
    scale = armature(design, params)
    tip_children = {beam.parent for beam in design.beams if not beam.from_start}
    n_bend = len(design.bending_dofs)
    identity = [0.0, 0.0, 0.0, 1.0]
    # Collision shapes as on MuJoCo for a floating design: the floor meets one sphere per
    # frame, the objects the capsules. The Trunk's capsules meet the floor too, as they
    # did when its agreement with MuJoCo was measured. Shapes only where something can
    # meet them.
    with_capsules = bool(scene.objects) or (scene.floor is not None and not design.floating)
    # A floating design's frame spheres meet the floor in the proxy's own implicit solve
    # (the module docstring), not in pybullet's: (created link or -1 for the base, centre
    # in that link's frame, radius).
    spheres: list[tuple[int, tuple[float, float, float], float]] = []
    with_spheres = scene.floor is not None and design.floating

    def sphere(link, radius, centre=(0.0, 0.0, 0.0)):
        if with_spheres:
            spheres.append((link, tuple(centre), radius))
        return -1

    # Link arrays for createMultiBody; a link's parent is given as its index + 1 (0: base).
    masses, shapes, positions, orientations, com_positions = [], [], [], [], []
    parents, types, axes, inertias, groups = [], [], [], [], []
    stiffness, damping, gear, joints = [], [], [], []

    def add_link(mass, shape, position, orientation, com, parent, joint_type, axis, inertia, group):
        masses.append(mass)
        shapes.append(shape)
        positions.append(list(position))
        orientations.append(list(orientation))
        com_positions.append(list(com))
        parents.append(parent + 1)
        types.append(joint_type)
        axes.append(list(axis))
        inertias.append(list(inertia))
        groups.append(group)
        if joint_type != pybullet.JOINT_FIXED:
            joints.append(len(masses) - 1)
        return len(masses) - 1

    def add_fixed(shape, position, parent, group):
        """A massless link welded to ``parent``, carrying a shape with its own filter."""
        return add_link(
            HINGE_MASS,
            shape,
            position,
            identity,
            [0, 0, 0],
            parent,
            pybullet.JOINT_FIXED,
            [0, 0, 1],
            [HINGE_INERTIA] * 3,
            group,
        )

    root_link, base_joint = -1, None
    origin = np.zeros(3)
    if design.base is not None:
        origin = skeleton.positions[0]
        base_armature = scale * (h * params.base_kv + theta * h * h * params.base_kp)
        root_link = add_link(
            BASE_MASS + base_armature,
            -1,
            origin,
            identity,
            [0, 0, 0],
            -1,
            pybullet.JOINT_PRISMATIC,
            design.base.axis,
            [1e-6] * 3,
            0,
        )
        base_joint = len(joints) - 1
        stiffness.append(params.base_kp)
        damping.append(params.base_kv)
        gear.append(np.zeros(n_bend))

    base = None  # the floating base: (mass, shape, position, orientation, com, inertia)
    frame_links = np.full(len(skeleton.positions), -2)
    frame_offset = np.zeros(len(skeleton.positions))
    first_link: dict[str, int] = {}
    tip_link: dict[str, int] = {}
    for b, beam in enumerate(design.beams):
        frames = skeleton.beam_frames[b]
        rotation = skeleton.rotations[frames[0]]
        ds = beam.length / beam.n_segments
        segment_mass = beam.mass / beam.n_segments
        parent_beam = None
        if beam.parent is not None:
            parent_beam = next(x for x in design.beams if x.name == beam.parent)
        for i in range(beam.n_segments):
            if i > 0:
                position, orientation = [ds, 0.0, 0.0], identity
            elif parent_beam is None:
                parent_link = root_link
                position = skeleton.positions[frames[0]] - origin
                orientation = _quat_xyzw(rotation)
            else:
                parent_rotation = skeleton.rotations[
                    skeleton.beam_frames[design.beams.index(parent_beam)][0]
                ]
                if beam.from_start:
                    parent_link, position = first_link[parent_beam.name], [0.0, 0.0, 0.0]
                else:
                    dsp = parent_beam.length / parent_beam.n_segments
                    parent_link, position = tip_link[parent_beam.name], [dsp, 0.0, 0.0]
                orientation = _quat_xyzw(parent_rotation.T @ rotation)
            hinges = segment_hinges(design, skeleton, b, i)[:: hinge_order(i)]
            radius = beam.radius_start + (beam.radius_end - beam.radius_start) * (i + 0.5) / (
                beam.n_segments
            )
            # The free tip's capsule stops at the body's end instead of overhanging it.
            free_tip = beam.name not in tip_children and i == beam.n_segments - 1
            end = max(ds - radius, ds / 2) if free_tip else ds
            capsule = -1
            if with_capsules:
                capsule = pybullet.createCollisionShape(
                    pybullet.GEOM_CAPSULE,
                    radius=radius,
                    height=end,
                    collisionFramePosition=[end / 2, 0.0, 0.0],
                    collisionFrameOrientation=[0.0, math.sqrt(0.5), 0.0, math.sqrt(0.5)],
                    **kw,
                )
            axial, transverse, _ = _capsule_inertia(segment_mass, radius, end)
            if not hinges:
                # The floating root's first segment is the multibody's base; its capsule
                # rides on a welded link so that it can have the capsules' filter.
                base = (segment_mass, sphere(-1, radius), skeleton.positions[frames[0]], rotation)
                base += ([end / 2, 0.0, 0.0], [axial, transverse, transverse])
                link = -1
                add_fixed(capsule, [0.0, 0.0, 0.0], link, _CAPSULE)
            else:
                # Contact armature: each joint's implicit terms H = hC + θh²K as
                # rotational inertia of the link behind it (see the module docstring).
                arm = [
                    scale * (h * beam.damping_time + theta * h * h) * x.stiffness for x in hinges
                ]
                # Each link's armature: its hinge's about that axis, half of it about the
                # other two.
                link_arm = [a / 2 * (1 + np.abs(x.axis)) for a, x in zip(arm, hinges, strict=True)]
                link = parent_link
                for hinge, mass, shape, group, com, inertia in (
                    (
                        hinges[0],
                        HINGE_MASS,
                        sphere(len(masses), radius),  # the frame's: turning leaves it in place
                        _SPHERE,
                        [0, 0, 0],
                        list(HINGE_INERTIA + link_arm[0]),
                    ),
                    (
                        hinges[1],
                        segment_mass,
                        capsule,
                        _CAPSULE,
                        [end / 2, 0, 0],
                        list(np.array([axial, transverse, transverse]) + link_arm[1]),
                    ),
                ):
                    link = add_link(
                        mass,
                        shape,
                        position,
                        orientation,
                        com,
                        link,
                        pybullet.JOINT_REVOLUTE,
                        hinge.axis,
                        inertia,
                        group,
                    )
                    position, orientation = [0.0, 0.0, 0.0], identity
                    stiffness.append(hinge.stiffness)
                    damping.append(hinge.damping)
                    gear.append(hinge.drive)
            if free_tip:
                sphere(link, radius, (end, 0.0, 0.0))
            if i == 0:
                first_link[beam.name] = link
            if frame_links[frames[i]] == -2:
                frame_links[frames[i]] = link
            parent_link = link
        tip_link[beam.name] = parent_link
        frame_links[frames[-1]] = parent_link
        frame_offset[frames[-1]] = ds

    n = len(masses)
    if base is None:
        base = (0.0, -1, [0.0, 0.0, 0.0], np.eye(3), [0.0, 0.0, 0.0], [0.0] * 3)
    base_mass, base_shape, base_position, base_rotation, base_com, base_inertia = base
    body = pybullet.createMultiBody(
        baseMass=base_mass,
        baseCollisionShapeIndex=base_shape,
        baseVisualShapeIndex=-1,
        basePosition=list(base_position),
        baseOrientation=_quat_xyzw(base_rotation),
        baseInertialFramePosition=list(base_com),
        baseInertialFrameOrientation=identity,
        linkMasses=masses,
        linkCollisionShapeIndices=shapes,
        linkVisualShapeIndices=[-1] * n,
        linkPositions=positions,
        linkOrientations=orientations,
        linkInertialFramePositions=com_positions,
        linkInertialFrameOrientations=[identity] * n,
        linkParentIndices=parents,
        linkJointTypes=types,
        linkJointAxis=axes,
        **kw,
    )
    # pybullet orders the links depth first (its joint k + 1 is the link given k-th):
    # created index -> pybullet's, the joints in pybullet's (the dofs') order.
    index = np.empty(n, dtype=np.int64)
    for j in range(n):
        index[int(pybullet.getJointInfo(body, j, **kw)[1][len("joint") :]) - 1] = j
    order = np.argsort(index[joints])
    created_joints = np.asarray(joints)[order]  # each dof's link, in created indices
    joints = index[joints][order].tolist()
    stiffness, damping = np.array(stiffness)[order], np.array(damping)[order]
    gear = np.array(gear).reshape(len(order), n_bend)[order]
    if base_joint is not None:
        base_joint = int(np.flatnonzero(order == base_joint)[0])
    frame_links = np.where(frame_links >= 0, index[np.maximum(frame_links, 0)], -1)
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
            body, -1, localInertiaDiagonal=list(base_inertia), lateralFriction=robot_friction, **kw
        )
    for link in range(n):
        pybullet.changeDynamics(
            body,
            int(index[link]),
            localInertiaDiagonal=inertias[link],
            lateralFriction=robot_friction,
            jointDamping=0.0,
            **kw,
        )
    # Collision groups, as on MuJoCo: frame spheres meet the floor, capsules the objects,
    # the robot never itself (pybullet would skip its self-pairs anyway, after the
    # broadphase: this saves ≈ 14 % a step).
    # A floating design's spheres are not pybullet shapes: they meet the floor in the
    # proxy's own solve.
    masks = {0: 0, _SPHERE: 0, _CAPSULE: _OBJECT | (0 if design.floating else _FLOOR)}
    for link, group in [(-1, 0), *zip(index, groups, strict=True)]:
        pybullet.setCollisionFilterGroupMask(body, int(link), group, masks[group], **kw)
    for uid in objects.values():
        pybullet.setCollisionFilterGroupMask(uid, -1, _OBJECT, _FLOOR | _OBJECT | _CAPSULE, **kw)
    if scene.floor is not None:
        robot = 0 if design.floating else _CAPSULE
        pybullet.setCollisionFilterGroupMask(floor, -1, _FLOOR, _OBJECT | robot, **kw)
    # The spheres' kinematics: which dofs move each one (its link's and its ancestors').
    ancestry = np.zeros((n + 1, n), dtype=bool)  # row c + 1: created link c, row 0: base
    for link in range(n):
        ancestry[link + 1] = ancestry[parents[link]]
        ancestry[link + 1, link] = True
    sphere_links = np.array([c for c, _, _ in spheres], dtype=np.int64)
    moves = ancestry[sphere_links + 1][:, created_joints]
    # Free the joints of pybullet's default velocity motors: the springs are torques.
    pybullet.setJointMotorControlArray(
        body, joints, pybullet.VELOCITY_CONTROL, forces=[0.0] * len(joints), **kw
    )
    return _Model(
        body=body,
        objects=objects,
        joints=joints,
        floating=design.floating,
        base_com=np.asarray(base_com, dtype=float),
        base_joint=base_joint,
        stiffness=stiffness,
        damping=damping,
        gear=gear,
        frame_links=frame_links,
        frame_offset=frame_offset,
        joint_axes=np.array(axes, dtype=float)[created_joints].reshape(-1, 3),
        sphere_links=np.where(sphere_links >= 0, index[np.maximum(sphere_links, 0)], -1),
        sphere_centres=np.array([c for _, c, _ in spheres], dtype=float).reshape(-1, 3),
        sphere_radii=np.array([r for _, _, r in spheres], dtype=float),
        sphere_moves=moves,
    )


class PybulletProxy(SkinnedProxy):
    """Simulation of a design's beam proxy on pybullet (see the module docstring); its
    command is a proxy's configuration (:class:`~softproxy_bench.simulation.Simulation`).

    Args:
        design, scene: what to build.
        dt: simulation time step, s, at most :func:`time_step_limit`.
        params: the backend's proxy parameters (:class:`PybulletParams`).
    """

    fidelity = "proxy"

    @staticmethod
    def max_dt(design: RobotDesign, scene: Scene, params: PybulletParams | None = None) -> float:
        """The largest time step the proxy takes, s (:func:`time_step_limit`)."""
        return time_step_limit(design, scene, params)[0]

    @staticmethod
    def supports(design: RobotDesign) -> bool:
        """Every design: clamped or base-driven skeletons (the Trunk) and floating ones
        (the Multigait, whose floor contacts are solved with the springs), branched or
        not, circular or rectangular sections (see the module docstring)."""
        return True

    def __init__(
        self,
        design: RobotDesign,
        scene: Scene,
        dt: float = 0.01,
        *,
        params: PybulletParams | None = None,
    ) -> None:
        self.params = PybulletParams() if params is None else params
        check_time_step(dt, *time_step_limit(design, scene, self.params))
        self.design, self.scene = design, scene
        self._dt = float(dt)
        self._client = -1
        self._init_skeleton(design)
        self._n_bend = len(design.bending_dofs)
        self._client = _connect()
        if self._client < 0:
            raise RuntimeError("pybullet could not open a DIRECT physics client")
        # The chain without the contact armature, never stepped: its mass matrix and bias
        # are the physical ones the springs are integrated with.
        self._shadow = -1
        if armature(design, self.params) > 0:
            self._shadow = _connect()
            if self._shadow < 0:
                raise RuntimeError("pybullet could not open a DIRECT physics client")
            self._shadow_body = build(
                self._shadow,
                design,
                Scene(gravity=scene.gravity),
                self._dt,
                dataclasses.replace(self.params, contact_armature=0.0),
            ).body
        self.reset()

    # World -------------------------------------------------------------------------------
    def _build(self) -> None:
        """(Re)build the world in this proxy's client from the design and the scene."""
        kw = {"physicsClientId": self._client}
        pybullet.resetSimulation(**kw)
        self._model = model = build(self._client, self.design, self.scene, self._dt, self.params)
        self._kw = kw
        self._joints = model.joints
        n = len(model.joints)
        # The dynamics' state: 6 base dofs (angular, then linear velocity, in the base
        # frame: pybullet's order for a floating base) before the joints.
        self._nb = nb = 6 if model.floating else 0
        self._zeros = [0.0] * (n + nb)
        self._n, self._nn = n + nb, (n + nb) ** 2
        h = self._dt / self.params.substeps
        theta = self.params.implicit_stiffness
        self._h, self._inv_h = h, 1.0 / h
        self._hk = h * model.stiffness
        self._hc = h * model.damping + theta * h * h * model.stiffness
        self._implicit = np.diag(np.concatenate([np.zeros(nb), self._hc]))
        links = model.frame_links
        self._base_frames = np.flatnonzero(links < 0)
        self._link_frames = np.flatnonzero(links >= 0)
        unique, self._frame_index = np.unique(links[self._link_frames], return_inverse=True)
        self._links = unique.tolist()
        self._frame_offset = model.frame_offset
        # Physical masses of the base and of every link, kg (the centre of mass): the
        # shadow chain's, where the stepped one carries the contact armature as mass.
        body, client = model.body, self._client
        if self._shadow >= 0:
            body, client = self._shadow_body, self._shadow
        n_links = pybullet.getNumJoints(body, physicsClientId=client)
        self._masses = np.array(
            [
                pybullet.getDynamicsInfo(body, link, physicsClientId=client)[0]
                for link in range(-1, n_links)
            ]
        )
        # A floating design's floor contacts (see _floor_contacts).
        self._spheres = len(model.sphere_radii) > 0
        if self._spheres:
            floor = self.scene.floor
            basis = orthonormal_frame(floor.normal).T  # rows: normal, two tangents
            self._basis, self._floor_point = basis, np.asarray(floor.point, dtype=float)
            # The step reads every joint's link frame (in dof order, which is pybullet's
            # link order); a sphere rides one of them or the base.
            joints = np.asarray(self._joints)
            assert np.all(np.diff(joints) > 0)
            self._sphere_rows = np.searchsorted(joints, np.maximum(model.sphere_links, 0))
            self._on_base = model.sphere_links < 0
            mu = self.design.friction
            # Pyramid edges n ± μ t of each contact (MuJoCo's pyramidal cone); μ = 0:
            # normal only.
            self._edges = (
                np.array([[1.0, 1.0, 1.0, 1.0], [mu, -mu, 0.0, 0.0], [0.0, 0.0, mu, -mu]])
                if mu > 0
                else np.array([[1.0], [0.0], [0.0]])
            )

    # Simulation protocol -------------------------------------------------------------------
    @property
    def dt(self) -> float:
        return self._dt

    @property
    def time(self) -> float:
        return self._time

    def _require_open(self) -> None:
        """Refuse a call after :meth:`close` with one clear error (pybullet's own, "Not
        connected to physics server", names no cause; the other backends keep working)."""
        if self._client < 0:
            raise RuntimeError(CLOSED)

    def reset(self) -> None:
        self._require_open()
        # A rebuild, not a state reset: pybullet's contact caches (points, warm-start
        # impulses) would otherwise carry the last episode into the next.
        self._build()
        self._time = 0.0
        self._frames_changed()
        self._reset_command()

    def actuate(self, command: np.ndarray) -> None:
        """Set the target configuration (clipped to the design's limits); refused once closed."""
        self._require_open()
        super().actuate(command)

    def step(self, n: int = 1) -> None:
        self._require_open()
        dt = self._dt
        commanded = self._ramp.ramp(self._commanded, self._target, n, dt)
        # Per step: the pre-curvature torques, and the base reference position and velocity.
        model = self._model
        drive = commanded[:, : self._n_bend] @ model.gear.T  # (n, joints)
        q_ref = np.zeros_like(drive)
        v_ref = np.zeros_like(drive)
        if model.base_joint is not None:
            base = commanded[:, -1]
            q_ref[:, model.base_joint] = base
            v_ref[:, model.base_joint] = np.diff(base, prepend=self._commanded[-1]) / dt
        drive += model.stiffness * q_ref + model.damping * v_ref
        drive = np.pad(drive, ((0, 0), (self._nb, 0)))  # a floating base: no drive
        self._frames_changed()
        try:
            for row in drive:
                for _ in range(self.params.substeps):
                    self._substep(row)
                self._time += dt
        finally:
            self._commanded = commanded[-1].copy()
        self._check()

    def _substep(self, drive: np.ndarray) -> None:
        """One engine step with the joint springs and dampers integrated implicitly.

        Linearly implicit Euler on M(q) v' = drive − K q − C v − b(q, v):
        (M + hC + θh²K) Δv = h (drive − K q − C v − b) − θh²K v, then the torque that makes
        pybullet's own explicit step give that Δv, τ = M Δv / h + b (b: gravity, Coriolis).
        A floating base's 6 dofs take part (no spring, no drive): its rows of τ are zero
        for the physical M and b (measured: pybullet's step then gives the joints' Δv
        to 1e-13 in free flight). Contacts act on top, through pybullet's constraint
        solver.
        """
        body, joints, kw = self._model.body, self._joints, self._kw
        states = _joint_states(body, joints, **kw)
        q = [s[0] for s in states]
        v = [s[1] for s in states]
        n, nn, nb, chain = self._n, self._nn, self._nb, itertools.chain.from_iterable
        q_id = q
        if nb:
            position, quat = _base_pose(body, **kw)
            linear, angular = _base_velocity(body, **kw)
            rotation = _matrices(np.array([quat]))[0]
            # Inverse dynamics takes the base pose (position, quaternion) before the joints.
            q_id = [*position, *quat, *q]
            # Velocities: the base's angular, then linear, in its own frame.
            v = [*(np.array(angular) @ rotation), *(np.array(linear) @ rotation), *v]
        # The physical mass matrix and bias: the shadow's, or the body's without armature.
        source = (
            (self._shadow_body, {"physicsClientId": self._shadow})
            if self._shadow >= 0
            else (body, kw)
        )
        mass = np.fromiter(chain(_mass_matrix(source[0], q, **source[1])), float, nn).reshape(n, n)
        bias = self._generalized(_inverse_dynamics(source[0], q_id, v, self._zeros, **source[1]))
        rhs = self._h * (drive - bias)
        rhs[nb:] -= self._hk * np.array(q) + self._hc * np.array(v[nb:])
        factor, info = _dpotrf(mass + self._implicit, lower=1, clean=0, overwrite_a=1)
        if info != 0:
            raise SimulationDiverged(f"pybullet state became non-finite at t = {self._time:.3f} s")
        dv, info = _dpotrs(factor, rhs, lower=1)
        contact = None
        if self._spheres:
            dv, contact = self._floor_contacts(factor, np.asarray(v) + dv, dv, position, rotation)
        if self._shadow >= 0:
            # M_armed Δv/h + b_armed, by inverse dynamics of the body that is stepped.
            torque = self._generalized(
                _inverse_dynamics(body, q_id, v, (dv * self._inv_h).tolist(), **kw)
            )
        else:
            torque = mass @ dv * self._inv_h + bias
        if contact is not None:
            # The contact forces act on the links at their points; the joints take the
            # rest of the torque that gives Δv (the base's share is theirs exactly).
            generalized, links, points, forces = contact
            torque -= generalized * self._inv_h
            for link, point, force in zip(links, points, forces, strict=True):
                _external_force(body, link, force, point, pybullet.WORLD_FRAME, **kw)
        if info != 0 or not math.isfinite(torque.sum()):
            raise SimulationDiverged(f"pybullet state became non-finite at t = {self._time:.3f} s")
        _motor_array(body, joints, pybullet.TORQUE_CONTROL, forces=torque[nb:].tolist(), **kw)
        _step(**kw)

    def _floor_contacts(self, factor, v_free, dv, com, rotation):
        """The floor's impulses on the spheres, solved with the implicit springs.

        With A = M + hC + θh²K (Cholesky ``factor``) and J the contact points' Jacobian
        in (normal, tangent, tangent) rows, the contact velocities after the step are
        u = J v_free + W λ, W = J A⁻¹ Jᵀ: the contacts meet the chain's implicit inertia,
        springs and dampers included, not its bare mass. The impulses are nonnegative
        combinations λ = E β of the pyramid's edges n ± μ t (MuJoCo's pyramidal cone),
        the convex problem min ½ βᵀ(EᵀWE + R)β + βᵀEᵀ(J v_free − b), β ≥ 0, with the
        regularization R = ρ diag(EᵀWE) and the normal target b: −gap/h for an open
        gap (it may close, not cross), depth/max(contact_time, h) for a penetration.

        Returns:
            (Δv with the contacts, (Jᵀλ, links, world points, world forces λ/h)), or
            (Δv, None) when no sphere is near the floor.
        """
        model, params, h = self._model, self.params, self._h
        points, gaps, jac = self._sphere_contacts(com, rotation)
        u = jac @ v_free  # (S, 3): normal, tangents
        active = gaps + h * np.minimum(u[:, 0], 0.0) < params.contact_margin
        if not active.any():
            return dv, None
        jac, u, gaps = jac[active], u[active], gaps[active]
        a = len(gaps)
        rows = jac.reshape(3 * a, self._n)
        y, _ = _dpotrs(factor, rows.T, lower=1)  # A⁻¹ Jᵀ
        w = (rows @ y).reshape(a, 3, a, 3)
        target = np.where(gaps > 0.0, -gaps / h, -gaps / max(params.contact_time, h))
        edges = self._edges
        # EᵀWE: [i, k, j, l] = Σ E[p, k] W[i, p, j, q] E[q, l]
        big = ((w @ edges).transpose(0, 2, 3, 1) @ edges).transpose(0, 3, 1, 2)
        big = big.reshape(a * edges.shape[1], -1)
        linear = (u @ edges - target[:, None]).ravel()
        big[np.diag_indices_from(big)] *= 1.0 + max(params.contact_softness, MIN_SOFTNESS)
        lower, info = _dpotrf(big, lower=1, clean=1, overwrite_a=1)
        if info != 0:
            raise SimulationDiverged(f"singular contact problem at t = {self._time:.3f} s")
        beta, _ = _nnls(lower.T, -_solve_triangular(lower, linear, lower=True))
        impulses = beta.reshape(a, -1) @ edges.T  # (a, 3) in contact rows
        dv = dv + y @ impulses.ravel()
        generalized = rows.T @ impulses.ravel()
        forces = impulses @ self._basis * self._inv_h
        links = model.sphere_links[active]
        return dv, (generalized, links.tolist(), points[active].tolist(), forces.tolist())

    def _sphere_contacts(self, com, rotation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Each floor sphere's contact point (S, 3) (world, m), gap to the floor (S,) (m,
        negative: penetrating) and the point's Jacobian (S, 3, dofs), rows (normal,
        tangent, tangent), columns the base's (angular, linear) in its frame, then the
        joints; ``com`` and ``rotation`` are the base's centre of mass and orientation."""
        model = self._model
        states = _link_states(model.body, self._joints, computeForwardKinematics=1, **self._kw)
        frames = np.array([s[4] + s[5] for s in states])
        origins, rotations = frames[:, :3], _matrices(frames[:, 3:])
        axes = (rotations @ model.joint_axes[:, :, None])[:, :, 0]
        base_origin = np.asarray(com) - rotation @ model.base_com
        on_base = self._on_base
        link_rotation = rotations[self._sphere_rows]
        link_rotation[on_base] = rotation
        link_origin = origins[self._sphere_rows]
        link_origin[on_base] = base_origin
        normal = self._basis[0]
        radii = model.sphere_radii
        centres = link_origin + (link_rotation @ model.sphere_centres[:, :, None])[:, :, 0]
        gaps = (centres - self._floor_point) @ normal - radii
        points = centres - radii[:, None] * normal
        # Jacobian of the contact points: the base's (angular, linear) in its frame, then
        # the joints that move each point.
        n_s = len(points)
        jac = np.empty((n_s, 3, self._n))
        jac[:, :, 0:3] = cross(rotation.T[None], (points - com)[:, None]).transpose(0, 2, 1)
        jac[:, :, 3:6] = rotation
        joint = cross(axes[None], points[:, None] - origins[None])
        jac[:, :, 6:] = (joint * model.sphere_moves[:, :, None]).transpose(0, 2, 1)
        return points, gaps, self._basis @ jac

    def _generalized(self, forces) -> np.ndarray:
        """pybullet's inverse dynamics in the mass matrix's order: a floating base's
        (force, moment) comes first there, (angular, linear) in the mass matrix."""
        forces = np.array(forces)
        if self._nb:
            forces[:6] = np.concatenate([forces[3:6], forces[:3]])
        return forces

    def _check(self) -> None:
        states = pybullet.getJointStates(self._model.body, self._joints, **self._kw)
        qv = np.array([s[:2] for s in states])
        if not np.all(np.isfinite(qv)):
            raise SimulationDiverged(f"pybullet state became non-finite at t = {self._time:.3f} s")
        if np.max(np.abs(qv[:, 1])) > MAX_JOINT_VELOCITY / 2:
            raise SimulationDiverged(
                f"a joint sped past {MAX_JOINT_VELOCITY / 2} at t = {self._time:.3f} s"
            )
        positions, _ = self.frames()
        poses = [self.object_pose(name) for name in self._model.objects]
        if not (np.all(np.isfinite(positions)) and np.all(np.isfinite(poses))):
            raise SimulationDiverged(f"pybullet state became non-finite at t = {self._time:.3f} s")
        if np.max(np.abs(positions)) > MAX_POSITION or (
            poses and np.max(np.abs(np.array(poses)[:, :3])) > MAX_POSITION
        ):
            raise SimulationDiverged(
                f"a body left the {MAX_POSITION} m box at t = {self._time:.3f} s"
            )

    def _read_frames(self) -> tuple[np.ndarray, np.ndarray]:
        self._require_open()
        kw = self._kw
        poses = np.empty((len(self._frame_offset), 7))
        if self._links:
            states = pybullet.getLinkStates(
                self._model.body, self._links, computeForwardKinematics=1, **kw
            )
            poses[self._link_frames] = np.array([s[4] + s[5] for s in states])[self._frame_index]
        if len(self._base_frames):
            # The base's pose is its centre of mass's: step back to its frame origin.
            position, quat = pybullet.getBasePositionAndOrientation(self._model.body, **kw)
            origin = np.array(position) - _matrices(np.array([quat]))[0] @ self._model.base_com
            poses[self._base_frames] = [*origin, *quat]
        rotations = _matrices(poses[:, 3:])
        positions = poses[:, :3] + self._frame_offset[:, None] * rotations[:, :, 0]
        return positions, rotations

    def mass_centre(self) -> np.ndarray:
        self._require_open()
        kw, body = self._kw, self._model.body
        # pybullet's base and link world positions are their centres of mass.
        centres = [pybullet.getBasePositionAndOrientation(body, **kw)[0]]
        if len(self._masses) > 1:
            states = pybullet.getLinkStates(body, list(range(len(self._masses) - 1)), **kw)
            centres += [state[0] for state in states]
        return self._masses @ np.array(centres) / self._masses.sum()

    def object_pose(self, name: str) -> np.ndarray:
        position, (x, y, z, w) = pybullet.getBasePositionAndOrientation(
            self._object(name), **self._kw
        )
        return np.array([*position, w, x, y, z])

    def set_object_pose(self, name: str, pose: np.ndarray) -> None:
        uid = self._object(name)
        pose = np.asarray(pose, dtype=float)
        w, x, y, z = pose[3:] / np.linalg.norm(pose[3:])
        pybullet.resetBasePositionAndOrientation(uid, pose[:3].tolist(), [x, y, z, w], **self._kw)
        pybullet.resetBaseVelocity(uid, [0.0] * 3, [0.0] * 3, **self._kw)

    def _object(self, name: str) -> int:
        self._require_open()  # object_pose and set_object_pose come through here
        if name not in self._model.objects:
            raise KeyError(f"no object {name!r}; objects: {sorted(self._model.objects)}")
        return self._model.objects[name]

    def close(self) -> None:
        """Disconnect the physics clients (idempotent); every later call that needs them
        raises RuntimeError, cached state readings included."""
        self._frames_changed()
        for name in ("_client", "_shadow"):
            client = getattr(self, name, -1)
            setattr(self, name, -1)
            if client >= 0:
                pybullet.disconnect(physicsClientId=client)

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # at interpreter exit pybullet may already be torn down
            pass

    # Pickling: rebuild the world from the design, then restore pybullet's full state
    # (positions, velocities and contact caches) from a .bullet snapshot.
    def __getstate__(self) -> dict:
        self._require_open()
        fd, path = tempfile.mkstemp(suffix=".bullet")
        os.close(fd)
        try:
            pybullet.saveBullet(path, **self._kw)
            with open(path, "rb") as file:
                snapshot = file.read()
        finally:
            os.unlink(path)
        return {
            "design": self.design,
            "scene": self.scene,
            "dt": self._dt,
            "params": self.params,
            "state": (self._time, self._commanded.copy(), self._target.copy(), snapshot),
        }

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["design"], state["scene"], state["dt"], params=state["params"])
        self._time, self._commanded, self._target, snapshot = state["state"]
        fd, path = tempfile.mkstemp(suffix=".bullet")
        try:
            with os.fdopen(fd, "wb") as file:
                file.write(snapshot)
            pybullet.restoreState(fileName=path, **self._kw)
        finally:
            os.unlink(path)
        self._frames_changed()
