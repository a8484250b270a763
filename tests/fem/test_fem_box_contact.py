"""A rigid box's corners and edges against a coarsely meshed FEM surface.

The block's surface nodes are 10 mm apart: a box resting on a corner or an edge between
them meets no node with its faces, so only ``add_box_surface_contacts`` holds it up — a
cube on a corner its corner–triangle rows, a beam lying on an edge across the block (its
corners beyond the block) its edge–edge rows. A box balanced on a corner or an edge is an
inverted pendulum: its rotation is held (inertia scaled up) so that the contact, not the
tipping, is what is tested.
"""

from __future__ import annotations

import numpy as np
import pytest
from softproxy_bench.backends.fem import FEMSimulation, Material, TetMesh
from softproxy_bench.backends.fem.pgs_constraints import (
    ConstraintSet,
    ConstraintSolution,
    Surface,
    add_box_surface_contacts,
    add_node_body_contacts,
    solve_constraints,
)
from softproxy_bench.backends.fem.rigid import RigidBody, quat_to_matrix

from softproxy_bench.design import RigidBox

MU = 0.5  # tan θ* = 0.5: θ* = 26.57°
MARGIN = 1e-3  # m, CableRobot's contact margin
TOL = 1e-6  # m, its Gauss–Seidel tolerance on row values
DT = 0.01  # s
G = 9.81  # m/s²
MASS = 0.02  # kg
CELL = 0.01  # m, the block's node spacing
BLOCK = (0.04, 0.04, 0.02)  # m
HALF = 0.01  # m, half the boxes' cross-section
AT = (0.013, 0.016)  # m, where the lowest point rests: inside a top triangle


def turned(axis: tuple[float, float, float], angle: float) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a turn by ``angle`` (rad) about ``axis``."""
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    return np.r_[np.cos(angle / 2), np.sin(angle / 2) * axis]


# Size (m), orientation, the point that rests on the surface and the one whose depth is
# measured (box frame, m): a 20 mm cube corner-down (its body diagonal vertical), at its
# corner; a 120 mm beam turned 45° about x, on its lowest edge, its ends beyond the
# block's (by 16 mm or more over the slides here), measured midway between the node
# lines x = 0 and 10 mm.
POSES = {
    "corner": (
        (2 * HALF,) * 3,
        turned((1, -1, 0), np.arccos(1 / np.sqrt(3))),
        np.array([-HALF, -HALF, -HALF]),
        np.array([-HALF, -HALF, -HALF]),
    ),
    "edge": (
        (0.12, 2 * HALF, 2 * HALF),
        turned((1, 0, 0), np.pi / 4),
        np.array([0.0, -HALF, -HALF]),
        np.array([-0.008, -HALF, -HALF]),
    ),
}
TAGS = {"corner": "object-corner", "edge": "object-edge"}


class Scene:
    """The block (bottom fixed) and a box (:data:`POSES`) resting on it at :data:`AT`,
    on a slope of θ along x, stepped with the FEM robots' contacts."""

    def __init__(self, pose: str, theta_deg: float = 0.0) -> None:
        self.mesh = TetMesh.box(BLOCK, tuple(round(s / CELL) for s in BLOCK))
        theta = np.radians(theta_deg)
        gravity = G * np.array([np.sin(theta), 0.0, -np.cos(theta)])
        material = Material(young=1e6, poisson=0.3, density=1000.0)
        fixed = self.mesh.nodes[:, 2] < 1e-9
        self.sim = FEMSimulation(self.mesh, material, fixed=fixed, gravity=gravity, dt=DT)
        faces = self.mesh.boundary_faces()
        self.nodes = np.setdiff1d(faces, np.flatnonzero(fixed))
        self.surface = Surface.of(faces)
        size, quat, resting, self.probe = POSES[pose]
        centre = np.array([*AT, BLOCK[2]]) - quat_to_matrix(quat) @ resting
        self.box = RigidBody(RigidBox("box", size, MASS, tuple(centre)), gravity)
        self.box.quaternion = quat
        self.box.inertia = self.box.inertia * 1e6
        self.warm: dict = {}

    def step(self) -> tuple[ConstraintSet, ConstraintSolution]:
        """One step: free motion, contact rows at its end, PGS, commit."""
        system = self.sim.begin_step()
        x, v = system.free_positions, system.free_velocities
        motion = self.box.free_motion(DT)
        rows = ConstraintSet(3 * self.mesh.n_nodes, 6)
        add_node_body_contacts(rows, 0, self.box, motion, self.nodes, x, v, DT, MU, MARGIN)
        add_box_surface_contacts(rows, 0, self.box, motion, self.surface, x, v, DT, MU, MARGIN)
        solution = solve_constraints(system, rows, [self.box], [motion], TOL, self.warm)
        system.commit(velocity_change=solution.velocity_change)
        self.box.finish(DT, solution.rigid_impulses)
        return rows, solution

    def depth(self) -> float:
        """How far the box's probe point is below the deformed top surface, m.

        The surface's height there is interpolated on the top triangle whose (x, y)
        projection holds the point: a measure independent of the contact rows.
        """
        tip = self.box.position + quat_to_matrix(self.box.quaternion) @ self.probe
        corners = self.sim.positions[self.mesh.boundary_faces()]
        up = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])[:, 2] > 0
        for triangle in corners[up]:
            sides = (triangle[1:, :2] - triangle[0, :2]).T
            weights = np.linalg.solve(sides, tip[:2] - triangle[0, :2])
            weights = np.r_[1.0 - weights.sum(), weights]
            if weights.min() >= 0.0:
                return float(weights @ triangle[:, 2] - tip[2])
        raise AssertionError(f"no top triangle under {tip}")


