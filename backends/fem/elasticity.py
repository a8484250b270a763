"""Corotational linear elasticity on linear tetrahedra, as batched numpy kernels.

Each element's rotation R is the polar factor of its deformation gradient F = R S. The
element's strain is measured in its rotated frame, ε = sym(Rᵀ F) − I, so a rigid motion
costs no energy however large, and the stress is Hooke's law σ = λ tr(ε) I + 2 μ ε. With R
held fixed, the element energy V (μ ε:ε + λ/2 tr(ε)²) gives the internal forces and the
tangent stiffness R Kₑ Rᵀ (Kₑ the linear element stiffness) — the usual corotational
approximation, which drops the derivative of R.

Nearly incompressible layers lock on linear tets: every tet's own volume constraint leaves
a thin layer too few modes to bend (with the Multigait's bottom layer, ν = 0.49, the body
walked 37 % less over five gait steps at twice the in-plane mesh). ``volume_groups``
relaxes it as a B-bar does: the tets of a group (a prism's three) share one volumetric
strain θ = Σ Vₑ tr(εₑ) / Σ Vₑ in the λ term, the deviatoric μ term stays per tet (no
zero-energy mode). Energy ½ λ V_g θ²; each tet's λ stress uses θ for its own trace, which
is exactly that energy's gradient.

Nothing here loops over elements or nodes in Python. Units: m, N, Pa, kg.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from softproxy_bench.design import Material

from .mesh import TetMesh

__all__ = [
    "Corotational",
    "ElasticState",
    "StiffnessAssembler",
    "polar_rotations",
    "stress_differential",
]

# Cofactor C of a row-major flattened 3×3 matrix M: C[k] = M[A1[k]] M[B1[k]] − M[A2[k]] M[B2[k]].
_A1 = (4, 5, 3, 2, 0, 1, 1, 2, 0)
_B1 = (8, 6, 7, 7, 8, 6, 5, 3, 4)
_A2 = (5, 3, 4, 1, 2, 0, 2, 0, 1)
_B2 = (7, 8, 6, 8, 6, 7, 4, 5, 3)


def _cofactors(r: np.ndarray) -> np.ndarray:
    """(9, T) cofactor matrices of (9, T) row-major flattened 3×3 matrices."""
    c = np.empty_like(r)
    for k, (a1, b1, a2, b2) in enumerate(zip(_A1, _B1, _A2, _B2, strict=True)):
        np.multiply(r[a1], r[b1], out=c[k])
        c[k] -= r[a2] * r[b2]
    return c


def polar_rotations(F: np.ndarray, tol: float = 1e-13, max_iter: int = 30) -> np.ndarray:
    """Rotation factors R of the polar decompositions F = R S.

    Scaled Newton iteration R ← (γ R + R⁻ᵀ/γ) / 2, γ = (det R)^(-1/3) (Higham), with R⁻ᵀ
    from the cofactor matrix, on the nine entries laid out as (9, T) rows: converges
    quadratically (3–4 iterations at 1 % strain) and costs a tenth of a batched SVD.
    Elements with det F <= 0 (inverted) take the SVD route, flipping the axis of the
    smallest singular value so that R stays a proper rotation.

    Args:
        F: (T, 3, 3) deformation gradients.
        tol: stop when no entry of R changed by more than this.
        max_iter: iteration cap.

    Returns:
        (T, 3, 3) rotation matrices (det = +1).
    """
    r = np.ascontiguousarray(np.reshape(F, (-1, 9)).T, dtype=float)
    c = _cofactors(r)
    det = np.einsum("it,it->t", r[:3], c[:3])
    inverted = ~(det > 0)
    if inverted.any():
        r[:, inverted] = c[:, inverted] = np.eye(3).reshape(9, 1)
        det[inverted] = 1.0
    for _ in range(max_iter):
        half_gamma = 0.5 / np.cbrt(det)
        new = half_gamma * r
        new += (0.25 / (half_gamma * det)) * c
        change = np.abs(new - r).max()
        r = new
        if change < tol:
            break
        c = _cofactors(r)
        det = np.einsum("it,it->t", r[:3], c[:3])
    R = np.ascontiguousarray(r.T).reshape(-1, 3, 3)
    if inverted.any():
        U, _, Vt = np.linalg.svd(F[inverted])
        U[:, :, 2] *= np.sign(np.linalg.det(U @ Vt))[:, None]
        R[inverted] = U @ Vt
    return R


@dataclass(frozen=True)
class ElasticState:
    """The elastic response at one configuration.

    Attributes:
        forces: (N, 3) internal elastic forces on the nodes, N.
        rotations: (T, 3, 3) element rotations.
        strains: (T, 3, 3) corotated small strains ε = sym(Rᵀ F) − I.
        energy: elastic energy, J.
    """

    forces: np.ndarray
    rotations: np.ndarray
    strains: np.ndarray
    energy: float


class Corotational:
    """Corotational linear tetrahedra for one mesh and one material per element.

    Args:
        mesh: the rest mesh.
        material: Young's modulus, Poisson ratio, density — one :class:`Material` for the
            whole mesh, or a sequence of them indexed by ``labels``.
        labels: (T,) index into ``material`` of each tet's material (a sequence needs it).
        volume_groups: (G, k) tet indices; each group's tets share one volumetric strain
            (module docstring). A tet is in at most one group, a group's tets have one λ
            and together the same number of nodes as every other group's.

    Attributes:
        lame_lambda, lame_mu: Lamé parameters, Pa: floats for one material, (T,) arrays
            per element otherwise.
        densities: (T,) mass density of each tet, kg/m³.
    """

    def __init__(
        self,
        mesh: TetMesh,
        material: Material | Sequence[Material],
        labels: np.ndarray | None = None,
        volume_groups: np.ndarray | None = None,
    ) -> None:
        self.mesh = mesh
        self.material = material
        if isinstance(material, Material):
            if labels is not None:
                raise ValueError("labels need a sequence of materials")
            E, nu = material.young, material.poisson
            self.densities = np.full(mesh.n_tets, float(material.density))
            self.homogeneous = True
        else:
            materials = tuple(material)
            labels = np.asarray(labels if labels is not None else [], dtype=np.int64)
            if labels.shape != (mesh.n_tets,):
                raise ValueError(f"labels must be ({mesh.n_tets},), got {labels.shape}")
            if labels.min() < 0 or labels.max() >= len(materials):
                raise ValueError(f"labels must index the {len(materials)} materials")
            E = np.array([m.young for m in materials])[labels]
            nu = np.array([m.poisson for m in materials])[labels]
            self.densities = np.array([m.density for m in materials], dtype=float)[labels]
            self.homogeneous = False
        self.labels = labels
        self.lame_lambda = E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))
        self.lame_mu = E / (2.0 * (1.0 + nu))
        # Shapes that broadcast against (T, 3, 3) stresses.
        self._lam3 = self.lame_lambda if self.homogeneous else self.lame_lambda[:, None, None]
        self._mu3 = self.lame_mu if self.homogeneous else self.lame_mu[:, None, None]
        corners = mesh.nodes[mesh.tets]
        inverse_edges = np.linalg.inv(np.transpose(corners[:, 1:] - corners[:, :1], (0, 2, 1)))
        # Gradients of the 4 shape functions, (T, 4, 3) 1/m: rows of Dm⁻¹, node 0 = −Σ.
        self.gradients = np.concatenate(
            [-inverse_edges.sum(axis=1, keepdims=True), inverse_edges], axis=1
        )
        self.volumes = mesh.volumes()
        # V (g_a · g_b), (T, 4, 4): the rotation-invariant part of the element stiffness.
        self._gram = self.volumes[:, None, None] * np.einsum(
            "tak,tbk->tab", self.gradients, self.gradients
        )
        self._scatter = mesh.tets.ravel()
        self.groups = None if volume_groups is None else _VolumeGroups(self, volume_groups)

    def _lambda_traces(self, traces: np.ndarray) -> np.ndarray:
        """(T,) the trace each tet's λ term sees: its own, or its group's θ."""
        if self.groups is None:
            return traces
        return self.groups.spread(traces)

    def lumped_masses(self) -> np.ndarray:
        """(N,) nodal masses, kg: a quarter of each tet's mass to each of its nodes."""
        share = np.repeat(self.densities * self.volumes / 4.0, 4)
        return np.bincount(self._scatter, weights=share, minlength=self.mesh.n_nodes)

    def deformation_gradients(self, positions: np.ndarray) -> np.ndarray:
        """(T, 3, 3) deformation gradients F = Σₐ xₐ ⊗ ∇Nₐ at ``positions`` (N, 3) m."""
        return np.matmul(np.transpose(positions[self.mesh.tets], (0, 2, 1)), self.gradients)

    def evaluate(self, positions: np.ndarray) -> ElasticState:
        """Forces, rotations, strains and energy at ``positions`` (N, 3) m."""
        F = self.deformation_gradients(positions)
        R = polar_rotations(F)
        local = np.matmul(np.transpose(R, (0, 2, 1)), F)
        strain = 0.5 * (local + np.transpose(local, (0, 2, 1))) - np.eye(3)
        trace = np.einsum("tii->t", strain)
        volumetric = self._lambda_traces(trace)
        stress = 2.0 * self._mu3 * strain
        stress[:, [0, 1, 2], [0, 1, 2]] += (self.lame_lambda * volumetric)[:, None]
        energy_density = self.lame_mu * np.einsum("tij,tij->t", strain, strain)
        # Σ over a group of Vₑ tr(εₑ) θ is V_g θ²: the group's ½ λ V_g θ².
        energy_density += 0.5 * self.lame_lambda * trace * volumetric
        # f_a = −V R σ ∇N_a (σ symmetric), (T, 4, 3).
        first_piola = np.matmul(R, stress) * self.volumes[:, None, None]
        element_forces = -np.matmul(self.gradients, np.transpose(first_piola, (0, 2, 1)))
        element_forces = element_forces.reshape(-1, 3)
        n = self.mesh.n_nodes
        forces = np.stack(
            [
                np.bincount(self._scatter, weights=element_forces[:, i], minlength=n)
                for i in range(3)
            ],
            axis=1,
        )
        return ElasticState(
            forces=forces,
            rotations=R,
            strains=strain,
            energy=float(self.volumes @ energy_density),
        )

    def force_differential(self, state: ElasticState, dx: np.ndarray) -> np.ndarray:
        """Exact change of the internal forces, df = (∂f/∂x) dx, rotation derivative included.

        With F = R S, the energy is μ‖F − R‖² + λ/2 (tr S − 3)²; its stress changes by
        :func:`stress_differential`. This is the consistent tangent that Newton needs for
        statics (the stiffness K of :class:`StiffnessAssembler` drops dR, which
        is close to K's size in a slender body's bending modes).

        Args:
            state: the elastic state at x.
            dx: (N, 3) displacement increment, m.

        Returns:
            (N, 3) force increment, N.
        """
        dF = self.deformation_gradients(dx)
        dP = stress_differential(state, dF, self._mu3, self._lam3, self._lambda_traces)
        dP *= self.volumes[:, None, None]
        element = -np.matmul(self.gradients, np.transpose(dP, (0, 2, 1))).reshape(-1, 3)
        n = self.mesh.n_nodes
        return np.stack(
            [np.bincount(self._scatter, weights=element[:, i], minlength=n) for i in range(3)],
            axis=1,
        )


