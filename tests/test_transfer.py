"""The inverse QP and the transfer env: bounds, optimality, identification, tracking."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
from softproxy_bench.backends.fem.cable_robot import CableRobot
from softproxy_bench.backends.fem.pneumatic_robot import PneumaticRobot
from softproxy_bench.tasks.multigait import multigait_design, multigait_scene
from softproxy_bench.tasks.trunk import trunk_design, trunk_scene

import softproxy_bench  # noqa: F401  (registers the IDs)
from softproxy_bench import registry
from softproxy_bench.inverse import QP_SOLVERS, InverseProblem, solve_inverse

NO_CUBE = dataclasses.replace(trunk_scene(), objects=())


def random_problem(rng: np.random.Generator, n_points: int = 6, n_actuators: int = 4):
    """A problem of the inverse model's shape: W_aa = J Jᵀ-like PSD, W_ea coupled to it."""
    basis = rng.normal(size=(3 * n_points + n_actuators, n_actuators)) * 0.05
    w_ea, w_aa = basis[: 3 * n_points], basis[3 * n_points :] @ basis[3 * n_points :].T
    w_aa += 1e-3 * np.eye(n_actuators)
    free = rng.uniform(-1e-3, 1e-3, n_actuators)
    window = np.stack([free - rng.uniform(0, 2e-3, n_actuators), free + 1e-3], axis=1)
    return InverseProblem(
        effector_free=rng.normal(size=(n_points, 3)) * 0.01,
        effector_response=w_ea,
        actuator_free=free,
        actuator_response=w_aa,
        displacement_bounds=window,
        effort_bounds=np.tile([0.0, np.inf], (n_actuators, 1)),
        commanded=free,
    )


@pytest.mark.parametrize("solver", QP_SOLVERS)
def test_bounds_hold_and_the_solution_is_optimal_on_fuzzed_targets(solver):
    """Targets from reachable to 1 m away: efforts never below their bound, displacements
    within the window wherever it is held, and the KKT residual at noise level."""
    rng = np.random.default_rng(0)
    for k in range(40):
        problem = random_problem(rng)
        scale = (1e-4, 1e-2, 1.0)[k % 3]
        targets = problem.effector_free + rng.normal(size=problem.effector_free.shape) * scale
        solution = solve_inverse(problem, targets, solver=solver)
        if solution.status == "failed":
            assert solver == "daqp"  # cycling on a degenerate problem, reported, efforts 0
            np.testing.assert_array_equal(solution.efforts, 0.0)
            continue
        assert (solution.efforts >= 0).all()
        low, high = problem.displacement_bounds.T
        slack = solution.relaxation + 1e-9
        assert (solution.displacements >= low - slack).all()
        assert (solution.displacements <= high + slack).all()
        assert solution.kkt_residual < 1e-6


def test_a_reachable_target_is_reached_exactly():
    """Targets that some admissible efforts produce are met, to 0.1 µm (the interior-point
    solver's tolerance, 1e-10 in mm, leaves a KKT residual ~1e-8 as qpsolvers measures it)."""
    rng = np.random.default_rng(1)
    problem = random_problem(rng)
    efforts = np.array([0.01, 0.0, 0.02, 0.005])
    reached = problem.displacements(efforts)
    window = np.stack([reached - 1e-3, reached + 1e-3], axis=1)
    problem = dataclasses.replace(problem, displacement_bounds=window)
    solution = solve_inverse(problem, problem.effectors(efforts), epsilon=0.0)
    assert solution.status == "optimal"
    assert solution.effector_error < 1e-7
    np.testing.assert_allclose(solution.efforts, efforts, atol=1e-6)


def test_unreachable_window_gives_the_closest_admissible_actuation_and_a_flag():
    """A window that no effort reaches (free displacement above it, efforts can only raise
    it) is relaxed, flagged, and the efforts stay at their bound."""
    rng = np.random.default_rng(2)
    problem = random_problem(rng)
    problem = dataclasses.replace(
        problem, displacement_bounds=problem.actuator_free[:, None] - np.array([3e-3, 2e-3])
    )
    solution = solve_inverse(problem, problem.effector_free)
    assert solution.status == "relaxed"
    assert solution.relaxation == pytest.approx(2e-3, rel=1e-3)
    assert (solution.efforts >= 0).all()


