"""Calibration of the proxies: the Trunk's shared configuration command, recovery of known
parameters, the shipped parameter records (Trunk and Multigait) and the CLI."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from softproxy_bench.tasks.multigait import WalkForward
from softproxy_bench.tasks.trunk import CubePush

import softproxy_bench  # noqa: F401
from softproxy_bench import calibration, cli
from softproxy_bench.params import load_params_file, nominal_params

BACKENDS = ("mujoco", "pybullet")
TASKS = {"Trunk-Proxy-v0": CubePush, "Multigait-Proxy-v0": WalkForward}
# The authors' calibration errors, % of the robot's length (the paper's results section).
AUTHORS_ERROR_PERCENT = {"Trunk-Proxy-v0": 5.2, "Multigait-Proxy-v0": 5.5}


class ShortTrunk(CubePush):
    """The Trunk with a short calibration trajectory: rest, two poses that load both
    halves in both planes, rest (two env steps each)."""

    def calibration_actions(self) -> np.ndarray:
        poses = [[0, 0, 0, 0], [1, 0, 1, 0], [0, 0, 0, 0], [0, -0.5, 0, 1], [0, 0, 0, 0]]
        return np.hstack([np.repeat(np.array(poses, float), 2, axis=0), np.ones((10, 1))])


def test_configuration_command_is_constant_curvature_inverse_kinematics():
    task = CubePush()
    stroke_max = np.array([c.stroke_max for c in task.design.cables])
    rest = task.configuration_command(np.array([0, 0, 0, 0, 1.0]))
    np.testing.assert_array_equal(rest, np.zeros(9))  # straight, base at 0
    # Base half toward +y: the +y cables pull, the −y ones are paid out as much.
    base_y = task.configuration_command(np.array([1, 0, 0, 0, 1.0]))[:8]
    assert base_y[0] > 0 and base_y[4] > 0 and base_y[[1, 3, 5, 7]] == pytest.approx(0)
    np.testing.assert_allclose(base_y[[2, 6]], -base_y[[0, 4]])
    # κ·∫r dx of the short cable over its 91 mm: r = 10 mm − 0.041 x.
    kappa = task.design.beams[0].dofs[0].curvature_max
    assert base_y[4] == pytest.approx(kappa * (0.010 * 0.091 - 0.041 * 0.091**2 / 2), rel=1e-3)
    # Tip half only: the short cables do not reach it.
    tip_z = task.configuration_command(np.array([0, 0, 0, 1, 1.0]))[:8]
    assert tip_z[1] > 0 > tip_z[3] and tip_z[4:] == pytest.approx(0)
    # S-shape: the long cable's base-half shortening outweighs its tip-half lengthening.
    s_shape = task.configuration_command(np.array([1, 0, -1, 0, 1.0]))[:8]
    assert 0 < s_shape[0] < base_y[0] and s_shape[2] < 0
    # Strokes stay in the FEM's range; the base follows the proxy's base command.
    corner = task.configuration_command(np.array([1, 1, 1, 1, -1.0]))
    assert np.all(np.abs(corner[:8]) <= stroke_max + 1e-12) and corner[8] == -0.2
    # The FEM env's own actuation still maps actions to [0, stroke_max].
    assert np.all(task.command(-np.ones(9), "fem")[:8] == 0)


def test_a_trunk_dof_ramps_as_fast_as_its_cables_drive_it():
    """Commanded alone from 0 to κ_max, a proxy DoF arrives when the FEM's slowest cable
    reaches its share of that configuration at its stroke rate, not sooner or later."""
    task = CubePush()
    stroke_rate = np.array([c.rate for c in task.design.cables])
    for d, (_, dof) in enumerate(task.design.bending_dofs):
        action = np.append(np.eye(4)[d], 1.0)
        cables_time = np.max(np.abs(task.configuration_command(action)[:8]) / stroke_rate)
        assert dof.curvature_max / dof.curvature_rate == pytest.approx(cables_time, rel=1e-6)


@pytest.mark.parametrize("backend", BACKENDS)
def test_shipped_trunk_parameters_are_no_faster_than_the_cables(backend):
    """Calibration may slow a DoF's ramp (the body lags its cables), never quicken it."""
    task = CubePush()
    nominal = nominal_params(task.design)
    shipped = load_params_file(task.params_file(backend))["params"]
    for name in (n for n in nominal if n.endswith("ramp_time")):
        assert shipped[name] >= nominal[name] * (1 - 1e-9), name


