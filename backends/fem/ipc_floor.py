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

Why not the alternatives (``docs/numerics.md`` gives what was measured): PGS in
constraint space needs W = H A⁻¹ Hᵀ, one back-substitution per contact row and step, for
the hundreds of nodes a walker has on the floor; ADMM on the node velocities does not
converge (one ρ per node cannot match the stiff bottom layer and the soft body's modes);
the exact stick/slide active set (the unsmoothed Coulomb cone) keeps nodes switching
between sticking and sliding without settling; an exact active set for the normal with
this friction cycles between releasing and taking in nodes on fast inflations.

Units: m, s, kg, N, Pa.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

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
        barrier_stiffness: κ as a fraction of the body's stiffness (module docstring);
            below 1 the Newton steps are cut less while legs land and lift, and nodes
            rest slightly deeper in the gap (``docs/numerics.md``).
        chord_tol: after a full Newton step that moved no DOF by more than this over h (m),
            steps of at most this size may reuse its factorization (chord steps).
        max_chord: cap on chord steps in a row; 0 turns them off (pure Newton). A chord
            step (a back-substitution and a gradient) costs a fraction of a
            factorization and its solve.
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
        step = _FloorStep(
            self, A, b, positions, velocities, h, candidates, gradients, volume_errors, start
        )
        step.solve_lagged()
        return step.result()


class _Terms(NamedTuple):
    """The Newton step's terms at the current Δv (:meth:`_FloorStep.gradient_terms`)."""

    d: np.ndarray  # (C,) end-of-step heights above the floor lowered by d̂, m
    rhs: np.ndarray  # (3N,) −∂E/∂Δv, N·s
    b2: np.ndarray  # (C,) the barrier's b''(d)
    hessian: np.ndarray  # (C, 2, 2) friction's Hessian blocks, kg


class _FloorStep:
    """One :meth:`FloorContact.solve`: the step's problem on the candidates and cavities, and
    its iterate ``dv`` (3N,) m/s, with the pressures (K,) Pa, the factorizations used and
    the Schur part of the factorization in use (arguments as there)."""

    def __init__(
        self,
        floor: FloorContact,
        A: sp.csr_array,
        b: np.ndarray,
        positions: np.ndarray,
        velocities: np.ndarray,
        h: float,
        candidates: np.ndarray,
        gradients,
        volume_errors: np.ndarray | None,
        start: np.ndarray | None,
    ) -> None:
        self.floor, self.A, self.b, self.h = floor, A, b, h
        self.dhat, self.eps_v, self.kappa = floor.dhat, floor.eps_v, floor.kappa
        c = self.c = np.asarray(candidates, dtype=np.int64)
        n3 = 3 * floor.n_nodes
        q = positions + h * velocities
        self.zdof, self.tdof = 3 * c + 2, 3 * c[:, None] + np.arange(2)
        self.rows_t = self.tdof.ravel()
        self.vt0 = velocities[c, :2]  # (C, 2) the candidates' tangential velocities, m/s
        # d = end-of-step height above the floor lowered by d̂.
        self.d0 = q[c, 2] - floor.height + self.dhat
        self.bound = floor.mu * floor._normal[c]  # (C,) friction bounds μ λ_z, N·s
        self.k = k = len(gradients)
        self.G = np.zeros((k, n3))
        for i, (nodes, grad) in enumerate(gradients):
            self.G[i, (3 * nodes[:, None] + np.arange(3)).ravel()] = grad.ravel()
        self.errors = np.zeros(k) if volume_errors is None else np.asarray(volume_errors, float)
        self.dv = self._start_point(positions, start)
        self.Y = self.S = None  # A⁻¹Gᵀ and h² G A⁻¹ Gᵀ of the current factorization
        self.fresh = True  # the Schur part of the factorization in use is still to be made
        self.pressures = np.zeros(k)
        self.iterations = 0

    def _start_point(self, positions: np.ndarray, start: np.ndarray | None) -> np.ndarray:
        """The first Newton iterate Δv (3N,), m/s."""
        # Start from Δv = 0, the body coasting (the last step's Δv took more Newton steps:
        # a gait cycle at resolution 1 cost 52.0 s against 47.7 s), or from the given
        # start of a repeated solve, where every candidate stays above the floor: a node
        # it would take below keeps half its current height instead.
        n3, h, zdof, d0 = 3 * self.floor.n_nodes, self.h, self.zdof, self.d0
        dv = np.zeros(n3) if start is None else np.array(start, dtype=float).reshape(n3)
        height = positions[self.c, 2] - self.floor.height + self.dhat
        if (height <= 0).any():
            raise ContactNotConverged("floor contact: a node started below the floor")
        low = d0 + h * dv[zdof] <= 0.5 * height
        dv[zdof[low]] = (0.5 * height[low] - d0[low]) / h
        return dv

    def energy(self, x: np.ndarray) -> float:
        """The step's energy E at Δv = x (3N,) m/s, J; inf once a node reaches the floor."""
        d = self.d0 + self.h * x[self.zdof]
        if (d <= 0).any():
            return np.inf
        friction, _, _ = _dissipation(self.vt0 + x[self.tdof], self.bound, self.eps_v)
        return (
            0.5 * float(x @ (self.A @ x))
            - float(self.b @ x)
            + self.kappa * float(_barrier(d, self.dhat)[0].sum())
            + friction
        )

    def gradient_terms(self) -> _Terms:
        """The Newton step's terms at the current Δv."""
        h, zdof, dv = self.h, self.zdof, self.dv
        d = self.d0 + h * dv[zdof]
        _, b1, b2 = _barrier(d, self.dhat)
        _, friction, hessian = _dissipation(self.vt0 + dv[self.tdof], self.bound, self.eps_v)
        rhs = self.b - self.A @ dv
        rhs[self.rows_t] += friction.ravel()
        rhs[zdof] -= self.kappa * h * b1
        return _Terms(d, rhs, b2, hessian)

    def normal_impulses(self) -> np.ndarray:
        """(C,) the candidates' normal impulses at the current Δv, N·s."""
        d = self.d0 + self.h * self.dv[self.zdof]
        return -self.h * self.kappa * _barrier(d, self.dhat)[1]

    def newton_step(self, rhs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The step δ (3N,) m/s and the pressures (K,) Pa with the current factorization,
        making its Schur part first if ``fresh`` (one solve with Gᵀ's columns beside
        ``rhs``: cheaper than two solves)."""
        fresh, self.fresh = self.fresh, False
        solver, G, h = self.floor.solver, self.G, self.h
        if not self.k:
            return solver.solve(rhs), np.zeros(0)
        if fresh:
            solved = solver.solve(np.column_stack([rhs, G.T]))
            delta, self.Y = solved[:, 0], solved[:, 1:]
            self.S = h * h * (G @ self.Y)
        else:
            delta = solver.solve(rhs)
        p = np.linalg.solve(self.S, self.errors - h * (G @ (self.dv + delta)))
        return delta + h * (self.Y @ p), p

    def factorize(self, terms: _Terms) -> None:
        """Factorize A plus the contacts' exact Hessian at the current Δv (A's pattern)."""
        floor, h = self.floor, self.h
        C = floor._C
        C.data[:] = self.A.data
        C.data[floor._blocks[self.c].reshape(-1)] += terms.hessian.reshape(-1)
        C.data[floor._diagonal[self.zdof]] += self.kappa * h * h * terms.b2
        floor.solver.factorize(C)
        floor._factored = True
        self.fresh = True

    def chord_steps(self, terms: _Terms, last: float) -> tuple[_Terms, float]:
        """Chord steps from the current Δv while they contract; ``last``: the size of the
        step before, m. Returns the terms at the new Δv and the last step's size, m."""
        # Chord steps: near the solution the Hessian barely changes, so the factorization
        # already made (this step's last, or the last step's: the contact terms a step
        # apart, and A's change over one step) may finish the step with back-substitutions
        # alone. A chord step is taken only while it stays below ``chord_tol`` and at most
        # half the step before it (Newton's or a chord's): a contraction, so they converge
        # to the step's solution (E's round-off hides their descent at these sizes); the
        # first that does not falls back to a new factorization. After a typical first
        # Newton step (a few µm) this replaces Newton's second and confirming
        # factorizations.
        h = self.h
        for _ in range(self.floor.max_chord):
            delta, p = self.newton_step(terms.rhs)
            size = h * np.abs(delta).max()
            if not size <= 0.5 * last:
                break
            trial = self.dv + delta
            if (self.d0 + h * trial[self.zdof] <= 0.1 * terms.d).any():  # nearing the floor
                break
            self.dv, self.pressures, last = trial, p, size
            if size <= self.floor.xtol:
                break
            terms = self.gradient_terms()
        return terms, last

    def step_length(self, d: np.ndarray, delta: np.ndarray) -> float:
        """The fraction α ≤ 1 of the Newton step δ (3N,) m/s to take from the current Δv,
        with ``d`` (C,) m the gaps there."""
        h, zdof, G, dv, errors = self.h, self.zdof, self.G, self.dv, self.errors
        # Stay above the floor: at most 90 % of the way to it in one step.
        down = delta[zdof] < 0
        alpha = min(1.0, 0.9 * float(np.min(d[down] / (-h * delta[zdof][down]), initial=np.inf)))
        # On the rows to round-off: scaled by the constraint's own terms too, since
        # with every cavity held at rest the errors are ~0 and h·G·dv's round-off
        # alone failed the test, skipping the line search (full Newton steps on the
        # smoothed friction then cycled on a sliding body).
        on_rows = not self.k or np.abs(h * (G @ dv) - errors).max() <= 1e-9 * max(
            np.abs(errors).max(), h * float((np.abs(G) @ np.abs(dv)).max()), 1e-15
        )
        if on_rows:  # δ stays on the cavity rows and descends E: backtrack on E
            e0 = self.energy(dv)
            slack = 1e-12 * abs(e0)
            while alpha > 1e-6 and self.energy(dv + alpha * delta) > e0 + slack:
                alpha *= 0.5
        return alpha

    def newton_iteration(self, terms: _Terms) -> tuple[float, float]:
        """One damped Newton iteration from the current Δv (one factorization), which it
        moves; returns the full step's size, m, and the fraction α of it taken."""
        floor = self.floor
        self.iterations += 1
        if self.iterations > floor.max_iter:
            raise ContactNotConverged(
                f"floor contact: Newton not converged after {floor.max_iter} factorizations "
                f"({len(self.c)} candidates); raise max_iter"
            )
        self.factorize(terms)
        delta, self.pressures = self.newton_step(terms.rhs)
        if not np.isfinite(delta).all():
            raise ContactNotConverged("floor contact: non-finite velocities")
        alpha = self.step_length(terms.d, delta)
        size = self.h * np.abs(delta).max()
        if size <= floor.xtol:  # converged, whatever round-off lets E do
            self.dv = self.dv + delta
        else:
            self.dv = self.dv + alpha * delta
        return size, alpha

    def newton(self) -> None:
        """Newton's method with chord steps from the current Δv, under the current bounds,
        until a step moves no DOF by more than ``xtol`` over h."""
        floor = self.floor
        chord = floor._factored and floor.max_chord > 0
        self.fresh = True
        last = 2.0 * floor.chord_tol  # the size of "the step before": the first may be chord_tol
        while True:
            terms = self.gradient_terms()
            if chord:
                terms, last = self.chord_steps(terms, last)
                if last <= floor.xtol:
                    return
            size, alpha = self.newton_iteration(terms)
            if size <= floor.xtol:
                return
            chord = alpha == 1.0 and size <= floor.chord_tol and floor.max_chord > 0
            last = size

    def solve_lagged(self) -> None:
        """:meth:`newton` under the lagged friction bounds, again while those of the nodes
        that just touched move (``lag_rounds``, ``lag_tol``)."""
        # A node without a lagged normal impulse (it just touched) has no friction bound
        # yet: its bound is iterated on this step's own normal impulse instead, until it
        # holds within ``lag_tol`` (a block set on an incline from rest otherwise slides
        # freely for a step, and over-slides near the threshold).
        floor = self.floor
        touched = floor._normal[self.c] == 0.0
        for lag_round in range(floor.lag_rounds + 1):
            self.newton()
            if not touched.any():
                break
            new = floor.mu * self.normal_impulses()[touched]
            change = np.abs(new - self.bound[touched]).max()
            if lag_round == floor.lag_rounds or change <= floor.lag_tol * max(new.max(), 1e-300):
                break
            self.bound[touched] = new

    def result(self) -> FloorSolve:
        """The solve at the current Δv."""
        lam_n = self.normal_impulses()
        _, friction, _ = _dissipation(self.vt0 + self.dv[self.tdof], self.bound, self.eps_v)
        impulses = np.column_stack([friction, lam_n])
        normals = np.zeros(self.floor.n_nodes)
        normals[self.c] = lam_n
        Y = self.Y
        if Y is None:  # no cavities: newton_step makes Y on every solve with them
            Y = np.zeros((3 * self.floor.n_nodes, 0))
        return FloorSolve(
            self.dv.reshape(-1, 3), impulses, lam_n > 0, self.pressures, self.iterations, normals, Y
        )
