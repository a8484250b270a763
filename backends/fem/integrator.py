"""Implicit-Euler dynamics and Newton statics of a corotational tetrahedral body.

Time stepping is the linearly-implicit backward Euler of SOFA's ``EulerImplicitSolver``:
one linearization of the forces per step, at the start of the step,

    A Δv = h (f(x, v) − h K v),    A = M + h C + h² K,    C = α M + β K,

then v ← v + Δv, x ← x + h v (positions from the new velocities). K is the corotational
tangent stiffness at x, M the lumped mass, C Rayleigh damping. Fixed nodes are eliminated:
the system is solved on the free DOFs only, their coupling to prescribed fixed-node motion
moved to the right-hand side, with a sparsity pattern built once.

One step protocol: :meth:`FEMSimulation.begin_step` linearizes at the current state and
returns the step in progress, a :class:`StepSystem`; :meth:`StepSystem.commit` adds a
velocity change (constraint impulses) and commits it; :meth:`FEMSimulation.step` is both
with none. Constraints (contact, cables) act in between, in one of two ways:

- in constraint space (the Trunk's projected Gauss–Seidel): the step factorizes A and
  solves the free (unconstrained) motion; the compliance H A⁻¹ Hᵀ of constraint rows H
  (:meth:`StepSystem.compliance`) comes from that factorization;
- by the caller's own solve of A Δv = b with its terms added to A (the Multigait's floor
  barrier, ``begin_step(solve=False)``), which may relinearize the step at its iterates
  (:meth:`StepSystem.relinearize`): implicit Euler solved by Newton's method.

A and K depend on the state only through the element rotations R (the corotational
K = R K₀ Rᵀ), so a step keeps the last A, and its factorization, while no element has
turned by more than ``max_rotation_drift`` since it was assembled: the step is then the
same linearly implicit Euler with a slightly stale Jacobian (a W-method; the forces f(x)
stay exact, so its equilibria are unchanged), and the assembly and factorization — half a
Trunk step — are skipped. ``max_rotation_drift = 0`` (the default) rebuilds and refactors
every step as SOFA does (see :class:`FEMSimulation` for the one exception).

:meth:`FEMSimulation.snapshot` and :meth:`FEMSimulation.restore` save and put back the
whole state, kept A and factorization included, for a copy to continue bit for bit.

The element follows the mesh: linear tets for a :class:`~.mesh.TetMesh`, quadratic
(10-node) ones for a :class:`~.quadratic_mesh.QuadraticTetMesh` (:mod:`.quadratic`: one
rotation per Gauss point, HRZ-lumped mass), whose rotations then stand for its Gauss
points' in the drift criterion.

Units: m, s, kg, N, Pa. Arrays are node-major: (N, 3), flattened as DOF 3·node + axis.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from softproxy_bench.design import Material
from softproxy_bench.simulation import SimulationDiverged

from .elasticity import Corotational, ElasticState, StiffnessAssembler
from .linsolve import LinearSolver, make_solver
from .mesh import TetMesh
from .quadratic import QuadraticCorotational, QuadraticStiffnessAssembler
from .quadratic_mesh import QuadraticTetMesh

__all__ = ["FEMSimulation", "FEMSnapshot", "SimulationDiverged", "StepSystem"]


class StepSystem:
    """One implicit-Euler step in progress, from :meth:`FEMSimulation.begin_step`.

    Its linear system A Δv = b lives on the free DOFs. Every velocity change Δv given to
    the step (:meth:`relinearize`, :meth:`commit`) is added to its base motion
    (``free_velocities``, ``free_positions``): the free (unconstrained) solution of
    A Δv = b where the step solved it (``solved``), else Δv = 0 — x₀ + h v₀, the fixed
    nodes moving to their targets — for a caller that solves A Δv = b itself.

    Attributes:
        matrix: (n_free, n_free) A = (1 + hα) M + (hβ + h²) K, kg: the simulation's own,
            read-only for the caller (reassembled in place by :meth:`relinearize` and
            later steps).
        rhs: (n_free,) b, N·s, of the step's linearization: at the start of the step, or
            at the last :meth:`relinearize` iterate.
        free_dofs: (n_free,) indices of the free DOFs in the flattened (3N,) DOF vector.
        free_velocities: (N, 3) the base end-of-step velocities, m/s.
        free_positions: (N, 3) the base end-of-step positions, m.
        dt: the step h, s.
        solved: whether A is factorized and the base motion is the free one (what
            :meth:`response`, :meth:`compliance`, :meth:`velocity_response` and a commit
            with impulses need).
    """

    def __init__(
        self,
        simulation: FEMSimulation,
        matrix: sp.csr_array,
        rhs: np.ndarray,
        free_positions: np.ndarray,
        free_velocities: np.ndarray,
        solver: LinearSolver,
        columns: dict[int, np.ndarray],
        solved: bool,
    ) -> None:
        self._simulation = simulation
        self.matrix = matrix
        self.rhs = rhs
        self.free_dofs = simulation.free_dofs
        self.free_positions = free_positions
        self.free_velocities = free_velocities
        self.dt = simulation.dt
        self.solved = solved
        self._solver = solver
        # A⁻¹ eⱼ by free-DOF index j, the simulation's, kept while the factorization is:
        # filled by response() for rows on at most 3 DOFs (a node's contact rows), so a
        # contact that persists costs no solve until the next refactorization.
        self._columns = columns

    def _check_solved(self, what: str) -> None:
        if not self.solved:
            raise RuntimeError(f"{what} needs a step begun with solve=True (a factorized A)")

    def velocity_response(self, impulses: np.ndarray) -> np.ndarray:
        """End-of-step velocity change A⁻¹ p from generalized impulses p.

        Args:
            impulses: (3N,) or (3N, k) impulses on the DOFs, N·s (fixed DOFs ignored).

        Returns:
            Same shape, m/s; zero on fixed DOFs. Positions change by ``dt`` times this.
        """
        self._check_solved("velocity_response()")
        impulses = np.asarray(impulses, dtype=float)
        response = np.zeros_like(impulses)
        response[self.free_dofs] = self._solver.solve(impulses[self.free_dofs])
        return response

    def response(self, jacobian: np.ndarray | sp.sparray) -> np.ndarray:
        """Y = A⁻¹ Hᵀ on the free DOFs: the velocity change per unit impulse of each row.

        Rows on at most 3 DOFs (a node's contact rows) are combined from cached columns
        A⁻¹ eⱼ, kept across steps while the factorization is; the others (cables) are
        solved directly.

        Args:
            jacobian: (m, 3N) H, dense or sparse.

        Returns:
            (n_free, m) m/(N·s), rows in :attr:`free_dofs` order.
        """
        self._check_solved("response()")
        H = sp.csr_array(jacobian)[:, self.free_dofs]
        H.sum_duplicates()
        counts = np.diff(H.indptr)
        short, long = (counts > 0) & (counts <= 3), counts > 3
        solved = np.zeros((H.shape[1], H.shape[0]))
        if short.any():
            local = H[np.flatnonzero(short)]
            dofs = np.unique(local.indices)
            missing = [int(j) for j in dofs if int(j) not in self._columns]
            if missing:
                unit = np.zeros((H.shape[1], len(missing)))
                unit[missing, np.arange(len(missing))] = 1.0
                for j, column in zip(missing, self._solver.solve(unit).T, strict=True):
                    self._columns[j] = column
            basis = np.stack([self._columns[int(j)] for j in dofs], axis=1)
            solved[:, short] = basis @ local[:, dofs].T.toarray()
        if long.any():
            solved[:, long] = self._solver.solve(H[np.flatnonzero(long)].T.toarray())
        return solved

    def compliance(
        self, jacobian: np.ndarray | sp.sparray, response: np.ndarray | None = None
    ) -> np.ndarray:
        """W = H A⁻¹ Hᵀ, s/kg, for constraint rows H.

        A constraint impulse λ (m,) N·s applied as p = Hᵀ λ changes the constrained
        velocities H v by W λ, and the constrained positions by ``dt`` · W λ.

        Args:
            jacobian: (m, 3N) H, dense or sparse.
            response: (n_free, m) Y = A⁻¹ Hᵀ of these rows (:meth:`response`) where the
                caller has it already; solved here otherwise.

        Returns:
            (m, m) symmetric positive semi-definite matrix.
        """
        H = sp.csr_array(jacobian)[:, self.free_dofs]
        return np.asarray(H @ (self.response(jacobian) if response is None else response))

    def relinearize(self, velocity_change: np.ndarray) -> tuple[sp.csr_array, np.ndarray]:
        """Newton's linearization of the step at the iterate Δv (the implicit Euler step
        solved exactly rather than linearly implicit).

        With v = v_base + Δv and x = x_base + h Δv, the step's residual is
        R(Δv) = M Δv − h (f(x) + f_ext − α M v − β K v); this re-evaluates the forces and
        reassembles A = (1 + hα) M + (hβ + h²) K at x, so that A Δv' = b is Newton's model
        around Δv: b = A Δv − R(Δv). Only for a step begun with ``solve=False``: its base
        is Δv = 0, and it has no factorization to spoil.

        Args:
            velocity_change: (N, 3) the iterate Δv, m/s (zero on fixed nodes).

        Returns:
            (:attr:`matrix`, :attr:`rhs`), both at the iterate.

        Raises:
            SimulationDiverged: on an exploded strain.
        """
        if self.solved:
            raise RuntimeError("relinearize() needs a step begun with solve=False")
        self._simulation._check_open(self)
        self.rhs = self._simulation._relinearize(self, velocity_change)
        return self.matrix, self.rhs

    def commit(
        self, impulses: np.ndarray | None = None, velocity_change: np.ndarray | None = None
    ) -> None:
        """Commit the step: the end-of-step state becomes the simulation's, time advances.

        Args:
            impulses: (N, 3) generalized constraint impulses p, N·s, added as A Δv = b + p
                (the velocities change by A⁻¹ p, the positions by h A⁻¹ p); needs a
                solved step. None for none.
            velocity_change: (N, 3) Δv added to the base motion, m/s (zero on fixed
                nodes): A⁻¹ p where the caller has it already (from
                :meth:`velocity_response`), or the caller's own solve; instead of
                ``impulses``.

        Raises:
            SimulationDiverged: on non-finite positions or velocities (the state is kept).
        """
        self._simulation._check_open(self)
        if impulses is not None and velocity_change is not None:
            raise ValueError("give impulses or velocity_change, not both")
        if impulses is not None:
            self._check_solved("commit(impulses)")
            impulses = np.asarray(impulses, dtype=float).reshape(-1)
            velocity_change = np.zeros_like(impulses)
            velocity_change[self.free_dofs] = self._solver.solve(impulses[self.free_dofs])
        x_new, v_new = self.free_positions, self.free_velocities
        if velocity_change is not None:
            dv = np.asarray(velocity_change, dtype=float).reshape(-1, 3)
            v_new = v_new + dv
            x_new = x_new + self.dt * dv
        self._simulation._commit(x_new, v_new)


@dataclass(frozen=True)
class FEMSnapshot:
    """A :class:`FEMSimulation`'s whole state (:meth:`FEMSimulation.snapshot`), to continue
    from bit for bit (:meth:`FEMSimulation.restore`).

    Attributes:
        positions: (N, 3) node positions, m.
        velocities: (N, 3) node velocities, m/s.
        time: simulated time, s.
        fixed_targets: (F, 3) where the fixed nodes go in the next step, m.
        external_forces: (N, 3) external nodal forces, N.
        matrix_rotations: the element rotations (per Gauss point on quadratic tets) the
            kept A was assembled with; None when none is kept.
        factorized: whether A's factorization is kept too.
        columns: the kept factorization's cached A⁻¹ eⱼ by free-DOF index j, m/(N·s).
        factorizations: the count of factorizations made (:attr:`FEMSimulation.factorizations`).
    """

    positions: np.ndarray
    velocities: np.ndarray
    time: float
    fixed_targets: np.ndarray
    external_forces: np.ndarray
    matrix_rotations: np.ndarray | None
    factorized: bool
    columns: dict[int, np.ndarray]
    factorizations: int


class FEMSimulation:
    """A corotational FEM body under gravity, with fixed (optionally driven) nodes.

    When it blows up (a non-finite quantity, an exploded strain, a failed solve) it raises
    :class:`~softproxy_bench.simulation.SimulationDiverged` and keeps its last good state.

    Args:
        mesh: the rest mesh: linear tets (:class:`TetMesh`) or quadratic ones
            (:class:`QuadraticTetMesh`, its N counting the mid-edge nodes).
        material: E, ν, ρ: one :class:`Material`, or a sequence indexed by ``labels``.
        fixed: which nodes are fixed: an (N,) bool mask or node indices; None for none
            (then only dynamics is possible, not :meth:`solve_static`).
        gravity: (3,) acceleration, m/s².
        dt: time step h, s.
        rayleigh: (α, β) Rayleigh damping C = α M + β K, α in 1/s, β in s.
        solver: linear solver name (see ``linsolve.available_solvers()``), None for the
            default.
        max_strain: a corotated strain (Frobenius norm) above this means the simulation
            exploded: :class:`SimulationDiverged` is raised.
        labels: (T,) index of each tet's material in a sequence ``material``.
        volume_groups: (G, k) tets sharing one volumetric strain (:class:`Corotational`;
            linear tets only).
        max_rotation_drift: rad; a step keeps the last A, and a solving step its
            factorization, while every element's rotation is within this angle of the
            one A was assembled with. 0: every step reassembles A, except that a solving
            step keeps a factorization while the drift rounds to 0 (no element has turned
            by more than ~1e-8 rad, the resolution of the angle's arccos).
    """

    def __init__(
        self,
        mesh: TetMesh | QuadraticTetMesh,
        material: Material | Sequence[Material],
        fixed: np.ndarray | None = None,
        gravity: tuple[float, float, float] = (0.0, 0.0, -9.81),
        dt: float = 0.01,
        rayleigh: tuple[float, float] = (0.1, 0.1),
        solver: str | None = None,
        max_strain: float = 10.0,
        labels: np.ndarray | None = None,
        max_rotation_drift: float = 0.0,
        volume_groups: np.ndarray | None = None,
    ) -> None:
        if not dt > 0:
            raise ValueError(f"dt must be > 0 s, got {dt}")
        if not 0.0 <= max_rotation_drift < np.pi:
            raise ValueError(f"max_rotation_drift must be in [0, π) rad, got {max_rotation_drift}")
        self.max_rotation_drift = float(max_rotation_drift)
        self.mesh = mesh
        self.material = material
        self.dt = float(dt)
        self.rayleigh = (float(rayleigh[0]), float(rayleigh[1]))
        self.gravity = np.array(gravity, dtype=float).reshape(3)
        self.max_strain = float(max_strain)
        self.elasticity: Corotational | QuadraticCorotational
        if isinstance(mesh, QuadraticTetMesh):
            if volume_groups is not None:
                raise ValueError("volume_groups need linear tets (a TetMesh)")
            self.elasticity = QuadraticCorotational(mesh, material, labels)
            assembler = QuadraticStiffnessAssembler
        else:
            self.elasticity = Corotational(mesh, material, labels, volume_groups)
            assembler = StiffnessAssembler
        self.masses = self.elasticity.lumped_masses()
        mask = np.zeros(mesh.n_nodes, dtype=bool)
        if fixed is not None:
            fixed = np.asarray(fixed)
            if fixed.dtype == bool:
                if fixed.shape != (mesh.n_nodes,):
                    raise ValueError(f"fixed mask must be ({mesh.n_nodes},), got {fixed.shape}")
                mask = fixed.copy()
            else:
                mask[fixed.astype(np.int64)] = True
        self.fixed_nodes = np.flatnonzero(mask)
        free = np.repeat(~mask, 3)
        self.free_dofs = np.flatnonzero(free)
        self._assembler = assembler(self.elasticity, free)
        K = self._assembler.K_ff
        self._matrix = sp.csr_array((np.zeros(K.nnz), K.indices, K.indptr), shape=K.shape)
        self._dof_masses = np.repeat(self.masses, 3)
        self._solver_name = solver
        self._solver = make_solver(solver)
        self._static_solver: LinearSolver | None = None
        # Factorizations of A made by the steps (the drift criterion's cost, observable).
        self.factorizations = 0
        self.reset()

    def reset(self) -> None:
        """Back to rest: rest positions, zero velocities and forces, t = 0, fixed at rest."""
        self._x = self.mesh.nodes.copy()
        self._v = np.zeros_like(self._x)
        self._time = 0.0
        self._fixed_targets = self.mesh.nodes[self.fixed_nodes].copy()
        self._external = np.zeros_like(self._x)
        self._open: StepSystem | None = None
        self._drop_matrix()

    def _drop_matrix(self) -> None:
        """Keep no A: the next step assembles (and, solving, factorizes) it."""
        # The rotations A was assembled with, whether the solver holds its factorization,
        # and that factorization's cached columns A⁻¹ eⱼ.
        self._matrix_rotations: np.ndarray | None = None
        self._factorized = False
        self._columns: dict[int, np.ndarray] = {}

    @property
    def positions(self) -> np.ndarray:
        """(N, 3) node positions, m (read-only view)."""
        view = self._x.view()
        view.flags.writeable = False
        return view

    @property
    def velocities(self) -> np.ndarray:
        """(N, 3) node velocities, m/s (read-only view)."""
        view = self._v.view()
        view.flags.writeable = False
        return view

    @property
    def time(self) -> float:
        """Simulated time, s."""
        return self._time

    @property
    def external_forces(self) -> np.ndarray:
        """(N, 3) external nodal forces, N, applied in every step until changed (a copy)."""
        return self._external.copy()

    @external_forces.setter
    def external_forces(self, forces: np.ndarray) -> None:
        forces = np.array(forces, dtype=float)
        if forces.shape != self._x.shape:
            raise ValueError(f"external_forces must be {self._x.shape}, got {forces.shape}")
        if not np.isfinite(forces).all():
            raise ValueError("external_forces must be finite")
        self._external = forces

    def set_state(
        self, positions: np.ndarray | None = None, velocities: np.ndarray | None = None
    ) -> None:
        """Overwrite the node positions (N, 3) m and/or velocities (N, 3) m/s.

        The fixed nodes' targets become their given positions. A step begun before is void.
        """
        for name, value in (("positions", positions), ("velocities", velocities)):
            if value is not None:
                value = np.asarray(value, dtype=float)
                if value.shape != self._x.shape or not np.isfinite(value).all():
                    raise ValueError(
                        f"{name} must be finite and {self._x.shape}, got {value.shape}"
                    )
        self._open = None
        if positions is not None:
            self._x = np.array(positions, dtype=float)
            self._fixed_targets = self._x[self.fixed_nodes].copy()
        if velocities is not None:
            self._v = np.array(velocities, dtype=float)

    def snapshot(self) -> FEMSnapshot:
        """The committed state (a step in progress is not part of it), copied."""
        rotations = self._matrix_rotations
        return FEMSnapshot(
            positions=self._x.copy(),
            velocities=self._v.copy(),
            time=self._time,
            fixed_targets=self._fixed_targets.copy(),
            external_forces=self._external.copy(),
            matrix_rotations=None if rotations is None else rotations.copy(),
            factorized=self._factorized,
            columns={j: column.copy() for j, column in self._columns.items()},
            factorizations=self.factorizations,
        )

    def restore(self, snapshot: FEMSnapshot) -> None:
        """Put back a :meth:`snapshot` (of this simulation or one built alike): A and its
        factorization are rebuilt from their rotations. A step begun before is void."""
        if snapshot.positions.shape != self._x.shape:
            raise ValueError(
                f"snapshot of {snapshot.positions.shape} positions, this body has {self._x.shape}"
            )
        self._open = None
        self._x, self._v = snapshot.positions.copy(), snapshot.velocities.copy()
        self._time = float(snapshot.time)
        self._fixed_targets = snapshot.fixed_targets.copy()
        self._external = snapshot.external_forces.copy()
        self._drop_matrix()
        if snapshot.matrix_rotations is not None:
            self._assemble_matrix(snapshot.matrix_rotations.copy())
            if snapshot.factorized:  # the same values factor to the same factorization
                self._solver.factorize(self._matrix)
                self._factorized = True
                self._columns = {j: column.copy() for j, column in snapshot.columns.items()}
        self.factorizations = snapshot.factorizations

    def set_fixed_positions(self, positions: np.ndarray) -> None:
        """Where the fixed nodes must be at the end of the next step (or static solve).

        They move there in one step at constant velocity (target − x) / dt.

        Args:
            positions: (F, 3) targets of :attr:`fixed_nodes`, in that order, m.
        """
        positions = np.array(positions, dtype=float)
        if positions.shape != (len(self.fixed_nodes), 3) or not np.isfinite(positions).all():
            raise ValueError(
                f"fixed positions must be finite and ({len(self.fixed_nodes)}, 3), "
                f"got {positions.shape}"
            )
        self._fixed_targets = positions

    def elastic_state(self) -> ElasticState:
        """Elastic forces, rotations, strains and energy at the current positions."""
        return self.elasticity.evaluate(self._x)

    def kinetic_energy(self) -> float:
        """½ Σ m v², J."""
        return 0.5 * float(self.masses @ np.einsum("ni,ni->n", self._v, self._v))

    def elastic_energy(self) -> float:
        """Corotational strain energy, J."""
        return self.elastic_state().energy

    def gravity_energy(self) -> float:
        """−Σ m g·x, J (zero at the origin)."""
        return -float(self.masses @ (self._x @ self.gravity))

    def total_energy(self) -> float:
        """Kinetic + elastic + gravitational energy, J."""
        return self.kinetic_energy() + self.elastic_energy() + self.gravity_energy()

    def _check_strain(self, state: ElasticState, when: str) -> None:
        norms = np.sqrt(np.einsum("tij,tij->t", state.strains, state.strains))
        worst = int(np.argmax(norms))
        # Strains are per tet, or per Gauss point (element-major) on quadratic tets.
        tet = worst // (len(norms) // self.mesh.n_tets)
        if not np.isfinite(norms[worst]) or norms[worst] > self.max_strain:
            raise SimulationDiverged(
                f"{when}: strain of tet {tet} is {norms[worst]:.3g} "
                f"(limit max_strain={self.max_strain:g}); the material is too soft or the "
                f"loads/dt too large for this mesh"
            )

    def _applied_forces(self) -> np.ndarray:
        return self.masses[:, None] * self.gravity + self._external

    def _evaluate_checked(self) -> ElasticState:
        state = self.elasticity.evaluate(self._x)
        self._check_strain(state, f"t = {self._time:.4g} s")
        return state

    def _assemble_matrix(self, rotations: np.ndarray) -> sp.csr_array:
        """Fill A = (1 + hα) M + (hβ + h²) K(R) in place (K_ff, K_fc kept for the rhs); its
        factorization, if any, is gone."""
        self._matrix_rotations = rotations
        self._factorized = False
        self._columns = {}
        h = self.dt
        alpha, beta = self.rayleigh
        K_ff, _ = self._assembler.assemble(rotations)
        A = self._matrix
        np.multiply(K_ff.data, h * beta + h * h, out=A.data)
        A.data[self._assembler.diagonal_slots] += (1.0 + h * alpha) * self._dof_masses[
            self.free_dofs
        ]
        return A

    def _linearize(self, state: ElasticState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """b = h (f − α M v − (β + h) K v) with the assembler's last K, and the end-of-step
        positions and velocities at Δv = 0."""
        h = self.dt
        alpha, beta = self.rayleigh
        K_ff, K_fc = self._assembler.K_ff, self._assembler.K_fc
        v = self._v.ravel()
        new_fixed_v = (self._fixed_targets - self._x[self.fixed_nodes]) / h
        forces = (state.forces + self._applied_forces()).ravel()[self.free_dofs]
        v_free = v[self.free_dofs]
        stiff_v = K_ff @ v_free
        if len(self.fixed_nodes):
            stiff_v += K_fc @ new_fixed_v.ravel()
        rhs = h * (forces - alpha * self._dof_masses[self.free_dofs] * v_free)
        rhs -= h * (beta + h) * stiff_v
        v_new = self._v.copy()
        v_new[self.fixed_nodes] = new_fixed_v
        x_new = self._x + h * v_new
        x_new[self.fixed_nodes] = self._fixed_targets
        return rhs, x_new, v_new

    def _relinearize(self, step: StepSystem, velocity_change: np.ndarray) -> np.ndarray:
        """:meth:`StepSystem.relinearize`: reassemble A at the iterate, return b there."""
        h = self.dt
        alpha, beta = self.rayleigh
        x_new, v_new = step.free_positions, step.free_velocities
        dv = np.asarray(velocity_change, dtype=float).reshape(-1, 3)
        v = v_new + dv
        state = self.elasticity.evaluate(x_new + h * dv)
        self._check_strain(state, f"t = {self._time:.4g} s, Newton iterate")
        A = self._assemble_matrix(state.rotations)
        K_ff, K_fc = self._assembler.K_ff, self._assembler.K_fc
        free = self.free_dofs
        masses = self._dof_masses[free]
        dv_free, v_free = dv.ravel()[free], v.ravel()[free]
        stiff_v = K_ff @ v_free
        if len(self.fixed_nodes):
            stiff_v += K_fc @ v[self.fixed_nodes].ravel()
        forces = (state.forces + self._applied_forces()).ravel()[free]
        rhs = A @ dv_free - masses * dv_free
        rhs += h * (forces - alpha * masses * v_free - beta * stiff_v)
        return rhs

    @staticmethod
    def _rotation_drift(reference: np.ndarray, rotations: np.ndarray) -> float:
        """Largest angle between an element's rotation and its ``reference``, rad."""
        # tr(R₀ᵀ R) = 1 + 2 cos θ.
        traces = np.einsum("tij,tij->t", reference, rotations)
        return float(np.arccos(np.clip(0.5 * (traces.min() - 1.0), -1.0, 1.0)))

    @property
    def diagonal_slots(self) -> np.ndarray:
        """(n_free,) positions of the diagonal entries in the data of the step's matrix A."""
        return self._assembler.diagonal_slots

    def _keeps_matrix(self, rotations: np.ndarray, solve: bool) -> bool:
        """Whether a step at element ``rotations`` keeps the last A (a solving step: only
        a factorized one) rather than reassembling it (``max_rotation_drift``)."""
        if self._matrix_rotations is None:
            return False
        drift = self._rotation_drift(self._matrix_rotations, rotations)
        if solve:
            return self._factorized and not drift > self.max_rotation_drift
        return self.max_rotation_drift > 0 and drift <= self.max_rotation_drift

    def begin_step(self, solve: bool = True) -> StepSystem:
        """Linearize a step of dt at the current state: the step in progress.

        A is the last one while no element has rotated by more than
        ``max_rotation_drift`` since it was assembled (b then uses its K): see the module
        docstring. A later :meth:`begin_step`, :meth:`reset`, :meth:`restore`,
        :meth:`set_state` or :meth:`solve_static` voids a step not yet committed.

        Args:
            solve: factorize A (the factorization kept as A is) and solve the free motion,
                for constraints in constraint space (:meth:`StepSystem.compliance`); False
                for a caller that solves A Δv = b itself (with its own terms added to A,
                say), possibly relinearizing it (:meth:`StepSystem.relinearize`).

        Returns:
            The step; commit it with :meth:`StepSystem.commit`.

        Raises:
            SimulationDiverged: on an exploded strain or a non-finite solve.
        """
        self._open = None
        state = self._evaluate_checked()
        if not self._keeps_matrix(state.rotations, solve):
            self._assemble_matrix(state.rotations)
        if solve and not self._factorized:
            self._solver.factorize(self._matrix)
            self.factorizations += 1
            self._factorized = True
        rhs, x_new, v_new = self._linearize(state)
        if solve:
            dv = self._solver.solve(rhs)
            if not np.isfinite(dv).all():
                raise SimulationDiverged(
                    f"t = {self._time:.4g} s: the linear solve ({self._solver.name}) returned "
                    f"non-finite velocity changes"
                )
            v_new.ravel()[self.free_dofs] += dv
            x_new.ravel()[self.free_dofs] += self.dt * dv
        self._open = StepSystem(
            self, self._matrix, rhs, x_new, v_new, self._solver, self._columns, solve
        )
        return self._open

    def _check_open(self, step: StepSystem) -> None:
        if step is not self._open:
            raise RuntimeError(
                "the step is no longer in progress: committed, or voided by a later "
                "begin_step, reset, restore, set_state or solve_static"
            )

    def _commit(self, x_new: np.ndarray, v_new: np.ndarray) -> None:
        """:meth:`StepSystem.commit`: the end-of-step state becomes the current one."""
        self._open = None
        if not (np.isfinite(x_new).all() and np.isfinite(v_new).all()):
            raise SimulationDiverged(f"t = {self._time:.4g} s: positions or velocities non-finite")
        self._x, self._v = x_new, v_new
        self._time += self.dt

    def step(self, n: int = 1) -> None:
        """Advance ``n`` steps of ``dt`` with no constraint impulses."""
        for _ in range(n):
            self.begin_step().commit()

    def _newton_direction(
        self, state: ElasticState, residual: np.ndarray, solver: LinearSolver
    ) -> np.ndarray:
        """dx solving J dx = residual, J = −∂f/∂x the exact tangent, on the free DOFs.

        MINRES (J is symmetric, possibly indefinite under compression) with J products from
        :meth:`Corotational.force_differential`, preconditioned by the factorized
        corotational stiffness K — close to J except in a few soft modes, so a handful of
        iterations suffice.
        """
        K_ff, _ = self._assembler.assemble(state.rotations)
        solver.factorize(K_ff)
        n = len(self.free_dofs)
        full = np.zeros(3 * self.mesh.n_nodes)

        def tangent(v: np.ndarray) -> np.ndarray:
            full[self.free_dofs] = v
            df = self.elasticity.force_differential(state, full.reshape(-1, 3))
            return -df.ravel()[self.free_dofs]

        J = spla.LinearOperator((n, n), matvec=tangent, dtype=float)
        M = spla.LinearOperator((n, n), matvec=solver.solve, dtype=float)
        dx, _ = spla.minres(J, residual, x0=solver.solve(residual), rtol=1e-6, maxiter=100, M=M)
        return dx

    def solve_static(self, tol: float = 1e-6, max_iter: int = 50) -> int:
        """Static equilibrium f_int(x) + m g + f_ext = 0 with the fixed nodes at their targets.

        Newton's method with the exact tangent (rotation derivative included, applied
        matrix-free, MINRES preconditioned by the factorized corotational stiffness K; K
        alone converges only linearly, slowly in slender bodies), each step shortened by
        backtracking until the potential energy or the residual decreases. The first step
        is linearized with K, moving the free nodes along with the prescribed jump of the
        fixed ones. Velocities become zero; time does not advance.

        Args:
            tol: stop when ‖residual‖∞ <= tol × the largest applied nodal force (gravity
                and external forces), or when a Newton step moves no node by more than
                tol × the body's size (its bounding box's diagonal): quadratic convergence
                leaves an error far below that step. The second criterion is the one that
                ends an unloaded body's solve (a prescribed motion alone), whose applied
                force is zero.
            max_iter: Newton iteration cap.

        Returns:
            The number of Newton iterations taken.

        Raises:
            ValueError: with no fixed node (the static problem is singular).
            SimulationDiverged: when Newton does not converge or blows up.
        """
        if len(self.fixed_nodes) == 0:
            raise ValueError("solve_static needs fixed nodes: a free body has no equilibrium")
        if self._static_solver is None:
            self._static_solver = make_solver(self._solver_name)
        # The Newton iterations reassemble K, which a reused step matrix's rhs reads.
        self._open = None
        self._drop_matrix()
        applied = self._applied_forces().ravel()[self.free_dofs]
        solver = self._static_solver
        # First step: linearized at the current state, with the prescribed jump of the
        # fixed nodes on the right-hand side (a predictor that moves the body with them).
        x = self._x.copy()
        state = self.elasticity.evaluate(x)
        K_ff, K_fc = self._assembler.assemble(state.rotations)
        jump = (self._fixed_targets - x[self.fixed_nodes]).ravel()
        rhs = state.forces.ravel()[self.free_dofs] + applied - K_fc @ jump
        x[self.fixed_nodes] = self._fixed_targets
        state = self.elasticity.evaluate(x)
        residual = state.forces.ravel()[self.free_dofs] + applied
        norm = np.abs(residual).max()
        # Not the residual after the jump: that scale loosens the tolerance by the jump's
        # size (a clamp turned by 90° stopped micrometres short of the rigid pose) and
        # never converges from equilibrium, where the residual is round-off.
        scale = np.abs(applied).max()
        step_tol = tol * float(np.linalg.norm(np.ptp(self.mesh.nodes, axis=0)))
        for iteration in range(max_iter + 1):
            if norm <= tol * scale:
                self._x, self._v = x, np.zeros_like(x)
                return iteration
            if iteration == 0:
                solver.factorize(K_ff)
                dx = solver.solve(rhs)
            else:
                dx = self._newton_direction(state, residual, solver)
            if not np.isfinite(dx).all():
                break
            if np.abs(dx).max() <= step_tol:
                x = x.copy()
                x.ravel()[self.free_dofs] += dx
                self._x, self._v = x, np.zeros_like(x)
                return iteration + 1
            # Backtrack until the total potential or the residual decreases: the potential
            # is the merit (a large first step may raise the residual and still be good),
            # the residual decides near convergence, where the potential is flat to round-off.
            potential = state.energy - applied @ x.ravel()[self.free_dofs]
            for _ in range(20):
                trial = x.copy()
                trial.ravel()[self.free_dofs] += dx
                trial_state = self.elasticity.evaluate(trial)
                trial_residual = trial_state.forces.ravel()[self.free_dofs] + applied
                trial_norm = np.abs(trial_residual).max()
                trial_potential = trial_state.energy - applied @ trial.ravel()[self.free_dofs]
                if trial_potential < potential or trial_norm < norm:
                    break
                dx *= 0.5
            else:
                break
            x, state, residual, norm = trial, trial_state, trial_residual, trial_norm
        raise SimulationDiverged(
            f"static Newton stopped after {iteration} iterations at residual {norm:.3e} N "
            f"(target {tol * scale:.3e} N)"
        )
