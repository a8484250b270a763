"""Proxy parameters as data: shipped defaults, overrides and noise-degraded proxies."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from softproxy_bench.tasks.multigait import multigait_design

import softproxy_bench  # noqa: F401
from softproxy_bench.params import apply_params, nominal_params, perturb


def test_apply_round_trips_and_scales_rates():
    design = multigait_design()
    params = nominal_params(design)
    assert apply_params(design, params) == design
    kappa = "leg_front_left.dof0.curvature_max"
    changed = apply_params(design, {kappa: 2 * params[kappa], "friction": 0.0})
    dof = changed.beams[3].dofs[0]
    assert dof.curvature_max == 2 * params[kappa]
    # The DoF still sweeps its range in the same time.
    assert dof.curvature_max / dof.curvature_rate == pytest.approx(
        design.beams[3].dofs[0].curvature_max / design.beams[3].dofs[0].curvature_rate
    )
    assert changed.friction == 0.0


@pytest.mark.parametrize(
    ("params", "match"),
    [({"nope.young": 1.0}, "unknown proxy parameters"), ({"spine_front.young": -1.0}, "positive")],
)
def test_bad_params_are_named(params, match):
    with pytest.raises(ValueError, match=match):
        apply_params(multigait_design(), params)


def test_noise_draws_are_bounded_and_reproducible():
    params = nominal_params(multigait_design())
    first = perturb(params, 0.05, np.random.default_rng(3))
    again = perturb(params, 0.05, np.random.default_rng(3))
    assert first == again
    ratios = np.array([first[k] / params[k] for k in params if params[k] > 0])
    assert np.all(np.abs(ratios - 1) <= 0.05) and np.std(ratios) > 0.01
    with pytest.raises(ValueError, match="param_noise"):
        perturb(params, 1.5, np.random.default_rng(0))


def test_env_noise_zero_is_nominal_and_noise_is_in_info():
    nominal = gym.make("Multigait-Proxy-v0")
    zero = gym.make("Multigait-Proxy-v0", param_noise=0.0, noise_seed=3)
    noisy = gym.make("Multigait-Proxy-v0", param_noise=0.05, noise_seed=3)
    again = gym.make("Multigait-Proxy-v0", param_noise=0.05, noise_seed=3)
    (_, info_a), (_, info_b) = nominal.reset(seed=0), zero.reset(seed=0)
    assert info_a["params"] == info_b["params"]
    action = np.array([1.0, -1.0, 1.0], dtype=np.float32)
    np.testing.assert_array_equal(nominal.step(action)[0], zero.step(action)[0])
    _, info_n = noisy.reset(seed=0)
    assert info_n["params"] == again.reset(seed=0)[1]["params"] != info_a["params"]
    ratio = np.array([info_n["params"][k] / info_a["params"][k] for k in info_a["params"]])
    assert np.all(np.abs(ratio - 1) <= 0.05)
    assert not np.array_equal(noisy.step(action)[0], nominal.step(action)[0])


def test_params_override_and_fem_refuses_them():
    env = gym.make("Multigait-Proxy-v0", params={"friction": 0.2})
    assert env.reset(seed=0)[1]["params"]["friction"] == 0.2
    assert env.unwrapped.task.design.friction == 0.2
    with pytest.raises(TypeError, match="params must be"):
        gym.make("Multigait-Proxy-v0", params=3)
