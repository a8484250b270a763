"""The pneumatic Multigait on the FEM: floor contact, friction, cavities (coarse mesh)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from softproxy_bench.backends.fem.pneumatic_robot import PneumaticRobot
from softproxy_bench.tasks.multigait import GAIT, WalkForward

RESOLUTION = 0.5  # 1 872 nodes: the physics asserted here does not need the fine mesh
DT = 0.02


def robot(friction: float = 0.7) -> tuple[WalkForward, PneumaticRobot]:
    task = WalkForward(friction=friction)
    return task, PneumaticRobot(task.design, task.scene, dt=DT, resolution=RESOLUTION)


def mass_centre(sim: PneumaticRobot) -> np.ndarray:
    return sim.fem.masses @ sim.fem.positions / sim.fem.masses.sum()


def test_resting_body_is_carried_by_the_floor_within_the_barrier_gap():
    """At rest on the floor, the normal impulses carry the weight (Σ λ_z / h = m g to
    0.5 %), no node sinks below the floor by more than the barrier's gap d̂, and the
    body does not slide (friction holds it: creep < ε_v · t)."""
    task, sim = robot()
    start = mass_centre(sim)
    sim.step(round(0.6 / DT))
    weight = task.design.mass * 9.81
    carried = sim.last_solve.impulses[:, 2].sum() / DT
    assert carried == pytest.approx(weight, rel=5e-3)
    assert sim.fem.positions[:, 2].min() > -sim.contact.dhat
    drift = np.hypot(*(mass_centre(sim) - start)[:2])
    assert drift < sim.contact.eps_v * sim.time


@pytest.mark.parametrize(
    ("ratio", "azimuth"), [(0.97, 0.0), (1.03, 0.0), (0.97, 30.0), (1.03, 30.0)]
)
def test_slab_on_an_incline_sticks_below_and_slides_above_the_friction_angle(ratio, azimuth):
    """Gravity tilted by θ, tan θ = ``ratio`` μ (μ = 0.7, θ* = 35.0°), downhill at
    ``azimuth`` degrees from the slab's long axis (30°: oblique to the mesh's rows), the
    slab set on the floor at rest from t = 0, 0.4 s: the threshold lies within 3 % of
    tan θ* = μ (Coulomb), whatever the direction (the friction cone is isotropic), and the
    slab moves downhill (within 0.5° of the azimuth).

    Below, static friction holds: the smoothed law leaves a creep at the speed s where
    f(s) = 2s/ε − s²/ε² = tan θ/μ, s = ε (1 − √(1 − tan θ/μ)) = 0.083 mm/s (ε = 0.1 mm/s),
    within 5 % (measured +1.1 %). Above, the slab slides as a rigid block with
    a = g (sin θ − μ cos θ) under implicit Euler and the Rayleigh mass damping α = 0.1 1/s,
    vₖ = (vₖ₋₁ + h a)/(1 + hα), x = h Σ vₖ (5 % beyond ½ a t² over 20 steps), within 1 %
    (measured −0.11 %: the friction force within 3e-5 of μ m g cos θ); a μ 1 % higher would slide
    it 33 % less.
    """
    task = WalkForward()
    mu, gravity = task.design.friction, 9.81
    theta = np.arctan(ratio * mu)
    downhill = np.array([np.cos(np.radians(azimuth)), np.sin(np.radians(azimuth))])
    along = gravity * np.sin(theta) * downhill
    tilted = replace(task.scene, gravity=(along[0], along[1], -gravity * np.cos(theta)))
    sim = PneumaticRobot(task.design, tilted, dt=DT, resolution=RESOLUTION)
    start = mass_centre(sim)
    steps = round(0.4 / DT)
    sim.step(steps)
    displacement = (mass_centre(sim) - start)[:2]
    moved = float(displacement @ downhill)
    heading = np.degrees(np.arctan2(displacement[1], displacement[0]))
    assert heading == pytest.approx(azimuth, abs=0.5)
    if ratio < 1.0:
        eps = sim.contact.eps_v
        velocity = (sim.fem.masses @ sim.fem.velocities[:, :2]) / sim.fem.masses.sum()
        speed = float(velocity @ downhill)
        assert speed < eps
        assert speed == pytest.approx(eps * (1.0 - np.sqrt(1.0 - ratio)), rel=0.05)
    else:
        a = gravity * (np.sin(theta) - mu * np.cos(theta))
        alpha = sim.fem.rayleigh[0]
        v = x = 0.0
        for _ in range(steps):
            v = (v + DT * a) / (1.0 + DT * alpha)
            x += DT * v
        assert moved == pytest.approx(x, rel=0.01)


def test_without_friction_the_mass_centre_does_not_move_horizontally():
    """With μ = 0 no horizontal force acts on the body, so its mass centre keeps its x and
    y through a whole gait cycle (to 0.1 µm, 1e-6 of its length: round-off and the
    Newton tolerance), whatever the cavities do."""
    task, sim = robot(friction=0.0)
    start = mass_centre(sim)
    for action in GAIT:
        sim.actuate(task.command(np.asarray(action), "fem"))
        sim.step(round(0.6 / DT))
    moved = mass_centre(sim) - start
    assert np.abs(moved[:2]).max() < 1e-7


def test_cavity_volume_tracks_the_command():
    """Inflating the rear pair to their largest growth over 0.6 s (ramped at the rate
    limit for 0.3 s), the others held at rest. Each step holds V(q) + ∇V(q)·(x − q) =
    V_rest + ΔV exactly (the pressure its multiplier, linearized at the predicted q = x₀ +
    h v₀): to round-off, 1e-12 of the span asserted (measured 6e-16). The true volume
    misses the command by that linearization's remainder, ½ (x − q)ᵀ ∇²V (x − q), second
    order in the step's velocity change: 0.19 % of the span on the ramp's first step,
    7.7e-9 at 0.6 s with the body settled, 1e-6 asserted."""
    task, sim = robot()
    sim.actuate(task.command(np.array([-1.0, -1.0, 1.0]), "fem"))
    span = np.array([c.volume_max for c in task.design.cavities])
    for _ in range(round(0.6 / DT)):
        q = sim.fem.positions + DT * sim.fem.velocities
        sim.step(1)
        moved = sim.fem.positions - q
        linearized = [c.volume(q) + (c.gradient(q) * moved[c.nodes]).sum() for c in sim.cavities]
        held = np.array(linearized) - sim.rest_volumes
        assert np.all(np.abs(held - sim.commanded_volumes) <= 1e-12 * span)
    commanded = sim.commanded_volumes
    np.testing.assert_array_equal(commanded, [0, 0, 0, span[3], span[4]])
    assert np.all(np.abs(sim.volume_growth() - commanded) <= 1e-6 * span)
    assert np.all(sim.pressures[3:] > 0)  # the inflated ones push


def body_frame(sim: PneumaticRobot, design) -> np.ndarray:
    """The nodes' positions with the spine's middle moved back onto its rest pose (a
    weightless free body drifts and turns as it inflates: the curl is read in its frame)."""
    rest, now = sim.mesh.nodes, sim.fem.positions
    spine = design.body.limb("spine")
    s, t = spine.local(rest[:, :2])
    middle = (np.abs(s - spine.length / 2) < 0.008) & (np.abs(t) < 0.01)
    a, b = rest[middle], now[middle]
    u, _, vt = np.linalg.svd((b - b.mean(0)).T @ (a - a.mean(0)))
    rotation = u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt  # rest -> now
    return (now - b.mean(0)) @ rotation + a.mean(0)


def leg_curvature(sim: PneumaticRobot, design, leg: str) -> float:
    """Curvature (1/m, negative: the tip curls down) of a leg's bottom centreline in the
    body's frame: twice the quadratic coefficient of its nodes' height over their rest
    distance along it."""
    limb = design.body.limb(leg)
    rest, now = sim.mesh.nodes, body_frame(sim, design)
    s, t = limb.local(rest[:, :2])
    line = (np.abs(t) < 0.004) & (rest[:, 2] < 1e-9) & (s > 0.004) & (s < limb.length)
    return 2.0 * np.polyfit(s[line], now[line, 2], 2)[0]


def test_stiff_bottom_layer_turns_inflation_into_a_downward_curl():
    """Weightless and clear of the floor, the front-left cavity inflated alone to
    1.5e-6 m³ (default mesh, dt = 0.01 s, 0.6 s) curls its leg down; with the bottom
    layer as soft as the body the same inflation bends it up instead (the roof then
    stretches less than the floor it balloons). Measured in the body's frame: −23.7 and
    +32.3 1/m; the volume growth within 0.25 % of the command."""
    from softproxy_bench.design import Floor, Scene

    weightless = Scene(gravity=(0.0, 0.0, 0.0), floor=Floor((0.0, 0.0, -1.0), (0.0, 0.0, 1.0)))
    design = WalkForward().design
    soft = replace(design, body=replace(design.body, bottom_material=design.material))
    curvature = {}
    for name, variant in (("stiff", design), ("soft", soft)):
        sim = PneumaticRobot(variant, weightless, dt=0.01, resolution=1)
        command = np.zeros(5)
        command[1] = variant.cavities[1].volume_max
        sim.actuate(command)
        sim.step(60)
        assert abs(sim.volume_growth()[1] - command[1]) < 0.05 * command[1]
        curvature[name] = leg_curvature(sim, variant, "front_left")
    assert curvature["stiff"] < -12.0, curvature
    assert curvature["soft"] > 0.0, curvature


WALK_RESOLUTION = 0.75  # 2 680 nodes: at 0.5 one element spans a chamber's height


def forward_after_a_cycle(sequence, friction: float = 0.7) -> float:
    """The mass centre's x after one cycle of ``sequence`` from rest, m (the task's
    forward distance; dt = 0.02 s)."""
    task = WalkForward(friction=friction)
    sim = PneumaticRobot(task.design, task.scene, dt=DT, resolution=WALK_RESOLUTION)
    start = sim.mass_centre()[0]
    for action in sequence:
        sim.actuate(task.command(np.asarray(action), "fem"))
        sim.step(round(0.6 / DT))
    return float(sim.mass_centre()[0] - start)


def test_nodes_the_prediction_misses_are_kept_above_the_floor():
    """With a contact margin of 1 nm the predicted positions name no candidate for a body
    let go 0.5 mm above the floor, yet the first step drops it 3.9 mm: the nodes ending
    under the floor join the candidates and the step is solved again, so no node passes
    below the barrier's gap (it would end the next step as "started below the floor")."""
    task = WalkForward()
    sim = PneumaticRobot(task.design, task.scene, dt=DT, resolution=RESOLUTION, contact_margin=1e-9)
    sim.fem.set_state(positions=sim.fem.positions + np.array([0.0, 0.0, 0.5e-3]))
    sim.step(5)
    assert sim.fem.positions[:, 2].min() > -sim.contact.dhat
    assert sim.last_solve.active.any()


