"""A pneumatic slab robot (the Multigait) on the FEM backend, as a Simulation (:mod:`.backend`,
the plugin, builds it).

The body is a :class:`~softproxy_bench.design.SlabBody` meshed by :func:`.slab.slab_mesh`:
the design's material above the bottom layer, ``body.bottom_material`` in it (one
material per tet), the density scaled so that the mesh carries the design's mass. The
bottom layer's prisms each share one volumetric strain (``volume_groups`` of
:class:`~.elasticity.Corotational`): its ν = 0.49 locks linear tets, which made the walk
mesh-dependent (one gait cycle, resolution 1 against 2: 74 % apart with per-tet strains,
6.6 % with shared ones). The design's cavities are closed holes inside the mesh. The
robot is free-floating (no node is clamped; the step matrix is SPD thanks to the mass) and
rests on the scene's floor.

Its command is a pneumatic FEM's actuation, the cavities' volume growths ΔV (layout:
:class:`~softproxy_bench.simulation.Simulation`).

Each step of dt:

1. the commanded volume growths move toward their targets at the rate limits;
2. the implicit-Euler system A Δv = b is linearized at the current state
   (:meth:`FEMSimulation.begin_step`, the solve left to the floor);
3. the floor contacts of the outer surface's nodes within ``contact_margin`` of the
   floor at x + h v (non-penetration within ``dhat`` m by IPC's barrier, Coulomb friction
   μ = ``design.friction`` smoothed below ``eps_v`` m/s) and the cavity volumes
   V_c(x_new) = V_c,rest + ΔV_c (bilateral: the pressure p_c is the multiplier,
   linearized at x + h v) are solved together (:mod:`.ipc_floor`: Newton with a line
   search on the step's convex energy, a Schur complement for the cavities);
4. beyond ``LINEAR_MAX_DT`` (or with ``newton_tol``) steps 3 and 2 repeat at the iterate:
   the forces, A and the cavity volumes relinearized at its end-of-step positions
   (:meth:`StepSystem.relinearize`), friction bounded by the same lagged normal impulses,
   until the iterate moves less than ``newton_tol`` — implicit Euler solved by Newton,
   stable where the one linearization is not (a leg's elements turning fast);
5. the step is committed, in the FEM and in the floor (its normal impulses bound the next
   step's friction).

Observables: :attr:`commanded_volumes` (m³), :meth:`volume_growth` (achieved ΔV, m³),
:attr:`pressures` (Pa, the last step's multipliers), :attr:`last_solve` (factorizations,
impulses, which nodes touch), :attr:`contact_impulses` (N·s), :attr:`newton_iterations`
(the last step's relinearizations, 0 for the linear step).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from softproxy_bench.design import Material, RobotDesign, Scene, SlabBody
from softproxy_bench.inverse import InverseProblem
from softproxy_bench.ramp import CommandRamp
from softproxy_bench.simulation import SimulationDiverged, check_time_step

from .cavity import CavitySurface
from .embedding import design_embeddings
from .integrator import FEMSimulation, StepSystem
from .ipc_floor import ContactNotConverged, FloorContact, FloorSolve
from .linsolve import make_solver
from .slab import slab_mesh
from .taps import tap_substeps

__all__ = ["PneumaticRobot"]

# s. The linearly implicit step (one linearization, at the step's start) ran the gait
# stably at dt = 0.02 s and blew up at 0.03 s (|v| > 1 m/s within an env step, resolutions
# 0.75 and 1): a curling leg's elements turn too far in one step for forces linearized
# before they turn (weightless in the air it fails from 0.01 s, 0.5 mm per step from the
# implicit solution). Beyond LINEAR_MAX_DT the step is implicit Euler solved by Newton
# (``newton_tol``), validated up to MAX_DT: a gait cycle at 0.03 s walks +1.024 mm against
# +1.015 mm at 0.01 s.
LINEAR_MAX_DT = 0.02
MAX_DT = 0.03
NEWTON_TOL = 1e-5  # m: Newton's default tolerance beyond LINEAR_MAX_DT
# m³: the inverse QP's volume unit (1 mm³; a cavity's window per 10 ms step is ~50 of them).
VOLUME_UNIT = 1e-9
MAX_CANDIDATE_ROUNDS = 4  # solves per step while nodes outside the candidates end under the floor


class PneumaticRobot:
    """A slab body with pneumatic cavities on a floor (see the module docstring).

    Args:
        design: a floating design with a :class:`SlabBody` and cavities.
        scene: must have a floor; objects are not supported.
        dt: time step, s, at most :meth:`time_step_limit` (``MAX_DT``, 0.03 s).
        resolution: mesh refinement of :func:`.slab.slab_mesh` (spacings 4 mm in plane
            and 2 mm through the thickness at 1, divided by the resolution): 3 816 nodes
            at 1, 2 680 at 0.75 (the chambers' walls are always resolved).
        solver: linear solver name, None for the default.
        rayleigh: (α 1/s, β s) Rayleigh damping.
        contact_margin: floor distance at x + h v below which a boundary node is a
            contact candidate, m.
        eps_v: friction's smoothing velocity (a sticking node creeps slower), m/s.
        dhat: the contact barrier's gap: nodes rest within it below the floor's height, m.
        contact_max_iter: cap on the contact solver's factorizations per step; exceeding
            it raises SimulationDiverged.
        max_rotation_drift: rad; the step matrix A is kept, not reassembled, while no
            element has turned by more than this since it was built
            (:class:`FEMSimulation`; 0: every step).
        newton_tol: None: the linearly implicit step; a length (m): implicit Euler solved
            by Newton's method, the forces, A and the cavities relinearized at each iterate
            until it moves no node by more than this over h. Default: None up to
            ``LINEAR_MAX_DT`` (0.02 s, where the linear step is stable), ``NEWTON_TOL``
            (10 µm) beyond.
        max_newton: Newton iterations before the step counts as diverged.
    """

    fidelity = "fem"

    @staticmethod
    def supports(design: RobotDesign) -> bool:
        """Whether the design is a floating slab body (cavities optional)."""
        return isinstance(design.body, SlabBody) and design.floating

    @staticmethod
    def time_step_limit(design: RobotDesign) -> tuple[float, str]:
        """The largest time step the model takes, s, and what sets it: ``MAX_DT``, the
        step validated against a converged one, or the fastest cavity's ramp over its
        full volume if shorter."""
        ramp = design.actuator_ramp_time()
        if ramp < MAX_DT:
            return ramp, f"the fastest actuator's ramp over its full range ({ramp:.3g} s)"
        return MAX_DT, f"the largest step validated against a converged one ({MAX_DT} s)"

    def __init__(
        self,
        design: RobotDesign,
        scene: Scene,
        dt: float = 0.01,
        resolution: float = 1.0,
        solver: str | None = None,
        rayleigh: tuple[float, float] = (0.1, 0.1),
        contact_margin: float = 1e-3,
        eps_v: float = 1e-4,
        dhat: float = 1e-5,
        contact_max_iter: int = 60,
        max_rotation_drift: float = 0.005,
        newton_tol: float | None = None,
        max_newton: int = 20,
    ) -> None:
        if not self.supports(design):
            raise ValueError(
                f"design {design.name!r}: PneumaticRobot builds a floating SlabBody, got "
                f"{type(design.body).__name__} (floating={design.floating})"
            )
        check_time_step(dt, *self.time_step_limit(design))
        if newton_tol is None and dt > LINEAR_MAX_DT + 1e-12:
            newton_tol = NEWTON_TOL
        if newton_tol is not None and not newton_tol > 0:
            raise ValueError(f"newton_tol must be > 0 m or None, got {newton_tol}")
        self.newton_tol, self.max_newton = newton_tol, int(max_newton)
        if scene.floor is None:
            raise ValueError("PneumaticRobot needs a floor in the scene")
        if scene.objects:
            raise ValueError(
                f"PneumaticRobot has no rigid objects; the scene has "
                f"{[o.name for o in scene.objects]}"
            )
        self.design, self.scene = design, scene
        self._options = dict(
            resolution=resolution,
            solver=solver,
            rayleigh=rayleigh,
            contact_margin=contact_margin,
            eps_v=eps_v,
            dhat=dhat,
            contact_max_iter=contact_max_iter,
            max_rotation_drift=max_rotation_drift,
            newton_tol=newton_tol,
            max_newton=max_newton,
        )
        body = design.body
        slab = slab_mesh(body, design.cavities, resolution)
        self.slab, self.mesh = slab, slab.mesh
        materials = (design.material, body.bottom_material)
        labels = slab.bottom.astype(np.int64)
        volumes = self.mesh.volumes()
        # The mesh's volume differs slightly from the design's: keep the design's mass.
        mass = sum(m.density * volumes[labels == i].sum() for i, m in enumerate(materials))
        scale = design.mass / mass
        materials = tuple(Material(m.young, m.poisson, m.density * scale) for m in materials)
        # The bottom layer (ν = 0.49) would lock on linear tets: its prisms each share one
        # volumetric strain (elasticity's module docstring).
        bottom_prisms = slab.prisms[slab.bottom[slab.prisms[:, 0]]]
        self.fem = FEMSimulation(
            self.mesh,
            materials,
            labels=labels,
            volume_groups=bottom_prisms if len(bottom_prisms) else None,
            gravity=scene.gravity,
            dt=dt,
            rayleigh=rayleigh,
            solver=solver,
            max_rotation_drift=max_rotation_drift,
        )
        self.cavities = [CavitySurface(f, self.mesh.n_nodes) for f in slab.cavity_faces]
        self.rest_volumes = np.array([c.volume(self.mesh.nodes) for c in self.cavities])
        floor = scene.floor
        if not np.allclose(np.asarray(floor.normal, dtype=float), (0.0, 0.0, 1.0)):
            raise ValueError(f"PneumaticRobot needs a horizontal floor (normal +z), got {floor}")
        # The step matrix at rest: the pattern every later one shares, and the barrier's κ.
        rest_matrix = self.fem.begin_step(solve=False).matrix
        self.contact = FloorContact(
            self.mesh.n_nodes,
            rest_matrix,
            dt,
            # Its own solver: it keeps its factorization across steps for chord steps.
            make_solver(solver),
            height=float(floor.point[2]),
            mu=design.friction,
            eps_v=eps_v,
            dhat=dhat,
            max_iter=contact_max_iter,
        )
        # Contact candidates: the outer surface's nodes (a cavity's walls are inside).
        boundary = self.mesh.boundary_faces()
        inner = np.unique(np.concatenate(slab.cavity_faces)) if slab.cavity_faces else []
        self._contact_nodes = np.setdiff1d(np.unique(boundary), inner)
        self._state_map, self._surface_map = design_embeddings(self.mesh, design)
        self._ramp = CommandRamp(
            low=np.zeros(len(design.cavities)),
            high=np.array([c.volume_max for c in design.cavities]),
            rate=np.array([c.rate for c in design.cavities]),
        )
        self.margin = contact_margin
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
        self.contact.reset()
        self._commanded = self._ramp.rest()
        self._target = self._ramp.rest()
        self._last_change = np.zeros(len(self.cavities))  # m³: the last step's command change
        self.pressures = np.zeros(len(self.cavities))
        self.contact_impulses = np.zeros((self.mesh.n_nodes, 3))
        self.last_solve = None
        self.newton_iterations = 0

    def actuate(self, command: np.ndarray) -> None:
        """Set the target volume growths, clipped to their ranges; a non-finite one raises
        ValueError."""
        command = np.asarray(command, dtype=float)
        target = self._ramp.clip(command)
        # Checked before clipping turns an inf into volume_max.
        if not np.isfinite(command).all():
            raise ValueError(f"command must be finite, got {command}")
        self._target = target

    @property
    def commanded_volumes(self) -> np.ndarray:
        """(K,) volume growths the cavities are held at this step, m³ (ramped)."""
        return self._commanded.copy()

    def volume_growth(self) -> np.ndarray:
        """(K,) achieved volume growth V(x) − V_rest of each cavity, m³."""
        x = self.fem.positions
        return np.array([c.volume(x) for c in self.cavities]) - self.rest_volumes

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self._substep()

    def step_inverse(self, solve: Callable[[InverseProblem], np.ndarray]) -> InverseProblem:
        """One step of dt whose cavity volumes come from an inverse model.

        The step is first solved with the volumes moving on as over the last step;
        ``solve`` then receives its :class:`InverseProblem` (effectors: the skeleton state
        points; actuators: the cavities, displacement = volume growth, m³; effort =
        pressure impulse h·p, Pa·s) and returns the volume growths, which become the
        commands, clipped to the step's window (the rate limits around the last commands,
        within [0, volume_max]). The step is then solved again with them, from the
        linearized prediction, and committed.

        Returns:
            The problem that was solved.
        """
        problems: list[InverseProblem] = []

        def volumes(result: FloorSolve, x, v, gradients, window, previous) -> np.ndarray:
            problem = self._inverse_problem(result, x, v, gradients, window, previous)
            problems.append(problem)
            return np.clip(solve(problem), *problem.displacement_bounds.T)

        self._substep(volumes)
        return problems[0]

    def _inverse_problem(
        self, result: FloorSolve, x, v, gradients, window, previous
    ) -> InverseProblem:
        """The step's linearization at the solve ``result`` (:meth:`step_inverse`), from its
        own factorization; ``window`` (K, 2) the step's admissible volumes around the
        ``previous`` commands (K,), m³.

        The solve's H⁻¹Gᵀ (``FloorSolve.cavity_response``) is the step's sensitivity to
        the pressures, the floor's barrier and friction as linearized at its solution (the
        implicit-function theorem on the converged step: one back-substitution per
        cavity, already made for its Schur complement). With λ = h p the pressure
        impulses, Δv = Δv_free + H⁻¹Gᵀ λ and the volumes V = V_solved + h G H⁻¹Gᵀ (λ − λ_solved).
        Cavity efforts are unbounded: the volumes are commanded (a pump drawing a cavity
        below ambient where the body relaxes slower than the ramp), so only their window
        binds.
        """
        h = self.dt
        Y = result.cavity_response
        solved = h * result.pressures
        W_aa = self._volume_response(result, gradients)
        dv_free = result.velocity_change.ravel() - Y @ solved
        effectors = self._state_map.matrix(self.mesh.n_nodes)
        return InverseProblem(
            effector_free=self._state_map(x + h * (v + dv_free.reshape(-1, 3))),
            effector_response=h * (effectors @ Y),
            actuator_free=self._commanded - W_aa @ solved,
            actuator_response=W_aa,
            displacement_bounds=window,
            effort_bounds=np.tile([-np.inf, np.inf], (len(self.cavities), 1)),
            commanded=previous,
            displacement_unit=VOLUME_UNIT,
        )

    def _volume_response(self, result: FloorSolve, gradients) -> np.ndarray:
        """(K, K) W_aa = h G H⁻¹Gᵀ, m³/(Pa·s): the volumes' change per pressure impulse of
        the solve ``result``, symmetrized against round-off."""
        Y = result.cavity_response
        W_aa = self.dt * (_cavity_rows(gradients, Y.shape[0]) @ Y)
        return 0.5 * (W_aa + W_aa.T)

    @property
    def actuation(self) -> np.ndarray:
        """(K,) the volume growths commanded this step, m³ (:attr:`commanded_volumes`)."""
        return self.commanded_volumes

    def _substep(self, inverse: Callable | None = None) -> None:
        """One step of dt; ``inverse(result, x, v, gradients, window, previous)``, if given,
        replaces the ramp (:meth:`step_inverse`): the step is solved with the volumes moving
        on as over the last step (within this step's window: the linearization point
        nearest what the inverse model will pick, so the second solve starts close), then
        again with the volumes it returns."""
        h = self.dt
        previous = self._commanded.copy()
        window = self._ramp.window(previous, h)
        if inverse is None:
            self._commanded = np.clip(self._target, *window.T)
        else:
            self._commanded = np.clip(previous + self._last_change, *window.T)
        x, v = self.fem.positions, self.fem.velocities
        step = self.fem.begin_step(solve=False)
        predicted = x + h * v
        gaps = self.contact.gaps(predicted[self._contact_nodes])
        candidates = self._contact_nodes[gaps < self.margin]
        result, candidates, gradients = self._implicit_solve(
            step, x, v, candidates, np.zeros_like(x)
        )
        if inverse is not None:
            commanded = inverse(result, x, v, gradients, window, previous)
            # Start the second solve where the held one's linearization puts the new volumes.
            W_aa = self._volume_response(result, gradients)
            efforts = np.linalg.lstsq(W_aa, commanded - self._commanded, rcond=None)[0]
            start = result.velocity_change + (result.cavity_response @ efforts).reshape(-1, 3)
            self._commanded = commanded
            if self.newton_tol is not None:
                step.relinearize(start)
            result, candidates, _ = self._implicit_solve(step, x, v, candidates, start)
        self._last_change = self._commanded - previous
        self.last_solve = result
        self.pressures = result.pressures.copy()
        self.contact_impulses = np.zeros((self.mesh.n_nodes, 3))
        self.contact_impulses[candidates] = result.impulses
        step.commit(velocity_change=result.velocity_change)
        self.contact.commit(result)

    def _implicit_solve(self, step: StepSystem, x, v, candidates, dv):
        """The ``step``'s floor and cavity solve from the iterate ``dv`` (N, 3), on its
        current linearization: once for the linearly implicit step, Newton's iterations
        (relinearizing the step) with ``newton_tol``. Returns the last solve, the
        candidates it ended with and the cavities' gradients it used."""
        h = self.dt
        A, b = step.matrix, step.rhs
        predicted = x + h * v
        for iteration in range(self.max_newton + 1):
            # The cavities' volumes linearized at the iterate's end-of-step positions.
            at = predicted + h * dv
            gradients, errors = [], []
            for c, cavity in enumerate(self.cavities):
                gradient = cavity.gradient(at)
                gradients.append((cavity.nodes, gradient))
                ahead = float((gradient * (h * dv[cavity.nodes])).sum())
                errors.append(self.rest_volumes[c] + self._commanded[c] - cavity.volume(at) + ahead)
            result, candidates = self._solve_floor(
                A, b, x, v, candidates, gradients, np.array(errors), dv
            )
            previous, dv = dv, result.velocity_change
            if self.newton_tol is None:  # the linearly implicit step: one solve
                break
            change = h * np.abs(dv - previous).max()
            if iteration and change <= self.newton_tol:
                break
            if iteration == self.max_newton:
                raise SimulationDiverged(
                    f"t = {self.time:.4g} s: implicit Euler's Newton iterations still moved "
                    f"{change:.2e} m after {self.max_newton} (newton_tol {self.newton_tol} m)"
                )
            A, b = step.relinearize(dv)
        self.newton_iterations = iteration
        return result, candidates, gradients

    def _solve_floor(self, A, b, x, v, candidates, gradients, errors, start):
        """The floor contact's solve of A Δv = b from Δv = ``start`` (N, 3), and the
        candidates it ended with."""
        for _ in range(MAX_CANDIDATE_ROUNDS):
            result = self.contact.solve(
                A, b, x, v, self.dt, candidates, gradients, errors, start=start
            )
            # A node predicted clear of the floor may still end the step under it, where
            # the barrier would have pushed it (a fast leg): take those in and solve the
            # step again, from this solve's Δv.
            end = x + self.dt * (v + result.velocity_change)
            under = self._contact_nodes[self.contact.gaps(end[self._contact_nodes]) < 0.0]
            missed = np.setdiff1d(under, candidates)
            if not len(missed):
                return result, candidates
            candidates = np.union1d(candidates, missed)
            start = result.velocity_change
        raise ContactNotConverged(
            f"floor contact: nodes still ending under the floor after "
            f"{MAX_CANDIDATE_ROUNDS} rounds of candidates"
        )

    def skeleton_points(self) -> np.ndarray:
        return self._state_map(self.fem.positions)

    def surface_vertices(self) -> np.ndarray:
        return self._surface_map(self.fem.positions)

    def mass_centre(self) -> np.ndarray:
        masses = self.fem.masses
        return masses @ self.fem.positions / masses.sum()

    def object_pose(self, name: str) -> np.ndarray:
        raise KeyError(f"no object {name!r}: the {self.design.name} scene has no objects")

    def set_object_pose(self, name: str, pose: np.ndarray) -> None:
        raise KeyError(f"no object {name!r}: the {self.design.name} scene has no objects")

    # Recordings' physics-step tap (Simulation's optional hook).
    tap_physics_steps = tap_substeps

    def close(self) -> None:
        """Nothing to release: numpy and scipy objects are freed with the object."""

    # Pickling: rebuild mesh and solver from the design, carry the state over.
    def __getstate__(self) -> dict:
        return {
            "args": (self.design, self.scene, self.dt),
            "options": self._options,
            "fem": self.fem.snapshot(),
            "contact": self.contact.snapshot(),
            "robot": {
                "_commanded": self._commanded.copy(),
                "_target": self._target.copy(),
                "_last_change": self._last_change.copy(),
                "pressures": self.pressures.copy(),
                "contact_impulses": self.contact_impulses.copy(),
            },
        }

    def __setstate__(self, state: dict) -> None:
        self.__init__(*state["args"], **state["options"])
        self.fem.restore(state["fem"])
        self.contact.restore(state["contact"])
        self.__dict__.update(state["robot"])


def _cavity_rows(gradients, n_dofs: int) -> np.ndarray:
    """(K, n_dofs) G = ∂V/∂x, m², from the cavities' (nodes, (n, 3) gradient) pairs."""
    G = np.zeros((len(gradients), n_dofs))
    for i, (nodes, gradient) in enumerate(gradients):
        G[i, (3 * nodes[:, None] + np.arange(3)).ravel()] = gradient.ravel()
    return G
