"""The beam proxy on MuJoCo.

Model (built by :func:`build_spec` from a :class:`~softproxy_bench.design.RobotDesign`):

- Each beam is a chain of ``n_segments`` rigid capsule bodies; every segment hangs from
  its start frame by two hinges (bending toward the frame's local +y and +z).
- Hinge stiffness, damping and pre-curvature follow the proxies' shared rule
  (:mod:`softproxy_bench.hinges`: the Euler–Bernoulli bending stiffness lumped at the
  joint). The damping, ``damping_time · k`` (a time constant, s), is integrated
  implicitly (``implicitfast``); stable while dt < 2 · ``damping_time``
  (:meth:`MujocoProxy.max_dt`).
- Pre-curvature is exact: the spring law is linear in (θ − θ_rest), so a rest curvature κ
  equals a joint torque k·κ·ℓ = E·I·κ. One ``motor`` per bending DoF acts on a fixed
  tendon over that beam's hinges with gear E·I, so ``ctrl`` is the curvature in 1/m. With
  no load the frames then lie exactly on the circular arc of curvature κ.
- MuJoCo sizes contact forces with the mass matrix alone and applies the implicit
  velocity terms afterwards, so every implicit term c is also given as armature c·dt
  (a hinge's damping, the base's velocity servo): contacts then meet the inertia the
  implicit step really has. Without the base's, a reversal of the base ramp (a
  velocity servo of h·kv = 1 kg on a 40 g robot) was sized as a 120 N push of 40 g:
  the 4.2 g cube left at 10 m/s.
- The base slides along the design's axis, driven by a position servo plus a velocity
  feed-forward servo following the rate-limited ramp.
- Contacts are explicit geom pairs, so the chain never meets itself: capsules meet the
  objects (free bodies, after the robot in the tree); the floor meets the objects and a
  sphere at every frame (the capsules' end caps, each once). They are speculative
  (MuJoCo 4's ``mjENBL_SPECULATIVE``: a pair that would touch within the step, found by
  conservative advancement, enters the constraint problem with a distance that lands it on
  the surface, so a soft contact found only once touching no longer lets a body sink
  v·dt, 20 mm at 1.5 m/s and dt = 0.01 s), and nearly hard (impedance
  ``CONTACT_IMPEDANCE``), where the robot is anchored at its base; a floating robot keeps
  MuJoCo's defaults.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import mujoco
import numpy as np

from softproxy_bench.design import Beam, BendingDoF, RobotDesign, Scene
from softproxy_bench.hinges import DAMPING_STEP_LIMIT, damping_step_limit, segment_hinges
from softproxy_bench.simulation import SimulationDiverged, check_time_step, override_attribute
from softproxy_bench.skeleton import Skeleton, SkinnedProxy, hinge_order

__all__ = ["MujocoProxy", "build_spec"]

BASE_KP = 2000.0  # N/m, base position servo
BASE_KV = 100.0  # N·s/m, base velocity servo (implicit, any value is stable)
BASE_MASS = 0.01  # kg, the base plate
# Contact impedance d (solimp's dmin = dmax) of a robot anchored at its base: a contact
# yields (1 − d) of the acceleration pressing into it; MuJoCo's 0.9–0.95 let a fully bent
# trunk rest 6.6 mm inside the floor, 0.99 lets it rest 1.5 mm inside. An anchored robot
# presses with its actuation's force; a floating one only with its weight, and keeps
# MuJoCo's defaults (and no speculative contacts): on the Multigait, 0.99 and speculative
# contacts sank the fuzzed body's surface 1.6 mm under the floor against 0.5 mm, and
# doubled its Newton iterations (1.9 against 1.0 a step).
CONTACT_IMPEDANCE = 0.99
MAX_POSITION = 10.0  # m: a state point farther than this from the origin has diverged
# Newton's termination tolerance (scaled improvement and gradient). Its iterations are spent
# finding the contacts' active set, which ends with an exact step, so a tighter tolerance
# costs nothing measurable; at MuJoCo's 1e-8 a step could stop before the last active-set
# change: the pushed cube's path then came up to 0.4 mm from the converged one (1e-13)
# over 15 s, at 1e-10 within 41 nm (benchmarks/mujoco_solver.py).
SOLVER_TOLERANCE = 1e-10
# MuJoCo's own checks of a step's state: each resets the data and only counts a warning.
_BAD_STATE = (
    int(mujoco.mjtWarning.mjWARN_BADQPOS),
    int(mujoco.mjtWarning.mjWARN_BADQVEL),
    int(mujoco.mjtWarning.mjWARN_BADQACC),
)


def _quat_from_matrix(rotation: np.ndarray) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(rotation).ravel())
    return quat


def _quat_z_to(normal) -> np.ndarray:
    """Quaternion rotating +z onto ``normal``."""
    quat = np.zeros(4)
    mujoco.mju_quatZ2Vec(quat, np.asarray(normal, dtype=float))
    return quat


def _gear(beam: Beam, dof: BendingDoF, rotation: np.ndarray) -> float:
    """E·I (N·m²) of ``beam`` (rest frame ``rotation``) in the DoF's bending direction:
    the motor's ctrl is then the curvature, 1/m."""
    ei_y, ei_z = beam.bending_stiffnesses
    toward = np.asarray(dof.toward, dtype=float)
    return ei_y * float(toward @ rotation[:, 1]) ** 2 + ei_z * float(toward @ rotation[:, 2]) ** 2


