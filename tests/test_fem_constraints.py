"""FEM constraints: Coulomb friction thresholds, pull-only cables, rigid contacts."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from softproxy_bench.backends.fem import FEMSimulation, Material, TetMesh
from softproxy_bench.backends.fem.cable_robot import CableRobot
from softproxy_bench.backends.fem.ipc_floor import FloorContact
from softproxy_bench.backends.fem.linsolve import make_solver
from softproxy_bench.backends.fem.pgs_constraints import (
    ConstraintSet,
    add_floor_contacts,
    solve_constraints,
)
from softproxy_bench.tasks.trunk import trunk_design, trunk_scene

from softproxy_bench.design import Floor

MU = 0.5  # tan θ* = 0.5: θ* = 26.57°


def implicit_euler_slide(theta_deg: float, duration: float, dt: float, alpha: float) -> float:
    """Distance (m) a rigid block slides in ``duration`` s with a = g (sin θ − μ cos θ)
    (Coulomb) under implicit Euler with Rayleigh mass damping α (1/s): vₖ = (vₖ₋₁ + h a) /
    (1 + hα), x = h Σ vₖ. Beyond ½ a t² by (n + 1)/n, less the damping's ~α t/3."""
    theta = np.radians(theta_deg)
    a = 9.81 * (np.sin(theta) - MU * np.cos(theta))
    v, x = 0.0, 0.0
    for _ in range(round(duration / dt)):
        v = (v + dt * a) / (1 + dt * alpha)
        x += dt * v
    return x


def slide_on_incline(theta_deg: float, duration: float = 0.4) -> float:
    """Distance (m) a soft block slides down a plane tilted by θ in ``duration`` s."""
    mesh = TetMesh.box(size=(0.02, 0.02, 0.01), cells=(3, 3, 2))
    sim = FEMSimulation(mesh, Material(young=1e6, poisson=0.3, density=1000.0), dt=0.01)
    theta = np.radians(theta_deg)
    sim.gravity = 9.81 * np.array([np.sin(theta), 0.0, -np.cos(theta)])
    floor = Floor(point=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0))
    nodes = np.unique(mesh.boundary_faces())
    start = sim.positions[:, 0].mean()
    warm: dict = {}
    for _ in range(round(duration / sim.dt)):
        system = sim.begin_step()
        rows = ConstraintSet(3 * mesh.n_nodes, 0)
        add_floor_contacts(
            rows, floor, nodes, system.free_positions, system.free_velocities, sim.dt, MU, 1e-3
        )
        impulse, *_ = solve_constraints(system, rows, [], [], tol=1e-6, warm_start=warm)
        system.commit(impulse)
    return sim.positions[:, 0].mean() - start


@pytest.mark.parametrize("theta", [20.0, 25.6])
def test_block_sticks_below_friction_angle(theta):
    """Below tan θ = μ static friction holds: only elastic creep, far under 0.1 mm."""
    assert abs(slide_on_incline(theta)) < 1e-4


@pytest.mark.parametrize("theta", [27.6, 35.0])
def test_block_slides_above_friction_angle(theta):
    """Above it the block slides as a rigid block under Coulomb friction, integrated as
    the FEM integrates (:func:`implicit_euler_slide`, α = 0.1 1/s), within 1 %: near θ*
    the net force is a small difference, so at 27.6° this checks the friction force itself
    to ≈ 0.05 % (measured +0.06 % and 0.00 %; against ½ a t², +1.1 %); the rest is the
    block's elastic start-up."""
    expected = implicit_euler_slide(theta, 0.4, dt=0.01, alpha=0.1)
    assert slide_on_incline(theta, 0.4) == pytest.approx(expected, rel=0.01)


def slide_on_barrier_floor(theta_deg: float, duration: float = 0.4) -> float:
    """As :func:`slide_on_incline` on the floating bodies' floor (IPC barrier, smoothed
    friction, :class:`FloorContact`), the block set on it at rest at t = 0: its first step
    has no lagged normal impulse to bound friction with."""
    mesh = TetMesh.box(size=(0.02, 0.02, 0.01), cells=(3, 3, 2))
    sim = FEMSimulation(mesh, Material(young=1e6, poisson=0.3, density=1000.0), dt=0.01)
    A = sim.begin_step(solve=False).matrix
    sim.reset()
    contact = FloorContact(mesh.n_nodes, A, sim.dt, make_solver(None), height=0.0, mu=MU)
    theta = np.radians(theta_deg)
    sim.gravity = 9.81 * np.array([np.sin(theta), 0.0, -np.cos(theta)])
    nodes = np.unique(mesh.boundary_faces())
    start = sim.positions[:, 0].mean()
    for _ in range(round(duration / sim.dt)):
        step = sim.begin_step(solve=False)
        x, v = sim.positions, sim.velocities
        candidates = nodes[x[nodes, 2] + sim.dt * v[nodes, 2] < 1e-3]
        result = contact.solve(step.matrix, step.rhs, x, v, sim.dt, candidates)
        step.commit(velocity_change=result.velocity_change)
        contact.commit(result)
    return sim.positions[:, 0].mean() - start


