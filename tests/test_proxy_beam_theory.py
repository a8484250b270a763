"""Static sag of a clamped proxy beam against Euler–Bernoulli beam theory, on each backend.

The arc tests cannot see E·I (the pre-curvature torque E·I·κ against the hinge springs
E·I/ℓ gives θ = κℓ whatever E·I is); a weight against the springs does. A horizontal
cantilever of length L, bending stiffness E·I and weight w per length (w = m g / L, N/m),
with a point load P at its tip, sags at the tip, in linear theory, by

    δ_c = w L⁴ / (8 E I) + P L³ / (3 E I).

The proxy is a chain of n rigid segments of length ℓ = L / n, segment i hanging from a
hinge at its start (x_i = i ℓ) of stiffness 2 E I / ℓ at the clamped root and E I / ℓ
inside; each segment's mass sits at its capsule's centre, ℓ / 2 from its start, except a
free tip's capsule, which stops at e = max(ℓ − r, ℓ / 2) (r its collision radius), so
its mass sits (ℓ − e) / 2 farther in. Hinge i carries the moment of everything beyond
it: for the uniform load exactly the continuum's w (L − x_i)² / 2 (full capsules), and it
turns by that moment over its stiffness; summing θ_i (L − x_i) (the trapezoidal rule for
∫ M (L − x) / E I dx, whose error on this cubic is exactly its ℓ²/12 end-slope term)
gives the chain's linear sag

    uniform, full capsules:        δ = w L⁴ / (8 E I) · (1 + 1 / n²)
    uniform, shortened free tip:   δ = w L⁴ / (8 E I) · (1 + (1 − 2 min(r / ℓ, ½)) / n²)
    tip load:                      δ = P L³ / (3 E I) · (1 + 1 / (2 n²))

(7 segments: +2.04 %, +1.02 %; 15: +0.44 %, +0.22 %). A capsule at least half a segment
thick puts the free tip's mass at ℓ / 4, which cancels the uniform load's 1 / n² exactly.
The tip load is a short, stiff stub hanging from the tip along gravity (a kinked child
beam, clamped there): its weight with no moment at rest; as the tip turns by φ its
centre swings inward by a sin φ (a its depth, included); its own hinge's turn (< 1e-9
rad, 3e-12 of the sag) is neglected. pybullet's chain also carries ``HINGE_MASS`` at
every hinge frame (the link between a segment's two hinges): 0.02–0.14 % of these sags,
in its prediction.

Assertions, each case and backend, after settling (no frame moves by more than 1e-6 of
the sag over the last 0.5 s; measured: none moves at all):

- the frames on the chain's exact static equilibrium (the sums above with the moment arms
  of the deformed chain: the sag's geometric nonlinearity, −2e-5 of it at 0.5 % of L,
  −5e-4 at 2.5 %): sag and out-of-plane to 1e-5 of the tip sag (measured: MuJoCo ≤ 3e-12,
  pybullet ≤ 8e-8), along the beam to 1e-7 L (pybullet's poses are single precision:
  measured 1e-8 L; MuJoCo 1e-14 L);
- the tip sag within 1 % of δ_c wherever the chain's linear excess above is under 0.5 %
  (the rest, 7 thin or tip-loaded segments at +1.3 % and +1.8 %, are held to the chain
  alone).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from analytical import arc
from softproxy_bench.backends.mujoco import MujocoProxy
from softproxy_bench.backends.pybullet import PybulletProxy
from softproxy_bench.backends.pybullet.simulation import HINGE_MASS
from softproxy_bench.tasks.trunk_design import tapered_cylinder_surface, trunk_design

from softproxy_bench.design import Beam, Material, RobotDesign, Scene

G = 9.81  # m/s²
LENGTH = 0.1  # m, as one half of the Trunk
YOUNG = 3e6  # Pa, the Trunk's silicone
MASS = 0.01  # kg: a 0.52 mm (0.5 % of L) sag on the 10 mm round section
SECTION = 0.01  # m, the round section's radius
STUB = 0.002  # m, the tip load's stub length
DT = 0.01  # s
BACKENDS = {"mujoco": MujocoProxy, "pybullet": PybulletProxy}
DOWN, SIDE = np.array([0.0, 0.0, -1.0]), np.array([0.0, -1.0, 0.0])

# name: (segments, collision radius m, section, gravity direction, tip mass kg). The
# rectangle is 20 mm wide (local y) by 10 mm tall (local z): sideways 4× as stiff.
CASES = {
    "round-7-down": (7, SECTION, {"section_radius": SECTION}, DOWN, 0.0),
    "round-7-side": (7, SECTION, {"section_radius": SECTION}, SIDE, 0.0),
    "round-15-down": (15, SECTION, {"section_radius": SECTION}, DOWN, 0.0),
    "thin-7-down": (7, 0.001, {"section_radius": SECTION}, DOWN, 0.0),
    "thin-15-side": (15, 0.001, {"section_radius": SECTION}, SIDE, 0.0),
    "rectangle-7-down": (7, SECTION, {"section_size": (0.02, 0.01)}, DOWN, 0.0),
    "rectangle-7-side": (7, SECTION, {"section_size": (0.02, 0.01)}, SIDE, 0.0),
    "tip-load-7-down": (7, SECTION, {"section_radius": SECTION}, DOWN, MASS),
    "tip-load-15-side": (15, SECTION, {"section_radius": SECTION}, SIDE, MASS),
}


def cantilever(n, radius, section, gravity, tip_mass) -> RobotDesign:
    """A clamped horizontal beam along +x from the origin; with ``tip_mass`` > 0 a stub
    beam of that mass hangs from its tip along ``gravity`` (stiff: E × 100)."""
    beams = [
        Beam(
            name="beam",
            length=LENGTH,
            n_segments=n,
            young=YOUNG,
            mass=MASS,
            radius_start=radius,
            radius_end=radius,
            **section,
        )
    ]
    if tip_mass > 0:
        beams.append(
            Beam(
                name="stub",
                length=STUB,
                n_segments=1,
                young=100 * YOUNG,
                mass=tip_mass,
                radius_start=SECTION,
                radius_end=SECTION,
                section_radius=SECTION,
                parent="beam",
                axis=tuple(gravity),
            )
        )
    return RobotDesign(
        name="cantilever",
        material=Material(young=YOUNG, poisson=0.45, density=1000.0),
        mass=MASS + tip_mass,
        beams=tuple(beams),
        surface=tapered_cylinder_surface(LENGTH, SECTION, SECTION),
    )


def bending_stiffness(beam: Beam, gravity: np.ndarray) -> float:
    """E·I toward ``gravity`` (local y or z of a beam along +x), N·m²."""
    ei_y, ei_z = beam.bending_stiffnesses
    return ei_z if gravity[2] else ei_y


def tip_radius(beam: Beam) -> float:
    """Collision radius of the last segment's capsule, m (the backends taper it)."""
    n = beam.n_segments
    return beam.radius_start + (beam.radius_end - beam.radius_start) * (n - 0.5) / n