def _add_floor(world: mujoco.MjsBody, design: RobotDesign, scene: Scene) -> mujoco.MjsGeom | None:
    """The scene's floor plane, if it has one."""
    if scene.floor is None:
        return None
    return world.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[0.0, 0.0, 1.0],
        pos=scene.floor.point,
        quat=_quat_z_to(scene.floor.normal),
        # A pair takes the larger coefficient of its geoms (_add_contact_pairs): the floor
        # takes the smallest object coefficient so each object meets it with its own.
        friction=[
            min((o.friction for o in scene.objects), default=design.friction),
            0.005,
            0.0001,
        ],
        # A zero friction cone is degenerate for the solver (NaN accelerations with
        # μ = 0): frictionless contacts are normal-only instead.
        condim=3 if design.friction > 0 else 1,
    )


def _add_objects(world: mujoco.MjsBody, scene: Scene) -> list[mujoco.MjsGeom]:
    """The scene's objects as free boxes, one geom each.

    Added after the robot, so that their degrees of freedom come last: the Newton solver's
    rank-one updates of its Hessian factor skip leading zeros, so an object–floor contact
    row (zero outside the object's DoFs) then touches only the factor's last rows.
    """
    geoms = []
    for obj in scene.objects:
        body = world.add_body(name=obj.name, pos=obj.position)
        body.add_freejoint(name=obj.name)
        geoms.append(
            body.add_geom(
                name=obj.name,
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=np.asarray(obj.size) / 2,
                mass=obj.mass,
                friction=[obj.friction, 0.005, 0.0001],
            )
        )
    return geoms


def _add_contact_pairs(
    spec, floor, objects, capsules, spheres, impedance: float | None, robot_object: float
) -> None:
    """Every contact of the model as an explicit pair: floor–sphere, floor–object,
    object–object and capsule–object; no other geoms ever meet. ``impedance`` sets each
    pair's solimp d (None: MuJoCo's default), ``robot_object`` the capsule–object pairs'
    sliding friction.

    Explicit pairs skip MuJoCo's broad phase (the bodies' bounding-box sweep) and give the
    same contacts: each other pair mixes its geoms' friction and condim as a dynamic
    contact would, by the larger of the two.
    """
    pairs = [(floor, geom) for geom in spheres + objects] if floor is not None else []
    pairs += [(a, b) for i, a in enumerate(objects) for b in objects[i + 1 :]]
    robot = {capsule.name for capsule in capsules}
    pairs += [(capsule, obj) for capsule in capsules for obj in objects]
    for a, b in pairs:
        pair = spec.add_pair(geomname1=a.name, geomname2=b.name)
        slide, spin, roll = np.maximum(a.friction, b.friction)
        if a.name in robot:
            slide = robot_object
        pair.friction = [slide, slide, spin, roll, roll]
        pair.condim = max(a.condim, b.condim)
        if impedance is not None:
            pair.solimp[:2] = impedance
    for geom in spec.geoms:
        geom.contype = geom.conaffinity = 0


