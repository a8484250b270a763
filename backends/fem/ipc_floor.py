"""Floor contact of many nodes with friction, plus cavity volumes, for a floating FEM body.

The step's implicit-Euler system is A Δv = b + λ + h Gᵀ p: λ the contact impulses on the
candidate nodes (N·s), p the cavity pressures (Pa), G the volume gradients ∂V/∂x (m²). The
floor is the plane z = z₀ (normal +z), so each contact's frame is the DOF axes: normal z,
tangents x, y. With q = x + h v the predicted end-of-step position:

- **Non-penetration within a stated gap** ``dhat`` (m), by IPC's barrier (Li et al. 2020):
  each candidate node adds κ b(d) to the step's energy, b(d) = −(d − d̂)² ln(d/d̂) for
  0 < d < d̂ (zero beyond), d its end-of-step height above the floor lowered by d̂ — so a
  node never crosses the floor and touches it within d̂ below its nominal height. κ (N/m)
  is set once, a fraction ``barrier_stiffness`` of the body's stiffness there:
  h²κ b''(d̂/2) = that fraction of the mean diagonal of A on the candidates' normal DOFs;
  the contact point moves by less than d̂ whatever κ.
- **Coulomb friction, smoothed at a stated velocity tolerance** ``eps_v`` (m/s), as in IPC
  (Li et al. 2020): the tangential impulse is λ_t = −μ λ_z f(‖v_t‖) v_t/‖v_t‖ with
  f(s) = 2s/ε − s²/ε² below ε and 1 above, v_t the end-of-step tangential velocity. Above
  ε it is Coulomb's sliding law exactly; below, a sticking node creeps at less than ε
  (ε·h per step) instead of being locked. The bound's λ_z is the node's normal impulse of
  the previous step (lagged by one step, as IPC lags it by one solve): the floor keeps
  those of the last solve committed (:meth:`FloorContact.commit`), so a step may be solved
  again (more candidates, Newton iterates of the FEM) from the same bounds. A node that
  just touched has no lagged impulse: its bound is iterated on the step's own.
- **Cavity volumes, exactly**: V(x_new) = V_rest + ΔV linearized at q, the pressure its
  multiplier, by a K × K Schur complement on each factor.

Δv minimizes the step's energy, smooth and convex on the constraints,
E(Δv) = ½ Δvᵀ A Δv − bᵀ Δv + κ Σ b(d) + Σ μ λ_z D(‖v_t‖) (D' = f), on the cavity rows:
Newton's method with its exact Hessian (A plus a diagonal normal term and a 2 × 2 positive
semidefinite friction block per candidate, which keeps A's sparsity pattern, so every
factorization reuses PARDISO's symbolic analysis) and a backtracking line search on E that
never lets a node reach the floor. One Newton iteration is one factorization; near the
solution, chord steps (back-substitutions on the factorization already made, this step's or
the last one's) replace Newton's last iterations while they contract. The step stops
when its last step moves no DOF by more than ``xtol`` (m, over the step h). More than
``max_iter`` factorizations raise :class:`ContactNotConverged`. No penalty stiffness sets
the answer: its tolerances are ``dhat`` (m) and ``eps_v`` (m/s).

Why not the alternatives (measured on the Multigait, 3 070 nodes, 522 on the floor): PGS in
constraint space needs W = H A⁻¹ Hᵀ, 1 566 back-substitutions per step (1.2 s); ADMM on
the node velocities missed 1e-7 m after 3 000 iterations on the first inflation step (one
ρ per node cannot match the 5 MPa bottom layer and the soft body's modes); the exact
stick/slide active set (the unsmoothed Coulomb cone) kept 10–40 nodes switching between
sticking and sliding without settling; an exact active set for the normal with this
friction cycled between releasing and taking in nodes on fast inflations (dt = 0.03 s).

Units: m, s, kg, N, Pa.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from softproxy_bench.simulation import SimulationDiverged

from .linsolve import LinearSolver

__all__ = ["ContactNotConverged", "FloorContact", "FloorSolve"]


class ContactNotConverged(SimulationDiverged):
    """The contact iteration did not settle within its cap."""


@dataclass(frozen=True)
class FloorSolve:
    """One step's solve.

    Attributes:
        velocity_change: (N, 3) Δv, m/s.
        impulses: (C, 3) contact impulses of the candidates (x, y, z), N·s.
        active: (C,) whether each candidate touches the floor (within d̂).
        pressures: (K,) cavity pressures, Pa (relative to the outside).
        iterations: factorizations used.
        normal_impulses: (N,) every node's normal impulse, N·s (zero off the candidates):
            the next step's friction bounds once the solve is committed.
        cavity_response: (3N, K) H⁻¹Gᵀ, m²/kg, with H the last factorized step matrix
            (A and the contacts' Hessian at the solution, or the one its chord steps
            reused): a pressure change δp moves Δv by h H⁻¹Gᵀ δp, the contacts as
            linearized there (the step's sensitivity to its cavities).
    """

    velocity_change: np.ndarray
    impulses: np.ndarray
    active: np.ndarray
    pressures: np.ndarray
    iterations: int
    normal_impulses: np.ndarray
    cavity_response: np.ndarray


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


def _barrier(d: np.ndarray, dhat: float):
    """IPC's b(d) = −(d − d̂)² ln(d/d̂) on 0 < d < d̂ (zero beyond) and its first two
    derivatives, elementwise (d in m)."""
    inside = d < dhat
    x = np.where(inside, d, dhat)
    r, log = x - dhat, np.log(x / dhat)
    b = np.where(inside, -r * r * log, 0.0)
    b1 = np.where(inside, -2.0 * r * log - r * r / x, 0.0)
    b2 = np.where(inside, -2.0 * log - 4.0 * r / x + r * r / (x * x), 0.0)
    return b, b1, b2


class FloorContact:
    """The floor z = ``height`` under a free-floating FEM body (module docstring).

    Args:
        n_nodes: nodes N; every DOF is free.
        matrix: the step matrix A whose pattern every later A shares (at rest: it also
            sets the barrier's κ).
        dt: the step h, s.
        solver: the linear solver the modified matrix is factorized with.
        height: the floor's z, m.
        mu: friction coefficient.
        eps_v: friction's smoothing velocity, m/s.
        dhat: the barrier's gap, m.
        xtol: Newton stops when its step moves no DOF by more than this over h, m.
        max_iter: cap on factorizations per step.
        barrier_stiffness: κ as a fraction of the body's stiffness (module docstring). At
            0.1 rather than 1 the Newton steps are cut less while legs land and lift (a
            gait cycle at resolution 1: 2.23 instead of 2.66 factorizations per step, the
            walk 0.04 % apart); nodes then rest up to 0.7 µm deep in the 10 µm gap.
        chord_tol: after a full Newton step that moved no DOF by more than this over h (m),
            steps of at most this size may reuse its factorization (chord steps). At 10 µm
            rather than 1 µm the step after a typical first Newton step already reuses it
            (a gait cycle at resolution 1, dt 0.01 s: 2.23 → 1.62 factorizations per step).
        max_chord: cap on chord steps in a row; 0 turns them off (pure Newton). A chord
            step (a back-substitution and a gradient, ~2.5 ms at resolution 1) costs a
            tenth of a factorization and its solve (~24 ms): 8 before a new factorization.
        lag_rounds: solves again, at most, while the friction bound of a node that just
            touched (no lagged normal impulse) still moves by more than ``lag_tol`` of the
            largest such bound: that bound is then the step's own μ λ_z, not zero.
        lag_tol: relative tolerance of those rounds.
    """

    def __init__(
        self,
        n_nodes: int,
        matrix: sp.csr_array,
        dt: float,
        solver: LinearSolver,
        height: float,
        mu: float,
        eps_v: float = 1e-4,
        dhat: float = 1e-5,
        xtol: float = 1e-9,
        max_iter: int = 60,
        barrier_stiffness: float = 0.1,
        chord_tol: float = 1e-5,
        max_chord: int = 8,
        lag_rounds: int = 4,
        lag_tol: float = 0.01,
    ) -> None:
        if matrix.shape != (3 * n_nodes, 3 * n_nodes):
            raise ValueError("FloorContact needs every DOF free (a floating body)")
        if not eps_v > 0:
            raise ValueError(f"eps_v must be > 0 m/s, got {eps_v}")
        self.n_nodes, self.solver = n_nodes, solver
        self.height, self.mu, self.eps_v = float(height), float(mu), float(eps_v)
        if not dhat > 0:
            raise ValueError(f"dhat must be > 0 m, got {dhat}")
        self.dhat, self.xtol, self.max_iter = float(dhat), float(xtol), max_iter
        self.chord_tol, self.max_chord = float(chord_tol), int(max_chord)
        self.lag_rounds, self.lag_tol = int(lag_rounds), float(lag_tol)
        if not barrier_stiffness > 0:
            raise ValueError(f"barrier_stiffness must be > 0, got {barrier_stiffness}")
        # κ (N/m): h²κ b''(d̂/2) = barrier_stiffness × the mean diagonal of A on the normal
        # DOFs.
        normal_diagonal = float(np.mean(matrix.diagonal()[2::3]))
        b2 = _barrier(np.array([self.dhat / 2]), self.dhat)[2][0]
        self.kappa = barrier_stiffness * normal_diagonal / (dt * dt * b2)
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
        """Forget the lagged normal impulses and the factorization."""
        # (N,) N·s: the last committed solve's normal impulses, this step's friction bounds.
        self._normal = np.zeros(self.n_nodes)
        self._factored = False

    def commit(self, result: FloorSolve) -> None:
        """End the step with the solve ``result``: its normal impulses bound the next
        step's friction."""
        self._normal = result.normal_impulses.copy()

    def snapshot(self) -> tuple[np.ndarray, np.ndarray | None]:
        """The floor's state, for a copy to continue identically (:meth:`restore`): the
        lagged normal impulses (N,) N·s and the values of the matrix last factorized
        (None if none), whose factorization the next solve's chord steps may reuse."""
        factored = self._C.data.copy() if self._factored else None
        return self._normal.copy(), factored

    def restore(self, snapshot: tuple[np.ndarray, np.ndarray | None]) -> None:
        """Put back a :meth:`snapshot`."""
        normal, factored = snapshot
        self._normal = np.array(normal, dtype=float)
        self._factored = factored is not None
        if self._factored:  # the same values factor to the same factorization
            self._C.data[:] = factored
            self.solver.factorize(self._C)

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
        start: np.ndarray | None = None,
    ) -> FloorSolve:
        """Solve one step: Δv, the candidates' impulses and the cavity pressures.

        Friction is bounded by the last committed solve's normal impulses, whatever was
        solved since: a step may be solved again (more candidates, a relinearized A and b)
        before :meth:`commit` ends it.

        Args:
            A, b: the step's system (A Δv = b), (3N, 3N) kg and (3N,) N·s.
            positions, velocities: (N, 3) state at the start of the step.
            h: the step, s.
            candidates: (C,) nodes that may touch the floor this step.
            gradients: per cavity (nodes, (n, 3) ∂V/∂x at q) — its row of G.
            volume_errors: (K,) V_rest + ΔV − V(q) per cavity, m³.
            start: (N, 3) Δv, m/s, the Newton iteration starts from (a repeated solve's:
                the last solve's, or the FEM's iterate); None: zero.
        """
        c = np.asarray(candidates, dtype=np.int64)
        n3 = 3 * self.n_nodes
        q = positions + h * velocities
        zdof, tdof = 3 * c + 2, 3 * c[:, None] + np.arange(2)
        rows_t = tdof.ravel()
        # d = end-of-step height above the floor lowered by d̂.
        d0 = q[c, 2] - self.height + self.dhat
        kappa = self.kappa
        bound = self.mu * self._normal[c]
        k = len(gradients)
        G = np.zeros((k, n3))
        for i, (nodes, grad) in enumerate(gradients):
            G[i, (3 * nodes[:, None] + np.arange(3)).ravel()] = grad.ravel()
        errors = np.zeros(k) if volume_errors is None else np.asarray(volume_errors, float)
        # Start from Δv = 0, the body coasting (the last step's Δv took more Newton steps:
        # a gait cycle at resolution 1 cost 52.0 s against 47.7 s), or from the given
        # start of a repeated solve, where every candidate stays above the floor: a node
        # it would take below keeps half its current height instead.
        dv = np.zeros(n3) if start is None else np.array(start, dtype=float).reshape(n3)
        height = positions[c, 2] - self.height + self.dhat
        if (height <= 0).any():
            raise ContactNotConverged("floor contact: a node started below the floor")
        low = d0 + h * dv[zdof] <= 0.5 * height
        dv[zdof[low]] = (0.5 * height[low] - d0[low]) / h

        def energy(x: np.ndarray) -> float:
            d = d0 + h * x[zdof]
            if (d <= 0).any():
                return np.inf
            friction, _, _ = _dissipation(velocities[c, :2] + x[tdof], bound, self.eps_v)
            return (
                0.5 * float(x @ (A @ x))
                - float(b @ x)
                + kappa * float(_barrier(d, self.dhat)[0].sum())
                + friction
            )

        C = self._C
        Y = S = None  # A⁻¹Gᵀ and h² G A⁻¹ Gᵀ of the current factorization (the Schur part)

        def newton_step(rhs: np.ndarray, fresh: bool = False) -> tuple[np.ndarray, np.ndarray]:
            """The step δ and the pressures with the current factorization; ``fresh``: its
            Schur part is still to be made (one solve with Gᵀ's columns beside ``rhs``:
            cheaper than two, 3.9 against 1.5 + 3.9 ms at resolution 1)."""
            nonlocal Y, S
            if not k:
                return self.solver.solve(rhs), np.zeros(0)
            if fresh:
                solved = self.solver.solve(np.column_stack([rhs, G.T]))
                delta, Y = solved[:, 0], solved[:, 1:]
                S = h * h * (G @ Y)
            else:
                delta = self.solver.solve(rhs)
            p = np.linalg.solve(S, errors - h * (G @ (dv + delta)))
            return delta + h * (Y @ p), p

        def gradient_terms(dv: np.ndarray):
            d = d0 + h * dv[zdof]
            _, b1, b2 = _barrier(d, self.dhat)
            _, friction, hessian = _dissipation(velocities[c, :2] + dv[tdof], bound, self.eps_v)
            rhs = b - A @ dv
            rhs[rows_t] += friction.ravel()
            rhs[zdof] -= kappa * h * b1
            return d, rhs, b2, hessian

        pressures = np.zeros(k)
        # Chord steps: near the solution the Hessian barely changes, so the factorization
        # already made (this step's last, or the last step's: the contact terms a step
        # apart, and A's change over one step) may finish the step with back-substitutions
        # alone. A chord step is taken only while it stays below ``chord_tol`` and at most
        # half the step before it (Newton's or a chord's): a contraction, so they converge
        # to the step's solution (E's round-off hides their descent at these sizes); the
        # first that does not falls back to a new factorization. After a typical first
        # Newton step (a few µm) this replaces Newton's second and confirming
        # factorizations.
        # A node without a lagged normal impulse (it just touched) has no friction bound
        # yet: its bound is iterated on this step's own normal impulse instead, until it
        # holds within ``lag_tol`` (a block set on an incline from rest otherwise slides
        # freely for a step, and over-slides near the threshold).
        touched = self._normal[c] == 0.0
        iterations = 0
        for lag_round in range(self.lag_rounds + 1):
            chord = self._factored and self.max_chord > 0
            fresh = True  # the Schur part of the factorization in use is still to be made
            last = 2.0 * self.chord_tol  # the size of "the step before": the first may be chord_tol
            while True:
                d, rhs, b2, hessian = gradient_terms(dv)
                if chord:
                    for _ in range(self.max_chord):
                        delta, p = newton_step(rhs, fresh)
                        fresh = False
                        size = h * np.abs(delta).max()
                        if not size <= 0.5 * last:
                            break
                        trial = dv + delta
                        if (d0 + h * trial[zdof] <= 0.1 * d).any():  # nearing the floor
                            break
                        dv, pressures, last = trial, p, size
                        if size <= self.xtol:
                            break
                        d, rhs, b2, hessian = gradient_terms(dv)
                    if last <= self.xtol:
                        break
                iterations += 1
                if iterations > self.max_iter:
                    raise ContactNotConverged(
                        f"floor contact: Newton not converged after {self.max_iter} factorizations "
                        f"({len(c)} candidates); raise max_iter"
                    )
                C.data[:] = A.data
                C.data[self._blocks[c].reshape(-1)] += hessian.reshape(-1)
                C.data[self._diagonal[zdof]] += kappa * h * h * b2
                self.solver.factorize(C)
                self._factored = True
                delta, pressures = newton_step(rhs, fresh=True)
                fresh = False
                if not np.isfinite(delta).all():
                    raise ContactNotConverged("floor contact: non-finite velocities")
                # Stay above the floor: at most 90 % of the way to it in one step.
                down = delta[zdof] < 0
                alpha = min(
                    1.0, 0.9 * float(np.min(d[down] / (-h * delta[zdof][down]), initial=np.inf))
                )
                # On the rows to round-off: scaled by the constraint's own terms too, since
                # with every cavity held at rest the errors are ~0 and h·G·dv's round-off
                # alone failed the test, skipping the line search (full Newton steps on the
                # smoothed friction then cycled on a sliding body).
                on_rows = not k or np.abs(h * (G @ dv) - errors).max() <= 1e-9 * max(
                    np.abs(errors).max(), h * float((np.abs(G) @ np.abs(dv)).max()), 1e-15
                )
                if on_rows:  # δ stays on the cavity rows and descends E: backtrack on E
                    e0 = energy(dv)
                    slack = 1e-12 * abs(e0)
                    while alpha > 1e-6 and energy(dv + alpha * delta) > e0 + slack:
                        alpha *= 0.5
                size = h * np.abs(delta).max()
                if size <= self.xtol:  # converged, whatever round-off lets E do
                    dv = dv + delta
                    break
                dv = dv + alpha * delta
                chord = alpha == 1.0 and size <= self.chord_tol and self.max_chord > 0
                last = size
            if not touched.any():
                break
            lam_n = -h * kappa * _barrier(d0 + h * dv[zdof], self.dhat)[1]
            new = self.mu * lam_n[touched]
            change = np.abs(new - bound[touched]).max()
            if lag_round == self.lag_rounds or change <= self.lag_tol * max(new.max(), 1e-300):
                break
            bound[touched] = new
        d = d0 + h * dv[zdof]
        lam_n = -h * kappa * _barrier(d, self.dhat)[1]
        _, friction, _ = _dissipation(velocities[c, :2] + dv[tdof], bound, self.eps_v)
        impulses = np.column_stack([friction, lam_n])
        active = lam_n > 0
        normals = np.zeros(self.n_nodes)
        normals[c] = lam_n
        if Y is None:  # no cavities: newton_step makes Y on every solve with them
            Y = np.zeros((n3, 0))
        return FloorSolve(dv.reshape(-1, 3), impulses, active, pressures, iterations, normals, Y)
