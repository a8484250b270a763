"""rsl-rl PPO through rsl-rl's own ``OnPolicyRunner`` (agent ``rsl-ppo``).

:class:`GymnasiumVecEnv` adapts a Gymnasium vector env to ``rsl_rl.env.VecEnv`` (rsl-rl
≥ 3 wants observations as a ``TensorDict`` of groups; this one has the single group
``"policy"``, (num_envs, D) float32). Episodes reset in the same step they end
(``AutoresetMode.SAME_STEP``), as rsl-rl assumes: the observation returned for a done env
is its next episode's first. ``extras["time_outs"]`` marks time-limit truncations (rsl-rl
bootstraps their value); a diverged simulation counts as a termination, not a time-out.
Finished episodes' success and final distance go to ``extras["log"]``.

Training writes ``policy.npz`` + ``policy.json`` (plain arrays and card, what
:meth:`RslPPO.policy` loads), rsl-rl's ``model_*.pt`` checkpoints (pickles, which can run
code when loaded: only to resume your own runs) and TensorBoard logs under ``out``.
Needs the ``agents`` extra.
"""

from __future__ import annotations

import contextlib
import functools
import io
import time
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from softproxy_bench.agents import hyperparams
from softproxy_bench.agents.common import Curve, finish, ppo_budget, report_steps
from softproxy_bench.agents.mlp import MLPPolicy, ShippedPolicies, save_policy

from softproxy_bench.evaluation import make_env

__all__ = ["GymnasiumVecEnv", "RslPPO", "export_policy", "runner_config"]

NAME = "rsl-ppo"


def _vec_env_base() -> type:
    from rsl_rl.env import VecEnv

    return VecEnv


class GymnasiumVecEnv:
    """A Gymnasium vector env as an rsl-rl ``VecEnv`` (CPU tensors).

    Attributes:
        num_envs, num_actions: batch size and action dimension.
        max_episode_length: the time limit in env steps.
        episode_length_buf: (num_envs,) int64, steps into the current episode.
        device: ``"cpu"``.
        cfg: a small dict describing the env (logged by rsl-rl).
        curve: optional :class:`~softproxy_bench.agents.common.Curve` fed with finished
            episodes.
    """

    def __init__(
        self,
        venv: gym.vector.VectorEnv,
        max_episode_length: int,
        seed: int = 0,
        curve: Curve | None = None,
    ) -> None:
        import torch

        if venv.metadata.get("autoreset_mode") != gym.vector.AutoresetMode.SAME_STEP:
            raise ValueError("rsl-rl needs a vector env with autoreset_mode=SAME_STEP")
        self.venv = venv
        self.num_envs = venv.num_envs
        self.num_actions = int(np.prod(venv.single_action_space.shape))
        self.max_episode_length = int(max_episode_length)
        self.device = "cpu"
        self.cfg = {"num_envs": self.num_envs, "max_episode_length": self.max_episode_length}
        self.curve = curve
        self.episode_length_buf = torch.zeros(self.num_envs, dtype=torch.long)
        self._returns = np.zeros(self.num_envs)
        obs, _ = venv.reset(seed=seed)
        self._obs = self._wrap(obs)

    def _wrap(self, obs: np.ndarray) -> Any:
        import torch
        from tensordict import TensorDict

        tensor = torch.as_tensor(np.asarray(obs, np.float32))
        return TensorDict({"policy": tensor}, batch_size=[self.num_envs])

    def get_observations(self) -> Any:
        return self._obs

    def step(self, actions: Any) -> tuple[Any, Any, Any, dict[str, Any]]:
        """actions (num_envs, num_actions) → obs, rewards (num_envs,), dones (num_envs,),
        extras with ``time_outs`` (num_envs,) and ``log``."""
        import torch

        act = np.clip(actions.detach().cpu().numpy().astype(np.float32), -1.0, 1.0)
        obs, rewards, terminated, truncated, infos = self.venv.step(act)
        done = np.logical_or(terminated, truncated)
        diverged = np.zeros(self.num_envs, bool)
        success = np.zeros(self.num_envs, bool)
        distance = np.full(self.num_envs, np.nan)
        final = infos.get("final_info", {})
        mask = infos.get("_final_info", np.zeros(self.num_envs, bool))
        targets = {"diverged": diverged, "is_success": success, "distance": distance}
        for key, target in targets.items():
            if key in final:
                present = final.get(f"_{key}", mask) & mask
                target[present] = np.asarray(final[key])[present]
        time_outs = truncated & ~terminated & ~diverged
        self._returns += rewards
        self.episode_length_buf += 1
        log: dict[str, float] = {}
        if done.any():
            self.episode_length_buf[torch.as_tensor(done)] = 0
            log["/episode/success_rate"] = float(success[done].mean())
            if np.isfinite(distance[done]).any():
                log["/episode/final_distance"] = float(np.nanmean(distance[done]))
            if self.curve is not None:
                for i in np.flatnonzero(done):
                    self.curve.episode(self._returns[i], success[i], distance[i])
            self._returns[done] = 0.0
        self._obs = self._wrap(obs)
        extras = {"time_outs": torch.as_tensor(time_outs, dtype=torch.float32), "log": log}
        return (
            self._obs,
            torch.as_tensor(np.asarray(rewards, np.float32)),
            torch.as_tensor(done, dtype=torch.float32),
            extras,
        )

    def close(self) -> None:
        self.venv.close()