@pytest.mark.parametrize(("action", "axis", "sign"), [(0, 1, 1), (1, 2, -1), (3, 2, 1)])
def test_fem_env_configuration_bends_toward_the_commanded_side(action, axis, sign):
    env = gym.make(
        "Trunk-FEM-v0", command="configuration", dt=0.03, backend_options={"resolution": 1}
    )
    assert env.action_space == gym.make("Trunk-Proxy-v0").action_space
    env.reset(seed=0)
    rest = env.unwrapped.simulation.skeleton_points()[-1]
    command = np.zeros(5, np.float32)
    command[action], command[-1] = sign, 1.0
    for _ in range(2):
        env.step(command)
    tip = env.unwrapped.simulation.skeleton_points()[-1]
    assert sign * (tip - rest)[axis] > 0.03  # m: the tip swings by centimetres
    env.close()


def test_calibration_recovers_known_proxy_parameters():
    """A proxy fitted to the same proxy with known scales of its stiffness and curvature
    limits finds them (gravity sag tells the stiffness apart from the pre-curvature), and
    the fit carries over to the held-out trajectory. 70 trials in SCALE_RANGE's box
    (young 0.2–30, kappa 0.05–2). Young is seen through the sag alone, so its loss is
    shallow: fitting all the snapshots, 40 and 60 trials stop at ×1.83 (+15 %), 70 at
    ×1.65 (+3 %); the pre-curvature's scale comes out within 0.6 %. Young to 10 %."""
    task = ShortTrunk()
    groups = {"young": ("*.young",), "kappa": ("*.curvature_max",)}
    truth = {"young": 1.6, "kappa": 0.7}
    nominal = nominal_params(task.design)
    params = calibration.group_params(nominal, groups, truth)
    reference = calibration.proxy_trajectory(task, "mujoco", params)
    validation = calibration.proxy_trajectory(task, "mujoco", params, held_out=True)
    result = calibration.calibrate(
        task, "mujoco", 70, 0, reference=reference, validation=validation, groups=groups
    )
    assert result.scales["kappa"] == pytest.approx(truth["kappa"], rel=0.05), result.scales
    assert result.scales["young"] == pytest.approx(truth["young"], rel=0.1), result.scales
    assert result.validation_error < 0.05 * result.nominal_validation_error
    # The result holds the fitted parameters only: the others stay the design's.
    assert set(result.params) == {n for n in nominal if n.endswith(("young", "curvature_max"))}


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("name", TASKS)
def test_shipped_parameters_reproduce_their_errors(name, backend):
    """The record's parameters, run on the reference it was fitted to and on the held-out
    one it was validated on (both shipped beside it, quantized to 10 µm), give the errors
    it records; envs load them."""
    task = TASKS[name]()
    path = task.params_file(backend)
    record = load_params_file(path)
    errors = {}
    for key, held_out in (("reference", False), ("validation_reference", True)):
        trajectory = calibration.load_reference(path.parent / record[key])
        assert calibration.reference_digest(trajectory) == record[f"{key}_sha256"]
        errors[key] = calibration.proxy_errors(
            task, backend, record["params"], trajectory, held_out=held_out
        )
    surface, _ = errors["reference"]
    held_out, held_out_skeleton = errors["validation_reference"]
    assert surface.mean() == pytest.approx(record["optimization_error"], abs=2e-5)
    assert held_out.mean() == pytest.approx(record["validation_error"], abs=2e-5)
    assert held_out_skeleton.mean() == pytest.approx(record["skeleton_validation_error"], abs=2e-5)
    # On the poses it was fitted to, closer than the design's own values, and at least as
    # close as the authors' calibration (which they quote on their calibration poses). How
    # the fit carries over to the held-out actions is the leaderboard's to report: on the
    # Multigait it does not beat the design's values (both within 1 % of the length).
    assert record["optimization_error"] < record["nominal_optimization_error"]
    assert record["optimization_error_percent"] <= AUTHORS_ERROR_PERCENT[name]
    # An env loads the record over the design's own values (a record holds what was
    # fitted: the Multigait's friction stays the task's).
    design = nominal_params(TASKS[name]().design)
    env = gym.make(name, backend=backend)
    assert env.reset(seed=0)[1]["params"] == {**design, **record["params"]}
    nominal = gym.make(name, backend=backend, params="nominal")
    assert nominal.reset(seed=0)[1]["params"] == design


