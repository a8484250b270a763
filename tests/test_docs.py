"""``help(env.unwrapped)`` documents the task: every registered ID's env carries its task's
docstring (Action Space, Observation Space, Rewards) and a line naming its backend."""

from __future__ import annotations

import inspect
import pickle
import pydoc
import re

import gymnasium as gym
import numpy as np
import pytest
from conftest import fast_kwargs

import softproxy_bench
from softproxy_bench import registry

IDS = sorted([*registry.env_ids(), *registry.transfer_ids()])
SECTIONS = ("Action Space", "Observation Space", "Rewards")


def _task_name(env_id: str) -> str:
    entry = registry.env_ids().get(env_id)
    return entry[0] if entry is not None else registry.transfer_ids()[env_id]


def _cheap(env_id: str) -> dict:
    """Keywords that make ``env_id`` cheap to build: the FEM on the tests' coarse mesh."""
    if env_id in registry.env_ids():
        return fast_kwargs(env_id)
    fem_id = registry.env_id(_task_name(env_id), "fem")
    return {"fem_options": fast_kwargs(fem_id).get("backend_options")}


def _section(doc: str, title: str) -> str:
    """The ``## title`` section of a docstring, heading included, up to the next heading."""
    match = re.search(rf"^## {title}\n.*?(?=^## |\Z)", doc, flags=re.MULTILINE | re.DOTALL)
    assert match is not None, f"no '## {title}' section in the task's docstring"
    return match.group(0).strip()


def _rendered(thing: object) -> str:
    """``pydoc.render_doc(thing)`` without its bold and its ``|`` margin."""
    text = re.sub(".\b", "", pydoc.render_doc(thing))
    return "\n".join(re.sub(r"^ \|  ", "", line).rstrip() for line in text.splitlines())


def test_every_registered_id_is_checked():
    robots, kinds = ("Trunk", "Multigait"), ("Proxy", "FEM", "Transfer")
    assert {f"{robot}-{kind}-v0" for robot in robots for kind in kinds} <= set(IDS)


@pytest.mark.parametrize("env_id", IDS)
def test_help_shows_the_tasks_spaces_rewards_and_backend(env_id):
    task_doc = inspect.cleandoc(registry.load_task(_task_name(env_id)).__doc__)
    env = gym.make(env_id, **_cheap(env_id))
    try:
        unwrapped = env.unwrapped
        doc, rendered = unwrapped.__doc__, _rendered(unwrapped)
        for title in SECTIONS:
            section = _section(task_doc, title)
            assert section in doc, (env_id, title)
            assert section in rendered, (env_id, title)
        proxy = getattr(unwrapped, "proxy", unwrapped)  # a transfer env names its proxy's
        line = doc.strip().splitlines()[-1]
        assert re.match(rf"Backends?: {re.escape(proxy.backend_name)} \(", line), line
        assert line in rendered
    finally:
        env.close()


def test_the_line_names_the_backend_chosen_and_the_env_still_pickles():
    env = gym.make("Trunk-Proxy-v0", backend="pybullet")
    default = gym.make("Trunk-Proxy-v0")
    try:
        assert env.unwrapped.__doc__.strip().splitlines()[-1].startswith("Backend: pybullet (")
        assert default.unwrapped.__doc__.strip().splitlines()[-1].startswith("Backend: mujoco (")
        assert isinstance(env.unwrapped, softproxy_bench.SoftRobotEnv)
        env.reset(seed=0)
        clone = pickle.loads(pickle.dumps(env))
        assert type(clone.unwrapped) is type(env.unwrapped)
        action = np.zeros(env.action_space.shape, np.float32)
        np.testing.assert_array_equal(env.step(action)[0], clone.step(action)[0])
    finally:
        env.close()
        default.close()