def chain_equilibrium(design: RobotDesign, ei: float, hinge_mass: float = 0.0):
    """The lumped-hinge chain's exact static frames under gravity (the module docstring):
    (along the beam, sag) of its n + 1 frames, m, by fixed-point iteration on the hinge
    angles (each pass shrinks the error by about (slope)², < 1e-3 here)."""
    beam, *stub = design.beams
    n, ds = beam.n_segments, beam.length / beam.n_segments
    offset = np.full(n, ds / 2)  # each segment's mass centre from its start, m
    if not stub:  # a free tip
        offset[-1] = max(ds - tip_radius(beam), ds / 2) / 2
    stiffness = np.full(n, ei / ds)
    stiffness[0] *= 2
    phi = np.zeros(n)  # each segment's angle below the horizontal, rad
    for _ in range(20):
        c, s = np.cos(phi), np.sin(phi)
        frames = np.concatenate([[0.0], np.cumsum(ds * c)])
        # (position along the beam m, weight N, last hinge carrying it) of every load.
        loads = [(frames[i] + offset[i] * c[i], beam.mass / n * G, i) for i in range(n)]
        loads += [(frames[i], hinge_mass * G, i) for i in range(n)]
        if stub:
            depth = max(STUB - stub[0].radius_end, STUB / 2) / 2
            weight = (stub[0].mass + hinge_mass) * G
            loads.append((frames[n] - depth * s[-1], weight, n - 1))
        moment = np.zeros(n)
        for x, weight, last in loads:
            moment[: last + 1] += weight * (x - frames[: last + 1])
        phi = np.cumsum(moment / stiffness)
    return frames, np.concatenate([[0.0], np.cumsum(ds * np.sin(phi))])


