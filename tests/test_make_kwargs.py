"""An ID fixes its task and fidelity: ``gym.make`` refuses ``task=`` and ``fidelity=``
(naming the ID to make instead) before building anything, and keeps every other keyword."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest

import softproxy_bench  # noqa: F401  (registers the IDs)
from softproxy_bench import env as env_module
from softproxy_bench import registry

#: (ID, the keyword given, the ID that keyword asks for).
OTHER_ID = [
    ("Trunk-Proxy-v0", {"fidelity": "fem"}, "Trunk-FEM-v0"),
    ("Trunk-FEM-v0", {"fidelity": "proxy"}, "Trunk-Proxy-v0"),
    ("Trunk-Proxy-v0", {"task": "multigait"}, "Multigait-Proxy-v0"),
    ("Multigait-FEM-v0", {"task": "trunk"}, "Trunk-FEM-v0"),
    ("Trunk-Transfer-v0", {"task": "multigait"}, "Multigait-Transfer-v0"),
    ("Trunk-Transfer-v0", {"fidelity": "fem"}, "Trunk-FEM-v0"),
]


def _boom(*args, **kwargs):
    raise AssertionError("an env was built")


@pytest.mark.parametrize(("env_id", "kwargs", "other"), OTHER_ID)
def test_task_or_fidelity_is_refused_naming_the_id_to_use(env_id, kwargs, other, monkeypatch):
    monkeypatch.setattr(env_module.SoftRobotEnv, "__init__", _boom)  # refused before
    ((key, value),) = kwargs.items()
    with pytest.raises(ValueError) as err:
        gym.make(env_id, **kwargs)
    message = str(err.value)
    assert f"{env_id} already fixes {key}" in message and f"{key}={value!r}" in message
    assert f"gym.make({other!r})" in message


@pytest.mark.parametrize(
    ("kwargs", "fix"),
    [({"fidelity": "proxy"}, "drop the keyword"), ({"task": "nope"}, "Multigait-Proxy-v0")],
)
def test_the_ids_own_value_or_an_unknown_one_is_refused_too(kwargs, fix):
    with pytest.raises(ValueError, match=fix):
        gym.make("Trunk-Proxy-v0", **kwargs)


def test_backend_and_other_keywords_still_reach_the_env():
    env = gym.make("Trunk-Proxy-v0", backend="pybullet", dt=0.005)
    assert env.unwrapped.backend_name == "pybullet" and env.unwrapped.substeps == 60
    assert (env.unwrapped.task.robot, env.unwrapped.fidelity) == ("Trunk", "proxy")
    again = gym.make(env.spec)  # the spec remakes the same env
    assert again.unwrapped.backend_name == "pybullet" and again.unwrapped.substeps == 60
    env.reset(seed=0)
    clone = pickle.loads(pickle.dumps(env))
    action = np.zeros(env.action_space.shape, np.float32)
    np.testing.assert_array_equal(env.step(action)[0], clone.step(action)[0])
    env.close()
    again.close()


def test_every_registered_id_refuses_both_keywords(monkeypatch):
    monkeypatch.setattr(env_module.SoftRobotEnv, "__init__", _boom)
    ids = [*registry.env_ids(), *registry.transfer_ids()]
    assert set(ids) <= gym.registry.keys()
    for env_id in ids:
        for key in ("task", "fidelity"):
            with pytest.raises(ValueError, match=f"{env_id} already fixes {key}"):
                gym.make(env_id, **{key: "x"})
