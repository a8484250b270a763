"""Frictional floor contact of many nodes plus cavity volumes, by an exact active-set method.

The step's implicit-Euler system is A Δv = b + λ + h Gᵀ p: λ the contact impulses on the
candidate nodes (N·s), p the cavity pressures (Pa), G the volume gradients ∂V/∂x (m²).
The floor is the plane z = z₀ (normal +z), so each contact's frame is the DOF axes:
normal z, tangents x, y. With q = (x + h v) the predicted end-of-step position, a
contact's conditions on the end-of-step state are

- gap g = z_new − z₀ ≥ 0, λ_z ≥ 0, λ_z g = 0;
- sticking (tangential end velocity 0) while ‖λ_t‖ ≤ μ λ_z, else sliding with
  λ_t = −μ λ_z v_t / ‖v_t‖ (Coulomb's cone, exactly);
- per cavity V(x_new) = V_rest + ΔV (linearized at x + h v; p is its multiplier).

Each node is in one of three states, and for a given assignment the step is one linear
solve: a *sticking* node's three DOFs are prescribed (its end velocity lands it on the
floor with no slip), a *sliding* node's normal DOF is prescribed and its tangential DOFs
carry the impulse −μ λ_z d (d the slip direction, λ_z from the previous iterate), a *free*
node carries nothing. Prescribed DOFs are eliminated symmetrically, keeping A's sparsity
pattern (their rows and columns zeroed, the diagonal kept), so the factorization reuses
PARDISO's symbolic analysis; the cavities enter by a K×K Schur complement on the same
factor. After each solve the reactions (A Δv − b − h Gᵀ p on prescribed DOFs) and the
motion update the states — stick → free if λ_z < 0, stick → slide if ‖λ_t‖ > μ λ_z,
slide → free if λ_z < 0, slide → stick if the slip reverses, free → stick if it ends
below the floor — and the slip directions and friction magnitudes are refreshed; the
iteration stops when no state changes, every slip direction moved less than ``angle_tol``
rad and every friction impulse by less than ``rtol`` of the largest normal impulse. An
iteration that does not settle within ``max_iter`` raises :class:`ContactNotConverged`.

There is no penalty and no regularization: the committed Δv solves the dynamics exactly
with impulses that satisfy the conditions above up to those tolerances. The states are
warm-started from the previous step, so a resting or steadily sliding body settles in one
or two solves.

Measured alternative (benchmarks/fem_multigait_speed.py, docstring): ADMM on the node
velocities with a per-node Coulomb local step (:mod:`.admm`) needs hundreds to thousands
of back-substitutions per step here — its one scalar ρ per node cannot match both the
near-incompressible 5 MPa bottom layer's local stiffness and the body's soft collective
modes — and failed to reach 1e-7 m within 3000 iterations on the first inflation step.

Units: m, s, kg, N, Pa.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .linsolve import LinearSolver

__all__ = ["ActiveSetResult", "ContactNotConverged", "FloorActiveSet"]

FREE, STICK, SLIDE = 0, 1, 2


class ContactNotConverged(RuntimeError):
    """The contact iteration did not settle within its cap."""


@dataclass(frozen=True)
class ActiveSetResult:
    """One step's solve.

    Attributes:
        velocity_change: (N, 3) Δv, m/s.
        impulses: (C, 3) contact impulses of the candidates (x, y, z), N·s.
        states: (C,) 0 free, 1 sticking, 2 sliding.
        pressures: (K,) cavity pressures, Pa (relative to the outside).
        iterations: linear solves used.
    """

    velocity_change: np.ndarray
    impulses: np.ndarray
    states: np.ndarray
    pressures: np.ndarray
    iterations: int


class FloorActiveSet:
    """The floor z = ``height`` (normal +z) under a free-floating FEM body (module doc).

    Args:
        n_nodes: nodes N; every DOF is free.
        matrix: the step matrix A whose pattern every later A shares.
        diagonal_slots: (3N,) positions of the diagonal entries in A's data.
        solver: the linear solver the eliminated matrix is factorized with.
        height: the floor's z, m.
        mu: friction coefficient.
        rtol: friction impulses must settle to this fraction of the largest normal one.
        angle_tol: slip directions must settle to this, rad.
        slip_tol: a sliding node slipping less than this per step (m) has stopped at the
            cone's rim; a sticking node breaks loose only when its friction demand
            exceeds μ λ_z by ``rtol`` of the largest normal impulse.
        max_iter: cap on linear solves per step.
    """

    def __init__(
        self,
        n_nodes: int,
        matrix: sp.csr_array,
        diagonal_slots: np.ndarray,
        solver: LinearSolver,
        height: float,
        mu: float,
        rtol: float = 1e-3,
        angle_tol: float = 1e-2,
        slip_tol: float = 1e-7,
        max_iter: int = 30,
    ) -> None:
        if len(diagonal_slots) != 3 * n_nodes:
            raise ValueError("FloorActiveSet needs every DOF free (a floating body)")
        self.n_nodes, self.solver = n_nodes, solver
        self.diagonal_slots = np.asarray(diagonal_slots)
        self.height, self.mu = float(height), float(mu)
        self.rtol, self.angle_tol, self.max_iter = rtol, angle_tol, max_iter
        self.slip_tol = slip_tol
        self._rows = np.repeat(np.arange(matrix.shape[0]), np.diff(matrix.indptr))
        self._cols = matrix.indices.astype(np.int64)
        self._C = sp.csr_array(
            (matrix.data.copy(), matrix.indices, matrix.indptr), shape=matrix.shape
        )
        self.reset()

    def reset(self) -> None:
        """Forget the warm start."""
        self._state = np.zeros(self.n_nodes, dtype=np.int64)
        self._direction = np.zeros((self.n_nodes, 2))
        self._normal = np.zeros(self.n_nodes)

    def warm_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self._state.copy(), self._direction.copy(), self._normal.copy()

    def set_warm_state(self, state, direction, normal) -> None:
        self._state = np.array(state, dtype=np.int64)
        self._direction = np.array(direction, dtype=float)
        self._normal = np.array(normal, dtype=float)

    def gaps(self, positions: np.ndarray) -> np.ndarray:
        """(N,) heights of points above the floor, m."""
        return positions[:, 2] - self.height

    def solve(
        self,
        A: sp.csr_array,
        b: np.ndarray,
        positions: np.ndarray,
        velocities: np.ndarray,
        h: float,
        candidates: np.ndarray,
        gradients=(),
        volume_errors: np.ndarray | None = None,
    ) -> ActiveSetResult:
        """Solve one step (arguments as :meth:`.admm.FloorADMM.solve`)."""
        c = np.asarray(candidates, dtype=np.int64)
        n3 = 3 * self.n_nodes
        predicted = positions + h * velocities
        # Δv that lands a node on the floor with no slip: rows q + h Δv = 0.
        target = np.column_stack([-velocities[c, :2], -(predicted[c, 2] - self.height) / h])
        state = self._state[c].copy()
        direction = self._direction[c].copy()
        normal = self._normal[c].copy()
        # A candidate new this step starts free unless its predicted position is below.
        new = state == FREE
        state[new & (target[:, 2] > 0)] = STICK
        k = len(gradients)
        G = np.zeros((k, n3))
        for i, (nodes, grad) in enumerate(gradients):
            G[i, (3 * nodes[:, None] + np.arange(3)).ravel()] = grad.ravel()
        errors = np.zeros(k) if volume_errors is None else np.asarray(volume_errors, float)
        C = self._C
        for iteration in range(1, self.max_iter + 1):
            solves = iteration
            prescribed = np.zeros(n3, dtype=bool)
            stick, slide = state == STICK, state == SLIDE
            dofs = 3 * c[:, None] + np.arange(3)
            prescribed[dofs[stick].ravel()] = True
            prescribed[dofs[slide, 2]] = True
            fixed_dv = np.zeros(n3)
            fixed_dv[dofs[stick].ravel()] = target[stick].ravel()
            fixed_dv[dofs[slide, 2]] = target[slide, 2]
            rhs = b.copy()
            friction = np.zeros((len(c), 2))
            friction[slide] = -self.mu * normal[slide, None] * direction[slide]
            rhs[dofs[slide, :2].ravel()] += friction[slide].ravel()
            rhs -= A @ fixed_dv
            diag = A.data[self.diagonal_slots]
            rhs[prescribed] = diag[prescribed] * fixed_dv[prescribed]
            C.data[:] = A.data
            C.data[prescribed[self._rows] | prescribed[self._cols]] = 0.0
            C.data[self.diagonal_slots[prescribed]] = diag[prescribed]
            self.solver.factorize(C)
            dv = self.solver.solve(rhs)
            pressures = np.zeros(k)
            if k:
                Gf = G.copy()
                Gf[:, prescribed] = 0.0
                Y = self.solver.solve(Gf.T)
                pressures = np.linalg.solve(h * h * (G @ Y), errors - h * (G @ dv))
                dv += h * (Y @ pressures)
            if not np.isfinite(dv).all():
                raise ContactNotConverged("floor contact: non-finite velocities")
            reaction = (A @ dv - b - h * (G.T @ pressures)).reshape(-1, 3)[c]
            impulse = np.zeros((len(c), 3))
            impulse[stick] = reaction[stick]
            impulse[slide, 2] = reaction[slide, 2]
            impulse[slide, :2] = friction[slide]
            # State updates.
            v_end = velocities[c] + dv.reshape(-1, 3)[c]
            new_state = state.copy()
            new_direction = direction.copy()
            lam_n = impulse[:, 2]
            tangential = np.hypot(impulse[:, 0], impulse[:, 1])
            release = (stick | slide) & (lam_n < 0)
            new_state[release] = FREE
            slack = self.rtol * max(float(np.abs(lam_n).max()) if len(c) else 0.0, 1e-300)
            breaking = stick & ~release & (tangential > self.mu * lam_n + slack)
            new_state[breaking] = SLIDE
            new_direction[breaking] = -impulse[breaking, :2] / tangential[breaking, None]
            slip = v_end[:, :2]
            speed = np.hypot(slip[:, 0], slip[:, 1])
            sliding = slide & ~release
            # A slip below slip_tol / h is a stop at the cone's rim (a Coulomb solution):
            # only a clear reversal sticks the node again.
            still = speed * h < self.slip_tol
            along = np.einsum("ij,ij->i", slip, direction)
            reverse = sliding & ~still & (along <= 0)
            new_state[reverse] = STICK
            keep = sliding & ~reverse & ~still
            new_direction[keep] = slip[keep] / speed[keep, None]
            gap_end = predicted[c, 2] + h * dv.reshape(-1, 3)[c, 2] - self.height
            touch = (state == FREE) & (gap_end < 0)
            new_state[touch] = STICK
            scale = max(float(np.abs(lam_n).max()) if len(c) else 0.0, 1e-300)
            moved = np.abs(
                np.arcsin(
                    np.clip(
                        direction[:, 0] * new_direction[:, 1]
                        - direction[:, 1] * new_direction[:, 0],
                        -1.0,
                        1.0,
                    )
                )
            )
            settled = (
                np.array_equal(new_state, state)
                and (not keep.any() or moved[keep].max() < self.angle_tol)
                and (
                    not sliding.any()
                    or self.mu * np.abs(lam_n[sliding] - normal[sliding]).max() <= self.rtol * scale
                )
            )
            normal = np.where(state == STICK, lam_n, np.where(state == SLIDE, lam_n, 0.0))
            state, direction = new_state, new_direction
            if settled:
                break
        else:
            raise ContactNotConverged(
                f"floor contact: states still changing after {self.max_iter} solves "
                f"({len(c)} candidates); raise max_iter"
            )
        self._state = np.zeros(self.n_nodes, dtype=np.int64)
        self._state[c] = state
        self._direction = np.zeros((self.n_nodes, 2))
        self._direction[c] = direction
        self._normal = np.zeros(self.n_nodes)
        self._normal[c] = normal
        return ActiveSetResult(dv.reshape(-1, 3), impulse, state, pressures, solves)
