"""The beam proxy on pybullet.

Model (built by :func:`build` with ``createMultiBody``; every proxy owns its DIRECT
clients, so two proxies in one process never share state):

- The skeleton of the MuJoCo proxy: each beam a chain of ``n_segments`` capsules; a
  segment hangs from its start frame by two revolute joints, local z (bending toward
  +y) then local −y (toward +z), linked through a massless link. The base is a link on
  a prismatic joint along the design's axis. A multibody does not collide with itself.
- Joint stiffness and pre-curvature exactly as on MuJoCo: k = E·I/ℓ inside a beam, 2·E·I/ℓ
  at the root, the series value at a junction; damping ``damping_time · k``; the
  pre-curvature torque E·I·κ shared at the junction like MuJoCo's tendons, so the rest
  angle is κℓ (κℓ/2 at the root). The base follows the rate-limited ramp with the same
  servo (``base_kp``, ``base_kv``, velocity feed-forward).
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

Known differences from MuJoCo: its contacts are soft and these are not, so dragging the
trunk over the floor at full base speed differs most (random actions: 0.7–2.2 % of the
length, mean over 10 steps); a cube flung by a fast sweep lands elsewhere.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import os
import tempfile
from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dposv as _dposv

from softproxy_bench.design import RobotDesign, Scene
from softproxy_bench.simulation import SimulationDiverged
from softproxy_bench.skeleton import Skeleton, SkinnedProxy


def _import_pybullet():
    """Import pybullet with its C-level build-date banner kept off stdout.

    Importing the package imports every backend, so the banner would otherwise open the
    output of every command and subprocess worker.
    """
    import ctypes
    import sys

    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 1)
            import pybullet as module

            ctypes.CDLL(None).fflush(None)  # the banner sits in C's stdout buffer
    finally:
        os.dup2(saved, 1)
        os.close(saved)
    return module


pybullet = _import_pybullet()

__all__ = ["PybulletParams", "PybulletProxy", "build"]

# Bound once: the step loop calls these 30 times per env step.
_joint_states = pybullet.getJointStates
_mass_matrix = pybullet.calculateMassMatrix
_inverse_dynamics = pybullet.calculateInverseDynamics
_motor_array = pybullet.setJointMotorControlArray
_step = pybullet.stepSimulation

_ROBOT_GROUP, _WORLD_GROUP = 2, 1  # collision bits
BASE_MASS = 0.01  # kg, the base plate (as on MuJoCo)
HINGE_MASS = 1e-6  # kg, the massless link between a segment's two hinges
HINGE_INERTIA = 1e-12  # kg·m², its inertia
# pybullet's default 1e-7 stops the contact solver early at gram-scale impulses (a 4 g
# cube resting on the floor then spins at 0.1°/s); run the iterations out instead.
SOLVER_RESIDUAL = 1e-12
FLOOR_HALF_WIDTH = 2 * 10.0  # m, the floor slab (beyond the divergence box)
MAX_POSITION = 10.0  # m: a state point farther than this from the origin has diverged
MAX_JOINT_VELOCITY = 1e3  # rad/s, m/s: faster is divergence (pybullet would clamp at 100)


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
            it off (and the shadow client with it).
    """

    base_kp: float = 2000.0
    base_kv: float = 100.0
    substeps: int = 1
    solver_iterations: int = 20
    implicit_stiffness: float = 1.0
    contact_armature: float = 1.0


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


def _joint_stiffness(design: RobotDesign, beam, i: int):
    """Lumped bending stiffness k (N·m/rad) of the joint at the start of segment ``i`` of
    ``beam``, and each beam's share of the pre-curvature torque there, as on MuJoCo:
    E·I/ℓ inside a beam, 2·E·I/ℓ at a clamped root, the series value of two half segments
    where a child beam meets its parent."""
    ds = beam.length / beam.n_segments
    ei = beam.bending_stiffness
    if i > 0:
        return ei / ds, [(beam, 1.0)]
    if beam.parent is None:
        return 2.0 * ei / ds, [(beam, 1.0)]
    parent = next(b for b in design.beams if b.name == beam.parent)
    dsp = parent.length / parent.n_segments
    eip = parent.bending_stiffness
    k = 1.0 / (dsp / (2 * eip) + ds / (2 * ei))
    return k, [(parent, k * dsp / (2 * eip)), (beam, k * ds / (2 * ei))]


