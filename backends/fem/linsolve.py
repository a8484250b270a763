"""Sparse symmetric positive-definite solvers behind one small interface.

The FEM step matrix keeps its sparsity pattern for the life of a simulation and changes its
values every step, so each solver is told the matrix once per step (``factorize``) and may
keep whatever depends only on the pattern (ordering, symbolic analysis) across calls.
``solve`` then takes one right-hand side (n,) or several (n, k) — the latter for a
constraint compliance H A⁻¹ Hᵀ.

Which backends exist depends on the installed wheels; :func:`available_solvers` lists them
and :func:`make_solver` builds one by name, listing the valid names on a typo.
"""

from __future__ import annotations

import ctypes
from collections.abc import Callable
from importlib.util import find_spec
from typing import Protocol

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse.csgraph import reverse_cuthill_mckee

__all__ = [
    "QDLDL",
    "BandedCholesky",
    "Cholespy",
    "LinearSolver",
    "Pardiso",
    "RefreshedPCG",
    "SuperLU",
    "available_solvers",
    "default_solver",
    "make_solver",
]


class LinearSolver(Protocol):
    """Solves A x = b for a symmetric positive-definite A whose pattern never changes."""

    name: str

    def factorize(self, A: sp.csr_array) -> None:
        """Take the new values of A (n, n), same pattern as every earlier call."""

    def solve(self, b: np.ndarray) -> np.ndarray:
        """x = A⁻¹ b for b of shape (n,) or (n, k)."""


class SuperLU:
    """scipy's SuperLU (``splu``) in symmetric mode, ordering on A + Aᵀ.

    A fresh ordering and factorization every call: SuperLU keeps no symbolic analysis.
    """

    name = "superlu"

    def __init__(self) -> None:
        self._lu: spla.SuperLU | None = None

    def factorize(self, A: sp.csr_array) -> None:
        # A symmetric CSR matrix read as CSC is the same matrix: no conversion needed.
        csc = sp.csc_array((A.data, A.indices, A.indptr), shape=A.shape)
        self._lu = spla.splu(
            csc, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True}
        )

    def solve(self, b: np.ndarray) -> np.ndarray:
        return self._lu.solve(np.asarray(b, dtype=float))


class BandedCholesky:
    """LAPACK banded Cholesky (``pbtrf``) after a reverse Cuthill–McKee ordering.

    A slender body (beam, trunk) ordered along its length has a narrow band, about the
    DOFs of two cross-sections, and a blocked dense band factor runs at BLAS speed. The
    ordering and the map from the CSR values into the band are computed once.
    """

    name = "banded"

    def __init__(self) -> None:
        self._band: np.ndarray | None = None
        self._order: np.ndarray | None = None

    def factorize(self, A: sp.csr_array) -> None:
        if self._band is None:
            self._order = reverse_cuthill_mckee(sp.csr_matrix(A), symmetric_mode=True)
            inverse = np.empty_like(self._order)
            inverse[self._order] = np.arange(A.shape[0])
            rows = inverse[np.repeat(np.arange(A.shape[0]), np.diff(A.indptr))]
            cols = inverse[A.indices]
            self._upper = np.flatnonzero(rows <= cols)
            width = int((cols - rows)[self._upper].max())
            self._band = np.zeros((width + 1, A.shape[0]))
            # Upper band storage: ab[width + i − j, j] = A[i, j] for i <= j.
            self._slots = (width + rows - cols)[self._upper], cols[self._upper]
        self._band.fill(0.0)
        self._band[self._slots] = A.data[self._upper]
        self._factor = sla.cholesky_banded(self._band, lower=False, check_finite=False)

    def solve(self, b: np.ndarray) -> np.ndarray:
        b = np.asarray(b, dtype=float)
        x = np.empty_like(b)
        x[self._order] = sla.cho_solve_banded(
            (self._factor, False), b[self._order], check_finite=False
        )
        return x


class Cholespy:
    """Sparse Cholesky of the ``cholespy`` wheel (bundled CHOLMOD-style supernodal factor).

    Its API has no refactorization: each call analyses and factors anew.
    """

    name = "cholespy"

    def __init__(self) -> None:
        import cholespy

        self._module = cholespy
        self._factor = None

    def factorize(self, A: sp.csr_array) -> None:
        self._factor = self._module.CholeskySolverD(
            A.shape[0],
            A.indptr.astype(np.int32),
            A.indices.astype(np.int32),
            np.ascontiguousarray(A.data, dtype=float),
            self._module.MatrixType.CSR,
        )

    def solve(self, b: np.ndarray) -> np.ndarray:
        b = np.ascontiguousarray(b, dtype=float)
        x = np.empty_like(b)
        self._factor.solve(b, x)
        return x


