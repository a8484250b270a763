"""Rerun recordings (softproxy_bench.viz and the rollout/evaluate --rrd options), read back
with rerun's own loader; and seeded proxy parameter noise."""

from __future__ import annotations

import contextlib
import io
import itertools
import re
import types
from pathlib import Path

import gymnasium as gym
import numpy as np
import pyarrow as pa
import pytest
import rerun as rr
from rerun.chunk import Chunk, RrdReader
from rrd_files import chunks, times

from softproxy_bench import cli, evaluation, registry
from softproxy_bench.cli.transfer import transfer_logger
from softproxy_bench.viz import RecordEpisode, Recorder, substep_tap

TRUNK_POLICY = registry.load_agent("sb3-ppo").shipped()["Trunk-Proxy-v0"]


# Reading a recording back --------------------------------------------------------------


def values(entity: list[Chunk], component: str, static: bool) -> list:
    """Every row's value of ``component`` (e.g. ``Mesh3D:triangle_indices``), static or
    temporal rows only."""
    rows = []
    for chunk in entity:
        batch = chunk.to_record_batch()
        if chunk.is_static == static and component in batch.schema.names:
            rows += [v for v in batch.column(component).to_pylist() if v is not None]
    return rows


def frames_at(entity: list[Chunk], component: str, dt: float = 0.01) -> dict[int, np.ndarray]:
    """The temporal rows of ``component`` by physics step index (sim_time / dt)."""
    found = {}
    for chunk in entity:
        batch = chunk.to_record_batch()
        if not chunk.is_static and component in batch.schema.names:
            ns = batch.column("sim_time").cast(pa.int64()).to_numpy()
            for t, value in zip(ns, batch.column(component).to_pylist(), strict=True):
                if value is not None:
                    found[round(t / 1e9 / dt)] = np.array(value, dtype=np.float32)
    return dict(sorted(found.items()))


def blueprint_rows(path: Path) -> dict[str, list]:
    """Every component of the (single) blueprint in the file: name → values."""
    reader = RrdReader(path)
    (store,) = reader.blueprints()
    found: dict[str, list] = {}
    for chunk in reader.stream(store=store).to_chunks():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if ":" in name:
                found.setdefault(name, []).extend(batch.column(name).to_pylist())
    return found


def view_code(coordinates) -> list:
    return coordinates.as_arrow_array().to_pylist()


def printed(out: str, key: str) -> str:
    return next(line for line in out.splitlines() if line.startswith(key))[len(key) :].strip()


# rollout --rrd -------------------------------------------------------------------------


@pytest.fixture(scope="module")
def trunk_recording(tmp_path_factory) -> tuple[Path, str]:
    """``rollout Trunk-Proxy-v0 --agent scripted --steps 3 --rrd``, and what it printed."""
    path = tmp_path_factory.mktemp("rrd") / "trunk.rrd"
    argv = ["rollout", "Trunk-Proxy-v0", "--agent", "scripted", "--steps", "3"]
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert cli.main([*argv, "--rrd", str(path)]) == 0
    return path, out.getvalue()


def test_rollout_records_every_physics_step(trunk_recording):
    path, out = trunk_recording
    found = chunks(path)
    steps, substeps, dt = 3, 30, 0.01  # Trunk: 0.3 s env steps of 0.01 s physics steps
    for entity in ("surface", "skeleton", "cube"):
        component = {"surface": "Mesh3D:vertex_positions", "skeleton": "Points3D:positions"}
        at = times(found[f"/proxy/{entity}"], component.get(entity, "Boxes3D:centers"))
        # The reset's frame, then one per physics step: not one per env step.
        assert len(at) == steps * substeps + 1, entity
        np.testing.assert_allclose(np.diff(at), dt, atol=1e-9)
        assert at[-1] == pytest.approx(steps * 0.3)
    rewards = times(found["/proxy/scalars/reward"], "Scalars:scalars")
    np.testing.assert_allclose(rewards, [0.3, 0.6, 0.9], atol=1e-9)  # per env step
    assert "/proxy/goal" in found and "/proxy/scalars/distance" in found
    assert f"{steps * substeps + 1} frames of proxy/ at 100 Hz" in printed(out, "recording")
    assert printed(out, "policy").startswith("scripted, seed 0, 3 steps")


