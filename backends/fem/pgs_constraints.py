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
value, is below ``tol`` (m). Impulses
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
    "Surface",
    "add_body_floor_contacts",
    "add_box_surface_contacts",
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


# An edge–edge contact needs the two edges at least this far from parallel (sine of their
# angle): the normal is their cross product, whose direction errs by an edge's own error
# over this sine; a box edge lying along a surface edge also crosses the surface's other
# edges, which are not parallel to it.
_MIN_EDGE_SINE = 0.1
# An edge–edge normal must lie in both edges' cones of outward normals (between the
# normals of the two faces that meet there); each cone is widened by this angle, rad: a
# flat surface edge's cone is a single direction, which deformation tilts by a little.
_CONE_SLACK = np.radians(10.0)


@dataclass(frozen=True)
class Surface:
    """A FEM body's closed boundary, precomputed once for its contacts with boxes.

    Attributes:
        nodes: (S,) mesh indices of the boundary nodes.
        triangles: (F, 3) boundary triangles, counter-clockwise seen from outside, as
            indices into ``nodes``.
        edges: (E, 2) the triangles' edges, each once, as indices into ``nodes``.
        edge_faces: (E, 2) the two triangles that share each edge.
    """

    nodes: np.ndarray
    triangles: np.ndarray
    edges: np.ndarray
    edge_faces: np.ndarray

    @classmethod
    def of(cls, faces: np.ndarray) -> Surface:
        """From outward (F, 3) faces on mesh node indices (``TetMesh.boundary_faces``).

        Raises:
            ValueError: an edge is not shared by exactly two faces (an open surface).
        """
        nodes, inverse = np.unique(faces, return_inverse=True)
        triangles = inverse.reshape(-1, 3)
        sides = np.sort(triangles[:, [[0, 1], [1, 2], [2, 0]]].reshape(-1, 2), axis=1)
        edges, index, counts = np.unique(sides, axis=0, return_inverse=True, return_counts=True)
        if np.any(counts != 2):
            raise ValueError(f"{np.sum(counts != 2)} surface edge(s) not shared by two faces")
        # Sorting the sides by edge puts each edge's two sides next to each other.
        edge_faces = (np.argsort(index.reshape(-1), kind="stable") // 3).reshape(-1, 2)
        return cls(nodes, triangles, edges, edge_faces)


def _box_edges(local_corners: np.ndarray) -> np.ndarray:
    """(12, 2) corner index pairs of a box's edges (corners differing on one axis)."""
    differs = np.sum(local_corners[:, None] != local_corners[None], axis=2) == 1
    return np.argwhere(np.triu(differs))


def _unit(vectors: np.ndarray) -> np.ndarray:
    return vectors / np.maximum(np.linalg.norm(vectors, axis=-1, keepdims=True), 1e-300)


def _in_cone(direction: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Whether unit ``direction`` (..., 3) lies within ``_CONE_SLACK`` of the cone between
    two unit normals ``normals`` (..., 2, 3), all normal to the edge they meet at."""
    mean = _unit(normals.sum(axis=-2))
    half = np.arccos(np.clip(np.sum(normals[..., 0, :] * mean, axis=-1), -1.0, 1.0))
    angle = np.arccos(np.clip(np.sum(direction * mean, axis=-1), -1.0, 1.0))
    return angle <= half + _CONE_SLACK


def _outcodes(local: np.ndarray, half: np.ndarray, margin: float) -> np.ndarray:
    """(S,) bit k of node s set where it lies beyond side k (−x, −y, −z, +x, +y, +z) of
    the box inflated by ``margin`` (m); ``local`` (S, 3) the nodes in the box's frame, m."""
    beyond = np.concatenate([local < -half - margin, local > half + margin], axis=1)
    return np.packbits(beyond, axis=1, bitorder="little")[:, 0]


def _near_box(codes: np.ndarray, simplices: np.ndarray) -> np.ndarray:
    """Indices of the simplices (K, n) on nodes with ``codes`` whose bounding box meets the
    inflated box: those not wholly beyond one of its sides."""
    return np.flatnonzero(np.bitwise_and.reduce(codes[simplices], axis=1) == 0)


def _segment_distance(points: np.ndarray, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """Distances, m, of points (P, 1, 3) from segments (K, 3) → (P, K)."""
    along = end - start
    t = np.sum((points - start) * along, axis=-1) / np.maximum(np.sum(along * along, -1), 1e-300)
    closest = start + np.clip(t, 0.0, 1.0)[..., None] * along
    return np.linalg.norm(points - closest, axis=-1)


def _triangle_normals(corners: np.ndarray) -> np.ndarray:
    """Unit outward normals (..., 3) of triangles (..., 3, 3) wound counter-clockwise."""
    a, b, c = corners[..., 0, :], corners[..., 1, :], corners[..., 2, :]
    return _unit(cross(b - a, c - a))


def _project_on_triangles(
    points: np.ndarray, corners: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Points (P, 3) against triangles (K, 3, 3), m.

    Returns:
        (P, K) heights above the triangles' planes along their outward normals, m; (P, K, 3)
        barycentric weights of the points' projections on the planes; (P, K) distances
        from the triangles, m; (K, 3) the unit outward normals.
    """
    a, b, c = corners[:, 0], corners[:, 1], corners[:, 2]
    normal = _triangle_normals(corners)
    offset = points[:, None] - a  # (P, K, 3)
    height = np.sum(offset * normal, axis=-1)
    e1, e2 = b - a, c - a
    d11, d12, d22 = np.sum(e1 * e1, -1), np.sum(e1 * e2, -1), np.sum(e2 * e2, -1)
    p1, p2 = np.sum(offset * e1, -1), np.sum(offset * e2, -1)
    det = np.maximum(d11 * d22 - d12 * d12, 1e-300)
    wb, wc = (d22 * p1 - d12 * p2) / det, (d11 * p2 - d12 * p1) / det
    weights = np.stack([1.0 - wb - wc, wb, wc], axis=-1)
    sides = np.stack(
        [_segment_distance(points[:, None], s, e) for s, e in ((a, b), (b, c), (c, a))]
    )
    inside = np.all(weights >= 0.0, axis=-1)
    distance = np.where(inside, np.abs(height), sides.min(axis=0))
    return height, weights, distance, normal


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


class _SurfaceContact(NamedTuple):
    """A box point against a point interpolated on the surface, with ``weights`` (k,) on
    the surface's nodes ``nodes`` (k,); ``normal`` points from the surface toward the box
    and ``gap`` is along it, m (≥ 0 separated)."""

    point: np.ndarray
    normal: np.ndarray
    gap: float
    nodes: np.ndarray
    weights: np.ndarray
    tag: tuple


def _corner_triangle_contacts(
    b: int,
    body: RigidBody,
    corners: np.ndarray,
    local: np.ndarray,
    x: np.ndarray,
    surface: Surface,
    candidates: np.ndarray,
    margin: float,
) -> list[_SurfaceContact]:
    """Box corners within ``margin`` (m) of the surface or inside the body, each against
    its nearest candidate triangle, where its projection falls on that triangle.

    Args:
        corners: (8, 3) the box's corners, m.
        local: (S, 3) the surface nodes in the box's frame, m: a corner outside the
            candidates' bounding box there is far from the surface, and skipped.
        x: (S, 3) the surface nodes, m.
        candidates: indices of the triangles near the box.
    """
    triangles = surface.triangles[candidates]
    nodes = local[triangles].reshape(-1, 3)
    low, high = nodes.min(axis=0) - margin, nodes.max(axis=0) + margin
    near = np.flatnonzero(np.all((body.local_corners > low) & (body.local_corners < high), 1))
    if not near.size:
        return []
    vertices = x[triangles]
    height, weights, distance, normal = _project_on_triangles(corners[near], vertices)
    longest = np.linalg.norm(vertices - np.roll(vertices, 1, axis=1), axis=-1).max(axis=1)
    nearest = np.argmin(distance, axis=1)
    contacts = []
    for i, (corner, k) in enumerate(zip(near, nearest, strict=True)):
        # A corner whose nearest point is on a triangle's rim faces a surface edge or
        # node: the edge–edge and node–face rows see it. One deeper than the triangle
        # is wide has not entered through it: the triangle's plane says nothing there.
        on_triangle = np.all(weights[i, k] >= 0.0)
        if on_triangle and -longest[k] < height[i, k] < margin:
            tag = ("object-corner", b, int(corner), int(candidates[k]))
            contact = _SurfaceContact(
                corners[corner], normal[k], height[i, k], triangles[k], weights[i, k], tag
            )
            contacts.append(contact)
    return contacts


def _box_face_normals(local_corners: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """(12, 2, 3) outward normals, box frame, of the two faces meeting at each box edge."""
    start, end = local_corners[edges[:, 0]], local_corners[edges[:, 1]]
    axes = np.eye(3)[None] * np.sign(start)[:, None, :]  # (12, 3, 3): ±e_k on row k
    return axes[start == end].reshape(len(edges), 2, 3)


def _edge_edge_contacts(
    b: int,
    body: RigidBody,
    corners: np.ndarray,
    rotation: np.ndarray,
    x: np.ndarray,
    surface: Surface,
    candidates: np.ndarray,
    margin: float,
) -> list[_SurfaceContact]:
    """Box edges against candidate surface edges: the closest points of the two segments,
    interior to both and less than ``margin`` (m) apart or crossed by less than the
    surface edge's length, with the normal (the edges' cross product) in both edges'
    cones of outward normals.

    Args:
        corners: (8, 3) the box's corners, m.
        rotation: (3, 3) the box's orientation.
        x: (S, 3) the surface nodes, m.
        candidates: indices of the surface edges near the box.
    """
    box_edges = _box_edges(body.local_corners)
    edges = surface.edges[candidates]
    p0, q0 = corners[box_edges[:, 0]], x[edges[:, 0]]
    d, e = corners[box_edges[:, 1]] - p0, x[edges[:, 1]] - q0
    dd, ee, de = np.sum(d * d, 1)[:, None], np.sum(e * e, 1)[None], d @ e.T
    dr = np.sum(d * p0, 1)[:, None] - d @ q0.T  # d · (p0 − q0), (12, K)
    er = p0 @ e.T - np.sum(e * q0, 1)[None]
    sq = dd * ee - de * de  # |d × e|²
    # The closest points of the two lines, p0 + s d and q0 + t e.
    s = (de * er - dr * ee) / np.maximum(sq, 1e-300)
    t = (dd * er - de * dr) / np.maximum(sq, 1e-300)
    interior = (sq > _MIN_EDGE_SINE**2 * dd * ee) & (s > 0) & (s < 1) & (t > 0) & (t < 1)
    i, k = np.nonzero(interior)
    if not i.size:
        return []
    s, t = s[i, k], t[i, k]
    box_normals = _box_face_normals(body.local_corners, box_edges[i]) @ rotation.T
    normal = _unit(cross(d[i], e[k]))
    # From the surface toward the box: against the box's outward normals at its edge.
    normal *= -np.sign(np.sum(normal * box_normals.sum(axis=1), 1))[:, None]
    p_box = p0[i] + s[:, None] * d[i]
    gap = np.sum(normal * (p_box - q0[k] - t[:, None] * e[k]), axis=1)
    faces = x[surface.triangles[surface.edge_faces[candidates[k]]]]  # (n, 2, 3, 3)
    # Crossed deeper than the surface edge is long, the pair is no longer local: the
    # cones describe the two bodies only near their edges.
    valid = (
        (gap < margin)
        & (gap > -np.sqrt(ee[0, k]))
        & _in_cone(-normal, box_normals)
        & _in_cone(normal, _triangle_normals(faces))
    )
    contacts = []
    for j in np.flatnonzero(valid):
        tag = ("object-edge", b, int(i[j]), int(candidates[k[j]]))
        weights = np.array([1.0 - t[j], t[j]])
        contact = _SurfaceContact(p_box[j], normal[j], gap[j], edges[k[j]], weights, tag)
        contacts.append(contact)
    return contacts


def _add_surface_contact(
    rows: ConstraintSet,
    b: int,
    motion: Motion,
    nodes: np.ndarray,
    v_free: np.ndarray,
    contact: _SurfaceContact,
    h: float,
    mu: float,
) -> None:
    """One contact block of box ``b`` with the surface: the FEM side interpolates the
    contact's mesh ``nodes`` (k,) with its weights."""
    v, w, centre, _ = motion
    arm = contact.point - centre
    directions = (contact.normal, *_tangents(contact.normal))
    slip = v + cross(w, arm) - contact.weights @ v_free[nodes]
    q = [contact.gap, h * directions[1] @ slip, h * directions[2] @ slip]
    dofs = (3 * nodes[:, None] + np.arange(3)).ravel()
    fem = [(dofs, -np.outer(contact.weights, d).ravel()) for d in directions]
    rigid = _body_rows(rows.n_rigid_dofs, b, arm, directions, 1.0)
    rows.add_contact(q, fem, rigid, mu, tag=contact.tag)


def add_box_surface_contacts(
    rows: ConstraintSet,
    b: int,
    body: RigidBody,
    motion: Motion,
    surface: Surface,
    x_free: np.ndarray,
    v_free: np.ndarray,
    h: float,
    mu: float,
    margin: float,
) -> None:
    """Frictional contacts of rigid box ``b``'s corners with the FEM surface's triangles and
    of its edges with the surface's edges, within ``margin`` (m) or penetrating.

    They complement :func:`add_node_body_contacts` (surface nodes against the box's
    faces), between whose nodes a box corner or edge would otherwise sink. A corner meets
    its nearest triangle along the triangle's normal; an edge crossing a surface edge
    meets it along their cross product. The FEM side of a row interpolates the triangle's
    (the edge's) nodes at the contact point. Where a node row sees the same touch (a
    corner on a node), the two rows share its load: redundant rows leave W singular,
    which PGS and its polish handle. Only the surface triangles and edges whose bounding
    boxes, in the box's frame, come within ``margin`` of the box are examined.

    Args:
        x_free, v_free: (N, 3) the FEM's free end-of-step positions (m), velocities (m/s).
        h: step, s.
        mu: Coulomb coefficient between the FEM and the box.
    """
    _, _, centre, quat = motion
    rotation = quat_to_matrix(quat)
    x = x_free[surface.nodes]
    local = (x - centre) @ rotation
    corners = centre + body.local_corners @ rotation.T
    codes = _outcodes(local, body.half, margin)
    if np.bitwise_and.reduce(codes):  # the whole surface beyond one side of the box
        return
    contacts = []
    triangles = _near_box(codes, surface.triangles)
    if triangles.size:
        contacts += _corner_triangle_contacts(
            b, body, corners, local, x, surface, triangles, margin
        )
    edges = _near_box(codes, surface.edges)
    if edges.size:
        contacts += _edge_edge_contacts(b, body, corners, rotation, x, surface, edges, margin)
    for contact in contacts:
        nodes = surface.nodes[contact.nodes]
        _add_surface_contact(rows, b, motion, nodes, v_free, contact, h, mu)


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
