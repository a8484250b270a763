"""Task keywords are validated in the task constructor: a bad value raises at
``gymnasium.make`` with a message naming the keyword, the value and what is valid."""

from __future__ import annotations

import math
import re
import warnings

import gymnasium as gym
import numpy as np
import pytest

import softproxy_bench  # noqa: F401  (registers the IDs)
from softproxy_bench.task import check_interval, check_number

TRUNK = "softproxy_bench:Trunk-Proxy-v0"
MULTIGAIT = "softproxy_bench:Multigait-Proxy-v0"
NAN, INF = math.nan, math.inf

# (env ID, keyword, bad value, exception)
BAD = [
    (TRUNK, "floor_friction", -1.0, ValueError),
    (TRUNK, "floor_friction", NAN, ValueError),
    (TRUNK, "floor_friction", 0.0, ValueError),
    (TRUNK, "floor_friction", 2.5, ValueError),
    (TRUNK, "floor_friction", "0.3", TypeError),
    (TRUNK, "floor_friction", True, TypeError),
    (TRUNK, "goal_x_range", (20.0, 30.0), ValueError),
    (TRUNK, "goal_x_range", (NAN, NAN), ValueError),
    (TRUNK, "goal_x_range", (0.135, 0.130), ValueError),
    (TRUNK, "goal_x_range", (0.13, INF), ValueError),
    (TRUNK, "goal_x_range", (-0.44, 0.0), ValueError),
    (TRUNK, "goal_x_range", 0.13, TypeError),
    (TRUNK, "goal_x_range", (0.1, 0.2, 0.3), TypeError),
    (TRUNK, "goal_x_range", ("0.1", "0.2"), TypeError),
    (TRUNK, "goal_z_range", (20.0, 30.0), ValueError),
    (TRUNK, "goal_z_range", (NAN, NAN), ValueError),
    (TRUNK, "goal_z_range", (0.07, 0.03), ValueError),
    (TRUNK, "goal_z_range", (-0.24, 0.0), ValueError),
    (TRUNK, "goal_z_range", None, TypeError),
    (TRUNK, "cube_x_range", (20.0, 30.0), ValueError),
    (TRUNK, "cube_x_range", (NAN, NAN), ValueError),
    (TRUNK, "cube_x_range", (0.12, 0.08), ValueError),
    (TRUNK, "cube_x_range", 0.1, TypeError),
    (TRUNK, "cube_z_range", (0.3, 0.3), ValueError),
    (TRUNK, "cube_z_range", (NAN, NAN), ValueError),
    (TRUNK, "cube_z_range", (0.05, 0.04), ValueError),
    (TRUNK, "cube_z_range", [0.04], TypeError),
    (TRUNK, "success_distance", 0.0, ValueError),
    (TRUNK, "success_distance", -0.008, ValueError),
    (TRUNK, "success_distance", NAN, ValueError),
    (TRUNK, "success_distance", INF, ValueError),
    (TRUNK, "success_distance", None, TypeError),
    (TRUNK, "success_bonus", NAN, ValueError),
    (TRUNK, "success_bonus", INF, ValueError),
    (TRUNK, "success_bonus", -1.0, ValueError),
    (TRUNK, "n_segments", 0, ValueError),
    (TRUNK, "n_segments", 7.0, TypeError),
    (TRUNK, "n_segments", True, TypeError),
    (TRUNK, "random_cube_start", 1, TypeError),
    (TRUNK, "random_cube_start", "yes", TypeError),
    (MULTIGAIT, "friction", -1.0, ValueError),
    (MULTIGAIT, "friction", NAN, ValueError),
    (MULTIGAIT, "friction", 2.5, ValueError),
    (MULTIGAIT, "friction", "0.7", TypeError),
    (MULTIGAIT, "n_segments", 0, ValueError),
    (MULTIGAIT, "n_segments", 4.0, TypeError),
    (MULTIGAIT, "all_or_nothing", 1, TypeError),
    (MULTIGAIT, "all_or_nothing", None, TypeError),
    (MULTIGAIT, "symmetric", 0, TypeError),
    (MULTIGAIT, "symmetric", "no", TypeError),
]


def make(env_id: str, **kwargs) -> gym.Env:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gymnasium's passive checker on odd keywords
        return gym.make(env_id, **kwargs)