def continuum_sag(design: RobotDesign, ei: float) -> float:
    """Linear Euler–Bernoulli tip sag w L⁴ / (8 E I) + P L³ / (3 E I), m."""
    beam = design.beams[0]
    w = beam.mass * G / beam.length
    tip = sum(stub.mass for stub in design.beams[1:]) * G
    return w * beam.length**4 / (8 * ei) + tip * beam.length**3 / (3 * ei)


def chain_excess(design: RobotDesign, ei: float) -> float:
    """The linear chain's relative sag above the continuum's (the module docstring)."""
    beam = design.beams[0]
    n, ds = beam.n_segments, beam.length / beam.n_segments
    w, tip = beam.mass * G / beam.length, sum(s.mass for s in design.beams[1:]) * G
    uniform, point = w * beam.length**4 / (8 * ei), tip * beam.length**3 / (3 * ei)
    shortened = 0.0 if tip else 2 * min(tip_radius(beam) / ds, 0.5)
    return (uniform * (1 - shortened) / n**2 + point / (2 * n**2)) / (uniform + point)


def settled_frames(backend: str, design: RobotDesign, gravity: np.ndarray):
    """The beam's frame positions (n + 1, 3), m, at rest after 40 damping times, and
    how far any frame moved over the last 0.5 s, m."""
    sim = BACKENDS[backend](design, Scene(gravity=tuple(G * gravity)), DT)
    tau = max(beam.damping_time for beam in design.beams)
    sim.step(math.ceil(40 * tau / DT))
    before = sim.frames()[0].copy()
    sim.step(math.ceil(0.5 / DT))
    positions = sim.frames()[0][sim._skeleton.beam_frames[0]]
    moved = np.abs(sim.frames()[0] - before).max()
    sim.close()
    return positions, moved


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("case", CASES.values(), ids=CASES.keys())
def test_cantilever_sags_as_euler_bernoulli(backend, case):
    """Tip sag δ (m) against the chain's exact equilibrium (1e-5) and the continuum δ_c
    (1 %, where the chain's 1 / n² lumping excess is under 0.5 %): module docstring."""
    n, radius, section, gravity, tip_mass = case
    design = cantilever(n, radius, section, gravity, tip_mass)
    ei = bending_stiffness(design.beams[0], gravity)
    positions, moved = settled_frames(backend, design, gravity)
    along, sag = positions[:, 0], positions @ gravity
    tip = sag[-1]
    assert moved < 1e-6 * tip, f"not settled: moved {moved:.1e} m"
    hinge_mass = HINGE_MASS if backend == "pybullet" else 0.0
    chain_along, chain_sag = chain_equilibrium(design, ei, hinge_mass)
    out_of_plane = positions @ np.cross([1.0, 0.0, 0.0], gravity)
    error = np.abs(np.concatenate([sag - chain_sag, out_of_plane])).max()
    assert error < 1e-5 * tip, (
        f"frames {error / tip:.1e} of the sag off the chain's "
        f"(tip {tip:.6e} m, chain {chain_sag[-1]:.6e} m)"
    )
    assert np.abs(along - chain_along).max() < 1e-7 * LENGTH
    continuum = continuum_sag(design, ei)
    if chain_excess(design, ei) < 0.005:
        assert tip == pytest.approx(continuum, rel=0.01), f"{tip / continuum - 1:+.2%}"