def test_mesh_triangles_and_colour_are_static_positions_per_frame(trunk_recording):
    path, _ = trunk_recording
    surface = chunks(path)["/proxy/surface"]
    faces = registry.task_design("trunk").surface.faces
    (static_faces,) = values(surface, "Mesh3D:triangle_indices", static=True)
    np.testing.assert_array_equal(np.array(static_faces), faces)
    assert values(surface, "Mesh3D:triangle_indices", static=False) == []
    assert len(values(surface, "Mesh3D:albedo_factor", static=True)) == 1
    assert values(surface, "Mesh3D:albedo_factor", static=False) == []
    assert values(surface, "Mesh3D:vertex_positions", static=True) == []
    frames = values(surface, "Mesh3D:vertex_positions", static=False)
    assert len(frames) == 91 and all(len(frame) == faces.max() + 1 for frame in frames)
    assert not np.allclose(frames[0], frames[-1])  # the trunk moved


def test_floor_up_axis_and_blueprint(trunk_recording):
    path, _ = trunk_recording
    found = chunks(path)
    scene = registry.load_task("trunk")().scene  # gravity −y, floor y = −0.055 m
    (code,) = values(found["/"], "ViewCoordinates:xyz", static=True)
    assert code == view_code(rr.ViewCoordinates.RIGHT_HAND_Y_UP)
    (corners,) = values(found["/floor"], "Mesh3D:vertex_positions", static=True)
    corners = np.array(corners)
    np.testing.assert_allclose(corners[:, 1], scene.floor.point[1], atol=1e-6)
    assert np.ptp(corners[:, 0]) > 0.2 and np.ptp(corners[:, 2]) > 0.2  # m, around the robot
    assert values(found["/floor"], "Mesh3D:triangle_indices", static=True) == [
        [[0, 1, 2], [0, 2, 3]]
    ]
    views = blueprint_rows(path)
    kinds = [k[0] for k in views["ViewBlueprint:class_identifier"]]
    assert sorted(kinds) == ["3D", "TimeSeries"]
    (plane,) = views["LineGrid3D:plane"]
    np.testing.assert_allclose(plane[0], [0.0, 1.0, 0.0, scene.floor.point[1]], atol=1e-6)
    queries = [rule for q in views["ViewContents:query"] for rule in q]
    assert "+ /floor" in queries and "+ /proxy/scalars/**" in queries


def test_multigait_is_z_up_and_a_stated_rate_thins_frames(tmp_path):
    path = tmp_path / "multigait.rrd"
    argv = ["rollout", "Multigait-Proxy-v0", "--agent", "scripted", "--steps", "2"]
    assert cli.main([*argv, "--rrd", str(path), "--rrd-rate", "20"]) == 0
    found = chunks(path)
    (code,) = values(found["/"], "ViewCoordinates:xyz", static=True)
    assert code == view_code(rr.ViewCoordinates.RIGHT_HAND_Z_UP)
    (corners,) = values(found["/floor"], "Mesh3D:vertex_positions", static=True)
    np.testing.assert_allclose(np.array(corners)[:, 2], 0.0, atol=1e-9)
    at = times(found["/proxy/surface"], "Mesh3D:vertex_positions")
    np.testing.assert_allclose(at, np.arange(0, 1.2 + 1e-9, 0.05), atol=1e-9)  # 20 Hz, 1.2 s


@pytest.mark.parametrize(
    ("env_name", "backend", "agent", "steps"),
    [
        ("Trunk-Proxy-v0", "mujoco", "random", 6),
        # Random actions drive pybullet's Trunk under the floor at once (the watchdog ends
        # the episode): the push heuristic keeps it valid.
        ("Trunk-Proxy-v0", "pybullet", "scripted", 4),
        ("Multigait-Proxy-v0", "mujoco", "random", 3),
        ("Multigait-Proxy-v0", "pybullet", "random", 1),  # 2 s per env step
    ],
)
def test_a_recorded_trajectory_is_bit_identical(tmp_path, env_name, backend, agent, steps):
    # Splitting sim.step(n) into n step(1) calls is not: the command ramps differ in
    # their last bits (pybullet's Multigait by 2e-6 m after 5 steps).
    def run(recorder: Recorder | None) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """The final state, and the surface after each env step."""
        env = gym.make(env_name, backend=backend)
        if recorder is not None:
            env = RecordEpisode(env, recorder)
        policy = registry.load_agent(agent).policy(env, seed=3)
        obs, _ = env.reset(seed=3)
        sim, surfaces = env.unwrapped.simulation, []
        for _ in range(steps):
            obs, _, terminated, truncated, _ = env.step(policy(obs))
            assert not (terminated or truncated)  # one episode throughout
            surfaces.append(sim.surface_vertices().copy())
        state = [obs, sim.surface_vertices(), sim.skeleton_points(), np.array([sim.time])]
        state += [sim.object_pose(o.name) for o in sim.scene.objects]
        state = [np.array(a, copy=True) for a in state]
        env.close()
        return state, surfaces

    path = tmp_path / "bits.rrd"
    recorder = Recorder(path)
    recorded, _ = run(recorder)
    recorder.close()
    plain, surfaces = run(None)
    for a, b in zip(plain, recorded, strict=True):
        np.testing.assert_array_equal(a, b)
    # The frames are the states the backend passes through: a skinned MuJoCo proxy's
    # positions after a step are those its last physics step started from (t − dt).
    frames = frames_at(chunks(path)["/proxy/surface"], "Mesh3D:vertex_positions")
    substeps, lag = gym.make(env_name).unwrapped.substeps, backend == "mujoco"
    assert len(frames) == steps * substeps + 1
    for k, surface in enumerate(surfaces, start=1):
        frame = frames[k * substeps - lag]
        np.testing.assert_array_equal(frame, surface.astype(np.float32))  # stored as f32
    shown = list(frames.values())
    moved = [not np.array_equal(a, b) for a, b in itertools.pairwise(shown)]
    assert np.mean(moved) > 0.5  # fresh reads, not a cached frame repeated