class QDLDL:
    """LDLᵀ of the ``qdldl`` wheel (OSQP's), AMD ordering and symbolic analysis kept.

    The first call orders and analyses; later ones only refactor (``update``).
    """

    name = "qdldl"

    def __init__(self) -> None:
        import qdldl

        self._module = qdldl
        self._factor = None

    def factorize(self, A: sp.csr_array) -> None:
        # A symmetric CSR matrix read as CSC is the same matrix; qdldl keeps its upper part.
        csc = sp.csc_matrix((A.data, A.indices, A.indptr), shape=A.shape)
        if self._factor is None:
            self._factor = self._module.Solver(csc)
        else:
            self._factor.update(csc)

    def solve(self, b: np.ndarray) -> np.ndarray:
        b = np.asarray(b, dtype=float)
        if b.ndim == 1:
            return self._factor.solve(b)
        return np.stack([self._factor.solve(column) for column in b.T], axis=1)


class Pardiso:
    """Intel MKL PARDISO through the ``pypardiso`` wheel, as a real SPD matrix (mtype 2).

    PARDISO's phases are called explicitly: ordering and symbolic analysis (phase 11) on the
    first call, numeric factorization only (22) on later ones, solve (33). ``pypardiso``'s
    public ``factorize`` would redo phase 11 every step, so this uses its ``_call_pardiso``.
    """

    name = "pardiso"

    def __init__(self) -> None:
        import pypardiso

        self._solver = pypardiso.PyPardisoSolver(mtype=2)
        self._local_threads = self._solver.libmkl.MKL_Set_Num_Threads_Local
        self._upper: sp.csr_matrix | None = None
        self._upper_entries: np.ndarray | None = None

    def factorize(self, A: sp.csr_array) -> None:
        if self._upper is None:
            n = A.shape[0]
            rows = np.repeat(np.arange(n), np.diff(A.indptr))
            upper = np.flatnonzero(A.indices >= rows)
            # Row-major, columns sorted within rows (PARDISO needs sorted CSR).
            upper = upper[np.lexsort((A.indices[upper], rows[upper]))]
            self._upper_entries = upper
            indptr = np.concatenate([[0], np.cumsum(np.bincount(rows[upper], minlength=n))])
            self._upper = sp.csr_matrix((A.data[upper], A.indices[upper], indptr), shape=A.shape)
            self._call(11, np.zeros((n, 1)))
            # With iparm(1) = 0 the analysis fills in PARDISO's defaults, so this must come
            # after it. No iterative refinement (iparm 8 = 0, no perturbed pivots in an SPD
            # matrix): the factorization alone is accurate to round-off, and refinement
            # made a solve several times slower (docs/numerics.md).
            self._solver.set_iparm(8, 0)
        self._upper.data[:] = A.data[self._upper_entries]
        self._call(22, np.zeros((A.shape[0], 1)))

    def _call(self, phase: int, b: np.ndarray) -> np.ndarray:
        # One MKL thread for the call, whatever MKL's global and per-domain settings: MKL
        # threaded sums in a varying order, so two runs of one seed differed (the envs'
        # determinism check, after other tests had set MKL's threads). Setting PARDISO's
        # domain to one thread, once or at every call, did not prevent it; the
        # thread-local setting, which takes precedence over both, does. The caller's is
        # restored.
        previous = self._local_threads(ctypes.c_int(1))
        try:
            self._solver.set_phase(phase)
            return self._solver._call_pardiso(self._upper, b)
        finally:
            self._local_threads(ctypes.c_int(previous))

    def solve(self, b: np.ndarray) -> np.ndarray:
        return self._call(33, np.asfortranarray(b, dtype=float))


