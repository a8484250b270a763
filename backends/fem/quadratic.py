"""Corotational quadratic (10-node) tetrahedra, as batched numpy kernels.

The material law is the linear tets' (:mod:`.elasticity`), applied at each of the 4 Gauss
points of an element (:data:`~.quadratic_element.GAUSS_POINTS`): the deformation gradient
there, F = Σₐ xₐ ⊗ ∇Nₐ, has its own polar factor R (F = R S), the strain ε = sym(Rᵀ F) − I,
the stress σ = λ tr(ε) I + 2 μ ε, and the element's energy is Σ_q w_q V (μ ε:ε + λ/2 tr(ε)²).

The rotation is taken per Gauss point, not once per element (from its 4 vertices):

* The energy density is then a function of the point's F alone, μ ‖F − R‖² + λ/2 (tr S − 3)²,
  frame-indifferent, and its gradient is exactly P = R σ — as for a linear tet. With one
  rotation per element, Rᵀ F is no longer symmetric at the Gauss points (F varies over a P2
  element), and the exact gradient gains a term through ∂R/∂x of the vertices.
* A P2 element bends, and its Gauss points turn by different angles: a rotation shared by
  the element would leave the differences θ as a spurious strain of order θ²/2.
* The exact tangent (:meth:`QuadraticCorotational.force_differential`) is the linear tet's
  formula at each point.

It costs 4 polar decompositions per element instead of 1, and the tangent stiffness is
summed from the points' rotated gradients (:class:`QuadraticStiffnessAssembler`) rather
than rotating a precomputed element matrix. Units: m, N, Pa, kg.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import scipy.sparse as sp

from softproxy_bench.design import Material

from .elasticity import (
    Corotational,
    ElasticState,
    StiffnessAssembler,
    polar_rotations,
    stress_differential,
)
from .quadratic_element import GAUSS_POINTS, GAUSS_WEIGHTS, HRZ_FRACTIONS, shape_derivatives
from .quadratic_mesh import QuadraticTetMesh

__all__ = ["QuadraticCorotational", "QuadraticStiffnessAssembler"]


class QuadraticCorotational:
    """Corotational 10-node tetrahedra for one mesh and one material per element.

    Same interface as :class:`~.elasticity.Corotational` (without ``volume_groups``); the
    states' rotations and strains are per Gauss point: (T·Q, 3, 3), element-major, Q =
    :attr:`points_per_tet`.

    Args:
        mesh: the rest mesh.
        material: one :class:`Material`, or a sequence of them indexed by ``labels``.
        labels: (T,) index into ``material`` of each tet's material.

    Attributes:
        lame_lambda, lame_mu: Lamé parameters, Pa: floats, or (T,) arrays per element.
        densities: (T,) mass density of each tet, kg/m³.
        gradients: (T, Q, 10, 3) shape-function gradients at the Gauss points, 1/m.
        weights: (T, Q) Gauss weights times the element volume, m³.
    """

    points_per_tet = len(GAUSS_WEIGHTS)
    groups = None

    def __init__(
        self,
        mesh: QuadraticTetMesh,
        material: Material | Sequence[Material],
        labels: np.ndarray | None = None,
    ) -> None:
        # The vertices' linear tets carry the materials, volumes and the barycentric
        # gradients ∇Lₖ that the P2 gradients are combinations of.
        linear = Corotational(mesh.linear, material, labels)
        self.mesh = mesh
        self.material = material
        self.labels = linear.labels
        self.homogeneous = linear.homogeneous
        self.lame_lambda, self.lame_mu = linear.lame_lambda, linear.lame_mu
        self.densities = linear.densities
        self.volumes = linear.volumes
        self.gradients = np.einsum(
            "qak,tkj->tqaj", shape_derivatives(GAUSS_POINTS), linear.gradients
        )
        self.weights = self.volumes[:, None] * GAUSS_WEIGHTS
        # Σ_q w_q (∇Nₐ · ∇N_b), (T, 10, 10): the rotation-invariant part of the stiffness
        # (StiffnessAssembler reads it).
        self._gram = np.einsum("tq,tqak,tqbk->tab", self.weights, self.gradients, self.gradients)
        # Lamé parameters per Gauss point, (T·Q,) and broadcasting against (T·Q, 3, 3).
        if self.homogeneous:
            self._lam = self._lam3 = self.lame_lambda
            self._mu = self._mu3 = self.lame_mu
        else:
            self._lam = np.repeat(self.lame_lambda, self.points_per_tet)
            self._mu = np.repeat(self.lame_mu, self.points_per_tet)
            self._lam3, self._mu3 = self._lam[:, None, None], self._mu[:, None, None]
        self._point_weights = self.weights.reshape(-1, 1, 1)

    def lumped_masses(self) -> np.ndarray:
        """(N,) nodal masses, kg: HRZ lumping, 1/36 of a tet's mass to each vertex and
        4/27 to each mid-edge node (:data:`~.quadratic_element.HRZ_FRACTIONS`)."""
        share = (self.densities * self.volumes)[:, None] * HRZ_FRACTIONS
        return np.bincount(
            self.mesh.tets.ravel(), weights=share.ravel(), minlength=self.mesh.n_nodes
        )

    def deformation_gradients(self, positions: np.ndarray) -> np.ndarray:
        """(T·Q, 3, 3) deformation gradients at the Gauss points, at ``positions`` (N, 3) m."""
        nodes = np.transpose(positions[self.mesh.tets], (0, 2, 1))[:, None]  # (T, 1, 3, 10)
        return np.matmul(nodes, self.gradients).reshape(-1, 3, 3)

    def _nodal_forces(self, first_piola: np.ndarray) -> np.ndarray:
        """(N, 3) forces −Σ_q P_q ∇Nₐ(q) from (T·Q, 3, 3) weighted stresses P, N."""
        T, Q = self.weights.shape
        P = first_piola.reshape(T, Q, 3, 3)
        element = -np.matmul(self.gradients, np.transpose(P, (0, 1, 3, 2))).sum(axis=1)
        element = element.reshape(-1, 3)
        scatter, n = self.mesh.tets.ravel(), self.mesh.n_nodes
        return np.stack(
            [np.bincount(scatter, weights=element[:, i], minlength=n) for i in range(3)], axis=1
        )

    def evaluate(self, positions: np.ndarray) -> ElasticState:
        """Forces, per-point rotations and strains, and energy at ``positions`` (N, 3) m."""
        F = self.deformation_gradients(positions)
        R = polar_rotations(F)
        local = np.matmul(np.transpose(R, (0, 2, 1)), F)
        strain = 0.5 * (local + np.transpose(local, (0, 2, 1))) - np.eye(3)
        trace = np.einsum("pii->p", strain)
        stress = 2.0 * self._mu3 * strain
        stress[:, [0, 1, 2], [0, 1, 2]] += (self._lam * trace)[:, None]
        energy_density = self._mu * np.einsum("pij,pij->p", strain, strain)
        energy_density += 0.5 * self._lam * trace**2
        return ElasticState(
            forces=self._nodal_forces(np.matmul(R, stress) * self._point_weights),
            rotations=R,
            strains=strain,
            energy=float(self.weights.ravel() @ energy_density),
        )

    def force_differential(self, state: ElasticState, dx: np.ndarray) -> np.ndarray:
        """Exact change of the internal forces, df = (∂f/∂x) dx, rotation derivative included.

        :func:`.elasticity.stress_differential` at each Gauss point.

        Args:
            state: the elastic state at x.
            dx: (N, 3) displacement increment, m.

        Returns:
            (N, 3) force increment, N.
        """
        dP = stress_differential(state, self.deformation_gradients(dx), self._mu3, self._lam3)
        return self._nodal_forces(dP * self._point_weights)


class QuadraticStiffnessAssembler(StiffnessAssembler):
    """:class:`~.elasticity.StiffnessAssembler` for 10-node tets.

    Block [a, b] is Σ_q w_q V (λ Gₐ ⊗ G_b + μ G_b ⊗ Gₐ + μ (gₐ·g_b) I) with each Gauss
    point's rotated gradients G = R_q g(q): the pattern, the free/fixed split, the swap and
    the constant μ term are the linear assembler's; the outer products are summed over the
    points before they are scattered.

    Args:
        elasticity: the element model.
        free: (3N,) bool, True for a free DOF.
    """

    def assemble(self, rotations: np.ndarray) -> tuple[sp.csr_array, sp.csr_array]:
        """Fill and return (K_ff, K_fc), N/m, for (T·Q, 3, 3) Gauss-point rotations.

        The returned matrices are owned by the assembler and overwritten by the next call.
        """
        e = self._elasticity
        T, Q = e.weights.shape
        R = rotations.reshape(T, Q, 3, 3)
        G = np.matmul(e.gradients, np.transpose(R, (0, 1, 3, 2))).reshape(T, Q, -1)
        weighted = G * e.weights[:, :, None]
        outer = np.matmul(np.transpose(weighted, (0, 2, 1)), G)  # (T, 30, 30): Σ_q w G ⊗ G
        if e.homogeneous:
            summed = self._scatter(self._slots, outer)
            data = e.lame_lambda * summed
            data += e.lame_mu * summed[self._swap]
        else:
            data = self._scatter(self._slots, outer * e.lame_lambda[:, None, None])
            data += self._scatter(self._slots, outer * e.lame_mu[:, None, None])[self._swap]
        data += self._constant
        self.K_ff.data = data[: self._split]
        self.K_fc.data = data[self._split : self._dump]
        return self.K_ff, self.K_fc