def stress_differential(
    state: ElasticState,
    dF: np.ndarray,
    mu: np.ndarray | float,
    lam: np.ndarray | float,
    traces: Callable[[np.ndarray], np.ndarray] = lambda t: t,
) -> np.ndarray:
    """(P, 3, 3) change of the corotational first Piola stress P = 2μ(F − R) + λ(tr S − 3)R
    at each integration point for a change dF (P, 3, 3) of the deformation gradient,
    Pa: dP = 2μ (dF − dR) + λ tr(Rᵀ dF) R + λ (tr S − 3) dR, with dR = R [ω]× and
    (tr S · I − S) ω = vee(Rᵀ dF − dFᵀ R). ``traces`` maps the per-point volumetric traces
    onto the ones the λ term uses (volume groups); μ and λ broadcast per point."""
    R = state.rotations
    S = state.strains + np.eye(3)
    M = np.matmul(np.transpose(R, (0, 2, 1)), dF)
    skew = M - np.transpose(M, (0, 2, 1))
    vee = np.stack([skew[:, 2, 1], skew[:, 0, 2], skew[:, 1, 0]], axis=1)
    trace_S = np.einsum("tii->t", S)
    omega = np.linalg.solve(trace_S[:, None, None] * np.eye(3) - S, vee[:, :, None])[:, :, 0]
    hat = np.zeros_like(R)
    hat[:, 0, 1], hat[:, 0, 2], hat[:, 1, 2] = -omega[:, 2], omega[:, 1], -omega[:, 0]
    hat[:, 1, 0], hat[:, 2, 0], hat[:, 2, 1] = omega[:, 2], -omega[:, 1], omega[:, 0]
    dR = np.matmul(R, hat)
    dP = 2.0 * mu * (dF - dR) + lam * traces(trace_S - 3.0)[:, None, None] * dR
    dP += lam * traces(np.einsum("tii->t", M))[:, None, None] * R
    return dP


