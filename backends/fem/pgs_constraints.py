"""Constraints of one step in constraint space, and their projected Gauss–Seidel solve.

Every constraint is linearized at the *free* end-of-step state (the state the step reaches
with no constraint impulse). A row j has a free value q_j (m) and Jacobians on the FEM's
DOFs and on the rigid bodies' (v, ω); impulses λ change the rows' end-of-step values to

    δ = q + W λ,    W = h (G_fem A⁻¹ G_femᵀ + G_rig M⁻¹ G_rigᵀ)   (m per N·s),

with A the step's implicit-Euler matrix and M the rigid bodies' mass matrices. The problem
solved is the exact one, with no penalty stiffness:

- unilateral rows (cables, pull-only; contact normals): δ ≥ 0, λ ≥ 0, λ·δ = 0;
- friction (the two tangent rows of a contact): sticking δ_t = 0 while ‖λ_t‖ < μ λ_n,
  otherwise sliding with ‖λ_t‖ = μ λ_n opposing the slip (Coulomb's cone, not a pyramid).

Projected Gauss–Seidel sweeps the blocks (a unilateral row, or a contact's normal then its
tangent pair) until the largest violation of these conditions, measured in metres of row
value, is below ``tol`` — the method and its tolerance the issue asks to state. Impulses
are warm-started from the previous step's by contact identity. Contact sets here are
small (tens of rows), so W is dense.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from softproxy_bench.design import Floor
from softproxy_bench.vectors import cross

from .integrator import StepSystem
from .rigid import RigidBody, quat_to_matrix

# A rigid body's free motion: (velocity, angular velocity, position, quaternion).
Motion = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]

__all__ = [
    "ConstraintSet",
    "ConstraintSolution",
    "PGSResult",
    "add_body_floor_contacts",
    "add_floor_contacts",
    "add_node_body_contacts",
    "by_tag",
    "compliance",
    "solve_constraints",
    "solve_pgs",
]


@dataclass
class ConstraintSet:
    """Rows being gathered for one step.

    Rows are appended block by block: ``add_unilateral`` (one row) or ``add_contact``
    (normal, tangent 1, tangent 2). FEM Jacobian entries are (row, dof, value) triplets on
    the flattened (3N,) DOF vector; rigid entries are dense rows on the (6·B,) rigid DOFs.
    """

    n_fem_dofs: int
    n_rigid_dofs: int
    free_values: list[float] = field(default_factory=list)
    blocks: list[tuple[int, int, float]] = field(default_factory=list)  # (start, size, μ)
    tags: list[object] = field(default_factory=list)
    _rows: list[int] = field(default_factory=list)
    _cols: list[int] = field(default_factory=list)
    _vals: list[float] = field(default_factory=list)
    _rigid: dict[int, np.ndarray] = field(default_factory=dict)
    _fem_jacobian: sp.csr_array | None = None

    @property
    def n_rows(self) -> int:
        return len(self.free_values)

    def _row(
        self, q: float, fem: tuple[np.ndarray, np.ndarray] | None, rigid: np.ndarray | None
    ) -> None:
        row = self.n_rows
        self.free_values.append(float(q))
        if fem is not None:
            dofs, values = fem
            self._rows.extend([row] * len(dofs))
            self._cols.extend(np.asarray(dofs).tolist())
            self._vals.extend(np.asarray(values, dtype=float).tolist())
        if rigid is not None:
            self._rigid[row] = np.asarray(rigid, dtype=float)

    def add_unilateral(
        self,
        q: float,
        fem: tuple[np.ndarray, np.ndarray] | None = None,
        rigid: np.ndarray | None = None,
        tag: object = None,
    ) -> None:
        """A row that must end ≥ 0 with a non-negative impulse (a cable, say)."""
        self.blocks.append((self.n_rows, 1, 0.0))
        self.tags.append(tag)
        self._row(q, fem, rigid)

    def add_contact(
        self,
        q: np.ndarray,
        fem: list[tuple[np.ndarray, np.ndarray]] | None,
        rigid: list[np.ndarray] | None,
        mu: float,
        tag: object = None,
    ) -> None:
        """A frictional contact: rows (normal gap, tangent slip 1, tangent slip 2)."""
        self.blocks.append((self.n_rows, 3, float(mu)))
        self.tags.append(tag)
        for k in range(3):
            self._row(q[k], None if fem is None else fem[k], None if rigid is None else rigid[k])

    def fem_jacobian(self) -> sp.csr_array:
        """(m, 3N) Jacobian on the FEM DOFs (built once, when the rows are complete)."""
        if self._fem_jacobian is None or self._fem_jacobian.shape[0] != self.n_rows:
            self._fem_jacobian = sp.csr_array(
                (self._vals, (self._rows, self._cols)), shape=(self.n_rows, self.n_fem_dofs)
            )
        return self._fem_jacobian

    def rigid_jacobian(self) -> np.ndarray:
        """(m, 6·B) Jacobian on the rigid bodies' (v, ω)."""
        jacobian = np.zeros((self.n_rows, self.n_rigid_dofs))
        for row, values in self._rigid.items():
            jacobian[row] = values
        return jacobian