class RefreshedPCG:
    """Conjugate gradients preconditioned by a factorization refreshed every k steps.

    Every ``refresh_every``-th ``factorize`` refactors exactly (its solves are then direct);
    in between, the stale factor preconditions CG on the current matrix, which converges in
    a handful of iterations while the matrix drifts slowly (a step's rotations). ``rtol``
    is the relative residual CG must reach: loose tolerances are fast and wrong.
    A solve with several right-hand sides (a compliance), or a CG run that does not
    converge, refactors exactly at once and restarts the refresh cycle.

    Args:
        inner: name of the direct solver used as the (refreshed) preconditioner.
        refresh_every: refactor every this many calls to ``factorize``.
        rtol: relative residual ‖b − A x‖ / ‖b‖ at which CG stops.
        max_iter: CG iteration cap per solve; reaching it refactors and solves directly.
    """

    def __init__(
        self,
        inner: str = "superlu",
        refresh_every: int = 10,
        rtol: float = 1e-8,
        max_iter: int = 200,
    ) -> None:
        self.name = f"pcg({inner}, every {refresh_every})"
        self._inner = make_solver(inner)
        self.refresh_every = refresh_every
        self.rtol = rtol
        self.max_iter = max_iter
        self._calls = 0
        self._A: sp.csr_array | None = None
        self._fresh = False

    def factorize(self, A: sp.csr_array) -> None:
        self._A = A
        self._fresh = self._calls % self.refresh_every == 0
        if self._fresh:
            self._inner.factorize(A)
        self._calls += 1

    def solve(self, b: np.ndarray) -> np.ndarray:
        b = np.asarray(b, dtype=float)
        if not self._fresh and b.ndim == 2:
            # Many right-hand sides (a compliance H A⁻¹ Hᵀ): one exact refactor is cheaper
            # than a CG run per column, and it restarts the refresh cycle.
            self._refactor()
        if self._fresh:
            return self._inner.solve(b)
        n = b.shape[0]
        preconditioner = spla.LinearOperator((n, n), matvec=self._inner.solve, dtype=float)
        x, info = spla.cg(
            self._A,
            b,
            x0=self._inner.solve(b),
            rtol=self.rtol,
            atol=0.0,
            maxiter=self.max_iter,
            M=preconditioner,
        )
        if info != 0:
            self._refactor()
            return self._inner.solve(b)
        return x

    def _refactor(self) -> None:
        self._inner.factorize(self._A)
        self._fresh = True
        self._calls = 1


_DIRECT: dict[str, tuple[str | None, Callable[[], LinearSolver]]] = {
    "superlu": (None, SuperLU),
    "banded": (None, BandedCholesky),
    "cholespy": ("cholespy", Cholespy),
    "qdldl": ("qdldl", QDLDL),
    "pardiso": ("pypardiso", Pardiso),
}
_FACTORIES: dict[str, tuple[str | None, Callable[[], LinearSolver]]] = {
    **_DIRECT,
    **{
        f"pcg-{inner}": (module, lambda inner=inner: RefreshedPCG(inner))
        for inner, (module, _) in _DIRECT.items()
    },
}

# By benchmarks/fem_solvers.py (2 cores, one BLAS thread, ms per step): PARDISO is the
# fastest at ~5000 nodes (143 vs 273 for the next, 795 for SuperLU) and on the Trunk (18 vs
# 20–90); the banded Cholesky is the fastest pure-scipy one on the slender Trunk (31 vs 70
# for SuperLU) but scales badly with the section (679 ms at ~5000 nodes in a bulky beam).
# The PCG variants only pay off on steps that need no compliance (none with contact), so
# they are opt-in. PARDISO (pypardiso, MKL wheels) is a dependency of the package: the
# default never falls back silently to a slower solver.
DEFAULT_SOLVER = "pardiso"


def available_solvers() -> tuple[str, ...]:
    """Names of the solvers whose packages are installed."""
    return tuple(
        name for name, (module, _) in _FACTORIES.items() if module is None or find_spec(module)
    )


def default_solver() -> str:
    """The default solver's name, chosen by benchmarks/fem_solvers.py."""
    return DEFAULT_SOLVER


def make_solver(name: str | None = None) -> LinearSolver:
    """A new solver by name (:func:`default_solver` when None).

    Raises:
        ValueError: for an unknown or uninstalled name, listing the available ones.
    """
    name = default_solver() if name is None else name
    if name not in available_solvers():
        known = "unknown" if name not in _FACTORIES else f"not installed ({_FACTORIES[name][0]})"
        raise ValueError(
            f"linear solver {name!r} is {known}; available: {', '.join(available_solvers())}"
        )
    return _FACTORIES[name][1]()