def test_a_step_beyond_the_validated_range_is_refused():
    task = WalkForward()
    with pytest.raises(ValueError, match=r"dt = 0.04 s exceeds .* 0.03 s: the largest step"):
        PneumaticRobot(task.design, task.scene, dt=0.04, resolution=RESOLUTION)
    with pytest.raises(ValueError, match="newton_tol must be > 0"):
        PneumaticRobot(task.design, task.scene, dt=0.03, resolution=RESOLUTION, newton_tol=0.0)


def test_newton_steps_walk_the_gait_at_dt_beyond_the_linear_limit():
    """At dt = 0.03 s the linearly implicit step blew up within the gait's fifth env step
    (|v| > 1 m/s); there the step is implicit Euler solved by Newton, and one gait cycle
    walks as far as the linear step at dt = 0.01 s (resolution 0.75, measured: +1.123
    against +1.142 mm, 1.7 % apart; at resolution 1 +1.024 against +1.015 mm)."""
    task = WalkForward()
    distances = {}
    for dt in (0.01, 0.03):
        sim = PneumaticRobot(task.design, task.scene, dt=dt, resolution=0.75)
        start = sim.mass_centre()[0]
        iterations = 0
        for action in GAIT:
            sim.actuate(task.command(np.asarray(action), "fem"))
            for _ in range(round(0.6 / dt)):
                sim.step(1)
                iterations = max(iterations, sim.newton_iterations)
        assert np.linalg.norm(sim.fem.velocities, axis=1).max() < 0.01  # at rest again
        assert (iterations > 0) == (dt > 0.02)  # Newton only beyond the linear limit
        distances[dt] = sim.mass_centre()[0] - start
    assert distances[0.01] > 0.5e-3
    assert distances[0.03] == pytest.approx(distances[0.01], rel=0.05)


def test_gait_walks_forward_by_friction():
    """One cycle of the paper's gait (``GAIT``) moves the body forward (+x); the same switches in
    reverse order do not (they move it backward); without friction the gait makes no
    net progress (< 10 %: the mass centre moves only by the floor's friction). Measured
    at this setting: +1.21 and −1.01 mm, μ = 0 −6e-7 mm (at the default mesh and
    dt = 0.01 s: see benchmarks/multigait_walk.py)."""
    forward = forward_after_a_cycle(GAIT)
    assert forward > 0.1e-3, forward
    assert forward_after_a_cycle(GAIT[::-1]) < 0.0
    assert abs(forward_after_a_cycle(GAIT, friction=0.0)) < 0.1 * forward