@dataclass(frozen=True)
class PGSResult:
    """Impulses λ (m,) N·s, final row values δ (m,) m, sweeps used, final residual (m)."""

    impulses: np.ndarray
    values: np.ndarray
    sweeps: int
    change: float


class _Problem:
    """δ = q + W λ with its blocks, and the per-block steps of the sweeps."""

    def __init__(self, W: np.ndarray, q: np.ndarray, blocks: list[tuple[int, int, float]]):
        self.W, self.q, self.blocks = W, q, blocks
        self.diag = np.maximum(np.diag(W), 1e-300)
        self.normals = np.array([start for start, _, _ in blocks], dtype=int)
        self.contacts = np.array([start for start, size, _ in blocks if size == 3], dtype=int)
        self.mu = np.array([mu for _, size, mu in blocks if size == 3])
        # The tangent pair takes a scalar step 1/w, w the larger eigenvalue of its 2×2
        # block: the fixed points of λ_t = proj_disc(λ_t − δ_t / w) are exactly Coulomb's
        # law (δ_t = 0 inside the disc, δ_t against λ_t on its rim). A matrix step
        # W_tt⁻¹ δ_t and a Euclidean projection would converge to the wrong point.
        pairs = self.contacts[:, None] + np.array([1, 2])
        self.pairs = pairs
        self.w = np.array([np.linalg.eigvalsh(W[np.ix_(p, p)])[-1] for p in pairs])
        self.w = np.maximum(self.w, 1e-300)
        self.step = dict(zip(self.contacts.tolist(), (1.0 / self.w).tolist(), strict=True))

    def residual(self, lam: np.ndarray, delta: np.ndarray) -> float:
        """Largest violation of the conditions, m (0 at an exact solution)."""
        n = self.normals
        worst = float(np.max(np.abs(np.minimum(lam[n] * self.diag[n], delta[n]))))
        if self.contacts.size:
            lt = lam[self.pairs]
            trial = lt - delta[self.pairs] / self.w[:, None]
            norm = np.hypot(trial[:, 0], trial[:, 1])
            limit = self.mu * lam[self.contacts]
            scale = np.where(norm > limit, limit / np.maximum(norm, 1e-300), 1.0)
            off = np.abs(lt - trial * scale[:, None]) * self.w[:, None]
            worst = max(worst, float(np.max(off)))
        return worst

    def sweep(self, lam: np.ndarray, delta: np.ndarray) -> None:
        """One projected Gauss–Seidel sweep, in place (δ kept equal to q + W λ)."""
        W, diag = self.W, self.diag
        for start, size, mu in self.blocks:
            old_n = lam[start]
            new_n = max(0.0, old_n - delta[start] / diag[start])
            if new_n != old_n:
                lam[start] = new_n
                delta += W[:, start] * (new_n - old_n)
            if size == 1:
                continue
            t = slice(start + 1, start + 3)
            old_t = lam[t].copy()
            new_t = old_t - self.step[start] * delta[t]
            limit = mu * lam[start]
            norm = np.hypot(new_t[0], new_t[1])
            if norm > limit:
                new_t *= limit / norm
            step_t = new_t - old_t
            if step_t[0] != 0.0 or step_t[1] != 0.0:
                lam[t] = new_t
                delta += W[:, t] @ step_t

    def polish(self, lam: np.ndarray) -> np.ndarray | None:
        """The exact solution on the active set PGS has found, or None if it has none.

        Active normals and sticking tangents must end at δ = 0; a sliding tangent keeps
        the direction d PGS gave it, λ_t = μ λ_n d; inactive rows keep λ = 0. That is one
        linear least-squares solve (normal loads may be statically indeterminate). It is
        kept only if it is admissible and lowers the residual; a fixed-point update of
        the slip directions from it was tried and is unstable.
        """
        m = len(self.q)
        columns: list[np.ndarray] = []  # λ = E z
        equations: list[int] = []
        for start, size, mu in self.blocks:
            if lam[start] <= 0.0:
                continue
            column = np.zeros(m)
            column[start] = 1.0
            equations.append(start)
            if size == 3:
                lt = lam[start + 1 : start + 3]
                norm = np.hypot(*lt)
                if norm >= mu * lam[start] * (1 - 1e-9) and norm > 0:
                    column[start + 1 : start + 3] = mu * lt / norm
                else:
                    for k in (1, 2):
                        tangent = np.zeros(m)
                        tangent[start + k] = 1.0
                        columns.append(tangent)
                        equations.append(start + k)
            columns.append(column)
        if not columns:
            return None
        E = np.column_stack(columns)
        rows = np.array(equations)
        return E @ np.linalg.lstsq((self.W @ E)[rows], -self.q[rows], rcond=None)[0]

    def admissible(self, lam: np.ndarray) -> bool:
        n = lam[self.normals]
        if np.any(n < 0):
            return False
        if self.contacts.size:
            norm = np.hypot(lam[self.pairs][:, 0], lam[self.pairs][:, 1])
            if np.any(norm > self.mu * lam[self.contacts] * (1 + 1e-9) + 1e-300):
                return False
        return True


