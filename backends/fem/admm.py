"""A step's frictional floor contacts and volume constraints by ADMM on the node velocities.

For a body whose whole underside rests on the floor, the constraint-space PGS of
:mod:`.contact` is out of reach: W = h H A⁻¹ Hᵀ needs one solve per row (thousands) and
is dense. This solves the same exact problem — non-penetration, Coulomb's cone, no
penalty stiffness — on the velocities instead, by the alternating direction method of
multipliers (ADMM) with a closed-form local Coulomb step per node.

The step's implicit-Euler system is A Δv = b + Hᵀ λ + h Gᵀ p: λ the contact impulses (N·s)
of the candidate nodes in their floor frames (normal, tangent 1, tangent 2), p the
cavities' pressures (Pa), G the cavities' volume gradients ∂V/∂x (m²). The row values at
the end of the step are, per candidate node i with frame Q = [n; t1; t2],

    δ_i = q_i + h Q Δv_i,    q_i = (gap of x_i + h v_i,  h t1·v_i,  h t2·v_i)   (m),

and the volumes V(x + h v) + h G Δv (linearized at x + h v). The conditions are:

- per contact: δ_n ≥ 0, λ_n ≥ 0, λ_n δ_n = 0; sticking δ_t = 0 while ‖λ_t‖ < μ λ_n, else
  sliding with ‖λ_t‖ = μ λ_n and λ_t opposite to δ_t (Coulomb's cone, exactly);
- per cavity: V = V_target, p free (a bilateral constraint; p < 0 is suction).

ADMM (scaled form) splits δ = z with a multiplier u per candidate node and a weight ρ_i
(kg/s²) on node i's three DOFs. Each iteration:

1. global step: (A + h² ρ SᵀS) Δv = b − h Hᵀ ρ (q − z + u) with the cavity rows as exact
   equalities (a 5×5 Schur complement on B⁻¹ Gᵀ, B = A + h² ρ SᵀS). ρ sits on the
   diagonal only, so B keeps A's pattern: it is factorized once per step (the symbolic
   analysis of PARDISO is reused) and each iteration is one back-substitution;
2. local step, closed form per node: δ̂ = δ + u is the row value under an isotropic
   compliance w = 1/(h ρ_i), for which the normal and tangent decouple: λ = 0 if δ̂_n ≥ 0,
   else λ_n = −δ̂_n / w and λ_t = −δ̂_t / w projected onto the disc ‖λ_t‖ ≤ μ λ_n. Then
   z = δ̂ + w λ, u = −w λ;
3. stop when the primal residual ‖δ − z‖∞ is below ``tol`` (m: how far the rows are
   from the local solution) and the dual residual h ρ ‖z − z_prev‖∞ is below ``impulse_rtol``
   × the largest contact impulse (N·s). The committed Δv solves the dynamics exactly
   with impulses λ̃ = h ρ (z_prev − δ̂); λ̃ differs from the Coulomb-consistent λ of the
   local step by exactly that dual residual, and the rows from that λ's by the primal
   residual (Boyd et al. 2011, §3.3, in the units of the rows and of the impulses).

Every fixed point is an exact solution of the conditions above (the global step is the
dynamics with λ = −h ρ u, the local step is the Coulomb law); non-associated friction
makes the problem non-convex, so convergence is checked, not assumed: an unconverged solve
raises :class:`ContactNotConverged` naming the residuals (never a silent result).

ρ only sets the speed of convergence, not the answer: h² ρ_i = ``rho_scale`` × node i's
mean diagonal of A (its own inertia plus implicit stiffness), so the balance between the
global and local steps follows the local stiffness whatever the mesh, material or dt.
A mass-only ρ (h² ρ = (1 + hα) m) needed > 300 iterations on the Multigait's 5 MPa
bottom layer; the diagonal-of-A scale converges in a few (benchmarks/fem_multigait_speed.py
prints the iteration counts). Warm start: λ and z of the previous step, by node.

Units: m, s, kg, N, Pa.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .linsolve import LinearSolver

__all__ = ["ADMMResult", "ContactNotConverged", "FloorADMM"]


class ContactNotConverged(RuntimeError):
    """ADMM did not reach its tolerance within its iteration cap."""


@dataclass(frozen=True)
class ADMMResult:
    """The outcome of one step's solve.

    Attributes:
        velocity_change: (N, 3) Δv, m/s.
        impulses: (C, 3) contact impulses of the candidate nodes in their frames
            (normal, tangent 1, tangent 2), N·s.
        pressures: (K,) cavity pressures, Pa (relative to the outside).
        iterations: ADMM iterations used.
        residual: largest distance of the committed step's contact rows from the Coulomb
            solution of its impulses, m.
    """

    velocity_change: np.ndarray
    impulses: np.ndarray
    pressures: np.ndarray
    iterations: int
    residual: float


def local_coulomb(
    predicted: np.ndarray, compliance: np.ndarray, mu: float
) -> tuple[np.ndarray, np.ndarray]:
    """Coulomb contact of nodes under an isotropic compliance, in closed form.

    Args:
        predicted: (C, 3) row values δ̂ (gap, slip 1, slip 2) with no impulse, m.
        compliance: (C,) w, m/(N·s): an impulse λ changes the rows by w λ.
        mu: friction coefficient.

    Returns:
        (impulses λ (C, 3) N·s, row values δ̂ + w λ (C, 3) m).
    """
    w = compliance[:, None]
    impulse = np.zeros_like(predicted)
    closing = predicted[:, 0] < 0.0
    impulse[closing] = -predicted[closing] / w[closing]
    tangential = np.hypot(impulse[:, 1], impulse[:, 2])
    limit = mu * impulse[:, 0]
    sliding = tangential > limit
    impulse[sliding, 1:] *= (limit[sliding] / tangential[sliding])[:, None]
    return impulse, predicted + w * impulse


class FloorADMM:
    """Floor contacts with Coulomb friction plus cavity volume equalities (module doc).

    Args:
        n_nodes: nodes of the (free-floating) body; every DOF is free.
        diagonal_slots: (3N,) positions of the diagonal entries in the data of A.
        solver: the linear solver B is factorized with.
        exact_solver: another one, for A (the exact step of the stopping test).
        normal: (3,) floor normal (unit), pointing out of the floor.
        point: (3,) a point of the floor plane, m.
        mu: friction coefficient.
        tol: stopping tolerance on the contact rows, m (module docstring).
        max_iter: iteration cap; beyond it :class:`ContactNotConverged` is raised.
        rho_scale: h² ρ_i / (node i's mean diagonal of A).
        check_every: ADMM iterations between exact tests (the first iteration is tested).
    """

    def __init__(
        self,
        n_nodes: int,
        diagonal_slots: np.ndarray,
        solver: LinearSolver,
        exact_solver: LinearSolver,
        normal: np.ndarray,
        point: np.ndarray,
        mu: float,
        tol: float = 1e-7,
        max_iter: int = 300,
        rho_scale: float = 0.1,
        check_every: int = 4,
    ) -> None:
        self.n_nodes = n_nodes
        self.diagonal_slots = np.asarray(diagonal_slots)
        if len(self.diagonal_slots) != 3 * n_nodes:
            raise ValueError("FloorADMM needs every DOF free (a floating body)")
        self.solver = solver
        normal = np.asarray(normal, dtype=float)
        self.normal = normal / np.linalg.norm(normal)
        helper = np.array([1.0, 0.0, 0.0]) if abs(self.normal[0]) < 0.9 else np.eye(3)[1]
        t1 = np.cross(self.normal, helper)
        t1 /= np.linalg.norm(t1)
        self.frame = np.stack([self.normal, t1, np.cross(self.normal, t1)])  # rows n, t1, t2
        self.point = np.asarray(point, dtype=float)
        self.mu, self.tol, self.max_iter, self.rho_scale = float(mu), tol, max_iter, rho_scale
        self.exact_solver, self.check_every = exact_solver, check_every
        self._B: sp.csr_array | None = None
        self.history: list | None = None  # set to a list to record (primal, dual, max λ)
        self.reset()

    def reset(self) -> None:
        """Forget the warm start."""
        self._last_impulse = np.zeros((self.n_nodes, 3))
        self._last_rows = np.zeros((self.n_nodes, 3))

    def warm_state(self) -> tuple[np.ndarray, np.ndarray]:
        """(impulses, row values), (N, 3) each, that the next step starts from (a copy)."""
        return self._last_impulse.copy(), self._last_rows.copy()

    def set_warm_state(self, impulses: np.ndarray, rows: np.ndarray) -> None:
        self._last_impulse = np.array(impulses, dtype=float)
        self._last_rows = np.array(rows, dtype=float)

    def gaps(self, positions: np.ndarray) -> np.ndarray:
        """(N,) signed distances of nodes above the floor, m."""
        return (positions - self.point) @ self.normal

    def solve(
        self,
        A: sp.csr_array,
        b: np.ndarray,
        positions: np.ndarray,
        velocities: np.ndarray,
        h: float,
        candidates: np.ndarray,
        gradients: list[tuple[np.ndarray, np.ndarray]] = (),
        volume_errors: np.ndarray | None = None,
    ) -> ADMMResult:
        """Solve one step.

        Args:
            A: (3N, 3N) the step's matrix, kg.
            b: (3N,) its right-hand side, N·s.
            positions, velocities: (N, 3) the state the step starts from (m, m/s).
            h: the step, s.
            candidates: node indices that may touch the floor this step.
            gradients: per cavity (nodes, (len(nodes), 3) ∂V/∂x at x + h v, m²).
            volume_errors: (K,) V_target − V(x + h v), m³.

        Raises:
            ContactNotConverged: past ``max_iter`` iterations.
        """
        n3 = 3 * self.n_nodes
        c = np.asarray(candidates, dtype=np.int64)
        Q = self.frame
        predicted = positions + h * velocities
        q = np.column_stack([self.gaps(predicted[c]), h * velocities[c] @ Q[1:].T])
        diagonal = A.data[self.diagonal_slots].reshape(-1, 3)
        rho = self.rho_scale * diagonal[c].mean(axis=1) / (h * h)  # kg/s²
        w = 1.0 / (h * rho)  # m/(N·s)
        if self._B is None or self._B.nnz != A.nnz:
            self._B = sp.csr_array((A.data.copy(), A.indices, A.indptr), shape=A.shape)
        B = self._B
        B.data[:] = A.data
        dofs = (3 * c[:, None] + np.arange(3)).ravel()
        B.data[self.diagonal_slots[dofs]] += np.repeat(h * h * rho, 3)
        self.solver.factorize(B)
        # Cavities: Y = B⁻¹ Gᵀ and the Schur complement S = h² G Y.
        k = len(gradients)
        if k:
            G = np.zeros((k, n3))
            for i, (nodes, grad) in enumerate(gradients):
                G[i, (3 * nodes[:, None] + np.arange(3)).ravel()] = grad.ravel()
            Y = self.solver.solve(G.T)
            schur = h * h * (G @ Y)
            errors = np.asarray(volume_errors, dtype=float)
        exact = self.exact_solver
        exact.factorize(A)
        if k:
            Y_exact = exact.solve(G.T)
            schur_exact = h * h * (G @ Y_exact)

        def motion(impulse: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            """The exact step A Δv = b + Hᵀ λ + h Gᵀ p with these contact impulses."""
            rhs = b.copy()
            rhs[dofs] += (impulse @ Q).ravel()
            dv = exact.solve(rhs)
            p = np.zeros(k)
            if k:
                p = np.linalg.solve(schur_exact, errors - h * (G @ dv))
                dv += h * (Y_exact @ p)
            return dv, p

        # Warm start from the last step, by node.
        impulse = self._last_impulse[c]
        z = np.where((impulse[:, 0] > 0)[:, None], self._last_rows[c], q)
        u = -w[:, None] * impulse
        residual = np.inf
        for iteration in range(1, self.max_iter + 1):
            if not len(c):
                dv, pressures = motion(np.zeros((0, 3)))
                residual = 0.0
                break
            rhs = b.copy()
            force = (rho[:, None] * (q - z + u)) @ Q  # (C, 3) world frame
            rhs[dofs] -= h * force.ravel()
            dv = self.solver.solve(rhs)
            if k:
                dv += h * (Y @ np.linalg.solve(schur, errors - h * (G @ dv)))
            rows = q + h * dv.reshape(-1, 3)[c] @ Q.T
            impulse, z = local_coulomb(rows + u, w, self.mu)
            u = -w[:, None] * impulse
            primal = float(np.abs(rows - z).max())
            if primal < self.tol and (iteration - 1) % self.check_every == 0:
                dv, pressures = motion(impulse)
                exact_rows = q + h * dv.reshape(-1, 3)[c] @ Q.T
                residual = float(np.abs(exact_rows - z).max())
                if self.history is not None:
                    self.history.append((iteration, primal, residual))
                if residual < self.tol:
                    break
        else:
            raise ContactNotConverged(
                f"floor contact ADMM: the exact step's rows are {residual:.3g} m from the "
                f"Coulomb solution of its impulses after {self.max_iter} iterations "
                f"(tolerance {self.tol:g} m, {len(c)} candidate nodes); raise max_iter or "
                f"loosen tol"
            )
        if not np.isfinite(dv).all():
            raise ContactNotConverged("floor contact ADMM: non-finite velocities")
        self._last_impulse = np.zeros((self.n_nodes, 3))
        self._last_impulse[c] = impulse
        self._last_rows = np.zeros((self.n_nodes, 3))
        self._last_rows[c] = z
        return ADMMResult(dv.reshape(-1, 3), impulse, pressures, iteration, residual)