def test_the_fem_tap_is_bit_identical_and_rollout_with_fem_records_both(tmp_path, capsys):
    # One coarse FEM env for both runs: 10 physics steps of 0.03 s per env step.
    env = gym.make(
        "Trunk-FEM-v0", command="configuration", dt=0.03, backend_options={"resolution": 1}
    )
    action = np.full(env.action_space.shape, 0.5, dtype=np.float32)
    env.reset(seed=0)
    plain = env.step(action)[0]
    plain_vertices = env.unwrapped.simulation.surface_vertices().copy()
    seen: list[float] = []
    env.reset(seed=0)
    with substep_tap(env.unwrapped.simulation, seen.append) as tapped:
        taped = env.step(action)[0]
    assert tapped
    np.testing.assert_allclose(seen, np.arange(1, 11) * 0.03, atol=1e-12)
    np.testing.assert_array_equal(taped, plain)
    np.testing.assert_array_equal(env.unwrapped.simulation.surface_vertices(), plain_vertices)
    env.close()

    path = tmp_path / "both.rrd"
    argv = ["rollout", "Trunk-Proxy-v0", "--agent", "scripted", "--steps", "1", "--with-fem"]
    assert cli.main([*argv, "--rrd", str(path)]) == 0
    out = capsys.readouterr().out
    assert printed(out, "FEM").startswith("Trunk-FEM-v0, the same actions open loop")
    found = chunks(path)
    for prefix in ("proxy", "fem"):
        at = times(found[f"/{prefix}/surface"], "Mesh3D:vertex_positions")
        np.testing.assert_allclose(at, np.arange(31) * 0.01, atol=1e-9)
        assert len(values(found[f"/{prefix}/surface"], "Mesh3D:triangle_indices", True)) == 1
        assert f"/{prefix}/scalars/reward" in found
    names = [n[0] for n in blueprint_rows(path)["ViewBlueprint:display_name"]]
    assert sorted(names) == ["fem", "overlay", "proxy", "scalars"]


def test_with_fem_refuses_a_fem_id(capsys):
    assert cli.main(["rollout", "Trunk-FEM-v0", "--with-fem"]) == 2
    assert "give Trunk-Proxy-v0" in capsys.readouterr().err


def test_an_untapped_backend_is_recorded_once_per_env_step(tmp_path):
    class Foreign:
        """A third party's simulation that offers no ``tap_physics_steps``."""

        def __init__(self, sim) -> None:
            self._sim = sim

        def __getattr__(self, name: str):
            if name == "tap_physics_steps":
                raise AttributeError(name)
            return getattr(self._sim, name)

    env = gym.make("Trunk-Proxy-v0")
    env.unwrapped.simulation = Foreign(env.unwrapped.simulation)
    recorder = Recorder(tmp_path / "foreign.rrd")
    env = RecordEpisode(env, recorder)
    env.reset(seed=0)
    for _ in range(2):
        env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    env.close()
    recorder.close()
    at = times(chunks(tmp_path / "foreign.rrd")["/proxy/surface"], "Mesh3D:vertex_positions")
    np.testing.assert_allclose(at, [0.0, 0.3, 0.6], atol=1e-9)


# Policies: rollout and evaluate resolve them alike -------------------------------------


@pytest.mark.parametrize(
    ("argv", "agent", "path"),
    [
        (["--agent", "scripted"], "scripted", None),
        (["--policy", str(TRUNK_POLICY)], "sb3-ppo", TRUNK_POLICY),
    ],
)
def test_rollout_plays_the_policy_evaluate_scores(capsys, argv, agent, path):
    seed = 10_000
    assert cli.main(["rollout", "Trunk-Proxy-v0", "--seed", str(seed), *argv]) == 0
    out = capsys.readouterr().out
    env = gym.make("Trunk-Proxy-v0")
    policy = registry.load_agent(agent).policy(env, seed=seed, path=path)
    result = evaluation.evaluate(env, policy, episodes=1, seed=seed)
    env.close()
    assert printed(out, "return") == f"{result.mean_return:.4f}"
    assert f"{int(result.mean_length)} steps" in printed(out, "policy")
    assert printed(out, "policy").startswith(agent)