def _set_options(spec: mujoco.MjSpec, design: RobotDesign, scene: Scene, dt: float) -> None:
    """The model's options: time step ``dt`` (s), the scene's gravity (m/s²), the implicit
    integrator and the contact solver's settings."""
    spec.option.timestep = dt
    spec.option.gravity = scene.gravity
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.tolerance = SOLVER_TOLERANCE
    # One constraint problem instead of one per island: the robot meets everything in its
    # scene, so islands only add their bookkeeping (2-3.5 % of a Trunk push step, 8 % of a
    # Multigait gait step); converged, both give the same motion (2e-13 m).
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_ISLAND
    if not design.floating:
        # Speculative contacts (module docstring), for a robot anchored at its base only.
        spec.option.enableflags |= mujoco.mjtEnableBit.mjENBL_SPECULATIVE


def _add_base(
    world: mujoco.MjsBody, design: RobotDesign, skeleton: Skeleton, dt: float
) -> mujoco.MjsBody:
    """The body the robot's root beams hang from: the base plate, sliding along the
    design's axis from the skeleton's first frame, or ``world`` where there is no base."""
    if design.base is None:
        return world
    root = world.add_body(name="base", pos=skeleton.positions[0])
    root.mass = BASE_MASS
    root.inertia = [1e-6, 1e-6, 1e-6]
    root.explicitinertial = True
    base = root.add_joint(name="base", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=design.base.axis)
    # The velocity servo is implicit: its h·kv is inertia the contacts must meet (see
    # the module docstring).
    base.armature = BASE_KV * dt
    return root


def _start_rotation(skeleton: Skeleton, b: int) -> np.ndarray:
    """The rest rotation of beam ``b``'s start frame."""
    return skeleton.rotations[skeleton.beam_frames[b][0]]


def _beam_index(design: RobotDesign) -> dict[str, int]:
    """Each beam's position in ``design.beams``, by name."""
    return {beam.name: b for b, beam in enumerate(design.beams)}


def _bending_gears(design: RobotDesign, skeleton: Skeleton) -> list[float]:
    """Per bending DoF, its motor's gear E·I (N·m²), from its beam's start frame."""
    index = _beam_index(design)
    return [
        _gear(beam, dof, _start_rotation(skeleton, index[beam.name]))
        for beam, dof in design.bending_dofs
    ]


def _chain_start(
    root: mujoco.MjsBody,
    design: RobotDesign,
    skeleton: Skeleton,
    b: int,
    first_body: dict[str, mujoco.MjsBody],
    tip_body: dict[str, mujoco.MjsBody],
) -> tuple[mujoco.MjsBody, np.ndarray | list[float], np.ndarray]:
    """The body beam ``b``'s first segment hangs from, and its position (m) and quaternion
    there: ``root`` for a root beam, else its parent's first (``from_start``) or tip
    segment, both already in ``first_body`` and ``tip_body``."""
    beam = design.beams[b]
    rotation = _start_rotation(skeleton, b)
    if beam.parent is None:
        pos = skeleton.positions[skeleton.beam_frames[b][0]] - (
            skeleton.positions[0] if design.base is not None else 0.0
        )
        return root, pos, _quat_from_matrix(rotation)
    index = _beam_index(design)
    parent = design.beams[index[beam.parent]]
    parent_rotation = _start_rotation(skeleton, index[parent.name])
    dsp = parent.length / parent.n_segments
    if beam.from_start:
        parent_body, pos = first_body[parent.name], [0.0, 0.0, 0.0]
    else:
        parent_body, pos = tip_body[parent.name], [dsp, 0.0, 0.0]
    return parent_body, pos, _quat_from_matrix(parent_rotation.T @ rotation)


