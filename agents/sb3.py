"""stable-baselines3 PPO on any registered ID (agent ``sb3-ppo``).

Training writes, under ``out``:

- ``policy.npz`` + ``policy.json`` — the deterministic policy as plain arrays and its card
  (what :meth:`SB3PPO.policy` loads; no pickle, see :mod:`softproxy_bench.agents.mlp`);
- ``model.zip``, ``vecnormalize.pkl`` and ``checkpoints/`` — SB3's own files, to resume
  training. They are pickles: loading one can execute arbitrary code, so load only files
  you made yourself;
- ``tb/`` — TensorBoard logs (``rollout/success_rate``, losses, fps), ``curve.csv``.

Observations are normalized by ``VecNormalize`` (its statistics go into the policy file);
rewards too when ``norm_reward`` (the Trunk's reward can be very negative once the cube is
flung, and a scale-free return keeps the value loss sane). Needs the ``agents`` extra.
"""

from __future__ import annotations

import functools
import time
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from softproxy_bench.agents import hyperparams
from softproxy_bench.agents.common import (
    Curve,
    Demonstrations,
    Validator,
    demonstrations,
    finish,
    ppo_budget,
    report_steps,
)
from softproxy_bench.agents.mlp import MLPPolicy, ShippedPolicies, save_policy

from softproxy_bench.evaluation import make_env

__all__ = ["SB3PPO", "budget_plan", "export_policy"]

NAME = "sb3-ppo"


def export_policy(model: Any, vec_normalize: Any) -> MLPPolicy:
    """The SB3 actor (policy MLP + action head) and observation statistics as an MLPPolicy."""
    import torch.nn as nn

    layers = [m for m in model.policy.mlp_extractor.policy_net if isinstance(m, nn.Linear)]
    layers.append(model.policy.action_net)
    activation = {nn.Tanh: "tanh", nn.ReLU: "relu", nn.ELU: "elu"}[model.policy.activation_fn]
    mean, var = vec_normalize.obs_rms.mean.copy(), vec_normalize.obs_rms.var.copy()
    return MLPPolicy(
        [layer.weight.detach().cpu().numpy() for layer in layers],
        [layer.bias.detach().cpu().numpy() for layer in layers],
        activation,
        mean,
        np.sqrt(var + vec_normalize.epsilon),
        vec_normalize.clip_obs,
        name=NAME,
    )


def warm_start(
    model: Any,
    vec_normalize: Any,
    demos: Demonstrations,
    epochs: int,
    seed: int = 0,
    set_statistics: bool = True,
    progress: bool = False,
) -> dict[str, float]:
    """Behaviour cloning before PPO: the policy mean regressed on the teacher's actions and
    the value on the discounted returns (MSE, Adam), and with ``set_statistics`` the
    observation statistics taken from the demonstrations. Returns the final losses."""
    import torch
    from tqdm.auto import tqdm

    rms = vec_normalize.obs_rms
    if set_statistics:
        rms.mean = demos.obs.mean(axis=0).astype(np.float64)
        # A floor of (1 mm)²: coordinates that never moved in the demonstrations (the
        # cube's height) must not be blown up to the clip range by PPO's exploration.
        rms.var = np.maximum(demos.obs.var(axis=0).astype(np.float64), 1e-6)
        rms.count = float(len(demos.obs))
    obs = torch.as_tensor(vec_normalize.normalize_obs(demos.obs), dtype=torch.float32)
    actions = torch.as_tensor(demos.actions)
    returns = torch.as_tensor(demos.returns)[:, None]
    policy = model.policy
    optimizer = torch.optim.Adam(policy.parameters(), lr=1e-3)
    generator = torch.Generator().manual_seed(seed)
    mse = torch.nn.functional.mse_loss
    for _ in tqdm(range(epochs), desc="behaviour cloning", disable=not progress, leave=False):
        for idx in torch.randperm(len(obs), generator=generator).split(256):
            mean = policy.action_net(policy.mlp_extractor.forward_actor(obs[idx]))
            value = policy.value_net(policy.mlp_extractor.forward_critic(obs[idx]))
            action_loss = mse(mean, actions[idx])
            value_loss = mse(value, returns[idx])
            optimizer.zero_grad()
            (action_loss + value_loss).backward()
            optimizer.step()
    return {"action_mse": action_loss.item(), "value_mse": value_loss.item()}


