"""The inverse QP: the actuator efforts that bring effector points to their targets over
one simulation step, on the step's linearized constraint-space model.

The method is SoftRobots.Inverse's (Coevoet et al., 2017; its source documents the QP): an
FEM model linearizes its step (:class:`InverseProblem`, built from the step's own
factorization) with the contacts solved first under the actuation held and then kept
fixed, and the QP

    minimize   ½ ‖W_ea λ + e_free − t‖² + ε·s·½ λᵀ W_aa λ + ½ ρ ‖σ‖²
    subject to λ_low ≤ λ ≤ λ_high                      (a cable only pulls: λ ≥ 0)
               d_low − σ ≤ W_aa λ + d_free ≤ d_high + σ,  σ ≥ 0

picks the efforts λ (N·s, impulses over the step). The second term is their energy
regularization with s = ‖W_eaᵀW_ea‖∞ / ‖W_aa‖∞ (the authors' scaling, ε = 1e-3 by
default). The displacement window [d_low, d_high] (the stroke range within one step's rate)
can be out of reach of the linearized step, for instance a slack cable that the others'
bending shortens past it: the relaxation σ ≥ 0, priced at ρ, then gives the closest
admissible actuation instead of an infeasible problem, and the solution says by how much
(``relaxation``). The model clips its commands to the window either way, so the bounds
hold in what is applied whatever the target.

SoftRobots.Inverse states that it implements patented Inria methods (FR3002047,
WO2014122134); this is an independent implementation of the published method.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import qpsolvers

__all__ = ["QP_SOLVERS", "InverseProblem", "InverseSolution", "solve_inverse"]

# The solvers offered, with their tolerances set explicitly (``_tolerances``); the
# default is piqp (interior point). daqp (dual active set) is faster where it converges
# but cycles to its iteration limit on degenerate problems (benchmarks/inverse_qp.py);
# proxqp and osqp at their default tolerances return wrong solutions to small QPs.
QP_SOLVERS = ("piqp", "daqp")
# The QP's length unit, m: its numbers are then O(1) for robots of centimetres.
LENGTH_UNIT = 1e-3
# Price of displacement-window relaxation against effector error, per effector: 1e-3
# displacement units of relaxation (1 µm of a cable) outweigh 1 mm of error on every effector.
RELAXATION_PRICE = 1e6
# A relaxation below this is the solver's round-off, not a bound out of reach, in
# displacement units (1 nm of a cable).
RELAXATION_TOLERANCE = 1e-6


@dataclass(frozen=True)
class InverseProblem:
    """One step's linearized inverse problem.

    With efforts λ (A,) N·s and the contacts held at their solved impulses, the step ends
    with the effectors at ``effector_free + effector_response @ λ`` and the actuators'
    displacements at ``actuator_free + actuator_response @ λ``.

    Attributes:
        effector_free: (P, 3) end-of-step effector positions with zero effort, m.
        effector_response: (3P, A) W_ea, m/(N·s).
        actuator_free: (A,) end-of-step actuator displacements with zero effort, m (a
            cable's: its path's shortening ℓ₀ − ℓ).
        actuator_response: (A, A) W_aa, symmetric positive semi-definite, m/(N·s).
        displacement_bounds: (A, 2) the step's admissible displacements, m.
        effort_bounds: (A, 2) admissible efforts, N·s (±inf: unbounded).
        commanded: (A,) the actuators' commanded displacements at the step's start, m
            (the window is the rate limit around them).
        displacement_unit: the unit the QP measures the actuators' displacements and
            their relaxation in: 1 mm (``LENGTH_UNIT``) for a cable's stroke; a model whose
            actuators displace something else says its own (1 mm³ for a cavity's volume).

    A model's efforts and displacements are in its actuators' own units (a cavity's: the
    pressure impulse h·p in Pa·s, its volume in m³); the units above are a cable's.
    """

    effector_free: np.ndarray
    effector_response: np.ndarray
    actuator_free: np.ndarray
    actuator_response: np.ndarray
    displacement_bounds: np.ndarray
    effort_bounds: np.ndarray
    commanded: np.ndarray
    displacement_unit: float = 1e-3

    def effectors(self, efforts: np.ndarray) -> np.ndarray:
        """(P, 3) the effectors the linearized step reaches with ``efforts``, m."""
        return self.effector_free + (self.effector_response @ efforts).reshape(-1, 3)

    def displacements(self, efforts: np.ndarray) -> np.ndarray:
        """(A,) the actuator displacements it reaches, m."""
        return self.actuator_free + self.actuator_response @ efforts


@dataclass(frozen=True)
class InverseSolution:
    """What :func:`solve_inverse` found.

    Attributes:
        efforts: (A,) λ, N·s.
        displacements: (A,) the actuators' displacements the step reaches, m.
        effector_error: mean distance of the predicted effectors to their targets, m.
        relaxation: largest relaxation σ of a displacement bound, in the actuators' unit
            (m for a cable; 0: all held).
        status: ``"optimal"``, ``"relaxed"`` (σ above ``RELAXATION_TOLERANCE``
            displacement units) or
            ``"failed"`` (the solver returned nothing: the efforts are then zero, the safe
            actuation).
        solve_time: wall time of the QP, s.
        kkt_residual: the largest of the returned point's primal residual, dual residual
            and duality gap, in the QP's scaled units (lengths in mm, :func:`_qp`); NaN
            when it failed.
    """

    efforts: np.ndarray
    displacements: np.ndarray
    effector_error: float
    relaxation: float
    status: str
    solve_time: float
    kkt_residual: float


def solve_inverse(
    problem: InverseProblem,
    targets: np.ndarray,
    solver: str = "piqp",
    epsilon: float = 1e-3,
    tolerance: float = 1e-10,
) -> InverseSolution:
    """Solve the inverse QP (module docstring) for effector ``targets`` (P, 3), m.

    Args:
        solver: one of :data:`QP_SOLVERS`.
        epsilon: weight ε of the effort regularization, ≥ 0.
        tolerance: the solver's primal and dual feasibility tolerance.
    """
    if solver not in QP_SOLVERS:
        raise ValueError(f"solver must be one of {QP_SOLVERS}, got {solver!r}")
    if not (np.isfinite(epsilon) and epsilon >= 0):
        raise ValueError(f"epsilon must be finite and >= 0, got {epsilon}")
    targets = np.asarray(targets, dtype=float)
    if targets.shape != problem.effector_free.shape or not np.isfinite(targets).all():
        raise ValueError(
            f"targets must be finite with shape {problem.effector_free.shape}, got {targets.shape}"
        )
    qp, c = _qp(problem, targets, epsilon)
    start = time.perf_counter()
    result = qpsolvers.solve_problem(qp, solver=solver, **_tolerances(solver, tolerance))
    elapsed = time.perf_counter() - start
    n = problem.actuator_free.size
    if not result.found or result.x is None or not np.isfinite(result.x).all():
        efforts, relaxation, status, kkt = np.zeros(n), 0.0, "failed", math.nan
    else:
        kkt = max(result.primal_residual(), result.dual_residual(), abs(result.duality_gap()))
        efforts = np.clip(result.x[:n] / c, *problem.effort_bounds.T)
        relaxed = float(max(result.x[n:].max(initial=0.0), 0.0))
        relaxation = relaxed * problem.displacement_unit
        status = "relaxed" if relaxed > RELAXATION_TOLERANCE else "optimal"
    error = np.linalg.norm(problem.effectors(efforts) - targets, axis=1).mean()
    return InverseSolution(
        efforts, problem.displacements(efforts), float(error), relaxation, status, elapsed, kkt
    )


def _qp(
    problem: InverseProblem, targets: np.ndarray, epsilon: float
) -> tuple[qpsolvers.Problem, float]:
    """The QP in z = (c·λ, σ/U) with effector lengths in L = 1 mm, displacements in the
    problem's unit U and the efforts scaled by c so that W_ea's largest column has unit
    norm: the solvers' tolerances then mean the same on any robot. Returns the problem and
    c, 1/(N·s)."""
    unit = problem.displacement_unit
    w_ea, w_aa = problem.effector_response / LENGTH_UNIT, problem.actuator_response / unit
    n = w_aa.shape[0]
    hessian = w_ea.T @ w_ea
    c = float(np.sqrt(max(hessian.diagonal().max(), 1e-300)))
    w_ea, w_aa, hessian = w_ea / c, w_aa / c, hessian / c**2
    offset = (problem.effector_free - targets).ravel() / LENGTH_UNIT
    scale = np.abs(hessian).sum(axis=1).max() / max(np.abs(w_aa).sum(axis=1).max(), 1e-300)
    P = np.zeros((2 * n, 2 * n))
    P[:n, :n] = hessian + epsilon * scale * 0.5 * (w_aa + w_aa.T)
    P[n:, n:] = RELAXATION_PRICE * len(targets) * np.eye(n)
    q = np.concatenate([w_ea.T @ offset, np.zeros(n)])
    low, high = problem.displacement_bounds.T / unit
    free = problem.actuator_free / unit
    G = np.block([[w_aa, -np.eye(n)], [-w_aa, -np.eye(n)]])
    h = np.concatenate([high - free, free - low])
    lb = np.concatenate([c * problem.effort_bounds[:, 0], np.zeros(n)])
    ub = np.concatenate([c * problem.effort_bounds[:, 1], np.full(n, np.inf)])
    return qpsolvers.Problem(P, q, G, h, lb=lb, ub=ub), c


def _tolerances(solver: str, tolerance: float) -> dict[str, float]:
    """Each solver's own names for the feasibility tolerances."""
    if solver == "piqp":
        return {"eps_abs": tolerance, "eps_rel": 0.0}
    return {"primal_tol": tolerance, "dual_tol": tolerance}