def solve_pgs(
    W: np.ndarray,
    q: np.ndarray,
    blocks: list[tuple[int, int, float]],
    tol: float = 1e-6,
    max_sweeps: int = 200,
    initial: np.ndarray | None = None,
    polish_every: int = 10,
) -> PGSResult:
    """Projected Gauss–Seidel on δ = q + W λ for unilateral rows and Coulomb contacts.

    Every ``polish_every`` sweeps the active set found so far is solved exactly
    (:meth:`_Problem.polish`) and kept if it satisfies every condition within ``tol``:
    Gauss–Seidel alone crawls on statically indeterminate contact loads (a body resting
    on many nodes), the polish finishes in one linear solve.

    Args:
        W: (m, m) symmetric positive semi-definite compliance, m/(N·s).
        q: (m,) free row values, m.
        blocks: (start, size, μ) per block; size 1 is unilateral, 3 a contact.
        tol: stop when the largest violation of the conditions is below this, m: for a
            unilateral row |min(λ W_jj, δ)|, for a tangent pair the distance (scaled by
            its step) of λ_t from its Coulomb projection.
        max_sweeps: upper bound on sweeps.
        initial: warm-start impulses.
        polish_every: sweeps between active-set polishes.
    """
    lam = np.zeros(len(q)) if initial is None else np.array(initial, dtype=float)
    delta = q + W @ lam
    if len(q) == 0:
        return PGSResult(lam, delta, 0, 0.0)
    problem = _Problem(W, q, blocks)
    residual = problem.residual(lam, delta)
    sweeps = 0
    while sweeps < max_sweeps and residual > tol:
        problem.sweep(lam, delta)
        sweeps += 1
        residual = problem.residual(lam, delta)
        if residual > tol and sweeps % polish_every == 0:
            polished = problem.polish(lam)
            if polished is not None and problem.admissible(polished):
                polished_delta = q + W @ polished
                polished_residual = problem.residual(polished, polished_delta)
                if polished_residual < residual:
                    lam, delta, residual = polished, polished_delta, polished_residual
    return PGSResult(lam, delta, sweeps, float(residual))