@dataclass
class _Model:
    """What the proxy needs to know about the multibody it built (indices, gains)."""

    body: int
    objects: dict[str, int]
    n_joints: int
    base_joint: int | None  # index of the base slide joint, or None
    stiffness: np.ndarray  # (n,) N·m/rad (N/m for the base)
    damping: np.ndarray  # (n,) N·m·s/rad (N·s/m for the base)
    gear: np.ndarray  # (n, n_bend) joint torque per unit pre-curvature, N·m²
    frame_links: np.ndarray  # (F,) link whose frame is the skeleton frame
    frame_offset: np.ndarray  # (F,) offset along that link's x axis, m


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
    # pybullet combines friction coefficients by product. With the floor and every object
    # at sqrt(μ_o) and the robot at μ_robot / sqrt(μ_o), each pair gets its own
    # coefficient: robot–object μ_robot, object–floor μ_o, robot–floor μ_robot (MuJoCo
    # takes the larger one, μ_robot). μ_o is the smallest object coefficient, as MuJoCo's floor.
    mu_ref = min((o.friction for o in scene.objects), default=1.0)
    floor_friction = math.sqrt(mu_ref)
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
    children = {beam.parent for beam in design.beams}
    n_bend = len(design.bending_dofs)
    dof_index = {}
    for beam in design.beams:
        for d in range(len(beam.dofs)):
            dof_index[beam.name, d] = len(dof_index)

    # Link arrays for createMultiBody; a link's parent is given as its index + 1 (0: base).
    masses, shapes, positions, orientations, com_positions = [], [], [], [], []
    parents, types, axes, inertias = [], [], [], []
    stiffness, damping, gear = [], [], []
    identity = [0.0, 0.0, 0.0, 1.0]

    def add_link(mass, shape, position, orientation, com, parent, joint_type, axis, inertia):
        masses.append(mass)
        shapes.append(shape)
        positions.append(list(position))
        orientations.append(list(orientation))
        com_positions.append(list(com))
        parents.append(parent + 1)
        types.append(joint_type)
        axes.append(list(axis))
        inertias.append(list(inertia))
        return len(masses) - 1

    root_link, base_joint = -1, None
    origin = np.zeros(3)
    if design.base is not None:
        origin = skeleton.positions[0]
        base_armature = params.contact_armature * (
            h * params.base_kv + theta * h * h * params.base_kp
        )
        root_link = base_joint = add_link(
            BASE_MASS + base_armature,
            -1,
            origin,
            identity,
            [0, 0, 0],
            -1,
            pybullet.JOINT_PRISMATIC,
            design.base.axis,
            [1e-6] * 3,
        )
        stiffness.append(params.base_kp)
        damping.append(params.base_kv)
        gear.append(np.zeros(n_bend))

    # Contact armature, per segment (both hinges alike): the implicit terms H = hC + θh²K
    # of the joint, as rotational inertia of the link behind it (see the module docstring).
    def armature_of(beam, i) -> float:
        k = _joint_stiffness(design, beam, i)[0]
        return params.contact_armature * (h * beam.damping_time + theta * h * h) * k

    frame_links = np.full(len(skeleton.positions), -1)
    frame_offset = np.zeros(len(skeleton.positions))
    tip_link: dict[str, int] = {}
    for b, beam in enumerate(design.beams):
        frames = skeleton.beam_frames[b]
        ds = beam.length / beam.n_segments
        segment_mass = beam.mass / beam.n_segments
        parent_beam = (
            None
            if beam.parent is None
            else design.beams[[x.name for x in design.beams].index(beam.parent)]
        )
        for i in range(beam.n_segments):
            if i == 0 and parent_beam is None:
                parent_link = root_link
                position = skeleton.positions[frames[0]] - origin
                orientation = _quat_xyzw(skeleton.rotations[frames[0]])
            elif i == 0:
                parent_link = tip_link[parent_beam.name]
                position = [parent_beam.length / parent_beam.n_segments, 0.0, 0.0]
                orientation = identity
            else:
                position, orientation = [ds, 0.0, 0.0], identity
            k, shares = _joint_stiffness(design, beam, i)
            radius = beam.radius_start + (beam.radius_end - beam.radius_start) * (i + 0.5) / (
                beam.n_segments
            )
            end = ds - radius if (beam.name not in children and i == beam.n_segments - 1) else ds
            end = max(end, ds / 2)
            capsule = pybullet.createCollisionShape(
                pybullet.GEOM_CAPSULE,
                radius=radius,
                height=end,
                collisionFramePosition=[end / 2, 0.0, 0.0],
                collisionFrameOrientation=[0.0, math.sqrt(0.5), 0.0, math.sqrt(0.5)],
                **kw,
            )
            link = parent_link
            armature = armature_of(beam, i)
            axial, transverse, _ = _capsule_inertia(segment_mass, radius, end)
            for hinge_axis, local_toward, mass, shape, com, inertia in (
                (
                    [0.0, 0.0, 1.0],
                    np.array([0.0, 1.0, 0.0]),
                    HINGE_MASS,
                    -1,
                    [0, 0, 0],
                    [
                        HINGE_INERTIA + armature / 2,
                        HINGE_INERTIA + armature / 2,
                        HINGE_INERTIA + armature,
                    ],
                ),
                (
                    [0.0, -1.0, 0.0],
                    np.array([0.0, 0.0, 1.0]),
                    segment_mass,
                    capsule,
                    [end / 2, 0, 0],
                    [axial + armature / 2, transverse + armature, transverse + armature / 2],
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
                    hinge_axis,
                    inertia,
                )
                position, orientation = [0.0, 0.0, 0.0], identity
                stiffness.append(k)
                damping.append(beam.damping_time * k)
                row = np.zeros(n_bend)
                for owner, share in shares:
                    owner_rotation = skeleton.rotations[
                        skeleton.beam_frames[design.beams.index(owner)][0]
                    ]
                    for d, dof in enumerate(owner.dofs):
                        toward_local = owner_rotation.T @ np.asarray(dof.toward, dtype=float)
                        row[dof_index[owner.name, d]] += (
                            share * float(toward_local @ local_toward) * owner.bending_stiffness
                        )
                gear.append(row)
            if frame_links[frames[i]] < 0:
                frame_links[frames[i]] = link
            parent_link = link
        tip_link[beam.name] = parent_link
        frame_links[frames[-1]] = parent_link
        frame_offset[frames[-1]] = ds

    n = len(masses)
    body = pybullet.createMultiBody(
        baseMass=0.0,
        baseCollisionShapeIndex=-1,
        baseVisualShapeIndex=-1,
        basePosition=[0.0, 0.0, 0.0],
        baseOrientation=identity,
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
    for link in range(n):
        pybullet.changeDynamics(
            body,
            link,
            localInertiaDiagonal=inertias[link],
            lateralFriction=design.friction / floor_friction,
            jointDamping=0.0,
            **kw,
        )
    # Collision groups, as on MuJoCo: the robot meets the world, never itself (pybullet
    # would skip its self-pairs anyway, after the broadphase: this saves ≈ 14 % a step).
    for link in range(-1, n):
        pybullet.setCollisionFilterGroupMask(body, link, _ROBOT_GROUP, _WORLD_GROUP, **kw)
    for uid in [*objects.values(), *([floor] if scene.floor is not None else [])]:
        pybullet.setCollisionFilterGroupMask(
            uid, -1, _WORLD_GROUP, _WORLD_GROUP | _ROBOT_GROUP, **kw
        )
    # Free the joints of pybullet's default velocity motors: the springs are torques.
    pybullet.setJointMotorControlArray(
        body, list(range(n)), pybullet.VELOCITY_CONTROL, forces=[0.0] * n, **kw
    )
    return _Model(
        body=body,
        objects=objects,
        n_joints=n,
        base_joint=base_joint,
        stiffness=np.array(stiffness),
        damping=np.array(damping),
        gear=np.array(gear),
        frame_links=frame_links,
        frame_offset=frame_offset,
    )


class PybulletProxy(SkinnedProxy):
    """Simulation of a design's beam proxy on pybullet (see the module docstring).

    Command layout: pre-curvature of each bending DoF (1/m, ``design.bending_dofs``
    order), then the base position (m). Targets are clipped to their ranges and reached
    at the design's rate limits.

    Args:
        design, scene: what to build.
        dt: simulation time step, s.
        params: the backend's proxy parameters (:class:`PybulletParams`).
    """

    fidelity = "proxy"

    @staticmethod
    def supports(design: RobotDesign) -> bool:
        """Clamped or base-driven skeletons of straight, circular-section beams (the
        Trunk); floating, branched ones (the Multigait) are not built here yet."""
        return not design.floating and all(
            beam.section_size is None and beam.axis is None and not beam.from_start
            for beam in design.beams
        )

    def __init__(
        self,
        design: RobotDesign,
        scene: Scene,
        dt: float = 0.01,
        *,
        params: PybulletParams | None = None,
    ) -> None:
        self.design, self.scene = design, scene
        self.params = PybulletParams() if params is None else params
        self._dt = float(dt)
        self._client = -1
        self._init_skeleton(design)
        self._n_bend = len(design.bending_dofs)
        self._client = pybullet.connect(pybullet.DIRECT)
        if self._client < 0:
            raise RuntimeError("pybullet could not open a DIRECT physics client")
        # The chain without the contact armature, never stepped: its mass matrix and bias
        # are the physical ones the springs are integrated with.
        self._shadow = -1
        if self.params.contact_armature > 0:
            self._shadow = pybullet.connect(pybullet.DIRECT)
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
        n = model.n_joints
        self._joints = list(range(n))
        self._zeros = [0.0] * n
        self._n, self._nn = n, n * n
        h = self._dt / self.params.substeps
        theta = self.params.implicit_stiffness
        self._h, self._inv_h = h, 1.0 / h
        self._hk = h * model.stiffness
        self._hc = h * model.damping + theta * h * h * model.stiffness
        self._implicit = np.diag(self._hc)
        links, self._frame_index = np.unique(model.frame_links, return_inverse=True)
        self._links = links.tolist()
        self._frame_offset = model.frame_offset

    # Simulation protocol -------------------------------------------------------------------
    @property
    def dt(self) -> float:
        return self._dt

    @property
    def time(self) -> float:
        return self._time

    def reset(self) -> None:
        # A rebuild, not a state reset: pybullet's contact caches (points, warm-start
        # impulses) would otherwise carry the last episode into the next.
        self._build()
        self._time = 0.0
        self._frames_changed()
        self._reset_command()

    def step(self, n: int = 1) -> None:
        dt = self._dt
        commanded = self._ramp(n, dt)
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
        Contacts act on top, through pybullet's constraint solver.
        """
        body, joints, kw = self._model.body, self._joints, self._kw
        states = _joint_states(body, joints, **kw)
        q = [s[0] for s in states]
        v = [s[1] for s in states]
        n, nn, chain = self._n, self._nn, itertools.chain.from_iterable
        # The physical mass matrix and bias: the shadow's, or the body's without armature.
        source = (
            (self._shadow_body, {"physicsClientId": self._shadow})
            if self._shadow >= 0
            else (body, kw)
        )
        mass = np.fromiter(chain(_mass_matrix(source[0], q, **source[1])), float, nn).reshape(n, n)
        bias = np.array(_inverse_dynamics(source[0], q, v, self._zeros, **source[1]))
        rhs = self._h * (drive - bias) - self._hk * np.array(q) - self._hc * np.array(v)
        _, dv, info = _dposv(mass + self._implicit, rhs, overwrite_a=1, overwrite_b=1)
        if self._shadow >= 0:
            # M_armed Δv/h + b_armed, by inverse dynamics of the body that is stepped.
            torque = np.array(_inverse_dynamics(body, q, v, (dv * self._inv_h).tolist(), **kw))
        else:
            torque = mass @ dv * self._inv_h + bias
        if info != 0 or not math.isfinite(torque.sum()):
            raise SimulationDiverged(f"pybullet state became non-finite at t = {self._time:.3f} s")
        _motor_array(body, joints, pybullet.TORQUE_CONTROL, forces=torque.tolist(), **kw)
        _step(**kw)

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
        states = pybullet.getLinkStates(
            self._model.body, self._links, computeForwardKinematics=1, **self._kw
        )
        flat = np.array([s[4] + s[5] for s in states])[self._frame_index]
        rotations = _matrices(flat[:, 3:])
        positions = flat[:, :3] + self._frame_offset[:, None] * rotations[:, :, 0]
        return positions, rotations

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
        if name not in self._model.objects:
            raise KeyError(f"no object {name!r}; objects: {sorted(self._model.objects)}")
        return self._model.objects[name]

    def close(self) -> None:
        """Disconnect the physics client (idempotent)."""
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