class _VolumeGroups:
    """Groups of tets sharing one volumetric strain (see the module docstring)."""

    def __init__(self, elasticity: Corotational, groups: np.ndarray) -> None:
        groups = np.asarray(groups, dtype=np.int64)
        T = elasticity.mesh.n_tets
        if groups.ndim != 2 or groups.size == 0 or groups.min() < 0 or groups.max() >= T:
            raise ValueError(f"volume_groups must be (G, k) indices of the {T} tets")
        if len(np.unique(groups)) != groups.size:
            raise ValueError("volume_groups: a tet is in more than one group")
        lam = np.broadcast_to(elasticity.lame_lambda, (T,))[groups]
        if not np.allclose(lam, lam[:, :1], rtol=1e-12):
            raise ValueError("volume_groups: a group's tets must share one λ")
        tets = elasticity.mesh.tets[groups]  # (G, k, 4)
        nodes = [np.unique(g) for g in tets.reshape(len(groups), -1)]
        if len({len(n) for n in nodes}) != 1:
            raise ValueError("volume_groups: every group must span the same number of nodes")
        self.tets = groups
        self.nodes = np.array(nodes)  # (G, m) sorted
        volumes = elasticity.volumes[groups]
        self.volumes = volumes.sum(axis=1)  # (G,) V_g
        self.fractions = volumes / self.volumes[:, None]  # (G, k) Vₑ / V_g
        self.lame_lambda = lam[:, 0]
        # (G, k, 4, m): corner a of the group's j-th tet is its node column n, weighted
        # by Vₑ / V_g — ḡ_n = Σ (Vₑ/V_g) Rₑ ∇Nₐ is then one einsum.
        position = np.stack(
            [np.searchsorted(self.nodes[g], tets[g].ravel()) for g in range(len(groups))]
        ).reshape(tets.shape)
        self.weights = np.zeros((*tets.shape, self.nodes.shape[1]))
        np.put_along_axis(
            self.weights,
            position[..., None],
            self.fractions[:, :, None, None],
            axis=-1,
        )

    def spread(self, traces: np.ndarray) -> np.ndarray:
        """(T,) each grouped tet's trace replaced by its group's volume average."""
        theta = np.einsum("gk,gk->g", traces[self.tets], self.fractions)
        out = traces.copy()
        out[self.tets] = theta[:, None]
        return out

    def gradients(self, G: np.ndarray) -> np.ndarray:
        """(G, m, 3) ∂θ_g/∂x of each group's nodes from the rotated gradients G (T, 4, 3)."""
        return np.einsum("gjan,gjai->gni", self.weights, G[self.tets])