def test_rollout_keeps_zero_and_refuses_agent_with_policy(capsys):
    assert cli.main(["rollout", "Trunk-Proxy-v0", "--policy", "zero", "--steps", "2"]) == 0
    assert printed(capsys.readouterr().out, "return") == "0.0000"
    with pytest.raises(SystemExit):
        cli.main(["rollout", "Trunk-Proxy-v0", "--policy", "zero", "--agent", "scripted"])


def test_evaluate_records_the_first_episode_and_scores_as_without(tmp_path, capsys):
    argv = ["evaluate", "Trunk-Proxy-v0", "--agent", "scripted", "--episodes", "2"]
    assert cli.main(argv) == 0
    table = capsys.readouterr().out
    path = tmp_path / "eval.rrd"
    assert cli.main([*argv, "--rrd", str(path)]) == 0
    out = capsys.readouterr().out
    assert out.startswith(table)  # the recording changes no score
    env = gym.make("Trunk-Proxy-v0")
    policy = registry.load_agent("scripted").policy(env)
    first = evaluation.evaluate(env, policy, episodes=1, seed=10_000)
    env.close()
    at = times(chunks(path)["/proxy/surface"], "Mesh3D:vertex_positions")
    frames = int(first.mean_length) * 30 + 1
    np.testing.assert_allclose(at, np.arange(frames) * 0.01, atol=1e-9)
    assert re.search(rf"{frames} frames of proxy/ .*seed 10000", printed(out, "recording"))


# The transfer command's use of Recorder.log --------------------------------------------


def test_the_transfer_logger_records_proxy_and_fem_side_by_side(tmp_path):
    # transfer_logger as `softproxy transfer --rrd` calls it, on two proxies standing
    # in for the transfer env's proxy and FEM (a FEM episode takes minutes).
    proxy, fem = gym.make("Trunk-Proxy-v0"), gym.make("Trunk-Proxy-v0")
    for env in (proxy, fem):
        env.reset(seed=0)
    transfer_env = types.SimpleNamespace(
        unwrapped=types.SimpleNamespace(proxy=proxy.unwrapped, fem=fem.unwrapped, qp_time=0.01)
    )
    recorder = Recorder(tmp_path / "transfer.rrd")
    log, recording = transfer_logger(recorder, None)
    info = {"tracking_error": 0.002, "qp_status": "optimal", "actuation": [0.1, 0.2]}
    with recording:
        log(transfer_env, {})  # the reset's call
        for _ in range(2):
            for env in (proxy, fem):
                env.step(np.zeros(env.action_space.shape, dtype=np.float32))
            log(transfer_env, info)
    recorder.close()
    found = chunks(tmp_path / "transfer.rrd")
    for prefix in ("proxy", "fem"):
        surface = found[f"/{prefix}/surface"]
        assert len(values(surface, "Mesh3D:triangle_indices", static=True)) == 1
        # Every physics step (dt 0.01 s) of the two 0.3 s env steps, from the reset on.
        at = times(surface, "Mesh3D:vertex_positions")
        np.testing.assert_allclose(at, np.arange(61) * 0.01, atol=1e-9)
    assert "/fem/scalars/tracking_error" in found and "/fem/scalars/actuation_1" in found
    assert "/floor" in found and "/" in found
    names = [n[0] for n in blueprint_rows(tmp_path / "transfer.rrd")["ViewBlueprint:display_name"]]
    assert sorted(names) == ["fem", "overlay", "proxy", "scalars"]


# Seeded parameter noise ---------------------------------------------------------------


def test_param_noise_needs_a_noise_seed():
    with pytest.raises(ValueError, match=r"param_noise=0\.05 needs a noise_seed"):
        gym.make("Trunk-Proxy-v0", param_noise=0.05)


def test_seeded_param_noise_reproduces_reset_and_steps():
    def run() -> tuple[dict, np.ndarray]:
        env = gym.make("Trunk-Proxy-v0", param_noise=0.05, noise_seed=7)
        _, info = env.reset(seed=0)
        obs = env.step(np.full(env.action_space.shape, 0.5, dtype=np.float32))[0]
        env.close()
        return info["params"], obs

    (params_a, obs_a), (params_b, obs_b) = run(), run()
    assert params_a == params_b
    np.testing.assert_array_equal(obs_a, obs_b)
    nominal = gym.make("Trunk-Proxy-v0").reset(seed=0)[1]["params"]
    assert params_a != nominal  # the noise was drawn
