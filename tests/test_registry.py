"""Plugin discovery: the project's own plugins and a third party's, found the same way."""

from __future__ import annotations

import inspect
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import softproxy_bench
from softproxy_bench import registry
from softproxy_bench.cli import main
from softproxy_bench.evaluation import Agent, Learner

TOY_BACKEND = '''
"""A third-party backend: a rigid, straight robot whose base slides (no bending)."""
import numpy as np
from softproxy_bench.skeleton import Skeleton


class RigidProxy:
    fidelity = "proxy"

    def __init__(self, design, scene, dt):
        self.design, self.scene, self._dt = design, scene, dt
        self._rest = Skeleton.from_design(design).positions
        self.reset()

    @property
    def dt(self):
        return self._dt

    @property
    def time(self):
        return self._time

    def reset(self):
        self._time, self._base = 0.0, 0.0
        self._target = 0.0
        self._poses = {o.name: np.r_[o.position, 1.0, 0.0, 0.0, 0.0] for o in self.scene.objects}

    def actuate(self, command):
        self._target = float(command[-1])

    def step(self, n=1):
        for _ in range(n):
            move = np.clip(self._target - self._base, -self.design.base.rate * self._dt,
                           self.design.base.rate * self._dt)
            self._base += move
            self._time += self._dt

    def skeleton_points(self):
        idx = np.linspace(0, len(self._rest) - 1, self.design.n_state_points).round().astype(int)
        return self._rest[idx] + [self._base, 0.0, 0.0]

    def surface_vertices(self):
        return self.design.surface.vertices + [self._base, 0.0, 0.0]

    def object_pose(self, name):
        return self._poses[name].copy()

    def set_object_pose(self, name, pose):
        self._poses[name] = np.asarray(pose, dtype=float).copy()

    def close(self):
        pass
'''


@pytest.fixture
def third_party(tmp_path, monkeypatch):
    """Install a plugin the way pip would: a module plus a dist-info with entry points."""
    (tmp_path / "toy_backend.py").write_text(TOY_BACKEND)
    dist = tmp_path / "toy_backend-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: toy-backend\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(
        "[softproxy_bench.backends]\nrigid = toy_backend:RigidProxy\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    registry.refresh()
    yield
    monkeypatch.undo()
    sys.modules.pop("toy_backend", None)
    registry.refresh()


def test_project_plugins_come_from_entry_points():
    assert registry.backends()["mujoco"].distribution == "softproxy-bench"
    assert registry.backends()["mujoco"].fidelity == "proxy"
    assert registry.tasks()["trunk"].distribution == "softproxy-bench"
    assert "Trunk-Proxy-v0" in registry.env_ids()
    assert gym.spec("Trunk-Proxy-v0").max_episode_steps == 20


def test_third_party_backend_makes_an_env(third_party):
    assert registry.backends()["rigid"].distribution == "toy-backend"
    env = gym.make("Trunk-Proxy-v0", backend="rigid")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (53,)
    action = np.zeros(5, dtype=np.float32)
    action[-1] = -1.0  # base to −0.2 m at 0.5 m/s: 0.15 m in one 0.3 s step
    obs, *_ = env.step(action)
    assert obs[0] == pytest.approx(-0.15)
    with pytest.raises(registry.BackendNotFound, match=r"installed proxy backends: \[.*'rigid'"):
        gym.make("Trunk-Proxy-v0", backend="bullet3")


def test_broken_plugin_is_reported_and_left_out(tmp_path, monkeypatch):
    dist = tmp_path / "broken-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: broken\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(
        "[softproxy_bench.backends]\nbroken = no_such_module:Nothing\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        with pytest.warns(RuntimeWarning, match="'broken'.*failed to load"):
            registry.refresh()
        assert "broken" not in registry.backends() and "mujoco" in registry.backends()
    finally:
        monkeypatch.undo()
        registry.refresh()


def test_unknown_backend_error_lists_installed_ones():
    with pytest.raises(ValueError, match=r"unknown proxy backend 'nope'.*\['mujoco'"):
        gym.make("Trunk-Proxy-v0", backend="nope")


def test_make_with_module_prefix_needs_no_prior_import():
    code = textwrap.dedent(
        """
        import sys, gymnasium as gym
        assert "softproxy_bench" not in sys.modules
        env = gym.make("softproxy_bench:Trunk-Proxy-v0")
        print(env.reset(seed=0)[0].shape)
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "(53,)"


def test_cli_list_names_ids_backends_and_providers(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    assert "Trunk-Proxy-v0" in out and "mujoco (default)" in out
    assert "softproxy_bench.backends.mujoco:MujocoProxy  [softproxy-bench]" in out


def test_cli_reports_unknown_backend(capsys):
    assert main(["rollout", "Trunk-Proxy-v0", "--backend", "nope", "--steps", "1"]) == 2
    assert "installed proxy backends" in capsys.readouterr().err


def test_package_exports():
    for name in softproxy_bench.__all__:
        assert hasattr(softproxy_bench, name)


def _keywords(method) -> dict:
    """The keywords a protocol's method is called with after its first argument (the env
    or its ID), each at its default (``out``, which has none, a path)."""
    params = list(inspect.signature(method).parameters.values())[2:]  # after self, target
    return {
        p.name: Path("out") if p.default is p.empty else p.default
        for p in params
        if p.kind is not p.VAR_KEYWORD
    }


def test_every_registered_agent_keeps_the_agent_contract():
    agents = registry.agents()
    assert {"sb3-ppo", "rsl-ppo", "scripted", "random"} <= set(agents)
    env = gym.make("Trunk-Proxy-v0")
    obs, _ = env.reset(seed=0)
    for name, plugin in agents.items():
        agent = plugin.loaded
        assert isinstance(agent, Agent), name
        assert isinstance(agent.trainable, bool), name
        # Every keyword its callers may pass is taken.
        inspect.signature(agent.policy).bind(env, **_keywords(Agent.policy))
        if agent.trainable:
            assert isinstance(agent, Learner), name
            inspect.signature(agent.train).bind("Trunk-Proxy-v0", **_keywords(Learner.train))
            shipped = agent.shipped()
            assert all(isinstance(path, Path) and path.is_file() for path in shipped.values())
            if "Trunk-Proxy-v0" not in shipped:
                continue
        policy = agent.policy(env, seed=0, path=None)
        action = np.asarray(policy(obs), dtype=np.float32)
        assert env.action_space.contains(action), (name, action)
    env.close()


def test_an_object_missing_a_member_is_no_agent():
    class NoPolicy:
        trainable = False

    class NoTrain:
        trainable = True

        @staticmethod
        def policy(env, seed=0, path=None):
            return None

    assert not isinstance(NoPolicy, Agent)
    assert isinstance(NoTrain, Agent) and not isinstance(NoTrain, Learner)