class StiffnessAssembler:
    """Tangent stiffness R Kₑ Rᵀ assembled into CSR matrices with a pattern built once.

    The global DOFs (3 per node, node-major) are split into free and fixed ones; the
    assembler fills K_ff (free rows, free columns) and K_fc (free rows, fixed columns).
    Element block [a, b] (3×3) is V (λ Gₐ ⊗ G_b + μ G_b ⊗ Gₐ + μ (gₐ·g_b) I) with the
    rotated shape-function gradients G = R g: the last term does not depend on R and is
    assembled once; the first two come from one outer product O = V G ⊗ G summed by one
    ``np.bincount`` into the pattern: the λ term is that sum, the μ term the same sum with
    the two component indices of each 3×3 node block swapped — one gather over the
    pattern's slots, cheaper than transposing the (T, 4, 3, 4, 3) array. The pattern, the
    split and the swap take any number of nodes per element: 10-node tets fill them with
    :class:`~.quadratic.QuadraticStiffnessAssembler`.

    Args:
        elasticity: the element model.
        free: (3N,) bool, True for a free DOF.
    """

    def __init__(self, elasticity: Corotational, free: np.ndarray) -> None:
        self._elasticity = elasticity
        tets = elasticity.mesh.tets
        free = np.asarray(free, dtype=bool)
        node_dofs = 3 * tets[:, :, None] + np.arange(3)  # (T, n, 3), n nodes per element
        n = tets.shape[1]
        shape = (len(tets), n, 3, n, 3)
        rows = np.broadcast_to(node_dofs[:, :, :, None, None], shape).ravel()
        cols = np.broadcast_to(node_dofs[:, None, None, :, :], shape).ravel()
        n_element_entries = rows.size
        groups = elasticity.groups
        if groups is not None:  # each group's nodes couple in its λ term
            m = groups.nodes.shape[1]
            group_dofs = 3 * groups.nodes[:, :, None] + np.arange(3)  # (G, m, 3)
            group_shape = (len(groups.nodes), m, 3, m, 3)
            rows = np.concatenate(
                [rows, np.broadcast_to(group_dofs[:, :, :, None, None], group_shape).ravel()]
            )
            cols = np.concatenate(
                [cols, np.broadcast_to(group_dofs[:, None, None, :, :], group_shape).ravel()]
            )
        local = np.empty(free.size, dtype=np.int64)
        local[free] = np.arange(free.sum())
        local[~free] = np.arange((~free).sum())
        self.n_free = int(free.sum())
        self.n_fixed = free.size - self.n_free
        free_rows = free[rows]
        self.K_ff, ff = self._pattern(local[rows], local[cols], free_rows & free[cols], self.n_free)
        self.K_fc, fc = self._pattern(
            local[rows], local[cols], free_rows & ~free[cols], self.n_fixed
        )
        self._split = self.K_ff.nnz
        # Entries in fixed rows go to one dump slot past the end; the slot after it stays
        # zero (the swap's image of a slot only a group's λ term fills).
        self._dump = self.K_ff.nnz + self.K_fc.nnz
        slots = np.full(rows.size, self._dump, dtype=np.int64)
        slots[ff[0]] = ff[1]
        slots[fc[0]] = fc[1] + self._split
        self._slots = slots[:n_element_entries]
        self._group_slots = slots[n_element_entries:]
        # Slot of (A, j, B, i) for each slot (A, i, B, j): fixed nodes are whole nodes, so
        # every 3×3 node block in the pattern is complete and the swap stays inside it.
        swapped = np.transpose(self._slots.reshape(shape), (0, 1, 4, 3, 2)).ravel()
        self._swap = np.full(self._dump + 2, self._dump + 1, dtype=np.int64)
        self._swap[self._slots] = swapped
        rows_in_ff = np.repeat(np.arange(self.n_free), np.diff(self.K_ff.indptr))
        self.diagonal_slots = np.flatnonzero(rows_in_ff == self.K_ff.indices)
        isotropic = np.zeros(shape)
        diagonal = np.arange(3)
        mu = elasticity.lame_mu if elasticity.homogeneous else elasticity.lame_mu[:, None, None]
        isotropic[:, :, diagonal, :, diagonal] = mu * elasticity._gram[None]
        self._constant = self._scatter(self._slots, isotropic)
        # Each tet's own λ term: zero where its group's term replaces it.
        self._element_lambda = np.array(np.broadcast_to(elasticity.lame_lambda, (len(tets),)))
        if groups is not None:
            self._element_lambda[groups.tets] = 0.0

    def _pattern(
        self, rows: np.ndarray, cols: np.ndarray, mask: np.ndarray, n_cols: int
    ) -> tuple[sp.csr_array, tuple[np.ndarray, np.ndarray]]:
        """An all-zero CSR (n_free, n_cols) holding the masked entries, and their slots."""
        entries = np.flatnonzero(mask)
        width = max(n_cols, 1)
        keys = rows[entries] * width + cols[entries]
        unique, slot = np.unique(keys, return_inverse=True)
        indptr = np.concatenate(
            [[0], np.cumsum(np.bincount(unique // width, minlength=self.n_free))]
        )
        matrix = sp.csr_array(
            (np.zeros(unique.size), (unique % width).astype(np.int32), indptr.astype(np.int32)),
            shape=(self.n_free, n_cols),
        )
        return matrix, (entries, slot)

    def _scatter(self, slots: np.ndarray, values: np.ndarray) -> np.ndarray:
        return np.bincount(slots, weights=values.ravel(), minlength=self._dump + 2)

    def assemble(self, rotations: np.ndarray) -> tuple[sp.csr_array, sp.csr_array]:
        """Fill and return (K_ff, K_fc), N/m, for (T, 3, 3) element rotations.

        The returned matrices are owned by the assembler and overwritten by the next call.
        """
        e = self._elasticity
        G = np.matmul(e.gradients, np.transpose(rotations, (0, 2, 1)))  # (T, 4, 3)
        groups = e.groups
        if e.homogeneous and groups is None:
            outer = (G * e.volumes[:, None, None])[:, :, :, None, None] * G[:, None, None, :, :]
            summed = self._scatter(self._slots, outer)
            data = e.lame_lambda * summed
            data += e.lame_mu * summed[self._swap]
        else:
            # Per-element Lamé parameters: the λ and μ sums are scattered separately.
            weighted = G * e.volumes[:, None, None]
            mu = np.broadcast_to(e.lame_mu, (len(G),))
            for_lambda = (weighted * self._element_lambda[:, None, None])[:, :, :, None, None]
            data = self._scatter(self._slots, for_lambda * G[:, None, None, :, :])
            for_mu = (weighted * mu[:, None, None])[:, :, :, None, None]
            data += self._scatter(self._slots, for_mu * G[:, None, None, :, :])[self._swap]
            if groups is not None:
                g = groups.gradients(G)  # (G, m, 3)
                scaled = g * (groups.lame_lambda * groups.volumes)[:, None, None]
                outer = scaled[:, :, :, None, None] * g[:, None, None, :, :]
                data += self._scatter(self._group_slots, outer)
        data += self._constant
        self.K_ff.data = data[: self._split]
        self.K_fc.data = data[self._split : self._dump]
        return self.K_ff, self.K_fc
