"""Trajectory fingerprints: a refactor that must not change the physics leaves these alone.

Each case resets one registered env with a fixed seed, plays a fixed pseudo-random action
sequence (uniform actions alternating with bang-bang ones, ±1 on every actuator, which
hit the rate limits and the clipping) and compares what it records with
``data/trajectory_fingerprint.json``: observations, rewards, the float64 skeleton state
points and object poses (the observations are float32, too coarse to see a change of one
part in 10⁹), and a few ``info`` values. The FEM cases run on the coarse mesh and the
large time step of the registry-wide tests, for few env steps.

The rollouts run with BLAS on one thread: a threaded BLAS sums in another order, and the
Multigait's pybullet contacts carry that round-off to 2e-7 m within six env steps.

An intended change of behaviour regenerates the data:
``python tests/test_trajectory_fingerprint.py --regenerate``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from threadpoolctl import threadpool_limits

import softproxy_bench  # noqa: F401  (registers the IDs)

DATA = Path(__file__).parent / "data" / "trajectory_fingerprint.json"
# Not exact equality: the same code gives results that differ in the last bits across
# CPUs and BLAS builds (fused multiply-adds, vectorized reductions), so a tight tolerance
# stands for "unchanged". It still sees a stiffness scaled by 1 + 1e-9 (the hinges', or
# the FEM's Young's moduli): every case then fails, its state points moved by 2.5e-12 to
# 2e-7 m.
RTOL = ATOL = 1e-12
SEED = 2024
INFO_KEYS = ("sim_time", "is_success", "diverged", "distance", "x_position", "forward_distance")
TRUNK_FEM = {"dt": 0.03, "backend_options": {"resolution": 1}}
MULTIGAIT_FEM = {"dt": 0.02, "backend_options": {"resolution": 0.75}}
# name: (env ID, backend, gym.make keywords, env steps)
CASES: dict[str, tuple[str, str, dict[str, Any], int]] = {
    "Trunk-Proxy-v0/mujoco": ("Trunk-Proxy-v0", "mujoco", {}, 8),
    "Trunk-Proxy-v0/pybullet": ("Trunk-Proxy-v0", "pybullet", {}, 8),
    "Multigait-Proxy-v0/mujoco": ("Multigait-Proxy-v0", "mujoco", {}, 12),
    "Multigait-Proxy-v0/pybullet": ("Multigait-Proxy-v0", "pybullet", {}, 6),
    "Trunk-FEM-v0/fem": ("Trunk-FEM-v0", "fem", TRUNK_FEM, 4),
    "Multigait-FEM-v0/fem": ("Multigait-FEM-v0", "fem", MULTIGAIT_FEM, 5),
}


def actions(shape: tuple[int, ...], n: int) -> np.ndarray:
    """(n, *shape) float32 actions: uniform in [-1, 1] on even steps, random signs (±1)
    on odd ones."""
    rng = np.random.default_rng(SEED)
    out = rng.uniform(-1.0, 1.0, (n, *shape))
    out[1::2] = rng.choice([-1.0, 1.0], out[1::2].shape)
    return out.astype(np.float32)


def _state(env: gym.Env) -> dict[str, list]:
    """The float64 state points (m) and object poses (m, quaternion) of the env's simulation."""
    sim = env.unwrapped.simulation
    poses = [sim.object_pose(obj.name).tolist() for obj in sim.scene.objects]
    return {"skeleton": sim.skeleton_points().tolist(), "objects": poses}


def rollout(name: str) -> dict[str, Any]:
    """What the case ``name`` records: per step (reset first) the observation, the float64
    state, and per env step the reward, terminated/truncated and :data:`INFO_KEYS`."""
    env_id, backend, kwargs, n = CASES[name]
    env = gym.make(env_id, backend=backend, **kwargs)
    with threadpool_limits(limits=1, user_api="blas"):
        return _play(env, n)


def _play(env: gym.Env, n: int) -> dict[str, Any]:
    """Reset with :data:`SEED`, play ``n`` of :func:`actions` and record (see rollout)."""
    try:
        obs, _ = env.reset(seed=SEED)
        record: dict[str, Any] = {"observations": [obs.tolist()], "rewards": [], "ends": []}
        states = [_state(env)]
        info_values: dict[str, list] = {}
        for action in actions(env.action_space.shape, n):
            obs, reward, terminated, truncated, info = env.step(action)
            record["observations"].append(obs.tolist())
            record["rewards"].append(float(reward))
            record["ends"].append([bool(terminated), bool(truncated)])
            states.append(_state(env))
            for key in INFO_KEYS:
                if key in info:
                    info_values.setdefault(key, []).append(float(info[key]))
    finally:
        env.close()
    record["skeleton"] = [s["skeleton"] for s in states]
    record["objects"] = [s["objects"] for s in states]
    record["info"] = info_values
    return record


def _load() -> dict[str, Any]:
    return json.loads(DATA.read_text())["cases"]


@pytest.mark.parametrize("name", list(CASES))
def test_trajectory_matches_its_fingerprint(name: str) -> None:
    expected = _load()[name]
    actual = rollout(name)
    assert actual["ends"] == expected["ends"], f"{name}: terminated/truncated"
    assert sorted(actual["info"]) == sorted(expected["info"]), f"{name}: info keys"
    fields = [(key, actual[key], expected[key]) for key in ("observations", "rewards")]
    fields += [(key, actual[key], expected[key]) for key in ("skeleton", "objects")]
    fields += [(f"info[{k!r}]", actual["info"][k], expected["info"][k]) for k in expected["info"]]
    for label, got, want in fields:
        np.testing.assert_allclose(
            np.asarray(got, dtype=float),
            np.asarray(want, dtype=float),
            rtol=RTOL,
            atol=ATOL,
            err_msg=f"{name}: {label} changed",
        )


def regenerate() -> None:
    """Record every case anew and rewrite the data file."""
    cases = {name: rollout(name) for name in CASES}
    for name, record in cases.items():
        # A diverged run repeats its last observation: a weak fingerprint.
        assert not any(record["info"]["diverged"]), f"{name} diverged"
    DATA.parent.mkdir(exist_ok=True)
    note = "Written by `python tests/test_trajectory_fingerprint.py --regenerate`."
    DATA.write_text(json.dumps({"note": note, "cases": cases}, indent=1) + "\n")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--regenerate", action="store_true", help="rewrite the data file (an intended change)"
    )
    if parser.parse_args().regenerate:
        regenerate()
        print(f"wrote {DATA}")
    else:
        parser.print_help()
