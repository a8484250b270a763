"""Floor contact of many nodes with friction, plus cavity volumes, for a floating FEM body.

The step's implicit-Euler system is A Δv = b + λ + h Gᵀ p: λ the contact impulses on the
candidate nodes (N·s), p the cavity pressures (Pa), G the volume gradients ∂V/∂x (m²). The
floor is the plane z = z₀ (normal +z), so each contact's frame is the DOF axes: normal z,
tangents x, y. With q = x + h v the predicted end-of-step position:

- **Non-penetration, exactly** (an active set): an active node's normal DOF is prescribed
  so that it ends on the floor, its reaction is λ_z ≥ 0; nodes with λ_z < 0 are released
  first, and only when none pulls are the nodes that would end more than ``gap_tol``
  below the floor taken in (doing both at once cycled).
- **Coulomb friction, smoothed at a stated velocity tolerance** ``eps_v`` (m/s), as in IPC
  (Li et al. 2020): the tangential impulse is λ_t = −μ λ_z f(‖v_t‖) v_t/‖v_t‖ with
  f(s) = 2s/ε − s²/ε² below ε and 1 above, v_t the end-of-step tangential velocity. Above
  ε it is Coulomb's sliding law exactly; below, a sticking node creeps at less than ε
  (ε·h per step) instead of being locked. The bound's λ_z is the node's normal impulse of
  the previous step (lagged by one step, as IPC lags it by one solve; updating it inside
  the iteration made the active set cycle); a node that just touched has no friction for
  that one step.
- **Cavity volumes, exactly**: V(x_new) = V_rest + ΔV linearized at q, the pressure its
  multiplier, by a K × K Schur complement on the same factor.

For a given active set, Δv minimizes the step's convex energy
E(Δv) = ½ Δvᵀ A Δv − bᵀ Δv + Σ μ λ_z D(‖v_t‖) (D' = f) on the prescribed and cavity
constraints: Newton's method with its exact Hessian (A plus a 2 × 2 positive semidefinite
block per touching node) and a backtracking line search on E — plain Newton overshot
between sticking and sliding, the lagged-viscosity fixed point crawled (rate → 1 at the
rim of the cone). Prescribed DOFs are eliminated symmetrically, keeping A's sparsity
pattern (rows and columns zeroed, the diagonal kept), so every factorization reuses
PARDISO's symbolic analysis. One Newton iteration is one factorization; the step stops
when the active set is unchanged and the Newton step moves no tangential velocity by
more than ``rtol`` · ``eps_v``. More than ``max_iter`` factorizations raise
:class:`ContactNotConverged`. No penalty stiffness enters: the only tolerance with a
physical meaning is ``eps_v``.

Why not the alternatives (measured on the Multigait, 3 070 nodes, 522 on the floor): PGS in
constraint space needs W = H A⁻¹ Hᵀ, 1 566 back-substitutions per step (1.2 s); ADMM on
the node velocities missed 1e-7 m after 3 000 iterations on the first inflation step (one
ρ per node cannot match the 5 MPa bottom layer and the soft body's modes); the exact
stick/slide active set (the unsmoothed Coulomb cone) kept 10–40 nodes switching between
sticking and sliding without settling.

Units: m, s, kg, N, Pa.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .linsolve import LinearSolver

__all__ = ["ContactNotConverged", "FloorContact", "FloorSolve"]


class ContactNotConverged(RuntimeError):
    """The contact iteration did not settle within its cap."""


@dataclass(frozen=True)
class FloorSolve:
    """One step's solve.

    Attributes:
        velocity_change: (N, 3) Δv, m/s.
        impulses: (C, 3) contact impulses of the candidates (x, y, z), N·s.
        active: (C,) whether each candidate touches the floor.
        pressures: (K,) cavity pressures, Pa (relative to the outside).
        iterations: factorizations used.
    """

    velocity_change: np.ndarray
    impulses: np.ndarray
    active: np.ndarray
    pressures: np.ndarray
    iterations: int


def _dissipation(v_t: np.ndarray, scale: np.ndarray, eps: float):
    """Smoothed Coulomb friction at tangential velocities v_t (C, 2) with bounds
    ``scale`` = μ λ_z (C,): the potential Σ scale·D(s) (N·m... per unit h: N·s·m/s), the
    impulses −∂/∂v_t (C, 2) and the Hessian blocks (C, 2, 2), positive semidefinite."""
    s = np.hypot(v_t[:, 0], v_t[:, 1])
    y = np.minimum(s / eps, 1.0)
    potential = np.where(s < eps, eps * (y * y - y**3 / 3.0), eps * 2.0 / 3.0 + (s - eps))
    f_over_s = np.where(s < eps, (2.0 - y) / eps, 1.0 / np.maximum(s, 1e-300))
    df = np.where(s < eps, (2.0 - 2.0 * y) / eps, 0.0)  # f'(s)
    u = v_t / np.maximum(s, 1e-300)[:, None]
    uu = np.einsum("ci,cj->cij", u, u)
    hessian = scale[:, None, None] * (
        f_over_s[:, None, None] * (np.eye(2) - uu) + df[:, None, None] * uu
    )
    return float(scale @ potential), -(scale * f_over_s)[:, None] * v_t, hessian


class FloorContact:
    """The floor z = ``height`` under a free-floating FEM body (module docstring).

    Args:
        n_nodes: nodes N; every DOF is free.
        matrix: the step matrix A whose pattern every later A shares.
        solver: the linear solver the modified matrix is factorized with.
        height: the floor's z, m.
        mu: friction coefficient.
        eps_v: friction's smoothing velocity, m/s.
        rtol: convergence tolerance on the tangential velocities, relative to eps_v.
        gap_tol: penetration below which a free node is not taken in, m.
        max_iter: cap on factorizations per step.
    """

    def __init__(
        self,
        n_nodes: int,
        matrix: sp.csr_array,
        solver: LinearSolver,
        height: float,
        mu: float,
        eps_v: float = 1e-4,
        rtol: float = 1e-2,
        gap_tol: float = 1e-7,
        max_iter: int = 20,
    ) -> None:
        if matrix.shape != (3 * n_nodes, 3 * n_nodes):
            raise ValueError("FloorContact needs every DOF free (a floating body)")
        if not eps_v > 0:
            raise ValueError(f"eps_v must be > 0 m/s, got {eps_v}")
        self.n_nodes, self.solver = n_nodes, solver
        self.height, self.mu, self.eps_v = float(height), float(mu), float(eps_v)
        self.rtol, self.gap_tol, self.max_iter = rtol, gap_tol, max_iter
        self._rows = np.repeat(np.arange(matrix.shape[0]), np.diff(matrix.indptr))
        self._cols = matrix.indices.astype(np.int64)
        self._C = sp.csr_array((matrix.data.copy(), matrix.indices, matrix.indptr), matrix.shape)
        # Slots of every node's (x, y) 2 × 2 block in the CSR data, for the friction terms.
        slot = {(r, c): k for k, (r, c) in enumerate(zip(self._rows, self._cols, strict=True))}
        self._blocks = np.array(
            [
                [[slot[3 * n + i, 3 * n + j] for j in range(2)] for i in range(2)]
                for n in range(n_nodes)
            ]
        )
        self._diagonal = np.array([slot[d, d] for d in range(3 * n_nodes)])
        self.reset()

    def reset(self) -> None:
        """Forget the warm start."""
        self._active = np.zeros(self.n_nodes, dtype=bool)
        self._normal = np.zeros(self.n_nodes)

    def warm_state(self) -> tuple[np.ndarray, np.ndarray]:
        return self._active.copy(), self._normal.copy()

    def set_warm_state(self, active, normal) -> None:
        self._active = np.array(active, dtype=bool)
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
    ) -> FloorSolve:
        """One step: Δv, the candidates' impulses and the cavity pressures.

        Args:
            A, b: the step's system (A Δv = b), (3N, 3N) kg and (3N,) N·s.
            positions, velocities: (N, 3) state at the start of the step.
            h: the step, s.
            candidates: (C,) nodes that may touch the floor this step.
            gradients: per cavity (nodes, (n, 3) ∂V/∂x at q) — its row of G.
            volume_errors: (K,) V_rest + ΔV − V(q) per cavity, m³.
        """
        c = np.asarray(candidates, dtype=np.int64)
        n3 = 3 * self.n_nodes
        q = positions + h * velocities
        # The normal Δv that lands a node on the floor at the end of the step.
        landing = -(q[c, 2] - self.height) / h
        active = self._active[c] | (landing > 0)
        # The friction bound μ λ_z takes the normal impulse of the previous step, fixed
        # within this one: iterating it with the active set cycled.
        lagged = self._normal[c].copy()
        normal = lagged
        k = len(gradients)
        G = np.zeros((k, n3))
        for i, (nodes, grad) in enumerate(gradients):
            G[i, (3 * nodes[:, None] + np.arange(3)).ravel()] = grad.ravel()
        errors = np.zeros(k) if volume_errors is None else np.asarray(volume_errors, float)
        zdof = 3 * c + 2
        tdof = 3 * c[:, None] + np.arange(2)
        dv = np.zeros(n3)
        C = self._C
        bound = self.mu * lagged
        rows_t = tdof.ravel()

        def energy(x: np.ndarray) -> float:
            on = np.where(active, bound, 0.0)
            potential, _, _ = _dissipation(velocities[c, :2] + x[tdof], on, self.eps_v)
            return 0.5 * float(x @ (A @ x)) - float(b @ x) + potential

        iterations = 0
        for iteration in range(1, self.max_iter + 1):
            iterations = iteration
            # Land the touching nodes first: Newton's step then keeps them there.
            dv[zdof[active]] = landing[active]
            on = np.where(active, bound, 0.0)
            _, friction, hessian = _dissipation(velocities[c, :2] + dv[tdof], on, self.eps_v)
            prescribed = np.zeros(n3, dtype=bool)
            prescribed[zdof[active]] = True
            # Newton: (A + H_f) δ = b + λ_t − A dv on the free DOFs, δ = 0 on the prescribed.
            C.data[:] = A.data
            C.data[self._blocks[c].reshape(-1)] += hessian.reshape(-1)
            rhs = b - A @ dv
            rhs[rows_t] += friction.ravel()
            diag = C.data[self._diagonal]
            rhs[prescribed] = 0.0
            C.data[prescribed[self._rows] | prescribed[self._cols]] = 0.0
            C.data[self._diagonal[prescribed]] = diag[prescribed]
            self.solver.factorize(C)
            delta = self.solver.solve(rhs)
            pressures = np.zeros(k)
            if k:
                Gf = G.copy()
                Gf[:, prescribed] = 0.0
                Y = self.solver.solve(Gf.T)
                pressures = np.linalg.solve(h * h * (G @ Y), errors - h * (G @ (dv + delta)))
                delta = delta + h * (Y @ pressures)
            if not np.isfinite(delta).all():
                raise ContactNotConverged("floor contact: non-finite velocities")
            # From a point on the cavity rows, δ stays on them and descends E: backtrack
            # on E. Off them (the first step, or after the landing moved), the full step
            # restores them.
            alpha = 1.0
            on_rows = (
                not k
                or np.abs(h * (G @ dv) - errors).max()
                <= 1e-9 * np.abs(errors).max(initial=1e-300) + 1e-15
            )
            if on_rows:
                e0 = energy(dv)
                slack = 1e-12 * abs(e0)  # round-off: a converged step may not lower E
                while alpha > 1e-3 and energy(dv + alpha * delta) > e0 + slack:
                    alpha *= 0.5
            dv = dv + alpha * delta
            moved = float(np.abs(delta[tdof]).max(initial=0.0))
            on = np.where(active, bound, 0.0)
            _, friction_new, _ = _dissipation(velocities[c, :2] + dv[tdof], on, self.eps_v)
            reaction = A @ dv - b - h * (G.T @ pressures)
            lam_n = np.where(active, reaction[zdof], 0.0)
            gap_end = q[c, 2] + h * dv[zdof] - self.height
            pulling = active & (lam_n < 0)
            if pulling.any():
                new_active = active & ~pulling
            else:
                new_active = active | (gap_end < -self.gap_tol)
            settled = np.array_equal(new_active, active) and moved <= self.rtol * self.eps_v
            active = new_active
            normal = np.maximum(lam_n, 0.0)
            if settled:
                break
        else:
            raise ContactNotConverged(
                f"floor contact: not settled after {self.max_iter} factorizations "
                f"({len(c)} candidates, {int(active.sum())} touching); raise max_iter"
            )
        impulses = np.column_stack([friction_new, lam_n])
        impulses[~active] = 0.0
        self._active = np.zeros(self.n_nodes, dtype=bool)
        self._active[c] = active
        self._normal = np.zeros(self.n_nodes)
        self._normal[c] = normal
        return FloorSolve(dv.reshape(-1, 3), impulses, active, pressures, iterations)