def vertical_impulse(rows: ConstraintSet, solution: ConstraintSolution, kind: str) -> float:
    """The upward impulse on the box, N·s, of the contact blocks tagged ``kind``."""
    jacobian = rows.rigid_jacobian()
    total = 0.0
    for (start, size, _), tag in zip(rows.blocks, rows.tags, strict=True):
        if tag[0] == kind:
            block = slice(start, start + size)
            total += solution.result.impulses[block] @ jacobian[block, 2]
    return total


@pytest.mark.parametrize("pose", ["corner", "edge"])
def test_box_does_not_sink_between_coarse_nodes(pose):
    """Set on the surface between nodes, the cube's corner (the beam's edge) stays on it:
    within 10 µm over 0.3 s, where with node–face rows alone it sank until faces met nodes.

    10 µm: the rows hold their linearized gaps to ``TOL`` (1 µm); the surface turning
    under the box within a step adds an error of second order. That is ten times the
    former, a thousandth of the cell and a hundredth of the contact margin.
    """
    scene = Scene(pose)
    depths = []
    for _ in range(30):
        scene.step()
        depths.append(scene.depth())
    assert max(depths) < 1e-5, max(depths)


@pytest.mark.parametrize("pose", ["corner", "edge"])
def test_corner_or_edge_carries_the_box_weight(pose):
    """Settled, the box is held by its corner's (its edge's) contacts alone: their upward
    impulse over the last 20 steps averages m g per second to 0.1 %.

    Momentum: that mean is m g plus m Δv / (20 dt), Δv the box's velocity change across
    the window. Rows exact to ``TOL`` hold the settled box's height to ±TOL, so its speed
    to 2 TOL / dt and |Δv| to 4 TOL / dt: 4 TOL / (20 g dt²) = 2e-4 of m g. 0.1 % is five
    times that bound.
    """
    scene = Scene(pose)
    for _ in range(30):
        scene.step()
    impulses = [vertical_impulse(*scene.step(), TAGS[pose]) for _ in range(20)]
    assert np.mean(impulses) / DT == pytest.approx(MASS * G, rel=1e-3)


def slide_along_edge(theta_deg: float, duration: float = 0.3) -> float:
    """Distance (m) the beam, on its edge, slides along it down a surface tilted by θ in
    ``duration`` s."""
    scene = Scene("edge", theta_deg)
    start = scene.box.position[0]
    for _ in range(round(duration / DT)):
        scene.step()
    return scene.box.position[0] - start


@pytest.mark.parametrize("theta", [20.0, 25.6])
def test_box_edge_sticks_below_friction_angle(theta):
    """Below tan θ = μ the edge's static friction holds the beam: it creeps only
    elastically, far under 0.1 mm (with node–face rows alone it slid as it sank)."""
    assert abs(slide_along_edge(theta)) < 1e-4


@pytest.mark.parametrize("theta", [27.6, 30.0])
def test_box_edge_slides_above_friction_angle(theta):
    """Above it the beam slides on its edge with a = g (sin θ − μ cos θ) (Coulomb).

    The box's steps (velocity, then position) integrate a constant a to a dt² n(n+1)/2
    in n steps. 1 %: about the elastic creep the stick test bounds (0.1 mm) at 27.6°,
    and at most 0.16 % of the friction force (the net force is the small difference:
    4 % of the pull at 27.6°, 13 % at 30°). With node–face rows alone the edge sank into
    a V between nodes, whose two faces' normal loads (√2 times a flat contact's) stuck it.
    """
    n = 30
    a = G * (np.sin(np.radians(theta)) - MU * np.cos(np.radians(theta)))
    assert slide_along_edge(theta, n * DT) == pytest.approx(a * DT**2 * n * (n + 1) / 2, rel=0.01)
