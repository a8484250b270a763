"""Rendering: render_mode on every ID, the rgb_array frames themselves, and the wrappers
that consume them (RenderCollection, RecordVideo, SB3's make_vec_env).

Frames are checked through what the renderer says each pixel shows (its labels) and
against the sim's own geometry projected by the camera; FEM IDs are rendered right after
reset only, on the coarse test mesh.
"""

from __future__ import annotations

import pickle
import sys
import types
import warnings
from typing import ClassVar

import gymnasium as gym
import numpy as np
import pytest
from conftest import fast_kwargs
from gymnasium.utils.env_checker import check_env

import softproxy_bench  # registers the IDs
from softproxy_bench.env import SoftRobotEnv
from softproxy_bench.render import Label, Renderer, rasterize

PROXY_CASES = [
    (env_id, backend)
    for env_id in ("Trunk-Proxy-v0", "Multigait-Proxy-v0")
    for backend in ("mujoco", "pybullet")
]
# Not (env_id, backend): conftest parametrizes those over every ID, the FEM's included.
PROXIES = pytest.mark.parametrize("case", PROXY_CASES, ids=[f"{i}-{b}" for i, b in PROXY_CASES])
# Trunk action: tip half bent toward +y at full curvature, base at its rest (0 m).
TIP_UP = np.array([0.0, 0.0, 1.0, 0.0, 1.0], dtype=np.float32)


def make(env_id: str, backend: str | None = None, **kwargs) -> gym.Env:
    if backend is not None:
        kwargs["backend"] = backend
    return gym.make(env_id, **fast_kwargs(env_id), **kwargs)


def labels(env: gym.Env) -> tuple[np.ndarray, np.ndarray]:
    """The env's current frame and its per-pixel labels."""
    env.render()  # builds the env's renderer
    base = env.unwrapped
    return base._renderer.render_labels(base.simulation, base.task.goal_position())