def test_bad_arguments_name_the_parameter():
    problem = random_problem(np.random.default_rng(3))
    with pytest.raises(ValueError, match="solver must be one of"):
        solve_inverse(problem, problem.effector_free, solver="osqp")
    with pytest.raises(ValueError, match="epsilon must be"):
        solve_inverse(problem, problem.effector_free, epsilon=-1.0)
    with pytest.raises(ValueError, match="targets must be finite with shape"):
        solve_inverse(problem, np.full_like(problem.effector_free, np.nan))
    with pytest.raises(ValueError, match="kp must be"):
        gym.make("Trunk-Transfer-v0", kp=-0.1)


def test_step_before_reset_is_refused():
    with pytest.raises(RuntimeError, match="reset"):
        gym.make("Trunk-Transfer-v0").unwrapped.step(np.zeros(5, dtype=np.float32))


def test_identification_recovers_a_known_actuation():
    """The FEM driven by known strokes (at half the cables' rate, so that a one-step lag
    can be caught up); the inverse model, given the skeleton points that resulted as
    targets, follows them within 0.5 mm (mean over points, every step) and recovers the
    pulling cables' strokes within 2 % of their range."""
    design = trunk_design()
    slow = dataclasses.replace(
        design, cables=tuple(dataclasses.replace(c, rate=c.rate / 2) for c in design.cables)
    )
    driven, tracking = CableRobot(slow, NO_CUBE), CableRobot(design, NO_CUBE)
    command = np.zeros(9)
    command[0], command[5], command[-1] = 0.02, 0.01, -0.02  # long +y, short +z, base
    driven.actuate(command)
    tracking.actuate(np.r_[np.zeros(8), command[-1]])
    errors = []
    for _ in range(60):
        driven.step(1)
        target = driven.skeleton_points()
        tracking.step_inverse(lambda problem, t=target: solve_inverse(problem, t).displacements)
        errors.append(np.linalg.norm(tracking.skeleton_points() - target, axis=1).mean())
    assert max(errors) < 0.5e-3
    pulling = driven.cable_tensions > 1.0  # N
    assert pulling[[0, 5]].all()
    ranges = np.array([c.stroke_max for c in design.cables])
    np.testing.assert_array_less(
        np.abs(tracking.strokes - driven.strokes)[pulling], 0.02 * ranges[pulling]
    )


def test_an_inverse_step_leaves_the_cables_to_the_inverse_model():
    """In ``step_inverse`` only the base ramps toward the last ``actuate`` command, at its
    rate; the cables move only as the inverse model says. A model that keeps the held
    strokes leaves them at 0 however far the command asks them to go."""
    robot = CableRobot(trunk_design(), NO_CUBE)
    command = np.zeros(9)
    command[1], command[4], command[-1] = 0.02, 0.01, -0.02  # long +z, short +y, base (m)
    robot.actuate(command)
    for _ in range(3):
        robot.step_inverse(lambda problem: problem.commanded)
    np.testing.assert_array_equal(robot.strokes, 0.0)
    base_rate = trunk_design().base.rate  # m/s
    assert robot.actuation[-1] == pytest.approx(-3 * base_rate * robot.dt, rel=1e-12)


def test_pneumatic_identification_recovers_known_volumes_and_holds_the_window():
    """The Multigait FEM inflating three cavities at half their rate; the inverse model
    (the converged step's sensitivity to its volumes), given the skeleton points that
    resulted as targets, follows them within 0.5 mm (mean over points, every step) and
    recovers the volumes within 2 % of their range; a target 5 cm away gets volumes within
    the step's window."""
    design = multigait_design()
    slow = dataclasses.replace(
        design, cavities=tuple(dataclasses.replace(c, rate=c.rate / 2) for c in design.cavities)
    )
    driven = PneumaticRobot(slow, multigait_scene(), resolution=0.75)
    tracking = PneumaticRobot(design, multigait_scene(), resolution=0.75)
    high = np.array([c.volume_max for c in design.cavities])
    driven.actuate(high * np.array([1.0, 0.0, 1.0, 0.0, 1.0]))
    errors = []
    for _ in range(12):
        driven.step(1)
        target = driven.skeleton_points()
        tracking.step_inverse(lambda problem, t=target: solve_inverse(problem, t).displacements)
        errors.append(np.linalg.norm(tracking.skeleton_points() - target, axis=1).mean())
    assert max(errors) < 0.5e-3
    np.testing.assert_array_less(
        np.abs(tracking.commanded_volumes - driven.commanded_volumes), 0.02 * high
    )
    before = tracking.commanded_volumes
    far = tracking.skeleton_points() + np.array([0.05, 0.0, 0.05])
    problem = tracking.step_inverse(lambda p: solve_inverse(p, far).displacements)
    low, up = problem.displacement_bounds.T
    applied = tracking.commanded_volumes
    assert (applied >= low).all() and (applied <= up).all()
    step = np.array([c.rate for c in design.cavities]) * tracking.dt
    assert (np.abs(applied - before) <= step * (1 + 1e-9)).all()