def make_vec_env(
    env_id: str,
    n_envs: int,
    seed: int = 0,
    backend: str | None = None,
    env_kwargs: dict[str, Any] | None = None,
    curve: Curve | None = None,
) -> Any:
    """An rsl-rl VecEnv of ``n_envs`` copies of ``env_id`` (subprocesses when n_envs > 1)."""
    factory = functools.partial(make_env, env_id, backend, env_kwargs)
    probe = factory()
    max_steps = probe.spec.max_episode_steps if probe.spec is not None else None
    probe.close()
    mode = gym.vector.AutoresetMode.SAME_STEP
    if n_envs > 1:
        venv = gym.vector.AsyncVectorEnv([factory] * n_envs, autoreset_mode=mode)
    else:
        venv = gym.vector.SyncVectorEnv([factory], autoreset_mode=mode)
    # Registered as a virtual subclass: rsl-rl only duck-types the VecEnv, and this keeps
    # torch out of the import of this module.
    _vec_env_base().register(GymnasiumVecEnv)
    return GymnasiumVecEnv(venv, max_steps or 1000, seed=seed, curve=curve)


def runner_config(hp: dict[str, Any]) -> dict[str, Any]:
    """rsl-rl's ``OnPolicyRunner`` configuration (rsl-rl 5 layout) from our hyperparameters."""
    model = {"hidden_dims": list(hp["hidden_dims"]), "activation": hp["activation"]}
    return {
        "num_steps_per_env": hp["num_steps_per_env"],
        "save_interval": hp["save_interval"],
        "obs_groups": {"actor": ["policy"], "critic": ["policy"]},
        "logger": "tensorboard",
        "algorithm": {
            "class_name": "PPO",
            "num_learning_epochs": hp["num_learning_epochs"],
            "num_mini_batches": hp["num_mini_batches"],
            "learning_rate": hp["learning_rate"],
            "schedule": hp["schedule"],
            "desired_kl": hp["desired_kl"],
            "gamma": hp["gamma"],
            "lam": hp["lam"],
            "clip_param": hp["clip_param"],
            "entropy_coef": hp["entropy_coef"],
            "value_loss_coef": hp["value_loss_coef"],
            "max_grad_norm": hp["max_grad_norm"],
        },
        "actor": {
            "class_name": "MLPModel",
            **model,
            "obs_normalization": True,
            "distribution_cfg": {
                "class_name": "GaussianDistribution",
                "init_std": hp["init_std"],
                "std_type": "log",
            },
        },
        "critic": {"class_name": "MLPModel", **model, "obs_normalization": True},
    }