@pytest.mark.parametrize("case", CASES.values(), ids=CASES.keys())
def test_chain_excess_is_the_derived_one(case):
    """The docstring's closed forms are the exact chain's in the small-load limit: at
    1e-4 of the case's load the nonlinearity leaves < 1e-11 of the sag, the tip stub's
    inward swing (linear in the load) 1.5e-8."""
    n, radius, section, gravity, tip_mass = case
    design = cantilever(n, radius, section, gravity, tip_mass)
    ei = 1e4 * bending_stiffness(design.beams[0], gravity)
    _, sag = chain_equilibrium(design, ei)
    linear = continuum_sag(design, ei) * (1 + chain_excess(design, ei))
    assert sag[-1] == pytest.approx(linear, rel=1e-7)


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_two_percent_stiffer_beam_fails_the_check(backend):
    """The checks see a 2 % stiffness error: E × 1.02 in the design against the
    predictions for the nominal E misses the chain by ≈ 2 % and the continuum by ≈ 2 %."""
    n, radius, section, gravity, tip_mass = CASES["round-15-down"]
    nominal = cantilever(n, radius, section, gravity, tip_mass)
    stiffer = dataclasses.replace(
        nominal, beams=(dataclasses.replace(nominal.beams[0], young=1.02 * YOUNG),)
    )
    ei = bending_stiffness(nominal.beams[0], gravity)
    positions, _ = settled_frames(backend, stiffer, gravity)
    tip = positions[-1] @ gravity
    hinge_mass = HINGE_MASS if backend == "pybullet" else 0.0
    chain = chain_equilibrium(nominal, ei, hinge_mass)[1][-1]
    assert tip / chain - 1 == pytest.approx(1 / 1.02 - 1, abs=2e-4)
    assert abs(tip / continuum_sag(nominal, ei) - 1) > 0.01


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_diagonal_precurvature_bends_in_its_plane(backend):
    """Both halves bent toward +y and +z at once (κ_y = κ_z = 12 1/m, |κ| = 17 1/m over
    the Trunk's 0.195 m, weightless): the frames lie on the planar arc of curvature |κ|
    toward (y + z)/√2, within the chord error of the straight segments (about
    (|κ|ℓ)²/24 of the length, 0.2 %; 0.5 % asked), and within 1 mm (0.5 % of the
    length) of its plane: 0.57 mm measured, the third-order residue of alternating the
    hinges' order.

    A segment's two hinges turned one after the other twist it by a·b/2 about its axis;
    summed along the chain, with every segment's hinges in the same order, that turned
    the tip 11.7 mm out of the plane on both backends.
    """
    design = trunk_design()
    sim = BACKENDS[backend](design, Scene(gravity=(0.0, 0.0, 0.0)), DT)
    component = 12.0
    sim.actuate(np.array([component] * 4 + [0.0]))
    sim.step(300)
    positions = sim.frames()[0]
    sim.close()
    x, y, z = np.eye(3)
    toward = (y + z) / math.sqrt(2)
    frames = np.concatenate([positions[f] for f in sim._skeleton.beam_frames])
    s = np.concatenate(
        [
            offset + np.linspace(0.0, beam.length, beam.n_segments + 1)
            for offset, beam in zip(
                np.cumsum([0.0] + [b.length for b in design.beams]), design.beams, strict=False
            )
        ]
    )
    expected, _ = arc(np.zeros(3), x, toward, math.sqrt(2) * component, s)
    out_of_plane = np.abs(frames @ np.cross(x, toward))
    assert out_of_plane.max() < 1e-3, f"{1e3 * out_of_plane.max():.2f} mm out of the plane"
    error = np.linalg.norm(frames - expected, axis=1).max()
    assert error < 0.005 * s[-1], f"{1e3 * error:.2f} mm from the arc"