def test_multigait_record_leaves_friction_to_the_task():
    """The Multigait's μ is the task's argument: the shipped records do not fit it, so
    ``friction=0`` still turns friction off in an env that loads them."""
    for backend in BACKENDS:
        assert "friction" not in load_params_file(WalkForward().params_file(backend))["params"]
    env = gym.make("Multigait-Proxy-v0", friction=0.0)
    assert env.reset(seed=0)[1]["params"]["friction"] == 0.0


def test_cli_calibrate_writes_record_plot_and_reference(tmp_path, monkeypatch, capsys):
    task = ShortTrunk()
    trajectories = {
        held_out: calibration.proxy_trajectory(task, "mujoco", {}, held_out=held_out)
        for held_out in (False, True)
    }

    def fem_reference(task, dt=0.01, fem_options=None, cache=True, held_out=False):
        return trajectories[held_out]

    monkeypatch.setattr(calibration, "fem_reference", fem_reference)
    monkeypatch.setattr(cli.registry, "load_task", lambda name: ShortTrunk)
    argv = ["calibrate", "Trunk", "--trials", "2", "--sampler", "tpe", "--out", str(tmp_path)]
    assert cli.main([*argv, "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "% of length" in out and "validation" in out
    record = json.loads((tmp_path / "Trunk-mujoco.json").read_text())
    assert record["trials"] == 2 and record["seed"] == 0 and record["date"]
    assert set(record["params"]) == set(nominal_params(task.design))
    assert (tmp_path / "Trunk-mujoco.png").stat().st_size > 0
    for key, held_out in (("reference", False), ("validation_reference", True)):
        shipped = calibration.load_reference(tmp_path / record[key])
        expected = trajectories[held_out].surface
        np.testing.assert_allclose(shipped.surface, expected, atol=calibration.QUANTUM)


def test_revalidate_restates_errors_on_a_changed_proxy_and_keeps_the_fit(tmp_path):
    """A shipped record restated on the Trunk with 8 segments per half (the shipped one
    has 7): the parameters and the fit's provenance stay, the errors become that proxy's
    (reproduced by running it), the note says why; a record whose reference does not
    match its hash is refused."""
    shipped = load_params_file(CubePush().params_file("mujoco"))
    task = CubePush(n_segments=8)
    result = calibration.revalidate(task, "mujoco", "on 8 segments", out=tmp_path)
    record = load_params_file(tmp_path / "Trunk-mujoco.json")
    assert record["params"] == shipped["params"] and record["note"] == "on 8 segments"
    assert (record["trials"], record["seed"], record["loss"]) == (
        shipped["trials"],
        shipped["seed"],
        shipped["loss"],
    )
    # The structure changed the error (by 0.02 mm here), and the record holds the new one.
    assert abs(record["validation_error"] - shipped["validation_error"]) > 1e-6
    validation = calibration.load_reference(tmp_path / record["validation_reference"])
    held_out, _ = calibration.proxy_errors(
        task, "mujoco", record["params"], validation, held_out=True
    )
    assert record["validation_error"] == pytest.approx(held_out.mean(), abs=1e-12)
    assert result.validation_error == record["validation_error"]
    assert (tmp_path / "Trunk-mujoco.png").stat().st_size > 0

    class Moved(CubePush):
        def params_file(self, backend: str):
            copy = tmp_path / "moved" / f"Trunk-{backend}.json"
            copy.parent.mkdir(exist_ok=True)
            copy.write_text(json.dumps({**record, "reference_sha256": "0" * 64}))
            (copy.parent / record["reference"]).write_bytes(
                (CubePush().params_file(backend).parent / record["reference"]).read_bytes()
            )
            return copy

    with pytest.raises(ValueError, match="does not match its sha256"):
        calibration.revalidate(Moved(), "mujoco", "x", out=tmp_path / "other")