def _warm_start_rounds(
    model: Any,
    venv: Any,
    hp: dict[str, Any],
    env_id: str,
    backend: str | None,
    env_kwargs: dict[str, Any] | None,
    seed: int,
    validator: Validator | None = None,
    progress: bool = False,
) -> dict[str, int]:
    """Behaviour cloning of the scripted heuristic, then ``bc_dagger_rounds`` DAgger rounds
    (the student drives, the teacher labels, the data is aggregated). With a validator, the
    round that validates best is restored. Returns the env steps spent, teacher and DAgger."""
    import copy

    steps, data, best = {"teacher": 0, "dagger": 0}, [], None
    for round_ in range(1 + hp["bc_dagger_rounds"]):
        student = export_policy(model, venv) if round_ else None
        demos = demonstrations(
            env_id,
            backend,
            env_kwargs,
            hp["bc_episodes"],
            seed=100_000 + 1000 * seed + hp["bc_episodes"] * round_,
            gamma=hp["gamma"],
            noise=hp["bc_noise"],
            student=student,
            progress=progress,
            desc=f"DAgger round {round_}" if round_ else "teacher episodes",
        )
        steps["dagger" if round_ else "teacher"] += demos.steps
        data.append(demos)
        merged = Demonstrations(
            *(np.concatenate([getattr(d, k) for d in data]) for k in ("obs", "actions", "returns")),
            demos.success_rate,
            sum(d.steps for d in data),
        )
        losses = warm_start(
            model, venv, merged, hp["bc_epochs"], seed, set_statistics=not round_, progress=progress
        )
        who = "student" if round_ else "teacher"
        print(
            f"warm start round {round_}: {demos.steps} steps, {who} "
            f"{100 * demos.success_rate:.0f} % success; {merged.steps} samples, {losses}"
        )
        if validator is not None:
            before = validator.best_score
            validator(export_policy(model, venv), 0)
            if validator.best_score > before:
                best = copy.deepcopy(model.policy.state_dict())
    if best is not None:
        model.policy.load_state_dict(best)
    return steps


def budget_plan(
    hp: dict[str, Any], budget: int, episode_steps: int, keep: frozenset[str] = frozenset()
) -> dict[str, Any]:
    """``hp`` with the warm start, validation and PPO sized so that all their env steps fit
    in ``budget`` (at most ``episode_steps`` per episode).

    The warm start and validation episodes shrink in proportion to ``budget`` over the
    recipe's PPO ``timesteps`` (never grow), except those named in ``keep`` (given
    explicitly); PPO gets the rest in whole rollouts, less the validations it triggers
    (every ``val_every`` steps, and one at the end). Early terminations leave some unspent.
    """
    hp = dict(hp)
    scale = min(1.0, budget / hp["timesteps"])
    rounds = 1 + hp["bc_dagger_rounds"]

    for key in {"bc_episodes", "val_episodes"} - keep:
        hp[key] = max(1, int(hp[key] * scale)) if hp[key] else 0
    validation = hp["val_episodes"] * episode_steps  # one validation's steps
    # Validations during the warm start: one per round (or one before PPO without it).
    warm = rounds * hp["bc_episodes"] * episode_steps + validation * (
        rounds if hp["bc_episodes"] else 1
    )
    while hp["bc_episodes"] and warm + validation > budget:  # tiny budgets: less cloning
        hp["bc_episodes"] -= 1
        warm -= rounds * episode_steps
    rollout = hp["n_steps"] * hp["n_envs"]
    hp["timesteps"] = ppo_budget(budget, rollout, warm, validation, hp["val_every"])
    return hp


def _callback(
    curve: Curve,
    checkpoint_dir: Path,
    save_freq: int,
    validator: Validator | None = None,
    validate_every: int = 0,
) -> Any:
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback

    class CurveCallback(BaseCallback):
        """Feeds finished episodes (Monitor's ``episode`` info) to the CSV curve."""

        def _on_step(self) -> bool:
            for info, done in zip(self.locals["infos"], self.locals["dones"], strict=True):
                if done and "episode" in info:
                    curve.episode(
                        info["episode"]["r"], info.get("is_success", False), info.get("distance")
                    )
            return True

        def _on_rollout_end(self) -> None:
            if validator is not None and (
                self.num_timesteps // validate_every > validator.history[-1][0] // validate_every
            ):
                policy = export_policy(self.model, self.model.get_vec_normalize_env())
                validator(policy, self.num_timesteps)
            means = curve.log(self.num_timesteps)
            if np.isfinite(means["mean_final_distance"]):
                self.logger.record("rollout/final_distance", means["mean_final_distance"])

    checkpoints = CheckpointCallback(
        save_freq, str(checkpoint_dir), name_prefix="ppo", save_vecnormalize=True
    )
    return CallbackList([CurveCallback(), checkpoints])