def _add_hinges(
    body: mujoco.MjsBody,
    design: RobotDesign,
    skeleton: Skeleton,
    b: int,
    i: int,
    gears: list[float],
    dt: float,
) -> list[tuple[int, str, float]]:
    """Segment ``i`` of beam ``b``'s hinges on its ``body``; returns its tendon wraps:
    (bending DoF, joint name, coefficient) for each DoF that drives a hinge, with
    ``gears`` the DoFs' motor gears (N·m²) and ``dt`` the time step (s)."""
    wraps = []
    beam = design.beams[b]
    for hinge in segment_hinges(design, skeleton, b, i)[:: hinge_order(i)]:
        joint_name = f"{beam.name}_{i}_{hinge.name}"
        joint = body.add_joint(name=joint_name, type=mujoco.mjtJoint.mjJNT_HINGE, axis=hinge.axis)
        joint.stiffness[0] = hinge.stiffness
        joint.damping[0] = hinge.damping
        # The implicit damping as inertia the contacts meet (module docstring).
        joint.armature = hinge.damping * dt
        # Through the tendon the motor's torque gear·κ reaches the joint as drive·κ,
        # the spring's pre-curvature torque k·θ_rest.
        for d, (drive, gear) in enumerate(zip(hinge.drive, gears, strict=True)):
            coef = float(drive / gear)
            if abs(coef) > 1e-12:
                wraps.append((d, joint_name, coef))
    return wraps


def _add_segment_geoms(
    body: mujoco.MjsBody, design: RobotDesign, beam: Beam, i: int, free_tip: bool
) -> tuple[mujoco.MjsGeom, list[mujoco.MjsGeom]]:
    """Segment ``i`` of ``beam``'s capsule (its share of the mass, kg, and the tapered
    radius at its middle, m) and its massless floor spheres; ``free_tip``: the segment is
    its beam's last and no beam hangs from its tip."""
    ds = beam.length / beam.n_segments
    radius = beam.radius_start + (beam.radius_end - beam.radius_start) * (i + 0.5) / (
        beam.n_segments
    )
    # The free tip's capsule stops at the body's end instead of overhanging it.
    end = max(ds - radius, ds / 2) if free_tip else ds
    friction = dict(
        friction=[design.friction, 0.005, 0.0001],
        condim=3 if design.friction > 0 else 1,  # as the floor's
    )
    capsule = body.add_geom(
        name=f"{beam.name}_{i}",
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        fromto=[0.0, 0.0, 0.0, end, 0.0, 0.0],
        size=[radius, 0.0, 0.0],
        mass=beam.mass / beam.n_segments,
        **friction,
    )
    # Against the plane a capsule touches with its end caps only: one massless
    # sphere per frame gives the same contacts without the duplicate that two
    # capsules meeting at a frame would make (half the contacts of the Multigait).
    centres = ([0.0, 0.0, 0.0], [end, 0.0, 0.0]) if free_tip else ([0.0, 0.0, 0.0],)
    spheres = [
        body.add_geom(
            name=f"{beam.name}_{i}_foot{c}",
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            pos=centre,
            size=[radius, 0.0, 0.0],
            density=0.0,
            **friction,
        )
        for c, centre in enumerate(centres)
    ]
    return capsule, spheres