def test_transfer_has_the_proxy_spaces_and_is_deterministic():
    """Same spaces as the proxy (the same policy runs unchanged); the same seed and
    actions give the same transfer, bit for bit."""
    proxy = gym.make("Trunk-Proxy-v0")
    runs = []
    for _ in range(2):
        env = gym.make("Trunk-Transfer-v0")
        assert env.action_space == proxy.action_space
        assert env.observation_space == proxy.observation_space
        obs, info = env.reset(seed=3)
        assert env.observation_space.contains(obs)
        trace = [obs]
        for action in ([1, -1, 0.5, 0, 0.9], [0, 1, -1, 0.5, 1.0]):
            obs, reward, _, _, info = env.step(np.array(action, dtype=np.float32))
            trace += [obs, [reward, info["tracking_error"]], info["actuation"]]
        runs.append(np.concatenate([np.ravel(t) for t in trace]))
        assert {"tracking_error", "actuation", "qp_status", "proxy_distance"} <= set(info)
    np.testing.assert_array_equal(runs[0], runs[1])


def test_transfer_env_passes_gymnasiums_checker():
    from gymnasium.utils.env_checker import check_env

    check_env(gym.make("Trunk-Transfer-v0").unwrapped, skip_render_check=True)


def test_scripted_push_transferred_moves_the_fem_cube_toward_the_goal():
    """The scripted push run through the closed loop brings the FEM's cube closer to the
    goal, and the FEM follows the proxy within millimetres."""
    env = gym.make("Trunk-Transfer-v0")
    policy = registry.load_agent("scripted").policy(gym.make("Trunk-Proxy-v0"))
    obs, info = env.reset(seed=10_001)
    policy.reset(10_001)
    start = info["distance"]
    tracking = []
    for _ in range(12):
        obs, _, terminated, truncated, info = env.step(policy(obs))
        assert not info["diverged"]
        tracking.append(info["tracking_error"])
        if terminated or truncated:
            break
    assert info["distance"] < 0.5 * start
    assert np.mean(tracking) < 5e-3


def test_scripted_gait_transferred_walks_the_fem_forward():
    """The scripted gait's first five switches (rear legs, centre, front legs, rear legs
    released) run through the closed loop walk the FEM forward by at least half what the
    proxy walks (the reversed gait walks backward), and the FEM follows the realigned
    proxy within 3 % of the robot's length. On a coarse mesh (resolution 0.75) to keep the
    test short."""
    env = gym.make("Multigait-Transfer-v0", fem_options={"resolution": 0.75})
    policy = registry.load_agent("scripted").policy(gym.make("Multigait-Proxy-v0"))
    obs, info = env.reset(seed=0)
    policy.reset(0)
    tracking = []
    for _ in range(5):
        obs, _, _, truncated, info = env.step(policy(obs))
        assert not truncated, info.get("diverged_reason")
        tracking.append(info["tracking_error"])
    assert info["forward_distance"] > 0.5 * info["proxy_forward_distance"] > 0
    assert max(tracking) < 0.03 * env.unwrapped.task.characteristic_length


def test_cli_refuses_an_unknown_transfer_id(capsys):
    from softproxy_bench.cli import main

    assert main(["transfer", "Trunk-Proxy-v0", "--episodes", "1"]) == 2
    assert "unknown transfer ID 'Trunk-Proxy-v0'" in capsys.readouterr().err