@pytest.mark.parametrize("theta", [20.0, 25.6])
def test_barrier_floor_holds_a_block_set_on_it_below_the_friction_angle(theta):
    """From the first contact step: only the smoothed friction's creep (ε_v = 0.1 mm/s),
    under 0.1 mm in 0.4 s (a first step without friction slid 0.65 and 5.0 mm)."""
    assert abs(slide_on_barrier_floor(theta)) < 1e-4


@pytest.mark.parametrize("theta", [27.6, 35.0])
def test_barrier_floor_slides_a_block_set_on_it_as_coulomb(theta):
    """Above the friction angle, from the first contact step: as a rigid block under
    Coulomb friction integrated as the FEM integrates (:func:`implicit_euler_slide`) within
    1 % (measured +0.19 % and +0.02 %; a first step without friction over-slid +109 % at
    27.6°)."""
    expected = implicit_euler_slide(theta, 0.4, dt=0.01, alpha=0.1)
    assert slide_on_barrier_floor(theta, 0.4) == pytest.approx(expected, rel=0.01)


@pytest.fixture(scope="module")
def trunk():
    return CableRobot(trunk_design(), trunk_scene(), dt=0.01, resolution=2)


@pytest.mark.parametrize(
    "cable, side", [(0, (0, 1, 0)), (1, (0, 0, 1)), (2, (0, -1, 0)), (3, (0, 0, -1))]
)
def test_pulling_a_cable_bends_the_trunk_toward_it(trunk, cable, side):
    trunk.reset()
    start = trunk.skeleton_points()[-1].copy()
    command = np.zeros(9)
    command[cable] = 0.015
    trunk.actuate(command)
    trunk.step(20)
    moved = trunk.skeleton_points()[-1] - start
    side = np.asarray(side, dtype=float)
    assert moved @ side > 0.02, f"tip moved {moved} for cable {cable}"


def test_cables_only_pull_and_never_exceed_stroke_or_rate(trunk):
    """Commands stay within stroke and rate; a cable holds its length but never pushes.

    A cable is a pull-only tendon at its commanded stroke s: its path may shorten (slack,
    zero tension) but never get longer than ℓ₀ − s. Antagonists at s = 0 therefore hold
    their side, as position-controlled motors do.
    """
    trunk.reset()
    design = trunk.design
    rate_step = np.array([c.rate for c in design.cables]) * trunk.dt
    command = np.zeros(9)
    command[[1, 5]] = 1.0  # beyond the stroke limits: clipped to 30 mm and 15 mm
    previous = trunk.strokes
    worst = 0.0
    for k in range(40):
        if k == 25:
            command[[1, 5]] = 0.0  # release
        trunk.actuate(command)
        trunk.step(1)
        strokes = trunk.strokes
        assert np.all(np.abs(strokes - previous) <= rate_step + 1e-12)
        assert np.all((strokes >= 0) & (strokes <= [c.stroke_max for c in design.cables]))
        assert np.all(trunk.cable_tensions >= 0.0)
        excess = strokes - trunk.achieved_strokes()  # > 0: path longer than allowed
        worst = max(worst, float(excess.max()))
        slack = excess < -1e-4
        assert np.all(trunk.cable_tensions[slack] == 0.0)
        previous = strokes
    # The length is enforced on its linearization over the step: 20 µm.
    assert worst < 2e-5, worst


def test_cube_pushed_by_fem_trunk_moves_and_stays_on_floor(trunk):
    trunk.reset()
    start = trunk.object_pose("cube")
    command = np.zeros(9)
    command[1] = 0.02
    trunk.actuate(command)
    trunk.step(30)
    end = trunk.object_pose("cube")
    assert end[2] - start[2] > 0.005
    assert end[1] == pytest.approx(start[1], abs=5e-4)


def test_trunk_mesh_convergence_under_full_long_cable_pull():
    """Default mesh (912 nodes) against the 2× refined one (5734 nodes): the tip at the
    end of a full 30 mm pull of the long +z cable agrees within 5 % of the length.

    Measured: 6.6 mm (3.4 %). Later the curled trunk, squeezed by its taut antagonists,
    falls sideways — a bifurcation whose side depends on the mesh, so the comparison is
    made at the end of the pull (0.3 s at the 0.1 m/s rate limit).
    """
    design, scene = trunk_design(), dataclasses.replace(trunk_scene(), objects=())
    tips = []
    for resolution in (2, 4):
        sim = CableRobot(design, scene, dt=0.03, resolution=resolution)
        command = np.zeros(9)
        command[1] = 0.03
        sim.actuate(command)
        sim.step(10)
        assert sim.strokes[1] == pytest.approx(0.03)
        tips.append(sim.skeleton_points()[-1])
    assert np.linalg.norm(tips[0] - tips[1]) < 0.05 * design.body.length
