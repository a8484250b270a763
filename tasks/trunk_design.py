"""The Trunk robot (the paper's robot, SI units): its geometry, cables, beam proxy and
scene. ``trunk_design`` and ``trunk_scene`` build the RobotDesign and Scene of the
CubePush task (``tasks/trunk.py``).

Where this model departs from the authors' scene, and why:

- The cube starts resting on the floor (centre y = floor + 0.04 m) rather than 5 mm above
  it as in the authors' scene, so an episode does not begin with a drop.
- Cables 0–3 are the long cables at +y, +z, −y, −z; cables 4–7 the short ones, same order.
- The proxy's nominal beams are derived from the body, not copied from the authors'
  calibration (their 14.3 / 62.7 MPa on a 10 mm section is 3–80× stiffer than the
  silicone and crushed the 4.2 g cube in contact): two halves of 0.0975 m, 7 segments
  each, E = 3 MPa on a circular section of the body's radius at the half's midpoint
  (11 mm, 7 mm). Curvature limits are first-order cable estimates, stroke / (mean cable
  radius × length): ≈ 20 1/m for the base half (short + long cables), ≈ 26 1/m for the
  tip half (long cable). Calibration against the FEM refines all of these. A DoF's
  curvature rate limit is what the cables realizing it can drive: commanded alone from 0
  to κ_max, its slowest cable (stroke rate 0.1 m/s, :func:`cable_curvature_map`) needs
  0.156 s on the base half and 0.095 s on the tip half; calibration may slow a DoF (the
  body lags its cables) but never make it faster than that (``calibration.SCALE_RANGE``).
- 7 segments per half, not the authors' 15 (31 frames): a 13.9 mm segment's chord
  departs from the arc by ℓ²κ/8 = 0.36 mm at the fitted 15 1/m, an order below the
  proxy's calibration error, and fewer segments make a cheaper step (the measured errors
  and speeds: ``leaderboards/calibration.md``, ``leaderboards/speed.md``;
  ``benchmarks/rtf.py --env-kwargs '{"n_segments": 8}'`` runs the former 8).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from softproxy_bench.design import (
    BaseSlide,
    Beam,
    BendingDoF,
    Cable,
    Floor,
    Material,
    RigidBox,
    RobotDesign,
    Scene,
    SurfaceMesh,
    TaperedCylinderBody,
)

__all__ = ["cable_curvature_map", "tapered_cylinder_surface", "trunk_design", "trunk_scene"]

LENGTH = 0.195  # m
RADIUS_BASE, RADIUS_TIP = 0.013, 0.005  # m
MASS = 0.042  # kg
FLOOR_Y = -0.055  # m, top face of the floor
CUBE_SIZE = (0.04, 0.08, 0.04)  # m
N_STATE_POINTS = 16
BASE_RANGE = (-0.200, 0.0)  # m, the base's travel along x; it rests at 0
# How far from the base the cube's centre can be pushed: the trunk's surface reaches
# LENGTH + RADIUS_TIP = 0.200 m, and the centre of a cube lies at most half its
# footprint's diagonal (0.028 m) beyond a point the trunk touches; 0.228 m, rounded up.
REACH = 0.23  # m


def _radius(x: np.ndarray | float) -> np.ndarray | float:
    """Outer radius of the body at distance x from the base, m."""
    return RADIUS_BASE + (RADIUS_TIP - RADIUS_BASE) * np.asarray(x) / LENGTH


def tapered_cylinder_surface(
    length: float = LENGTH,
    radius_start: float = RADIUS_BASE,
    radius_end: float = RADIUS_TIP,
    n_rings: int = 40,
    n_around: int = 16,
) -> SurfaceMesh:
    """Closed triangle surface of a tapered cylinder along +x from x = 0 (m)."""
    x = np.linspace(0.0, length, n_rings)
    radius = radius_start + (radius_end - radius_start) * x / length
    phi = np.linspace(0.0, 2 * np.pi, n_around, endpoint=False)
    ring = np.stack(
        [
            np.repeat(x, n_around),
            np.outer(radius, np.cos(phi)).ravel(),
            np.outer(radius, np.sin(phi)).ravel(),
        ],
        axis=1,
    )
    vertices = np.vstack([ring, [[0.0, 0.0, 0.0], [length, 0.0, 0.0]]])
    i = np.arange(n_rings - 1)[:, None] * n_around
    a = np.arange(n_around)[None]
    b = (a + 1) % n_around
    p00, p01, p10, p11 = i + a, i + b, i + n_around + a, i + n_around + b
    side = np.concatenate(
        [np.stack([p00, p01, p11], -1).reshape(-1, 3), np.stack([p00, p11, p10], -1).reshape(-1, 3)]
    )
    c0, c1 = len(ring), len(ring) + 1
    last = (n_rings - 1) * n_around
    cap0 = np.stack([np.full(n_around, c0), b[0], a[0]], axis=1)
    cap1 = np.stack([np.full(n_around, c1), last + a[0], last + b[0]], axis=1)
    return SurfaceMesh(vertices=vertices, faces=np.concatenate([side, cap0, cap1]))


def _cable_path(angle_index: int, end_x: float, n: int = 12) -> np.ndarray:
    x = np.linspace(0.0, end_x, n)
    r = 0.010 - 0.041 * x  # m: 10 mm at the base, converging toward the axis
    direction = [(0, 1, 0), (0, 0, 1), (0, -1, 0), (0, 0, -1)][angle_index]
    return np.column_stack([x, r * direction[1], r * direction[2]])


def trunk_design(n_segments: int = 7) -> RobotDesign:
    """The Trunk: 0.195 m tapered silicone cylinder, 8 cables, base slide (the paper's)."""
    half = LENGTH / 2
    # Mass split by volume of the two frusta (mass ∝ ∫ r² dx).
    x = np.linspace(0.0, LENGTH, 2001)
    area = _radius(x) ** 2
    first = np.trapezoid(area[:1001], x[:1001]) / np.trapezoid(area, x)
    young = 3e6  # Pa, the silicone's modulus

    def dofs(kappa_max: float) -> tuple[BendingDoF, ...]:
        # Unlimited until _limit_by_cables gives each DoF its cables' rate.
        return tuple(
            BendingDoF(toward=t, curvature_max=kappa_max, curvature_rate=math.inf)
            for t in ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
        )

    beams = (
        Beam(
            name="base_half",
            length=half,
            n_segments=n_segments,
            section_radius=float(_radius(half / 2)),
            young=young,
            mass=MASS * first,
            radius_start=RADIUS_BASE,
            radius_end=float(_radius(half)),
            dofs=dofs(20.0),
        ),
        Beam(
            name="tip_half",
            length=half,
            n_segments=n_segments,
            section_radius=float(_radius(1.5 * half)),
            young=young,
            mass=MASS * (1 - first),
            radius_start=float(_radius(half)),
            radius_end=RADIUS_TIP,
            dofs=dofs(26.0),
            parent="base_half",
        ),
    )
    cables = tuple(
        Cable(f"{kind}_{k}", _cable_path(k, end_x), stroke_max=stroke, rate=0.1)
        for kind, end_x, stroke in (("long", 0.184, 0.030), ("short", 0.091, 0.015))
        for k in range(4)
    )
    return RobotDesign(
        name="Trunk",
        material=Material(young=3e6, poisson=0.3, density=MASS / _volume()),
        mass=MASS,
        beams=_limit_by_cables(beams, cables),
        surface=tapered_cylinder_surface(),
        body=TaperedCylinderBody(LENGTH, RADIUS_BASE, RADIUS_TIP),
        cables=cables,
        base=BaseSlide(axis=(1.0, 0.0, 0.0), range=BASE_RANGE, rate=0.5),
        friction=0.9,
        # The silicone on the cube, as the FEM has it: calibration fits the proxy's floor
        # contact, which it sees, and must not carry that fit (1.35) to the cube, which it
        # does not (a grippier trunk flings the cube farther than the FEM does).
        object_friction=0.9,
    )


def cable_curvature_map(beams: tuple[Beam, ...], cables: tuple[Cable, ...]) -> np.ndarray:
    """(C, D) matrix of ∂stroke/∂κ, m²: cable c's shortening per unit curvature of bending
    DoF d in the constant-curvature model, ∫ (p(x)·t_d) dx over the part of DoF d's beam
    that cable c spans, with p(x) the cable's offset from the axis and t_d the direction
    DoF d bends toward. The beams run along +x from the base (the Trunk's skeleton)."""
    starts = np.cumsum([0.0] + [beam.length for beam in beams])
    result = np.zeros((len(cables), sum(len(beam.dofs) for beam in beams)))
    for c, cable in enumerate(cables):
        path = np.asarray(cable.path)
        x = np.linspace(path[0, 0], path[-1, 0], 2001)
        offset = np.column_stack([np.interp(x, path[:, 0], path[:, k]) for k in (1, 2)])
        d = 0
        for b, beam in enumerate(beams):
            inside = (x >= starts[b]) & (x <= starts[b + 1])
            for dof in beam.dofs:
                toward = np.asarray(dof.toward, dtype=float)[1:]
                if inside.sum() > 1:
                    result[c, d] = np.trapezoid(offset[inside] @ toward, x[inside])
                d += 1
    return result


def _limit_by_cables(beams: tuple[Beam, ...], cables: tuple[Cable, ...]) -> tuple[Beam, ...]:
    """``beams`` with each bending DoF's curvature rate (1/(m·s)) the fastest its cables
    drive: commanded alone, DoF d moves cable c by |∂s_c/∂κ_d| per unit curvature at c's
    stroke rate (m/s), so its configuration is realized no faster than
    min_c rate_c / |∂s_c/∂κ_d|."""
    stroke_map = np.abs(cable_curvature_map(beams, cables))
    stroke_rate = np.array([cable.rate for cable in cables])
    with np.errstate(divide="ignore"):
        rates = iter(np.min(stroke_rate[:, None] / stroke_map, axis=0))
    return tuple(
        replace(
            beam, dofs=tuple(replace(dof, curvature_rate=float(next(rates))) for dof in beam.dofs)
        )
        for beam in beams
    )


def _volume() -> float:
    """Volume of the tapered body, m³."""
    r0, r1 = RADIUS_BASE, RADIUS_TIP
    return np.pi * LENGTH * (r0**2 + r0 * r1 + r1**2) / 3


def trunk_scene(floor_friction: float = 0.3) -> Scene:
    """Floor at y = −0.055 m, gravity −y, the 4.2 g cube resting on the floor at +z.

    Args:
        floor_friction: Coulomb coefficient between the cube and the floor.
    """
    cube_y = FLOOR_Y + CUBE_SIZE[1] / 2
    return Scene(
        gravity=(0.0, -9.81, 0.0),
        floor=Floor(point=(0.0, FLOOR_Y, 0.0), normal=(0.0, 1.0, 0.0)),
        objects=(
            RigidBox("cube", CUBE_SIZE, 0.0042, (0.100, cube_y, 0.045), friction=floor_friction),
        ),
    )
