"""A cable-driven robot (the Trunk) on the FEM backend, as a Simulation: a tapered-cylinder
body, its cables, base and scene (:mod:`.backend`, the plugin, builds it).

Each step of dt:

1. the commanded cable strokes and base position move toward their targets at the
   design's rate limits; the clamped base face is driven to the base position;
2. :meth:`FEMSimulation.begin_step` gives the free (unconstrained) implicit-Euler motion
   and its factorized matrix A; the rigid objects take their free motion too;
3. constraints are gathered at the free end-of-step state — cables (pull-only,
   ℓ(x) ≤ ℓ₀ − s), contacts of surface nodes with the floor and with the objects, and of
   the objects' corners with the floor, each with Coulomb friction — and solved exactly in
   constraint space by projected Gauss–Seidel on W = h (G A⁻¹ Gᵀ + G_r M⁻¹ G_rᵀ)
   (:mod:`.pgs_constraints`; no penalty stiffness);
4. the impulses are applied to the FEM and the objects, and the step is committed.

Contacts: a surface node against the floor plane or a box's faces, a box corner against
the floor, and a box's corners against the surface's triangles and its edges against the
surface's edges (which a box corner or edge would otherwise pass between nodes through).
Candidates are those within ``contact_margin`` (m) at the free end-of-step positions.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from softproxy_bench.design import RobotDesign, Scene, TaperedCylinderBody
from softproxy_bench.inverse import InverseProblem
from softproxy_bench.ramp import CommandRamp
from softproxy_bench.simulation import SimulationDiverged, check_time_step

from .cables import EmbeddedCable
from .embedding import design_embeddings
from .integrator import FEMSimulation
from .mesh import TetMesh
from .pgs_constraints import (
    ConstraintSet,
    Surface,
    add_body_floor_contacts,
    add_box_surface_contacts,
    add_floor_contacts,
    add_node_body_contacts,
    by_tag,
    compliance,
    solve_constraints,
    solve_pgs,
)
from .rigid import RigidBody
from .taps import tap_substeps

__all__ = ["CableRobot"]


class CableRobot:
    """A design's faithful FEM model in its scene (see the module docstring).

    Its command is a cable-driven FEM's actuation, cable strokes then the base position
    (layout: :class:`~softproxy_bench.simulation.Simulation`). A negative stroke, paying a
    cable out, is what an antagonist needs while the body bends away from it (the shared
    configuration command, ``Task.configuration_command``); the FEM env's own action
    maps to [0, stroke_max].

    Args:
        design: the robot; ``design.body`` gives the meshed geometry.
        scene: floor, objects, gravity.
        dt: time step, s, at most :meth:`time_step_limit` (0.15 s on the Trunk).
        resolution, aspect: mesh parameters of :meth:`TetMesh.tapered_cylinder`; the
            default (2, 1.0) makes near-cubic tets, which bend far better than the
            mesher's elongated default (3, 3.0) at the same node count
            (``docs/numerics.md``).
        solver: linear solver name, None for the default.
        rayleigh: (α 1/s, β s) Rayleigh damping.
        contact_margin: distance below which a contact candidate is kept, m.
        pgs_tol: Gauss–Seidel tolerance on row values, m.
        passes: constraint linearizations per step; the second re-linearizes at the
            state the first pass's impulses reach and solves for the correction.
        max_rotation_drift: rad; the step matrix is refactored once an element has
            turned this far since the last factorization (:class:`FEMSimulation`); the
            default keeps the error it adds below the time step's own
            (``docs/numerics.md``).
    """

    fidelity = "fem"

    @staticmethod
    def supports(design: RobotDesign) -> bool:
        """Whether the mesher knows the design's body (a tapered cylinder)."""
        return isinstance(design.body, TaperedCylinderBody)

    @staticmethod
    def time_step_limit(design: RobotDesign) -> tuple[float, str]:
        """The largest time step the model takes, s, and what sets it: the fastest
        actuator's ramp over its full range (the short cables' 15 mm at 0.1 m/s on the
        Trunk). Implicit Euler is stable beyond it, but the rate-limited command would
        jump its whole range in one step."""
        ramp = design.actuator_ramp_time()
        return ramp, f"the fastest actuator's ramp over its full range ({ramp:.3g} s)"

    def __init__(
        self,
        design: RobotDesign,
        scene: Scene,
        dt: float = 0.01,
        resolution: int = 2,
        aspect: float = 1.0,
        solver: str | None = None,
        rayleigh: tuple[float, float] = (0.1, 0.1),
        contact_margin: float = 1e-3,
        pgs_tol: float = 1e-6,
        passes: int = 2,
        max_rotation_drift: float = 0.005,
    ) -> None:
        if not self.supports(design):
            raise ValueError(
                f"design {design.name!r}: the cable robot meshes a TaperedCylinderBody, "
                f"got {type(design.body).__name__}"
            )
        check_time_step(dt, *self.time_step_limit(design))
        self.design, self.scene = design, scene
        self._options = dict(
            resolution=resolution,
            aspect=aspect,
            solver=solver,
            rayleigh=rayleigh,
            contact_margin=contact_margin,
            pgs_tol=pgs_tol,
            passes=passes,
            max_rotation_drift=max_rotation_drift,
        )
        body = design.body
        self.mesh = TetMesh.tapered_cylinder(
            body.length, body.radius_start, body.radius_end, resolution=resolution, aspect=aspect
        )
        # The mesh's volume differs from the ideal cone: keep the design's total mass.
        material = replace(design.material, density=design.mass / self.mesh.volumes().sum())
        self._base_nodes = np.flatnonzero(self.mesh.nodes[:, 0] < 1e-9)
        self.fem = FEMSimulation(
            self.mesh,
            material,
            fixed=self._base_nodes,
            gravity=scene.gravity,
            dt=dt,
            rayleigh=rayleigh,
            solver=solver,
            max_rotation_drift=max_rotation_drift,
        )
        self._base_rest = self.mesh.nodes[self.fem.fixed_nodes].copy()
        self.cables = [EmbeddedCable(self.mesh, cable.path) for cable in design.cables]
        self._state_map, self._surface_map = design_embeddings(self.mesh, design)
        fixed = np.zeros(self.mesh.n_nodes, dtype=bool)
        fixed[self.fem.fixed_nodes] = True
        faces = self.mesh.boundary_faces()
        boundary = np.unique(faces)
        self._contact_nodes = boundary[~fixed[boundary]]
        self._surface = Surface.of(faces)
        self.bodies = {obj.name: RigidBody(obj, np.asarray(scene.gravity)) for obj in scene.objects}
        self._ramp = CommandRamp(
            low=np.array([-c.stroke_max for c in design.cables] + [design.base.range[0]]),
            high=np.array([c.stroke_max for c in design.cables] + [design.base.range[1]]),
            rate=np.array([c.rate for c in design.cables] + [design.base.rate]),
        )
        self.margin, self.pgs_tol, self.passes = contact_margin, pgs_tol, passes
        self.reset()

    # Simulation protocol -------------------------------------------------------------------
    @property
    def dt(self) -> float:
        return self.fem.dt

    @property
    def time(self) -> float:
        return self.fem.time

    def reset(self) -> None:
        self.fem.reset()
        for body in self.bodies.values():
            body.reset()
        self._commanded = self._ramp.rest()
        self._target = self._commanded.copy()
        self.cable_tensions = np.zeros(len(self.cables))
        self.last_solve = None
        self._warm_start: dict = {}

    def actuate(self, command: np.ndarray) -> None:
        self._target = self._ramp.clip(command)

    @property
    def actuation(self) -> np.ndarray:
        """(C + 1,) the commanded cable strokes and base position this step, m."""
        return self._commanded.copy()

    @property
    def strokes(self) -> np.ndarray:
        """(C,) commanded cable strokes this step, m."""
        return self._commanded[:-1].copy()

    def achieved_strokes(self) -> np.ndarray:
        """(C,) ℓ₀ − ℓ(x) of each cable, m (≤ the commanded stroke; less when slack)."""
        x = self.fem.positions
        return np.array([c.rest_length - c.length(x) for c in self.cables])

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self._substep()

    def _gather(
        self, x: np.ndarray, v: np.ndarray, motions: list, every_cable: bool = False
    ) -> ConstraintSet:
        """Cable and contact rows linearized at FEM state (x, v) and body ``motions``:
        the cables near taut or pulling (all of them with ``every_cable``), first and in
        order, then the contacts."""
        h = self.dt
        bodies = list(self.bodies.values())
        rows = ConstraintSet(3 * self.mesh.n_nodes, 6 * len(bodies))
        for c, cable in enumerate(self.cables):
            q = cable.rest_length - self._commanded[c] - cable.length(x)
            if every_cable or q < self.margin or self.cable_tensions[c] > 0:
                dofs, values = cable.gradient(x)
                rows.add_unilateral(q, fem=(dofs, -values), tag=("cable", c))
        floor = self.scene.floor
        nodes, mu, mu_objects = (
            self._contact_nodes,
            self.design.friction,
            self.design.friction_with_objects,
        )
        if floor is not None:
            add_floor_contacts(rows, floor, nodes, x, v, h, mu, self.margin)
        for b, (body, motion) in enumerate(zip(bodies, motions, strict=True)):
            if floor is not None:
                add_body_floor_contacts(rows, floor, b, body, motion, h, self.margin)
            add_node_body_contacts(rows, b, body, motion, nodes, x, v, h, mu_objects, self.margin)
            add_box_surface_contacts(
                rows, b, body, motion, self._surface, x, v, h, mu_objects, self.margin
            )
        return rows

    def _prediction_error(self, rows: ConstraintSet, result, x: np.ndarray) -> float:
        """Largest gap between the cables' predicted and actual lengths at ``x``, m."""
        worst = 0.0
        for (start, _, _), tag in zip(rows.blocks, rows.tags, strict=True):
            if tag[0] == "cable":
                cable, c = self.cables[tag[1]], tag[1]
                actual = cable.rest_length - self._commanded[c] - cable.length(x)
                worst = max(worst, abs(actual - result.values[start]))
        return worst

    def step_inverse(self, solve: Callable[[InverseProblem], np.ndarray]) -> InverseProblem:
        """One step of dt whose cable strokes come from an inverse model.

        The base ramps toward its commanded target as in :meth:`step`; then ``solve``
        receives the step's :class:`InverseProblem` (effectors: the skeleton state
        points; actuators: the cables, displacement = stroke) and returns the cables'
        displacements, m, which become their strokes, clipped to the step's window. The
        step then ends as a forward one, its contacts solved again with those strokes.

        Returns:
            The problem that was solved.
        """
        problems: list[InverseProblem] = []

        def strokes(system, x, v, motions) -> np.ndarray:
            problem = self._inverse_problem(system, x, v, motions)
            problems.append(problem)
            return np.clip(solve(problem), *problem.displacement_bounds.T)

        self._substep(strokes)
        return problems[0]

    def _inverse_problem(self, system, x: np.ndarray, v: np.ndarray, motions) -> InverseProblem:
        """The step's linearized inverse problem (:class:`InverseProblem`), from its own
        factorization.

        First the step is solved forward with the cables held at their strokes (every
        cable's row and the contacts, at the free end-of-step state). The problem is then
        linearized again at the state that reaches, as the forward step's second pass
        does: at the free state, where no cable holds the bent body, a cable's path is
        millimetres from where it ends (a linearization there missed a held pose by
        0.2–0.4 mm a step). The contacts stay at their held impulses; the efforts are
        increments on the held cables' (bounded below by minus them).
        """
        h, n_cables = self.dt, len(self.cables)
        bodies = list(self.bodies.values())
        rows = self._gather(x, v, motions, every_cable=True)
        W, Y = compliance(system, rows, bodies, motions)
        held = solve_pgs(
            W,
            np.asarray(rows.free_values),
            rows.blocks,
            tol=self.pgs_tol,
            initial=by_tag(rows, self._warm_start),
        ).impulses
        dv = np.zeros(x.size)
        dv[system.free_dofs] = Y @ held
        dv = dv.reshape(-1, 3)
        d_rigid = rows.rigid_jacobian().T @ held
        x, v = x + h * dv, v + dv
        motions = [
            body.apply_impulse(motion, d_rigid[6 * b : 6 * b + 6], h)
            for b, (body, motion) in enumerate(zip(bodies, motions, strict=True))
        ]
        cable = np.arange(n_cables)  # _gather puts every cable's row first, in order
        cable_rows = ConstraintSet(rows.n_fem_dofs, rows.n_rigid_dofs)
        for c in cable:
            dofs, values = self.cables[c].gradient(x)
            q = self.cables[c].rest_length - self._commanded[c] - self.cables[c].length(x)
            cable_rows.add_unilateral(q, fem=(dofs, -values))
        W_aa, Y_a = compliance(system, cable_rows, [], [])
        effectors = self._state_map.matrix(self.mesh.n_nodes)[:, system.free_dofs]
        strokes = self._commanded[:n_cables]
        window = self._ramp.window(self._commanded, h)[:n_cables]
        # A cable row's value is ℓ₀ − s − ℓ: its displacement (shortening ℓ₀ − ℓ) is s plus it.
        free = strokes + np.asarray(cable_rows.free_values)
        effort_low = -held[cable]
        return InverseProblem(
            effector_free=self._state_map(x),
            effector_response=h * (effectors @ Y_a),
            actuator_free=free,
            actuator_response=W_aa,
            displacement_bounds=window,
            effort_bounds=np.stack([effort_low, np.full(n_cables, np.inf)], axis=1),
            commanded=strokes.copy(),
        )

    def _substep(self, inverse: Callable | None = None) -> None:
        h = self.dt
        ramped = self._ramp.ramp(self._commanded, self._target, 1, h)[0]
        if inverse is None:
            self._commanded = ramped
        else:
            # Only the base ramps: the cables keep their held strokes until the inverse
            # model sets them. Ramping them too toward the last actuate()'s strokes would
            # jerk every cable toward open-loop strokes at each new command, and the tip
            # with them.
            self._commanded[-1] = ramped[-1]
        offset = self._commanded[-1] * np.asarray(self.design.base.axis, dtype=float)
        self.fem.set_fixed_positions(self._base_rest + offset)
        system = self.fem.begin_step()
        x, v = system.free_positions, system.free_velocities
        bodies = list(self.bodies.values())
        motions = [body.free_motion(h) for body in bodies]
        if inverse is not None:
            n_cables = len(self.cables)
            self._commanded[:n_cables] = inverse(system, x, v, motions)
            self._target[:n_cables] = self._commanded[:n_cables]
        velocity_change = np.zeros((self.mesh.n_nodes, 3))
        rigid_impulse = np.zeros(6 * len(bodies))
        applied: dict | None = None
        for _ in range(self.passes):
            rows = self._gather(x, v, motions)
            # Each pass takes the exact compliance of its rows: reusing the first pass's
            # (a quasi-Newton step) left slack cables with tension in a test.
            solution = solve_constraints(
                system, rows, bodies, motions, self.pgs_tol, self._warm_start, applied
            )
            result, d_rigid, dv = solution.result, solution.rigid_impulses, solution.velocity_change
            if result is None:
                break
            self.last_solve, self._last_rows = result, rows
            velocity_change += dv
            rigid_impulse += d_rigid
            applied = dict(self._warm_start)
            # Re-linearize at the state these impulses reach: a large cable impulse moves
            # the body by millimetres, enough for the path length's curvature to matter.
            # Skip that when the rows' linear prediction already holds.
            x, v = x + h * dv, v + dv
            motions = [
                body.apply_impulse(motion, d_rigid[6 * b : 6 * b + 6], h)
                for b, (body, motion) in enumerate(zip(bodies, motions, strict=True))
            ]
            if self._prediction_error(rows, result, x) < self.pgs_tol:
                break
        self.cable_tensions[:] = 0.0
        if self._warm_start:
            for tag, impulse in self._warm_start.items():
                if tag[0] == "cable":
                    self.cable_tensions[tag[1]] = impulse[0] / h
        system.commit(velocity_change=velocity_change)
        for b, body in enumerate(bodies):
            body.finish(h, rigid_impulse[6 * b : 6 * b + 6])
            if not np.all(np.isfinite(body.pose)):
                raise SimulationDiverged(f"object {body.box.name!r} pose became non-finite")

    def skeleton_points(self) -> np.ndarray:
        return self._state_map(self.fem.positions)

    def surface_vertices(self) -> np.ndarray:
        return self._surface_map(self.fem.positions)

    def mass_centre(self) -> np.ndarray:
        masses = self.fem.masses
        return masses @ self.fem.positions / masses.sum()

    def object_pose(self, name: str) -> np.ndarray:
        return self._body(name).pose

    def set_object_pose(self, name: str, pose: np.ndarray) -> None:
        self._body(name).set_pose(pose)

    def _body(self, name: str) -> RigidBody:
        if name not in self.bodies:
            raise KeyError(f"no object {name!r}; objects: {sorted(self.bodies)}")
        return self.bodies[name]

    # Recordings' physics-step tap (Simulation's optional hook).
    tap_physics_steps = tap_substeps

    def close(self) -> None:
        """Nothing to release: numpy and scipy objects are freed with the object."""

    # Pickling: rebuild the mesh from the design, carry the state over (the FEM's snapshot
    # rebuilds its kept factorization).
    _BODY_STATE = ("position", "quaternion", "velocity", "angular_velocity")

    def __getstate__(self) -> dict:
        return {
            "args": (self.design, self.scene, self.dt),
            "options": self._options,
            "fem": self.fem.snapshot(),
            "bodies": {
                name: {key: getattr(body, key).copy() for key in self._BODY_STATE}
                for name, body in self.bodies.items()
            },
            "robot": {
                "_commanded": self._commanded.copy(),
                "_target": self._target.copy(),
                "cable_tensions": self.cable_tensions.copy(),
                "_warm_start": {k: v.copy() for k, v in self._warm_start.items()},
            },
        }

    def __setstate__(self, state: dict) -> None:
        self.__init__(*state["args"], **state["options"])
        self.fem.restore(state["fem"])
        for name, values in state["bodies"].items():
            for key, value in values.items():
                setattr(self.bodies[name], key, value)
        self.__dict__.update(state["robot"])