def export_policy(actor: Any) -> MLPPolicy:
    """rsl-rl's MLPModel actor (normalizer + MLP, mean output) as an MLPPolicy."""
    import torch.nn as nn

    layers = [m for m in actor.mlp if isinstance(m, nn.Linear)]
    activation = {nn.Tanh: "tanh", nn.ReLU: "relu", nn.ELU: "elu"}[
        type(next(m for m in actor.mlp if not isinstance(m, nn.Linear)))
    ]
    norm = actor.obs_normalizer
    return MLPPolicy(
        [layer.weight.detach().cpu().numpy() for layer in layers],
        [layer.bias.detach().cpu().numpy() for layer in layers],
        activation,
        norm.mean.cpu().numpy(),
        norm.std.cpu().numpy() + norm.eps,
        None,
        name=NAME,
    )


class RslPPO(ShippedPolicies):
    """The ``rsl-ppo`` agent: rsl-rl PPO (``OnPolicyRunner``) with MLP actor and critic."""

    trainable: ClassVar[bool] = True
    name: ClassVar[str] = NAME

    @staticmethod
    def train(
        env_id: str,
        *,
        out: str | Path,
        timesteps: int | None = None,
        seed: int = 0,
        n_envs: int | None = None,
        backend: str | None = None,
        env_kwargs: dict[str, Any] | None = None,
        progress: bool = True,
        eval_episodes: int = 50,
        **overrides: Any,
    ) -> Path:
        """Train with rsl-rl's OnPolicyRunner; return the exported ``out/policy.npz``.

        A ``timesteps`` budget bounds every env step of training: PPO gets the whole
        iterations of n_envs × num_steps_per_env steps that fit in it (as sb3-ppo's, see
        :func:`~softproxy_bench.agents.common.ppo_budget`). Without one the recipe's
        timesteps run, rounded up to whole iterations. The held-out evaluation is not
        counted.
        """
        import torch
        from rsl_rl.runners import OnPolicyRunner
        from tqdm import tqdm

        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        probe = make_env(env_id, backend, env_kwargs)
        robot = probe.unwrapped.task.robot
        probe.close()
        hp = hyperparams.defaults(NAME, robot, n_envs=n_envs, **overrides)
        per_iteration = hp["n_envs"] * hp["num_steps_per_env"]
        if timesteps is None:
            iterations = max(1, -(-hp["timesteps"] // per_iteration))
        else:
            hp["timesteps"] = ppo_budget(timesteps, per_iteration)
            hp["budget"] = timesteps
            iterations = hp["timesteps"] // per_iteration
        torch.manual_seed(seed)
        torch.set_num_threads(1)
        curve = Curve(out / "curve.csv")
        env = make_vec_env(env_id, hp["n_envs"], seed, backend, env_kwargs, curve)
        quiet = io.StringIO()
        with contextlib.redirect_stdout(quiet):  # rsl-rl prints a block per iteration
            runner = OnPolicyRunner(env, runner_config(hp), log_dir=str(out), device="cpu")
        bar = tqdm(total=iterations * per_iteration, unit="step", disable=not progress)
        log = runner.logger.log
        done = [0]

        def log_and_tick(*args: Any, **kwargs: Any) -> None:
            with contextlib.redirect_stdout(quiet):
                log(*args, **kwargs)
            quiet.seek(0)
            quiet.truncate()
            done[0] += per_iteration
            means = curve.log(done[0])
            bar.update(per_iteration)
            bar.set_postfix(success=f"{means['success_rate']:.2f}")

        runner.logger.log = log_and_tick
        start = time.perf_counter()
        try:
            with contextlib.redirect_stdout(quiet):
                runner.learn(iterations)
        finally:
            bar.close()
            curve.close()
            env.close()
        wall = time.perf_counter() - start
        report_steps({"ppo": iterations * per_iteration})
        policy = export_policy(runner.alg.get_policy())
        path = save_policy(policy, out / "policy.npz")
        finish(
            policy,
            path,
            agent=NAME,
            env_id=env_id,
            backend=backend,
            env_kwargs=env_kwargs,
            timesteps=iterations * per_iteration,
            seed=seed,
            wall_time_s=wall,
            hyperparameters=hp,
            eval_episodes=eval_episodes,
        )
        return path
