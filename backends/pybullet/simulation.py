"""The beam proxy on pybullet: :class:`PybulletProxy`, the simulation of the world that
:mod:`softproxy_bench.backends.pybullet.builder` builds (whose module docstring describes
the model: links, joints, collision shapes, friction, floor). Here: the time step limit,
stepping (the implicit spring solve, the floor contacts), the state and
its checks, observations, object poses and pickling. Every proxy owns its DIRECT clients,
so two proxies in one process never share state.

Why the springs are implicit torques. pybullet has no joint springs, and neither of its
own means stands in for them on the Trunk:

- An explicit spring-damper in TORQUE_CONTROL diverges at any practical number of
  substeps: the joints' damping on gram-scale segments needs an engine step
  h < 2·I/c of microseconds.
- POSITION_CONTROL motors (targets the rest angles, position gain dt/τ, velocity gain 1)
  are velocity constraints of the contact solver: they miss their targets unless the
  solver runs many iterations, leaving the shape far from MuJoCo's, and have no physical
  compliance (their stiffness scales as M/dt²).
- Chosen: linearly implicit Euler, (M + hC + θh²K) Δv = h(Gκ − Kq − Cv − b) − θh²Kv with
  the mass matrix M and bias b from pybullet, applied as the torque τ = M Δv/h + b that
  makes pybullet's own step give that Δv. Stable at any dt, it settles exactly on
  Kq = Gκ (arcs to round-off on the discrete circle) and gives MuJoCo's sag under
  gravity, for one mass matrix, two inverse-dynamics calls and one Cholesky solve a step.

Contact armature. pybullet's contact solver sees the chain's inertia (grams), not its
joint damping: a contact impulse of physical size kicks the distal joints to high speeds
and lets the trunk sink into the objects. Each link of a clamped design therefore
carries, as rotational inertia about its joint, that joint's implicit terms
H = hC + θh²K (the builder's), so contacts meet the damped chain as MuJoCo's do. The
springs are still integrated with the physical M and b, read from a copy of the chain
without the armature in a second, never-stepped client (the shadow), and the torque that
makes the armed body take that Δv is one inverse-dynamics call on it: free motion is
unchanged to round-off.

Floor contacts in the spring solve. The free base's six dofs of a floating design (the
Multigait) enter the same implicit solve as the joints (pybullet's mass matrix is
[ω, v, joints] in the base frame, its inverse dynamics returns [F, M, τ]; in free flight
pybullet then gives the joints' Δv to round-off). Against the floor, pybullet's contact
solver cannot take part: it sees M, not A = M + hC + θh²K, so it cancels the spring
torques (a curled leg stays flat), and the link armature that stands in for A on a
clamped design loads a free base's rotation many times over (the gait then strays from
MuJoCo's). On a clamped design (the Trunk) it let a hard press sink the trunk's capsules
up to 37 mm into the floor in one 10 ms step (fuzzed bang-bang actions). The frame
spheres are therefore no pybullet shapes; each engine step
(:meth:`PybulletProxy._floor_contacts`) takes the spheres that can reach the floor
within the step at their free velocity, their contact points' Jacobian J (one link-state
call: joint axes and origins, a free base's [ω, v]) and solves, with the step's Cholesky
factor of A, the contact problem on W = J A⁻¹ Jᵀ — the springs, dampers and free base
are in the inertia the contacts meet, as in MuJoCo, where the contacts see the joints'
armature c·dt. The impulses are MuJoCo's pyramidal cone (edges n ± μ t, nonnegative
weights; μ = 0 normal only) regularized as MuJoCo's soft contacts (``contact_softness``,
``contact_time``), one NNLS solve. pybullet then steps with the contact forces applied
at their points and joint torques M Δv/h + b − Jᵀλ/h, which gives that Δv (a free base's
share of the contact term is exactly Jᵀλ, since A and M differ in the joints only; on an
armed body, inverse dynamics of the armed chain gives the torque for Δv). Why not the
alternatives on the Multigait:

- pybullet's POSITION_CONTROL motors are hard velocity constraints (btMultiBodyJointMotor:
  target joint velocity kp·(q* − q)/dt + v + kd·(v* − v), no constraint mixing): a loaded
  hinge does not deflect whatever kp — no gain stands for a stiffness E·I/ℓ, and the
  Multigait's legs must yield to its weight.
- Explicit spring–dampers need h < 2/λmax(M⁻¹C), microseconds for the connectors'
  in-plane damping on gram links: thousands of substeps per env step.

Known differences from MuJoCo: objects meet the capsules through pybullet's solver, hard
and with the contact armature (a floating design carries none), where MuJoCo's are soft;
a cube flung by a fast sweep lands elsewhere.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import os
import tempfile
from collections.abc import Callable

import numpy as np
from scipy.linalg import solve_triangular as _solve_triangular
from scipy.linalg.lapack import dpotrf as _dpotrf
from scipy.linalg.lapack import dpotrs as _dpotrs
from scipy.optimize import nnls as _nnls

# The builder's public names stay importable from here, where they were defined before.
from softproxy_bench.backends.pybullet.builder import BASE_MASS as BASE_MASS
from softproxy_bench.backends.pybullet.builder import FLOOR_HALF_WIDTH as FLOOR_HALF_WIDTH
from softproxy_bench.backends.pybullet.builder import HINGE_INERTIA as HINGE_INERTIA
from softproxy_bench.backends.pybullet.builder import HINGE_MASS as HINGE_MASS
from softproxy_bench.backends.pybullet.builder import (
    MAX_JOINT_VELOCITY,
    PybulletSettings,
    _Model,
    _quiet,
    armature,
    build,
    # pybullet, imported quietly there: importing it here first would print its banner.
    pybullet,
)
from softproxy_bench.backends.pybullet.builder import SOLVER_RESIDUAL as SOLVER_RESIDUAL

from softproxy_bench.design import RobotDesign, Scene
from softproxy_bench.hinges import DAMPING_STEP_LIMIT, damping_step_limit
from softproxy_bench.simulation import SimulationDiverged, check_time_step, override_attribute
from softproxy_bench.skeleton import SkinnedProxy, orthonormal_frame
from softproxy_bench.vectors import cross


def _connect() -> int:
    """A new DIRECT physics client, quietly (older builds print the banner again on
    stdout; stderr is kept, for pybullet's own error messages)."""
    with _quiet(1):
        return pybullet.connect(pybullet.DIRECT)


__all__ = ["PybulletProxy", "PybulletSettings", "build", "time_step_limit"]

# Bound once: the step loop calls these on every engine step.
_joint_states = pybullet.getJointStates
_mass_matrix = pybullet.calculateMassMatrix
_inverse_dynamics = pybullet.calculateInverseDynamics
_motor_array = pybullet.setJointMotorControlArray
_step = pybullet.stepSimulation
_base_pose = pybullet.getBasePositionAndOrientation
_base_velocity = pybullet.getBaseVelocity
_link_states = pybullet.getLinkStates
_external_force = pybullet.applyExternalForce

MAX_POSITION = 10.0  # m: a state point farther than this from the origin has diverged
# The floor contacts' regularization is at least this (relative): resting on many spheres
# the body is statically indeterminate and the contact problem otherwise singular.
MIN_SOFTNESS = 1e-6
CLOSED = "this pybullet simulation was closed: make a new env"


def time_step_limit(
    design: RobotDesign, scene: Scene, settings: PybulletSettings | None = None
) -> tuple[float, str]:
    """The largest time step dt the proxy takes, s, and what sets it: the tightest of

    - the fastest ramp (a DoF's full range over its rate, 2κ_max/κ̇, or the base's range
      over its speed): the command is rate-limited per step, a longer step makes it a jump;
    - the soft floor contacts (solved with the springs, ρ > 0): the engine step h at
      which the sink ρ·g·h·max(contact_time, h) under the body's own weight reaches the
      smallest frame radius (the neutral fibre at the floor);
    - with θ < 1/2, the hinge springs' explicit part (:func:`damping_step_limit`): the
      step at which the shortest damping time's relaxation stops decaying, with a
      margin; from θ = 1/2 on (backward Euler at 1) it is stable at any step.

    pybullet's own contact solver (the capsules against the objects) has no time constant
    to derive a limit from; the env's watchdog flags the penetration it lets through.
    """
    settings = PybulletSettings() if settings is None else settings
    low, high, rate = design.configuration_limits()
    ramp = float(np.min((high - low) / rate, initial=math.inf))  # inf: nothing to ramp
    limits = [(ramp, f"the fastest ramp, a DoF's full range at its rate ({ramp:.3g} s)")]
    steps, rho = settings.substeps, settings.contact_softness
    g = float(np.linalg.norm(scene.gravity))
    if scene.floor is not None and rho > 0 and g > 0:
        radii = [r for beam in design.beams for r in (beam.radius_start, beam.radius_end)]
        r, tau = min(radii), settings.contact_time
        # ρ g h max(τ, h) = r: h = r / (ρ g τ) while that is under τ, else √(r / (ρ g)).
        h = r / (rho * g * tau) if r / (rho * g * tau) <= tau else math.sqrt(r / (rho * g))
        limits.append(
            (
                steps * h,
                f"a soft contact's sink ρ·g·h·max(contact_time, h) under the body's weight "
                f"(ρ = {rho:.3g}) reaching the smallest radius, {r * 1e3:.3g} mm",
            )
        )
    theta, tau = settings.implicit_stiffness, min(beam.damping_time for beam in design.beams)
    if math.isfinite(h := damping_step_limit(tau, theta)):
        limits.append(
            (
                steps * h,
                f"the hinge springs' explicit part (θ = {theta:.3g}): {DAMPING_STEP_LIMIT} / "
                f"(1 − 2θ) times the shortest hinge damping time τ, {tau:.3g} s",
            )
        )
    return min(limits)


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


class PybulletProxy(SkinnedProxy):
    """Simulation of a design's beam proxy on pybullet (see the module docstring); its
    command is a proxy's configuration (:class:`~softproxy_bench.simulation.Simulation`).

    Args:
        design, scene: what to build.
        dt: simulation time step, s, at most :func:`time_step_limit`.
        settings: the engine's settings (:class:`PybulletSettings`).
    """

    fidelity = "proxy"

    @staticmethod
    def max_dt(
        design: RobotDesign, scene: Scene, settings: PybulletSettings | None = None
    ) -> float:
        """The largest time step the proxy takes, s (:func:`time_step_limit`)."""
        return time_step_limit(design, scene, settings)[0]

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
        settings: PybulletSettings | None = None,
    ) -> None:
        self.settings = PybulletSettings() if settings is None else settings
        check_time_step(dt, *time_step_limit(design, scene, self.settings))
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
        if armature(design, self.settings) > 0:
            self._shadow = _connect()
            if self._shadow < 0:
                raise RuntimeError("pybullet could not open a DIRECT physics client")
            self._shadow_body = build(
                self._shadow,
                design,
                Scene(gravity=scene.gravity),
                self._dt,
                dataclasses.replace(self.settings, contact_armature=0.0),
            ).body
        self.reset()

    # World -------------------------------------------------------------------------------
    def _build(self) -> None:
        """(Re)build the world in this proxy's client from the design and the scene."""
        kw = {"physicsClientId": self._client}
        pybullet.resetSimulation(**kw)
        self._model = model = build(self._client, self.design, self.scene, self._dt, self.settings)
        self._kw = kw
        self._joints = model.joints
        self._init_dynamics(model)
        self._init_frames(model)
        self._masses = self._physical_masses()
        # The floor contacts (see _floor_contacts).
        self._spheres = len(model.sphere_radii) > 0
        if self._spheres:
            self._init_floor_contacts(model)

    def _init_dynamics(self, model: _Model) -> None:
        """The implicit solve's sizes and per-joint terms: hK, and hC + θh²K (as a
        diagonal matrix too, zero on a floating base's dofs), h the engine step, s."""
        n = len(model.joints)
        # The dynamics' state: 6 base dofs (angular, then linear velocity, in the base
        # frame: pybullet's order for a floating base) before the joints.
        self._nb = nb = 6 if model.floating else 0
        self._zeros = [0.0] * (n + nb)
        self._n, self._nn = n + nb, (n + nb) ** 2
        h = self._dt / self.settings.substeps
        theta = self.settings.implicit_stiffness
        self._h, self._inv_h = h, 1.0 / h
        self._hk = h * model.stiffness
        self._hc = h * model.damping + theta * h * h * model.stiffness
        self._implicit = np.diag(np.concatenate([np.zeros(nb), self._hc]))

    def _init_frames(self, model: _Model) -> None:
        """Which skeleton frames ride the base and which a link (read in one link-state
        call over the distinct links)."""
        links = model.frame_links
        self._base_frames = np.flatnonzero(links < 0)
        self._link_frames = np.flatnonzero(links >= 0)
        unique, self._frame_index = np.unique(links[self._link_frames], return_inverse=True)
        self._links = unique.tolist()
        self._frame_offset = model.frame_offset

    def _physical_masses(self) -> np.ndarray:
        """Physical masses of the base and of every link, kg (for the centre of mass): the
        shadow chain's, where the stepped one carries the contact armature as mass."""
        body, client = self._model.body, self._client
        if self._shadow >= 0:
            body, client = self._shadow_body, self._shadow
        n_links = pybullet.getNumJoints(body, physicsClientId=client)
        return np.array(
            [
                pybullet.getDynamicsInfo(body, link, physicsClientId=client)[0]
                for link in range(-1, n_links)
            ]
        )

    def _init_floor_contacts(self, model: _Model) -> None:
        """The floor's contact frame, where each sphere's link frame is read, and the
        friction pyramid's edges."""
        floor = self.scene.floor
        basis = orthonormal_frame(floor.normal).T  # rows: normal, two tangents
        self._basis, self._floor_point = basis, np.asarray(floor.point, dtype=float)
        # The step reads every joint's link frame (in dof order, which is pybullet's
        # link order); a sphere rides one of them or the base.
        joints = np.asarray(self._joints)
        assert np.all(np.diff(joints) > 0)
        self._sphere_rows = np.searchsorted(joints, np.maximum(model.sphere_links, 0))
        self._on_base = model.sphere_links < 0
        self._sphere_offset = np.flatnonzero(
            ~self._on_base & np.any(model.sphere_centres != 0.0, axis=1)
        )
        self._levers = self._sphere_levers(model)
        # A lower bound on each sphere's gap, m, carried from the last exact one over the
        # engine steps since (None: compute the gaps); see _floor_contacts.
        self._gap_bound: np.ndarray | None = None
        mu = self.design.friction
        # Pyramid edges n ± μ t of each contact (MuJoCo's pyramidal cone); μ = 0:
        # normal only.
        self._edges = (
            np.array([[1.0, 1.0, 1.0, 1.0], [mu, -mu, 0.0, 0.0], [0.0, 0.0, mu, -mu]])
            if mu > 0
            else np.array([[1.0], [0.0], [0.0]])
        )

    def _sphere_levers(self, model: _Model) -> np.ndarray:
        """(S, dofs) the most a unit rate of each dof moves each floor sphere's centre, m/s
        per rad/s (per m/s for a slide or the base's linear rates): the length of the path
        through the links from the dof's joint (a free base's centre of mass) to the centre,
        which no pose of rigid links exceeds; 0 for a dof that does not move it. The contact
        point, the centre less a radius along the floor normal, approaches the floor as
        fast as the centre."""
        body, kw, joints = model.body, self._kw, self._joints
        n_links = pybullet.getNumJoints(body, **kw)
        parents = [pybullet.getJointInfo(body, j, **kw)[16] for j in range(n_links)]
        states = _link_states(body, list(range(n_links)), computeForwardKinematics=1, **kw)
        origins = np.array([s[4] for s in states])
        com, quat = _base_pose(body, **kw)
        base = np.asarray(com) - _matrices(np.array([quat]))[0] @ model.base_com
        # Path length from the base frame's origin to each link's origin, at rest.
        along = np.zeros(n_links)
        for link in range(n_links):
            parent = parents[link]
            start = base if parent < 0 else origins[parent]
            along[link] = (0.0 if parent < 0 else along[parent]) + np.linalg.norm(
                origins[link] - start
            )
        links = model.sphere_links
        sphere_along = np.where(links >= 0, along[np.maximum(links, 0)], 0.0) + np.linalg.norm(
            model.sphere_centres, axis=1
        )
        nb = self._nb
        levers = np.zeros((len(links), self._n))
        rotational = np.ones(len(joints), dtype=bool)
        if model.base_joint is not None:
            levers[:, nb + model.base_joint] = model.sphere_moves[:, model.base_joint]
            rotational[model.base_joint] = False
        joint_along = along[joints]
        levers[:, nb:][:, rotational] = (
            sphere_along[:, None] - joint_along[None, rotational]
        ) * model.sphere_moves[:, rotational]
        if nb:
            # The base's rates move every sphere: ω by at most the path from its centre of
            # mass to the sphere, that is from the base frame's origin plus the offset.
            levers[:, 0:3] = sphere_along[:, None] + np.linalg.norm(model.base_com)
            levers[:, 3:6] = 1.0
        return np.maximum(levers, 0.0)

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
        self._gap_bound = None  # the state may have been set since the last step
        try:
            for row in drive:
                for _ in range(self.settings.substeps):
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
        for the physical M and b (pybullet's step then gives the joints' Δv to round-off
        in free flight). Contacts act on top, through pybullet's constraint solver.
        """
        body, joints, kw = self._model.body, self._joints, self._kw
        states = _joint_states(body, joints, **kw)
        q = [s[0] for s in states]
        v = [s[1] for s in states]
        n, nn, nb, chain = self._n, self._nn, self._nb, itertools.chain.from_iterable
        q_id = q
        position = rotation = None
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
            dv, contact = self._floor_contacts(factor, np.asarray(v), dv, position, rotation)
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

    def _floor_contacts(self, factor, v, dv, com, rotation):
        """The floor's impulses on the spheres, solved with the implicit springs.

        With A = M + hC + θh²K (Cholesky ``factor``) and J the contact points' Jacobian
        in (normal, tangent, tangent) rows, the contact velocities after the step are
        u = J v_free + W λ, W = J A⁻¹ Jᵀ: the contacts meet the chain's implicit inertia,
        springs and dampers included, not its bare mass. The impulses are nonnegative
        combinations λ = E β of the pyramid's edges n ± μ t (MuJoCo's pyramidal cone),
        the convex problem min ½ βᵀ(EᵀWE + R)β + βᵀEᵀ(J v_free − b), β ≥ 0, with the
        regularization R = ρ diag(EᵀWE) and the normal target b: −gap/h for an open
        gap (it may close, not cross), depth/max(contact_time, h) for a penetration.
        ``v`` is the generalized velocity at the step's start, ``dv`` its change in the
        step without contacts (v_free = v + dv); ``com``, ``rotation`` a floating base's.

        Returns:
            (Δv with the contacts, (Jᵀλ, links, world points, world forces λ/h)), or
            (Δv, None) when no sphere is near the floor.
        """
        model, settings, h = self._model, self.settings, self._h
        v_free = v + dv
        if self._gap_bound is not None:
            # Conservative advancement: the last engine step moved each sphere by at most
            # h · Σ |rate| · lever at the velocity it ended with, v (pybullet integrates
            # positions with the step's end velocity); nothing is near the floor while the
            # bound less this step's approach stays above the margin.
            self._gap_bound -= h * (self._levers @ np.abs(v))
            if self._out_of_reach(self._gap_bound, v_free):
                return dv, None
        contacts = self._sphere_contacts(com, rotation, v_free)
        if contacts is None:
            return dv, None
        points, gaps, jac = contacts
        u = jac @ v_free  # (S, 3): normal, tangents
        active = gaps + h * np.minimum(u[:, 0], 0.0) < settings.contact_margin
        if not active.any():
            return dv, None
        jac, u, gaps = jac[active], u[active], gaps[active]
        a = len(gaps)
        rows = jac.reshape(3 * a, self._n)
        y, _ = _dpotrs(factor, rows.T, lower=1)  # A⁻¹ Jᵀ
        w = (rows @ y).reshape(a, 3, a, 3)
        target = np.where(gaps > 0.0, -gaps / h, -gaps / max(settings.contact_time, h))
        edges = self._edges
        # EᵀWE: [i, k, j, l] = Σ E[p, k] W[i, p, j, q] E[q, l]
        big = ((w @ edges).transpose(0, 2, 3, 1) @ edges).transpose(0, 3, 1, 2)
        big = big.reshape(a * edges.shape[1], -1)
        linear = (u @ edges - target[:, None]).ravel()
        big[np.diag_indices_from(big)] *= 1.0 + max(settings.contact_softness, MIN_SOFTNESS)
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

    def _out_of_reach(self, gaps: np.ndarray, v_free: np.ndarray) -> bool:
        """No sphere of ``gaps`` (S,) m (or lower bounds on them) can come within the
        contact margin during the engine step at the generalized velocity ``v_free``: each
        gap less h · Σ |rate| · lever (:meth:`_sphere_levers`) stays at least the margin."""
        reach = self._h * (self._levers @ np.abs(v_free))
        return bool((gaps - reach >= self.settings.contact_margin).all())

    def _sphere_contacts(self, com, rotation, v_free):
        """Each floor sphere's contact point (S, 3) (world, m), gap to the floor (S,) (m,
        negative: penetrating) and the point's Jacobian (S, 3, dofs), rows (normal,
        tangent, tangent), columns a floating base's (angular, linear) in its frame, then
        the joints; ``com`` and ``rotation`` are a floating base's centre of mass and
        orientation. None where no sphere can come within the contact margin during the
        step at the generalized velocity ``v_free`` (:meth:`_out_of_reach`). The gaps
        restart the bound :meth:`_floor_contacts` carries between exact ones."""
        model = self._model
        states = _link_states(model.body, self._joints, computeForwardKinematics=1, **self._kw)
        origins = np.array([s[4] for s in states])
        nb, on_base, rows = self._nb, self._on_base, self._sphere_rows
        normal = self._basis[0]
        radii = model.sphere_radii
        # Centres first, rotating only the spheres that sit off their link's origin.
        centres = origins[rows]
        offset = self._sphere_offset
        if offset.size:
            quats = np.array([states[r][5] for r in rows[offset]])
            centres[offset] += (_matrices(quats) @ model.sphere_centres[offset, :, None])[:, :, 0]
        if nb:
            base_origin = np.asarray(com) - rotation @ model.base_com
            centres[on_base] = (
                base_origin + (rotation[None] @ model.sphere_centres[on_base, :, None])[:, :, 0]
            )
        gaps = (centres - self._floor_point) @ normal - radii
        self._gap_bound = gaps.copy()
        if self._out_of_reach(gaps, v_free):
            return None
        rotations = _matrices(np.array([state[5] for state in states]))
        axes = (rotations @ model.joint_axes[:, :, None])[:, :, 0]
        points = centres - radii[:, None] * normal
        # Jacobian of the contact points: the base's (angular, linear) in its frame, then
        # the joints that move each point (a slide by its axis).
        jac = np.empty((len(points), 3, self._n))
        if nb:
            jac[:, :, 0:3] = cross(rotation.T[None], (points - com)[:, None]).transpose(0, 2, 1)
            jac[:, :, 3:6] = rotation
        joint = cross(axes[None], points[:, None] - origins[None])
        if model.base_joint is not None:
            joint[:, model.base_joint] = axes[model.base_joint]
        jac[:, :, nb:] = (joint * model.sphere_moves[:, :, None]).transpose(0, 2, 1)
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

    def tap_physics_steps(self, fire: Callable[[float], None]) -> Callable[[], None]:
        """Call ``fire(t)`` after every physics step inside :meth:`step`
        (:class:`~softproxy_bench.simulation.Simulation`): the proxy takes
        ``settings.substeps`` engine steps per physics step and advances its clock after
        them, so the state after the last one is at ``time + dt``."""
        step, substep = self.step, self._substep
        per, count = self.settings.substeps, 0

        def tapped_step(n: int = 1) -> None:
            nonlocal count
            count = 0
            step(n)

        def tapped_substep(drive: np.ndarray) -> None:
            nonlocal count
            substep(drive)
            count += 1
            if count % per == 0:
                fire(self.time + self.dt)

        untap_step = override_attribute(self, "step", tapped_step)
        untap_substep = override_attribute(self, "_substep", tapped_substep)

        def untap() -> None:
            untap_substep()
            untap_step()

        return untap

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
            "settings": self.settings,
            "state": (self._time, self._commanded.copy(), self._target.copy(), snapshot),
        }

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["design"], state["scene"], state["dt"], settings=state["settings"])
        self._time, self._commanded, self._target, snapshot = state["state"]
        fd, path = tempfile.mkstemp(suffix=".bullet")
        try:
            with os.fdopen(fd, "wb") as file:
                file.write(snapshot)
            pybullet.restoreState(fileName=path, **self._kw)
        finally:
            os.unlink(path)
        self._frames_changed()