def projected(env: gym.Env, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(row, column) of world points (N, 3) m in the env's frame."""
    pixels, _ = env.unwrapped._renderer.camera.project(points)
    return pixels[:, 1].astype(int), pixels[:, 0].astype(int)


# render_mode and metadata ---------------------------------------------------------------
@PROXIES
@pytest.mark.parametrize("mode", [None, "rgb_array"])
def test_render_mode_is_accepted(case, mode):
    env_id, backend = case
    env = make(env_id, backend, render_mode=mode)
    assert env.render_mode == mode
    env.reset(seed=0)
    if mode is not None:
        assert env.render().shape == (240, 320, 3)
    env.close()


@pytest.mark.parametrize("env_id", ["Trunk-Proxy-v0", "Multigait-Proxy-v0"])
def test_metadata_declares_rgb_array_at_one_frame_per_step(env_id):
    env = make(env_id, render_mode="rgb_array")
    control_dt = env.unwrapped.task.control_dt
    assert env.metadata["render_modes"] == ["rgb_array"]
    assert isinstance(env.metadata["render_fps"], float)
    assert env.metadata["render_fps"] == pytest.approx(1.0 / control_dt)
    # The fps is the instance's: the class's dict, shared by every task, is left alone.
    assert "render_fps" not in SoftRobotEnv.metadata


@pytest.mark.parametrize("env_id", ["Trunk-Proxy-v0", "Multigait-Proxy-v0"])
def test_check_env_with_render_check_is_clean(env_id):
    env = make(env_id, "mujoco", render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)  # renders this env and one made per declared mode


@pytest.mark.parametrize("mode", ["human", "ansi", "rgb_array_list_x", ""])
def test_an_unsupported_mode_is_refused_at_construction(mode):
    with pytest.raises(ValueError, match=r"render_mode must be None or one of \['rgb_array'\]"):
        SoftRobotEnv("trunk", render_mode=mode)


def test_gym_make_refuses_an_unknown_mode():
    # Gymnasium warns that the mode is undeclared, then the constructor refuses it.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(ValueError, match="render_mode"):
            gym.make("Trunk-Proxy-v0", render_mode="depth_array")


def test_gym_make_human_wraps_rgb_array_in_gymnasiums_human_rendering():
    # Gymnasium's own route for an env without a native window: frames from rgb_array,
    # shown by its HumanRendering wrapper (which needs pygame and a display at reset).
    with pytest.warns(UserWarning, match="HumanRendering"):
        env = gym.make("Trunk-Proxy-v0", render_mode="human")
    assert isinstance(env, gym.wrappers.HumanRendering)
    assert env.unwrapped.render_mode == "rgb_array"


@pytest.mark.parametrize(
    ("size", "error"), [({"width": 0}, ValueError), ({"height": 2.5}, TypeError)]
)
def test_image_size_is_validated(size, error):
    with pytest.raises(error, match=next(iter(size))):
        SoftRobotEnv("trunk", render_mode="rgb_array", **size)


def test_render_without_a_mode_warns_and_returns_none():
    env = make("Trunk-Proxy-v0").unwrapped
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode=None"):
        assert env.render() is None


# The frames -----------------------------------------------------------------------------
@PROXIES
def test_frame_is_an_image_and_the_robot_is_in_it(case):
    env_id, backend = case
    env = make(env_id, backend, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (240, 320, 3) and frame.dtype == np.uint8
    image, label = labels(env)
    np.testing.assert_array_equal(image, frame)
    robot = label == Label.ROBOT
    assert robot.sum() > 500, "the robot covers too few pixels to be seen"
    # Where the robot is drawn, the frame differs from the empty scene, in its colour
    # (orange: red over blue).
    empty = env.unwrapped._renderer.background().astype(int)
    assert np.abs(frame.astype(int) - empty)[robot].sum(axis=1).min() > 30
    assert (frame[robot, 0].astype(int) - frame[robot, 2] > 40).all()
    # The sim's own neutral fibre, projected, lies on the drawn robot (the cube may hide
    # a few points of the trunk's).
    rows, cols = projected(env, env.unwrapped.simulation.skeleton_points())
    assert robot[rows, cols].mean() > 0.8
    # Far from the robot the frame is the empty scene.
    assert (frame == empty)[0:20].all()


@pytest.mark.parametrize("backend", ["mujoco", "pybullet"])
def test_bending_the_trunk_tip_up_moves_it_up_in_the_frame(backend):
    env = make("Trunk-Proxy-v0", backend, render_mode="rgb_array")
    env.reset(seed=0)
    rest, rest_label = labels(env)
    rest_rows, rest_cols = projected(env, env.unwrapped.simulation.skeleton_points())
    for _ in range(2):
        env.step(TIP_UP)
    bent, bent_label = labels(env)
    tip_rows, tip_cols = projected(env, env.unwrapped.simulation.skeleton_points()[-1:])
    # The sim's tip rose (+y), and the frame shows it: the robot now covers the tip's new
    # pixel, which is above where the tip was and showed the floor at rest.
    assert tip_rows[0] < rest_rows[-1] - 20
    assert rest_label[tip_rows[0], tip_cols[0]] == Label.FLOOR
    assert bent_label[tip_rows[0], tip_cols[0]] == Label.ROBOT
    # The tip half's pixels (right of the trunk's middle; the base is on the left) moved up.
    mid = rest_cols[len(rest_cols) // 2]
    before, after = (np.nonzero(lab == Label.ROBOT) for lab in (rest_label, bent_label))
    assert after[0][after[1] > mid].min() < before[0][before[1] > mid].min() - 5
    assert after[0][after[1] > mid].mean() < before[0][before[1] > mid].mean() - 5
    # The base did not move: around it the frames agree, and all that changed (the tip
    # half and its shadow) lies right of it.
    around = np.s_[rest_rows[0] - 3 : rest_rows[0] + 4, rest_cols[0] - 3 : rest_cols[0] + 4]
    np.testing.assert_array_equal(bent[around], rest[around])
    changed = np.nonzero(np.any(bent != rest, axis=2))
    assert changed[0].size > 100
    assert changed[1].min() > rest_cols[0]


def test_the_goal_and_the_cube_are_drawn_where_they_are():
    env = make("Trunk-Proxy-v0", "mujoco", render_mode="rgb_array")
    env.reset(seed=3)
    _, label = labels(env)
    sim, task = env.unwrapped.simulation, env.unwrapped.task
    rows, cols = projected(env, np.vstack([task.goal_position(), sim.object_pose("cube")[:3]]))
    assert label[rows[0], cols[0]] in (Label.GOAL, Label.OBJECT)  # the cube may cover it
    assert label[rows[1], cols[1]] == Label.OBJECT
    assert (label == Label.GOAL).sum() > 20


def test_width_and_height_set_the_frame_size():
    env = make("Multigait-Proxy-v0", render_mode="rgb_array", width=160, height=100)
    env.reset(seed=0)
    assert env.render().shape == (100, 160, 3)


@PROXIES
def test_render_is_deterministic(case):
    env_id, backend = case
    first = make(env_id, backend, render_mode="rgb_array")
    second = make(env_id, backend, render_mode="rgb_array")
    for env in (first, second):
        env.reset(seed=5)
        env.step(np.ones(env.action_space.shape, dtype=np.float32))
    frame = first.render()
    np.testing.assert_array_equal(frame, first.render())
    np.testing.assert_array_equal(frame, second.render())


@PROXIES
def test_rendering_does_not_change_the_simulation(case):
    env_id, backend = case
    plain = make(env_id, backend)
    drawn = make(env_id, backend, render_mode="rgb_array")
    rng = np.random.default_rng(2)
    plain.reset(seed=2)
    drawn.reset(seed=2)
    drawn.render()
    for _ in range(2):
        action = rng.uniform(-1, 1, plain.action_space.shape).astype(np.float32)
        out_plain, out_drawn = plain.step(action), drawn.step(action)
        drawn.render()
        drawn.render()
        np.testing.assert_array_equal(out_plain[0], out_drawn[0])
        assert out_plain[1:4] == out_drawn[1:4]
        assert out_plain[4].keys() == out_drawn[4].keys()


def test_trunk_fem_renders_after_reset():
    env = make("Trunk-FEM-v0", render_mode="rgb_array")
    env.reset(seed=0)
    frame, label = labels(env)
    assert frame.shape == (240, 320, 3) and frame.dtype == np.uint8
    assert (label == Label.ROBOT).sum() > 500 and (label == Label.OBJECT).sum() > 200
    rows, cols = projected(env, env.unwrapped.simulation.skeleton_points())
    assert (label[rows, cols] == Label.ROBOT).mean() > 0.8


@pytest.mark.parametrize("task_name", ["trunk", "multigait"])
def test_up_is_up_and_the_long_axis_runs_left_to_right(task_name):
    # The Trunk's scene is y-up, the Multigait's z-up: each is drawn with its up up.
    task = softproxy_bench.registry.load_task(task_name)()
    camera = Renderer(task.design, task.scene).camera
    up = np.asarray(task.scene.floor.normal, dtype=float)
    centre = np.asarray(task.design.surface.vertices).mean(axis=0)
    (low, high), _ = camera.project(np.vstack([centre, centre + 0.01 * up]))
    assert high[1] < low[1] - 1
    (left, right), _ = camera.project(np.vstack([centre, centre + np.array([0.01, 0.0, 0.0])]))
    assert right[0] > left[0] + 1  # +x, each robot's long axis (the Multigait walks +x)


def test_a_rendering_env_pickles_and_the_clone_draws_the_same_frames():
    env = make("Trunk-Proxy-v0", "mujoco", render_mode="rgb_array")
    env.reset(seed=1)
    env.step(TIP_UP)
    env.render()
    clone = pickle.loads(pickle.dumps(env))
    # Compared after a step: right after unpickling, the MuJoCo proxy's frames are
    # recomputed from its positions while the original's still lag them by a substep.
    for _ in range(2):
        env.step(TIP_UP)
        clone.step(TIP_UP)
        np.testing.assert_array_equal(clone.render(), env.render())


class _Diverged:
    """A Simulation whose surface went non-finite (only what the renderer reads)."""

    def __init__(self, design, scene):
        self.design, self.scene = design, scene

    def surface_vertices(self) -> np.ndarray:
        vertices = np.array(self.design.surface.vertices, dtype=float)
        vertices[::3] = np.nan
        vertices[1::3] *= 1e12  # far beyond the picture
        return vertices

    def object_pose(self, name: str) -> np.ndarray:
        return np.r_[self.scene.object(name).position, 1.0, 0.0, 0.0, 0.0]


def test_a_diverged_surface_renders_without_error():
    task = softproxy_bench.registry.load_task("trunk")()
    renderer = Renderer(task.design, task.scene)
    frame = renderer.render(_Diverged(task.design, task.scene), task.goal_position())
    assert frame.shape == (240, 320, 3)


def test_rasterize_fills_the_covered_pixel_centres_in_any_chunking():
    # The lower-left half of an 8 × 8 px square: centres with y > x, and the diagonal.
    pixels = np.array([[0.0, 0.0], [0.0, 8.0], [8.0, 8.0]])
    faces = np.array([[0, 1, 2], [0, 1, 2]])
    inv_depth = np.array([1.0, 0.5, 0.25])
    whole, chunked = (
        [
            np.concatenate(f)
            for f in zip(*rasterize(pixels, inv_depth, faces, 10, 10, budget), strict=True)
        ]
        for budget in (1 << 20, 1)  # one chunk, and one triangle per chunk
    )
    for a, b in zip(whole, chunked, strict=True):
        np.testing.assert_array_equal(a, b)
    pixel, face, z = whole
    rows, cols = np.divmod(pixel[face == 0], 10)
    assert set(zip(rows.tolist(), cols.tolist(), strict=True)) == {
        (r, c) for r in range(8) for c in range(8) if c <= r
    }
    assert z.min() > 0.25 and z.max() < 1.0


# Wrappers ------------------------------------------------------------------------------
def test_rgb_array_list_collects_a_frame_per_step():
    env = make("Trunk-Proxy-v0", render_mode="rgb_array_list")  # Gymnasium's RenderCollection
    env.reset(seed=0)
    for _ in range(3):
        env.step(TIP_UP)
    frames = env.render()
    assert len(frames) == 4 and all(f.shape == (240, 320, 3) for f in frames)
    assert not np.array_equal(frames[0], frames[-1])


class _Clip:
    """Stands in for moviepy's ImageSequenceClip: keeps what RecordVideo gives it."""

    made: ClassVar[list[_Clip]] = []

    def __init__(self, frames, fps):
        self.frames, self.fps, self.paths = list(frames), fps, []
        _Clip.made.append(self)

    def write_videofile(self, path, logger=None):
        self.paths.append(path)


def test_record_video_gets_every_frame_at_the_env_fps(monkeypatch, tmp_path):
    # RecordVideo's writer is stubbed to see the frames it is given; the wrapper is real
    # (the next test writes the file with moviepy itself).
    stub = types.ModuleType("moviepy.video.io.ImageSequenceClip")
    stub.ImageSequenceClip = _Clip
    for name in ("moviepy", "moviepy.video", "moviepy.video.io"):
        monkeypatch.setitem(sys.modules, name, sys.modules.get(name, types.ModuleType(name)))
    monkeypatch.setitem(sys.modules, stub.__name__, stub)
    _Clip.made.clear()
    env = gym.wrappers.RecordVideo(
        make("Trunk-Proxy-v0", render_mode="rgb_array"),
        str(tmp_path / "videos"),
        episode_trigger=lambda episode: True,
    )
    env.reset(seed=0)
    for _ in range(4):
        env.step(TIP_UP)
    env.close()
    (clip,) = _Clip.made
    assert len(clip.frames) == 5 and clip.frames[0].shape == (240, 320, 3)
    assert clip.fps == pytest.approx(1 / 0.3)
    assert clip.paths[0].endswith(".mp4")


def test_record_video_writes_a_video(tmp_path):
    env = gym.wrappers.RecordVideo(
        make("Trunk-Proxy-v0", render_mode="rgb_array"), str(tmp_path / "videos")
    )
    env.reset(seed=0)
    for _ in range(3):
        env.step(TIP_UP)
    env.close()
    assert list((tmp_path / "videos").glob("*.mp4"))


def test_sb3_make_vec_env_makes_rendering_workers_without_warnings():
    env_util = pytest.importorskip("stable_baselines3.common.env_util")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        vec = env_util.make_vec_env("Trunk-Proxy-v0", n_envs=2)
        vec.reset()
        images = vec.get_images()
    assert vec.render_mode == "rgb_array"
    assert [i.shape for i in images] == [(240, 320, 3)] * 2
    vec.close()


@pytest.mark.parametrize("env_id", ["Trunk-Transfer-v0", "Multigait-Transfer-v0"])
def test_a_transfer_env_renders_the_proxy_beside_the_fem(env_id):
    """``render_mode="rgb_array"`` on a transfer ID: the proxy's frame (left) beside the
    FEM's (right), each as its own env draws it; None is accepted too."""
    env = gym.make(env_id, render_mode="rgb_array", width=96, height=64)
    assert env.metadata["render_fps"] == pytest.approx(1.0 / env.unwrapped.task.control_dt)
    env.reset(seed=0)
    if env_id.startswith("Trunk"):  # one step bends the two models apart (the FEM lags)
        env.step(np.array([1.0, 0.0, 1.0, 0.0, 1.0], dtype=np.float32))
    frame = env.render()
    inner = env.unwrapped
    assert frame.shape == (64, 192, 3) and frame.dtype == np.uint8
    np.testing.assert_array_equal(frame[:, :96], inner.proxy.render())
    np.testing.assert_array_equal(frame[:, 96:], inner.fem.render())
    if env_id.startswith("Trunk"):  # so the halves' order is seen
        assert not np.array_equal(frame[:, :96], frame[:, 96:])
    env.close()
    assert gym.make(env_id, render_mode=None).render_mode is None