@pytest.mark.parametrize(
    ("env_id", "keyword", "value", "error"),
    BAD,
    ids=[f"{i.split(':')[1].split('-')[0]}-{k}={v!r}" for i, k, v, _ in BAD],
)
def test_bad_value_raises_naming_keyword_value_and_range(env_id, keyword, value, error):
    with pytest.raises(error, match=rf"^{re.escape(keyword)} must be") as excinfo:
        make(env_id, **{keyword: value})
    message = str(excinfo.value)
    assert f"got {value!r}" in message
    assert re.search(r"<=|in [(\[]|True or False|integer >=", message), message


@pytest.mark.parametrize(
    ("env_id", "keyword", "value"),
    [
        ("softproxy_bench:Trunk-FEM-v0", "floor_friction", -1.0),
        ("softproxy_bench:Multigait-FEM-v0", "friction", -1.0),
    ],
)
def test_fem_ids_validate_the_same_keywords(env_id, keyword, value):
    with pytest.raises(ValueError, match=rf"^{re.escape(keyword)} must be"):
        make(env_id, **{keyword: value})


@pytest.mark.parametrize(
    ("cube_x_range", "cube_z_range"),
    [((0.08, 0.12), (0.0, 0.0)), ((0.1, 0.1), (0.02, 0.03)), ((-0.43, 0.23), (-0.23, 0.23))],
)
def test_cube_start_inside_the_trunk_raises(cube_x_range, cube_z_range):
    with pytest.raises(ValueError, match="cube_x_range × cube_z_range must keep") as excinfo:
        make(TRUNK, random_cube_start=True, cube_x_range=cube_x_range, cube_z_range=cube_z_range)
    assert f"cube_z_range={cube_z_range}" in str(excinfo.value)


# Defaults and values on the boundaries of what is valid.
GOOD = [
    (TRUNK, {}),
    (TRUNK, {"floor_friction": 0.01}),
    (TRUNK, {"floor_friction": 2}),
    (TRUNK, {"goal_x_range": (-0.43, -0.43), "goal_z_range": (-0.23, -0.23)}),
    (TRUNK, {"goal_x_range": [0.23, 0.23], "goal_z_range": np.array([0.23, 0.23])}),
    (TRUNK, {"random_cube_start": True, "cube_z_range": (0.033, 0.05)}),
    (TRUNK, {"random_cube_start": np.True_, "cube_z_range": (-0.05, -0.033)}),
    (TRUNK, {"random_cube_start": True, "cube_x_range": (0.215, 0.23), "cube_z_range": (0, 0)}),
    (TRUNK, {"random_cube_start": True, "cube_x_range": (-0.43, -0.033), "cube_z_range": (0, 0)}),
    (TRUNK, {"success_distance": 1e-9, "success_bonus": 0}),
    (TRUNK, {"n_segments": 1}),
    (TRUNK, {"n_segments": np.int64(2)}),
    (MULTIGAIT, {}),
    (MULTIGAIT, {"friction": 0}),
    (MULTIGAIT, {"friction": 2.0, "n_segments": 1}),
    (MULTIGAIT, {"all_or_nothing": False, "symmetric": np.False_}),
]


@pytest.mark.parametrize(("env_id", "kwargs"), GOOD, ids=[f"{i}-{k}" for i, k in GOOD])
def test_defaults_and_boundary_values_are_accepted(env_id, kwargs):
    env = make(env_id, **kwargs)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    env.action_space.seed(0)
    obs, _, _, _, info = env.step(env.action_space.sample())
    assert not info["diverged"] and env.observation_space.contains(obs)
    env.close()


def test_validated_values_are_normalized():
    task = make(TRUNK, goal_x_range=[0.13, 0.135], n_segments=np.int64(3)).unwrapped.task
    assert task.goal_x_range == (0.13, 0.135) and type(task.goal_x_range[0]) is float
    assert type(task.design.beams[0].n_segments) is int


def test_helpers_take_infinite_bounds():
    with pytest.raises(ValueError, match=r"r must be a pair .* got \(0.0, inf\)"):
        check_interval("r", (0.0, INF), -INF, INF)
    with pytest.raises(ValueError, match=r"x must be a finite number in \(-inf, inf\), got inf"):
        check_number("x", INF)
    assert check_number("x", -5) == -5.0