class SB3PPO(ShippedPolicies):
    """The ``sb3-ppo`` agent: stable-baselines3 PPO with an MLP policy."""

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
        """Train PPO on ``env_id``; return the exported policy file (``out/policy.npz``).

        ``overrides`` replace entries of :data:`~softproxy_bench.agents.hyperparams.HYPERPARAMS`.
        A ``timesteps`` budget bounds every env step of training, the warm start's teacher
        and DAgger episodes and the validations included (see :func:`budget_plan`); without
        one the recipe runs as shipped. The held-out evaluation is not counted.
        """
        import torch
        import torch.nn as nn
        from stable_baselines3 import PPO
        from stable_baselines3.common.env_util import make_vec_env
        from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        probe = make_env(env_id, backend, env_kwargs)
        robot = probe.unwrapped.task.robot
        episode_steps = probe.spec.max_episode_steps
        probe.close()
        hp = hyperparams.defaults(NAME, robot, n_envs=n_envs, **overrides)
        if timesteps is not None:
            hp = budget_plan(hp, timesteps, episode_steps, frozenset(overrides))
            hp["budget"] = timesteps
        start = time.perf_counter()  # wall time includes the warm start
        torch.set_num_threads(1)  # the env workers need the cores more than the small MLP
        factory = functools.partial(make_env, env_id, backend, env_kwargs)
        vec_cls = SubprocVecEnv if hp["n_envs"] > 1 else DummyVecEnv
        venv = make_vec_env(factory, n_envs=hp["n_envs"], seed=seed, vec_env_cls=vec_cls)
        venv = VecNormalize(
            venv,
            norm_obs=True,
            norm_reward=hp["norm_reward"],
            clip_obs=hp["clip_obs"],
            gamma=hp["gamma"],
        )
        activation = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU}[hp["activation"]]
        model = PPO(
            "MlpPolicy",
            venv,
            n_steps=hp["n_steps"],
            batch_size=hp["batch_size"],
            n_epochs=hp["n_epochs"],
            learning_rate=hp["learning_rate"],
            gamma=hp["gamma"],
            gae_lambda=hp["gae_lambda"],
            clip_range=hp["clip_range"],
            ent_coef=hp["ent_coef"],
            max_grad_norm=hp["max_grad_norm"],
            target_kl=hp["target_kl"],
            policy_kwargs={
                "net_arch": {"pi": hp["net_arch"], "vf": hp["net_arch"]},
                "activation_fn": activation,
                "log_std_init": hp["log_std_init"],
            },
            tensorboard_log=str(out / "tb"),
            seed=seed,
            device="cpu",
            verbose=0,
        )
        validator = None
        if hp["val_episodes"]:
            validator = Validator(env_id, backend, env_kwargs, hp["val_episodes"], progress)
        steps = {"teacher": 0, "dagger": 0}
        if hp["bc_episodes"]:
            steps = _warm_start_rounds(
                model, venv, hp, env_id, backend, env_kwargs, seed, validator, progress
            )
            # Freeze the observation statistics: drifting ones would move every input of the
            # cloned policy (and undo it within a few PPO updates).
            venv.training = False
        if validator is not None and not validator.history:
            validator(export_policy(model, venv), 0)
        curve = Curve(out / "curve.csv")
        save_freq = max(hp["checkpoint_every"] // hp["n_envs"], 1)
        try:
            model.learn(
                hp["timesteps"],
                callback=_callback(
                    curve, out / "checkpoints", save_freq, validator, hp["val_every"]
                ),
                progress_bar=progress,
                tb_log_name="ppo",
            )
            if validator is not None:
                validator(export_policy(model, venv), model.num_timesteps)
        finally:
            curve.close()
            venv.close()
            if validator is not None:
                validator.close()
        wall = time.perf_counter() - start
        steps["ppo"] = model.num_timesteps
        steps["validation"] = validator.steps if validator is not None else 0
        report_steps(steps)
        model.save(out / "model.zip")
        venv.save(str(out / "vecnormalize.pkl"))
        policy = export_policy(model, venv) if validator is None else validator.best
        if validator is not None:
            hp["selected_at_timesteps"] = validator.best_timesteps
        path = save_policy(policy, out / "policy.npz")
        finish(
            policy,
            path,
            agent=NAME,
            env_id=env_id,
            backend=backend,
            env_kwargs=env_kwargs,
            timesteps=steps["ppo"] + steps["teacher"] + steps["dagger"],
            seed=seed,
            wall_time_s=wall,
            hyperparameters=hp,
            eval_episodes=eval_episodes,
        )
        return path