def _add_beams(
    root: mujoco.MjsBody,
    design: RobotDesign,
    skeleton: Skeleton,
    gears: list[float],
    dt: float,
) -> tuple[list[mujoco.MjsGeom], list[mujoco.MjsGeom], list[list[tuple[str, float]]]]:
    """Every beam as a chain of segment bodies, a tip site after its last, with
    ``gears`` the bending motors' gears (N·m²) and ``dt`` the time step (s). Returns the
    capsules, the floor spheres and, per bending DoF, (joint name, coefficient) for its
    tendon."""
    tip_children = {beam.parent for beam in design.beams if not beam.from_start}
    first_body: dict[str, mujoco.MjsBody] = {}
    tip_body: dict[str, mujoco.MjsBody] = {}
    capsules: list[mujoco.MjsGeom] = []
    spheres: list[mujoco.MjsGeom] = []
    tendons: list[list[tuple[str, float]]] = [[] for _ in design.bending_dofs]
    for b, beam in enumerate(design.beams):
        ds = beam.length / beam.n_segments
        # The body the next segment hangs from (its previous one), and its pose there.
        parent_body, pos, quat = _chain_start(root, design, skeleton, b, first_body, tip_body)
        for i in range(beam.n_segments):
            body = parent_body.add_body(name=f"{beam.name}_{i}", pos=pos, quat=quat)
            if i == 0:
                first_body[beam.name] = body
                if beam.parent is None and design.floating:
                    body.add_freejoint(name=beam.name)
            for d, joint_name, coef in _add_hinges(body, design, skeleton, b, i, gears, dt):
                tendons[d].append((joint_name, coef))
            free_tip = beam.name not in tip_children and i == beam.n_segments - 1
            capsule, feet = _add_segment_geoms(body, design, beam, i, free_tip)
            capsules.append(capsule)
            spheres += feet
            parent_body, pos, quat = body, [ds, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]
        body.add_site(name=f"{beam.name}_tip", pos=[ds, 0.0, 0.0])
        tip_body[beam.name] = body
    return capsules, spheres, tendons


def _add_bending_motors(
    spec: mujoco.MjSpec,
    design: RobotDesign,
    tendons: list[list[tuple[str, float]]],
    gears: list[float],
) -> None:
    """Per bending DoF, a fixed tendon over its hinges and a motor on it with gear E·I
    (N·m²), so that its ctrl is the curvature (1/m), limited to ±``curvature_max``."""
    for (_, dof), wraps, gear, n in zip(
        design.bending_dofs, tendons, gears, range(len(tendons)), strict=True
    ):
        tendon = spec.add_tendon(name=f"bend_{n}")
        for joint_name, coef in wraps:
            tendon.wrap_joint(joint_name, coef)
        actuator = spec.add_actuator(name=f"bend_{n}", target=f"bend_{n}")
        actuator.trntype = mujoco.mjtTrn.mjTRN_TENDON
        actuator.set_to_motor()
        actuator.gear[0] = gear
        actuator.ctrllimited = True
        actuator.ctrlrange = [-dof.curvature_max, dof.curvature_max]


def _add_base_servos(spec: mujoco.MjSpec) -> None:
    """The base joint's position servo (kp, N/m) and velocity feed-forward servo (kv,
    N·s/m)."""
    position = spec.add_actuator(name="base_position", target="base")
    position.trntype = mujoco.mjtTrn.mjTRN_JOINT
    position.set_to_position(kp=BASE_KP)
    velocity = spec.add_actuator(name="base_velocity", target="base")
    velocity.trntype = mujoco.mjtTrn.mjTRN_JOINT
    velocity.set_to_velocity(kv=BASE_KV)


def build_spec(design: RobotDesign, scene: Scene, dt: float) -> mujoco.MjSpec:
    """The MuJoCo model of the design's proxy in the scene, with time step ``dt`` (s)."""
    spec = mujoco.MjSpec()
    spec.modelname = design.name
    _set_options(spec, design, scene, dt)
    world = spec.worldbody
    floor = _add_floor(world, design, scene)
    skeleton = Skeleton.from_design(design)
    root = _add_base(world, design, skeleton, dt)
    gears = _bending_gears(design, skeleton)
    capsules, spheres, tendons = _add_beams(root, design, skeleton, gears, dt)
    objects = _add_objects(world, scene)
    impedance = None if design.floating else CONTACT_IMPEDANCE
    _add_contact_pairs(
        spec, floor, objects, capsules, spheres, impedance, design.friction_with_objects
    )
    _add_bending_motors(spec, design, tendons, gears)
    if design.base is not None:
        _add_base_servos(spec)
    return spec


