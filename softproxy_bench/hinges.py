"""The bending hinges of a beam proxy, by one rule for every proxy backend.

Each segment hangs from its start frame by two hinges: about local z (bending toward
local +y) and about local −y (toward +z). The Euler–Bernoulli bending stiffness is lumped
at the joint, with the E·I about that hinge's axis (a rectangular section has two):

- k = E·I/ℓ inside a beam (ℓ the segment length);
- 2·E·I/ℓ where the segment is clamped, as it carries half a segment: a root, or a
  child beam leaving its parent at a kink (a connector, a splayed leg), the parent taken
  as rigid there;
- the series value of two half segments, 1 / (ℓ_p / (2·E·I_p) + ℓ / (2·E·I)), where a
  child beam continues its parent in line;
- none on a floating design's root segment: it is the free body the others hang from.

Damping is ``damping_time · k``; a step that integrates the spring (partly) explicitly
has a largest stable length (:func:`damping_step_limit`). Pre-curvature: the spring law
is linear in θ − θ_rest, so a curvature κ of a bending DoF moves a hinge's rest angle by
κ·Σ w·(n · a) over the shares (owner beam, w m) of beam length the hinge spans: its own
segment inside a beam, half of it at a root or kink, half a segment of each beam at an
in-line junction (the parent's counted backward from its start when the child leaves
from there). n = t × toward is the owner DoF's bending axis and a the hinge's, both in
world; with no load the frames then lie on the circular arc of curvature κ.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from softproxy_bench.design import Beam, RobotDesign
from softproxy_bench.skeleton import Skeleton

__all__ = ["DAMPING_STEP_LIMIT", "Hinge", "damping_step_limit", "segment_hinges"]

#: The largest step of an explicitly integrated hinge spring, in damping times τ: at 2τ
#: an overdamped hinge's relaxation stops decaying (it swings across its rest angle for
#: ever), beyond it grows; the margin keeps a decay.
DAMPING_STEP_LIMIT = 1.9


def damping_step_limit(damping_time: float, theta: float = 0.0) -> float:
    """The largest step h, s, at which a hinge of damping time τ (s) still relaxes, its
    damping implicit and its stiffness weighted θ in the implicit solve (0: explicit, as
    MuJoCo's ``implicitfast``; 1: backward Euler).

    Overdamped (the hinge's inertia negligible against C·h), each step scales the angle
    by 1 − h / (τ + θ·h), which stays in (−1, 1) while h (1 − 2θ) < 2τ: the bound
    2τ / (1 − 2θ) for θ < 1/2, none from θ = 1/2 on. Returned with the margin
    :data:`DAMPING_STEP_LIMIT` / 2 (inf where there is no bound).
    """
    if theta >= 0.5:
        return float("inf")
    return DAMPING_STEP_LIMIT * damping_time / (1.0 - 2.0 * theta)


@dataclass(frozen=True)
class Hinge:
    """One bending hinge at the start of a segment.

    Attributes:
        name: ``"y"`` (bending toward the frame's local +y) or ``"z"`` (toward +z).
        axis: the hinge axis in the segment's frame.
        stiffness: k, N·m/rad.
        damping: ``damping_time · k``, N·m·s/rad.
        drive: (n_bend,) the spring's torque per unit pre-curvature of each bending DoF
            (``design.bending_dofs`` order), N·m², k·Σ w·(n · a): the rest angle per unit
            curvature (rad·m) is ``drive / stiffness``.
    """

    name: str
    axis: tuple[float, float, float]
    stiffness: float
    damping: float
    drive: np.ndarray


class _Spans(NamedTuple):
    """How a segment's hinges meet the beams."""

    shares: list[tuple[int, float]]  # (beam index, w m) of beam length the hinges span
    clamped: bool
    series: tuple[Beam, float, np.ndarray] | None  # in line: (parent, ℓ_p m, rest frame)


def _spans(design: RobotDesign, skeleton: Skeleton, b: int, i: int) -> _Spans | None:
    """Where segment ``i`` of beam ``b`` hangs from (None: a floating root, no hinges)."""
    beams = design.beams
    beam = beams[b]
    ds = beam.length / beam.n_segments
    if i > 0:
        return _Spans([(b, ds)], False, None)
    if beam.parent is None:
        return None if design.floating else _Spans([(b, ds / 2)], True, None)
    p = [x.name for x in beams].index(beam.parent)
    parent = beams[p]
    rotation = skeleton.rotations[skeleton.beam_frames[b][0]]
    parent_rotation = skeleton.rotations[skeleton.beam_frames[p][0]]
    if abs(abs(parent_rotation[:, 0] @ rotation[:, 0]) - 1.0) < 1e-9:
        sign = -1.0 if beam.from_start else 1.0
        dsp = parent.length / parent.n_segments
        return _Spans([(p, sign * dsp / 2), (b, ds / 2)], False, (parent, dsp, parent_rotation))
    return _Spans([(b, ds / 2)], True, None)


def segment_hinges(design: RobotDesign, skeleton: Skeleton, b: int, i: int) -> list[Hinge]:
    """The two hinges at the start of segment ``i`` of beam ``b`` (none on a floating
    root's first segment), by the module docstring's rule; ``skeleton`` is the design's."""
    spans = _spans(design, skeleton, b, i)
    if spans is None:
        return []
    shares, clamped, series = spans
    beams = design.beams
    beam = beams[b]
    rotation = skeleton.rotations[skeleton.beam_frames[b][0]]
    ds = beam.length / beam.n_segments
    first_dof = np.cumsum([0] + [len(x.dofs) for x in beams])
    hinges = []
    for name, local_axis, world_axis, ei in (
        ("y", (0.0, 0.0, 1.0), rotation[:, 2], beam.bending_stiffnesses[0]),
        ("z", (0.0, -1.0, 0.0), -rotation[:, 1], beam.bending_stiffnesses[1]),
    ):
        if series is not None:
            parent, dsp, parent_rotation = series
            eip = parent.stiffness_about(parent_rotation, world_axis)
            k = 1.0 / (dsp / (2 * eip) + ds / (2 * ei))
        else:
            k = (2.0 if clamped else 1.0) * ei / ds
        drive = np.zeros(first_dof[-1])
        for owner, weight in shares:
            owner_rotation = skeleton.rotations[skeleton.beam_frames[owner][0]]
            for d, dof in enumerate(beams[owner].dofs):
                n = np.cross(owner_rotation[:, 0], np.asarray(dof.toward, dtype=float))
                drive[first_dof[owner] + d] += k * weight * float(n @ world_axis)
        hinges.append(Hinge(name, local_axis, k, beam.damping_time * k, drive))
    return hinges