def _tangents(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    t1 = cross(normal, helper)
    t1 /= np.linalg.norm(t1)
    return t1, cross(normal, t1)


def _node_rows(node: int, directions) -> list[tuple[np.ndarray, np.ndarray]]:
    dofs = 3 * node + np.arange(3)
    return [(dofs, d) for d in directions]


def _body_rows(n_rigid: int, b: int, arm: np.ndarray, directions, sign: float) -> list[np.ndarray]:
    rows = []
    for d in directions:
        row = np.zeros(n_rigid)
        row[6 * b : 6 * b + 3] = sign * d
        row[6 * b + 3 : 6 * b + 6] = sign * cross(arm, d)
        rows.append(row)
    return rows


def add_floor_contacts(
    rows: ConstraintSet,
    floor: Floor,
    nodes: np.ndarray,
    x_free: np.ndarray,
    v_free: np.ndarray,
    h: float,
    mu: float,
    margin: float,
) -> None:
    """Frictional contacts of FEM ``nodes`` within ``margin`` (m) of the floor plane."""
    normal = np.asarray(floor.normal, dtype=float)
    t1, t2 = _tangents(normal)
    gaps = (x_free[nodes] - floor.point) @ normal
    near = gaps < margin
    for node, gap in zip(nodes[near], gaps[near], strict=True):
        q = [gap, h * t1 @ v_free[node], h * t2 @ v_free[node]]
        rows.add_contact(q, _node_rows(node, (normal, t1, t2)), None, mu, tag=("floor", int(node)))


def add_body_floor_contacts(
    rows: ConstraintSet,
    floor: Floor,
    b: int,
    body: RigidBody,
    motion: Motion,
    h: float,
    margin: float,
) -> None:
    """Frictional contacts of rigid body ``b``'s box corners with the floor."""
    v, w, centre, quat = motion
    normal = np.asarray(floor.normal, dtype=float)
    t1, t2 = _tangents(normal)
    arms = body.local_corners @ quat_to_matrix(quat).T
    gaps = (centre + arms - floor.point) @ normal
    near = gaps < margin
    for corner in np.flatnonzero(near):
        arm = arms[corner]
        point_v = v + cross(w, arm)
        q = [gaps[corner], h * t1 @ point_v, h * t2 @ point_v]
        rigid = _body_rows(rows.n_rigid_dofs, b, arm, (normal, t1, t2), 1.0)
        rows.add_contact(q, None, rigid, body.box.friction, tag=("object-floor", b, int(corner)))


def add_node_body_contacts(
    rows: ConstraintSet,
    b: int,
    body: RigidBody,
    motion: Motion,
    nodes: np.ndarray,
    x_free: np.ndarray,
    v_free: np.ndarray,
    h: float,
    mu: float,
    margin: float,
) -> None:
    """Frictional contacts of FEM ``nodes`` with rigid box ``b``'s faces.

    A node inside the box (or within ``margin`` of it) is pushed out through the face it
    is least deep behind.
    """
    v, w, centre, quat = motion
    rotation = quat_to_matrix(quat)
    local = (x_free[nodes] - centre) @ rotation
    excess = np.abs(local) - body.half
    near = np.all(excess < margin, axis=1)
    for node, loc, exc in zip(nodes[near], local[near], excess[near], strict=True):
        axis = int(np.argmax(exc))
        sign = 1.0 if loc[axis] >= 0 else -1.0
        normal = sign * rotation[:, axis]
        surface = loc.copy()
        surface[axis] = sign * body.half[axis]
        arm = rotation @ surface
        t1, t2 = _tangents(normal)
        slip = v_free[node] - (v + cross(w, arm))
        q = [exc[axis], h * t1 @ slip, h * t2 @ slip]
        rigid = _body_rows(rows.n_rigid_dofs, b, arm, (normal, t1, t2), -1.0)
        rows.add_contact(
            q, _node_rows(node, (normal, t1, t2)), rigid, mu, tag=("object", b, int(node))
        )


class ConstraintSolution(NamedTuple):
    """What :func:`solve_constraints` found.

    Attributes:
        fem_impulses: (N, 3) generalized impulses on the FEM nodes, N·s.
        rigid_impulses: (6·B,) impulses on the rigid bodies' (v, ω), N·s and N·m·s.
        result: the PGS result, None when there were no rows.
        compliance: (m, m) W, m/(N·s), None when there were no rows.
        velocity_change: (N, 3) A⁻¹ of ``fem_impulses``, m/s (zero on fixed nodes).
    """

    fem_impulses: np.ndarray
    rigid_impulses: np.ndarray
    result: PGSResult | None
    compliance: np.ndarray | None
    velocity_change: np.ndarray


def compliance(
    system: StepSystem, rows: ConstraintSet, bodies: list[RigidBody], motions: list[Motion]
) -> tuple[np.ndarray, np.ndarray]:
    """W = h (G A⁻¹ Gᵀ + G_r M⁻¹ G_rᵀ), (m, m) m/(N·s), with the step's factorization,
    and Y = A⁻¹ Gᵀ (n_free, m) on the free DOFs."""
    h = system.dt
    G = rows.fem_jacobian()
    G_r = rows.rigid_jacobian()
    W = np.zeros((rows.n_rows, rows.n_rows))
    Y = np.zeros((len(system.free_dofs), rows.n_rows))
    if G.nnz:
        Y = system.response(G)
        W += h * system.compliance(G, Y)
    if bodies:
        inverse = np.zeros((rows.n_rigid_dofs, rows.n_rigid_dofs))
        for b, (body, motion) in enumerate(zip(bodies, motions, strict=True)):
            inverse[6 * b : 6 * b + 6, 6 * b : 6 * b + 6] = body.inverse_mass(motion[3])
        W += h * G_r @ inverse @ G_r.T
    return W, Y


def by_tag(rows: ConstraintSet, impulses: dict | None) -> np.ndarray:
    """(m,) the impulses of ``rows`` from a dict by block tag, zero for blocks it lacks."""
    out = np.zeros(rows.n_rows)
    for (start, size, _), tag in zip(rows.blocks, rows.tags, strict=True):
        if impulses and tag in impulses:
            out[start : start + size] = impulses[tag]
    return out


def solve_constraints(
    system: StepSystem,
    rows: ConstraintSet,
    bodies: list[RigidBody],
    motions: list[Motion],
    tol: float,
    warm_start: dict | None = None,
    applied: dict | None = None,
) -> ConstraintSolution:
    """Solve the rows by PGS.

    Args:
        warm_start: impulses by block tag to start from; replaced in place by the solution.
            A persistent contact or cable starts from its last impulse, which makes steady
            contact converge in a few sweeps.
        applied: impulses by block tag already contained in the state the rows were
            linearized at (a second pass). The solve is then for the totals,
            δ = q + W (λ − λ_applied), and the impulses returned are the increments.
    """
    n_nodes = rows.n_fem_dofs // 3
    if not rows.n_rows:
        zero = np.zeros((n_nodes, 3))
        return ConstraintSolution(zero, np.zeros(rows.n_rigid_dofs), None, None, zero.copy())
    W, Y = compliance(system, rows, bodies, motions)
    previous = by_tag(rows, applied)
    q = np.asarray(rows.free_values) - W @ previous
    initial = by_tag(rows, warm_start) if applied is None else previous
    result = solve_pgs(W, q, rows.blocks, tol=tol, initial=initial)
    if warm_start is not None:
        warm_start.clear()
        for (start, size, _), tag in zip(rows.blocks, rows.tags, strict=True):
            warm_start[tag] = result.impulses[start : start + size].copy()
    increment = result.impulses - previous
    fem = (rows.fem_jacobian().T @ increment).reshape(-1, 3)
    velocity_change = np.zeros(rows.n_fem_dofs)
    velocity_change[system.free_dofs] = Y @ increment
    return ConstraintSolution(
        fem,
        rows.rigid_jacobian().T @ increment,
        result,
        W,
        velocity_change.reshape(-1, 3),
    )