class MujocoProxy(SkinnedProxy):
    """Simulation of a design's beam proxy on MuJoCo (see the module docstring); its
    command is a proxy's configuration (:class:`~softproxy_bench.simulation.Simulation`).
    """

    fidelity = "proxy"

    @staticmethod
    def max_dt(design: RobotDesign, scene: Scene) -> float:
        """The largest time step the proxy takes, s (:meth:`time_step_limit`)."""
        return MujocoProxy.time_step_limit(design, scene)[0]

    @staticmethod
    def time_step_limit(design: RobotDesign, scene: Scene) -> tuple[float, str]:
        """The largest time step, s, and what sets it: the tighter of

        - the hinge springs, integrated explicitly (``implicitfast``): 1.9 times the
          shortest hinge damping time τ (:func:`~softproxy_bench.hinges.damping_step_limit`
          at θ = 0): an overdamped hinge relaxes toward its rest angle by dt/τ of the gap
          per step with its damping alone, so at dt = 2τ it swings across the gap forever
          and beyond it grows; at 1.9τ a step leaves 0.9 of the gap, which decays;
        - on a floor, the step at which a soft contact's resting sink under gravity g,
          (1 − d)·d·g·(ζ·τ_c)², reaches the smallest frame radius (the neutral fibre at the
          floor), with each pair's impedance d, damping ratio ζ and time constant
          τ_c = max(solref's, 2·dt) (MuJoCo softens a contact to twice the step). The
          Multigait at dt = 0.1 s sank its fibre 30 mm under the floor, at 0.05 s 2.1 mm.
        """
        limits = [
            (
                damping_step_limit(min(beam.damping_time for beam in design.beams)),
                f"{DAMPING_STEP_LIMIT} times the shortest hinge damping time τ (2τ is where "
                "a hinge's relaxation stops decaying)",
            )
        ]
        g = float(np.linalg.norm(scene.gravity))
        model = build_spec(design, scene, 0.01).compile()
        if scene.floor is not None and g > 0 and model.npair:
            d = model.pair_solimp[:, 1]
            softness = float(((1 - d) * d * model.pair_solref[:, 1] ** 2).max())
            radius = min(r for beam in design.beams for r in (beam.radius_start, beam.radius_end))
            tau = math.sqrt(radius / (softness * g))  # the time constant that sinks a radius
            tau_c = float(model.pair_solref[:, 0].min())
            limits.append(
                (
                    max(tau, tau_c) / 2,
                    f"a soft contact's resting sink (1 − d)·d·g·(ζ·max(τ_c, 2·dt))² reaching "
                    f"the smallest frame radius, {radius * 1e3:.3g} mm",
                )
            )
        return min(limits)

    def __init__(self, design: RobotDesign, scene: Scene, dt: float = 0.01) -> None:
        check_time_step(dt, *self.time_step_limit(design, scene))
        self.design, self.scene = design, scene
        self.model = build_spec(design, scene, dt).compile()
        # The model's time step, fixed with its armatures (build_spec); model.opt builds a
        # new wrapper at every read, and each step's controls need the step.
        self._dt = float(self.model.opt.timestep)
        self.data = mujoco.MjData(self.model)
        # MuJoCo's warning counters, a view of the data's own: reading them through
        # data.warning builds a new array at every step.
        self._warnings = self.data.warning.number
        self._init_skeleton(design)
        self._frame_rows = self._frames()
        # The state points' two frames as rows of the same poses: fixed by the model, so
        # a step reads them in one indexing each (skeleton.SkinnedProxy.skeleton_points).
        self._state_rows = self._frame_rows[self._state_j], self._frame_rows[self._state_k]
        self._n_bend = len(design.bending_dofs)
        self._objects = {obj.name: self.model.joint(obj.name).qposadr[0] for obj in scene.objects}
        # The robot's root body: its subtree holds every robot body and no object.
        root = "base" if design.base is not None else f"{design.beams[0].name}_0"
        self._root = self.model.body(root).id
        self.reset()

    def _frames(self) -> np.ndarray:
        """For each skeleton frame, its row in the bodies' poses followed by the sites':
        a beam's tip site, or else the body whose origin the frame is."""
        rows = np.full(len(self._skeleton.positions), -1)
        beams = list(zip(self.design.beams, self._skeleton.beam_frames, strict=True))
        for beam, frames in beams:
            for i in range(beam.n_segments):
                if rows[frames[i]] < 0:
                    rows[frames[i]] = self.model.body(f"{beam.name}_{i}").id
        for beam, frames in beams:
            rows[frames[-1]] = self.model.nbody + self.model.site(f"{beam.name}_tip").id
        return rows

    # Simulation protocol -------------------------------------------------------------------
    @property
    def dt(self) -> float:
        return self._dt

    @property
    def time(self) -> float:
        return float(self.data.time)

    def reset(self) -> None:
        mujoco.mj_resetData(self.model, self.data)
        self._frames_changed()
        self._reset_command()
        self.data.ctrl[:] = 0.0
        if self.design.base is not None:
            self.data.ctrl[self._n_bend] = self._commanded[-1]
        mujoco.mj_forward(self.model, self.data)

    def step(self, n: int = 1) -> None:
        model, data = self.model, self.data
        controls = self._controls(n)
        # Once the ramps reach their targets the controls stay constant: the steps from the
        # last distinct row on go to MuJoCo in one call.
        if len(controls) > 1:  # at dt = 0.01 s most env steps ramp within one step
            for row in controls[:-1]:
                data.ctrl[:] = row
                mujoco.mj_step(model, data)
        data.ctrl[:] = controls[-1]
        mujoco.mj_step(model, data, n - len(controls) + 1)
        self._frames_changed()
        self._check()

    def _controls(self, n: int) -> np.ndarray:
        """Advance the command by n steps; return the controls of those steps up to the
        first one that all later steps repeat: the bending motors' curvatures (1/m), then
        the base servos' position (m) and velocity feed-forward (the ramp's, m/s)."""
        dt = self.dt
        # Row 0 holds the command the steps start from, rows 1…n the steps' controls. The
        # actuators come in the command's order (bending motors, then the base position
        # servo) and the base velocity servo last: the ramp goes straight into the first
        # columns, and the velocity is the difference of consecutive base positions.
        rows = np.empty((n + 1, self.model.nu))
        size = len(self._commanded)
        rows[0, :size] = self._commanded
        self._ramp.ramp(self._commanded, self._target, n, dt, out=rows[1:, :size])
        if self.design.base is not None:
            velocity = rows[1:, -1]
            np.subtract(rows[1:, size - 1], rows[:-1, size - 1], out=velocity)
            velocity /= dt
        ctrl = rows[1:]
        self._commanded = ctrl[-1, :size].copy()
        # The last step whose controls differ from the step before, from the flat index of
        # the last element that differs (cheaper than a per-row any()).
        changes = (ctrl[1:] != ctrl[:-1]).ravel().nonzero()[0]
        return ctrl[: changes[-1] // ctrl.shape[1] + 2 if changes.size else 1]

    def _check(self) -> None:
        data = self.data
        # MuJoCo resets the state itself on a bad position, velocity or acceleration (the
        # run would go on from rest) and only counts a warning.
        if any(self._warnings[warning] for warning in _BAD_STATE):
            raise SimulationDiverged(
                f"MuJoCo reported a non-finite or huge position, velocity or acceleration "
                f"and reset its state, at t = {self.time:.3f} s"
            )
        # Squared norms: non-finite where an entry is (or beyond 1e154, far past the 1e10
        # at which MuJoCo itself calls a state bad), at a quarter of np.isfinite(·).all()'s
        # cost. The largest |coordinate| by the ufunc's reduce skips ndarray.max's wrapper.
        qpos, qvel = data.qpos, data.qvel
        if not math.isfinite(qpos.dot(qpos) + qvel.dot(qvel)):
            raise SimulationDiverged(f"MuJoCo state became non-finite at t = {self.time:.3f} s")
        if np.maximum.reduce(np.abs(data.xpos), axis=None) > MAX_POSITION:
            raise SimulationDiverged(
                f"a body left the {MAX_POSITION} m box at t = {self.time:.3f} s"
            )

    def _read_positions(self) -> np.ndarray:
        return np.concatenate((self.data.xpos, self.data.site_xpos))[self._frame_rows]

    def _read_state_frames(self) -> tuple[np.ndarray, np.ndarray]:
        positions = np.concatenate((self.data.xpos, self.data.site_xpos))
        return positions[self._state_rows[0]], positions[self._state_rows[1]]

    def _read_frames(self) -> tuple[np.ndarray, np.ndarray]:
        rotations = np.concatenate((self.data.xmat, self.data.site_xmat))[self._frame_rows]
        return self._read_positions(), rotations.reshape(-1, 3, 3)

    def mass_centre(self) -> np.ndarray:
        # Computed with the body poses, at the state the last step started from (as the
        # state points).
        return self.data.subtree_com[self._root].copy()

    def object_pose(self, name: str) -> np.ndarray:
        adr = self._object_address(name)
        return self.data.qpos[adr : adr + 7].copy()

    def set_object_pose(self, name: str, pose: np.ndarray) -> None:
        adr = self._object_address(name)
        pose = np.asarray(pose, dtype=float)
        self.data.qpos[adr : adr + 7] = pose
        self.data.qpos[adr + 3 : adr + 7] /= np.linalg.norm(pose[3:])
        dof = self.model.joint(name).dofadr[0]
        self.data.qvel[dof : dof + 6] = 0.0
        mujoco.mj_forward(self.model, self.data)
        self._frames_changed()

    def _object_address(self, name: str) -> int:
        if name not in self._objects:
            raise KeyError(f"no object {name!r}; objects: {sorted(self._objects)}")
        return self._objects[name]

    def tap_physics_steps(self, fire: Callable[[float], None]) -> Callable[[], None]:
        """Call ``fire(t)`` after every ``mj_step`` inside :meth:`step`
        (:class:`~softproxy_bench.simulation.Simulation`): MuJoCo calls its control
        callback once per ``mj_step``, after the positions are computed, where the whole
        state is the one at ``data.time``. The callback is global, so it is installed only
        for the duration of this simulation's ``step``."""
        step = self.step

        def tapped(n: int = 1) -> None:
            previous = mujoco.get_mjcb_control()

            def control(model: Any, data: Any) -> None:
                if previous is not None:
                    previous(model, data)
                if data is self.data:
                    fire(float(data.time))

            mujoco.set_mjcb_control(control)
            try:
                step(n)
            finally:
                mujoco.set_mjcb_control(previous)

        return override_attribute(self, "step", tapped)

    def close(self) -> None:
        """Nothing to release: MuJoCo's model and data are freed with the object."""

    # Pickling: rebuild the model from the design, carry the state over.
    def __getstate__(self) -> dict:
        return {
            "design": self.design,
            "scene": self.scene,
            "dt": self.dt,
            "state": (
                self.data.time,
                self.data.qpos.copy(),
                self.data.qvel.copy(),
                self.data.ctrl.copy(),
                self._commanded.copy(),
                self._target.copy(),
                # The contact solver starts from the last step's accelerations: without
                # them a copy drifts from its original at round-off (1e-15 m/s).
                self.data.qacc_warmstart.copy(),
            ),
        }

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["design"], state["scene"], state["dt"])
        time, qpos, qvel, ctrl, commanded, target, warmstart = state["state"]
        self.data.time, self.data.qpos[:], self.data.qvel[:], self.data.ctrl[:] = (
            time,
            qpos,
            qvel,
            ctrl,
        )
        self._commanded, self._target = commanded, target
        self._frames_changed()
        mujoco.mj_forward(self.model, self.data)
        self.data.qacc_warmstart[:] = warmstart
