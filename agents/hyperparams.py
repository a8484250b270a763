"""Default hyperparameters per agent and robot, as data.

``defaults(agent, robot)`` returns a fresh copy (never a shared mutable default); keyword
overrides replace single entries. A robot without an entry gets the agent's ``"*"`` set.
"""

from __future__ import annotations

import copy
from typing import Any

__all__ = ["HYPERPARAMS", "defaults"]

HYPERPARAMS: dict[str, dict[str, dict[str, Any]]] = {
    "sb3-ppo": {
        "*": {
            "n_envs": 4,
            "timesteps": 200_000,
            "n_steps": 256,  # per env and rollout
            "batch_size": 256,
            "n_epochs": 10,
            "learning_rate": 3e-4,
            "gamma": 0.99,
            "gae_lambda": 0.95,
            "clip_range": 0.2,
            "ent_coef": 0.0,
            "max_grad_norm": 0.5,
            "target_kl": None,  # stop an update's epochs beyond this KL
            "net_arch": [128, 128],
            "activation": "tanh",
            "log_std_init": -0.5,
            "norm_reward": True,
            "clip_obs": 10.0,
            "checkpoint_every": 50_000,  # env steps
            # Warm start by behaviour cloning of the robot's scripted heuristic (0: none).
            "bc_episodes": 0,
            "bc_epochs": 100,
            "bc_noise": 0.005,  # action noise in every other teacher episode
            "bc_dagger_rounds": 0,  # then rounds of student rollouts labelled by the teacher
            # Keep the best policy on validation goals (common.VALIDATION_SEED; 0: the last).
            "val_episodes": 0,
            "val_every": 10_000,  # env steps
        },
        # 12-step episodes of 0.6 s, a deterministic start and on/off groups; whole
        # episodes per rollout. σ₀ = 0.37: at σ₀ = 1 the stochastic policy walked 4.5 mm an
        # episode through its noise while its mean action stood still (0.03 mm).
        "Multigait": {
            "n_envs": 2,
            "timesteps": 60_000,
            "n_steps": 240,
            "batch_size": 120,
            "n_epochs": 10,
            "learning_rate": 3e-4,
            "gamma": 0.99,
            "gae_lambda": 0.95,
            "clip_range": 0.2,
            "ent_coef": 0.0,
            "max_grad_norm": 0.5,
            "target_kl": None,
            "net_arch": [64, 64],
            "activation": "tanh",
            "log_std_init": -1.0,
            "norm_reward": True,
            "clip_obs": 10.0,
            "checkpoint_every": 20_000,
            "bc_episodes": 0,
            "bc_epochs": 100,
            "bc_noise": 0.005,
            "bc_dagger_rounds": 0,
            "val_episodes": 0,
            "val_every": 10_000,
        },
        # 20-step episodes of 0.3 s: a shorter horizon than the default, small steps.
        # 20-step episodes of 0.3 s: a short horizon. The proxy's 4.2 g cube is flung by
        # command noise of 1 % of the base range, so exploration from scratch throws it away:
        # PPO starts from a behaviour clone of the scripted push (DAgger) and fine-tunes it
        # with a small action noise (σ = e^-5.5 ≈ 0.004) and small steps.
        "Trunk": {
            "n_envs": 2,
            "timesteps": 100_000,
            "n_steps": 256,
            "batch_size": 128,
            "n_epochs": 5,
            # Adam moves the weights by ~lr per step whatever the gradient's scale, and at
            # σ ≈ 0.004 a step of 1e-4 already moves the mean by several σ: the clone was
            # undone within 5 updates. A small lr and a KL stop keep PPO's trust region.
            "learning_rate": 1e-5,
            "gamma": 0.95,
            "gae_lambda": 0.95,
            "clip_range": 0.1,
            "ent_coef": 0.0,
            "max_grad_norm": 0.5,
            "target_kl": 0.02,
            "net_arch": [128, 128],
            "activation": "tanh",
            "log_std_init": -5.5,
            "norm_reward": False,  # the zero-based reward is bounded (see CubePush)
            "clip_obs": 10.0,
            "checkpoint_every": 50_000,
            "bc_episodes": 200,
            "bc_epochs": 100,
            "bc_noise": 0.005,
            "bc_dagger_rounds": 2,
            "val_episodes": 50,
            "val_every": 10_000,
        },
    },
    "rsl-ppo": {
        "*": {
            "n_envs": 8,
            "timesteps": 200_000,
            "num_steps_per_env": 32,
            "num_learning_epochs": 5,
            "num_mini_batches": 4,
            "learning_rate": 1e-3,
            "schedule": "adaptive",
            "desired_kl": 0.01,
            "gamma": 0.99,
            "lam": 0.95,
            "clip_param": 0.2,
            "entropy_coef": 0.005,
            "value_loss_coef": 1.0,
            "max_grad_norm": 1.0,
            "hidden_dims": [128, 128],
            "activation": "elu",
            "init_std": 0.5,
            "save_interval": 50,  # iterations
        },
        "Trunk": {
            "n_envs": 8,
            "timesteps": 300_000,
            "num_steps_per_env": 40,  # two episodes per env and iteration
            "num_learning_epochs": 5,
            "num_mini_batches": 4,
            "learning_rate": 1e-3,
            "schedule": "adaptive",
            "desired_kl": 0.01,
            "gamma": 0.95,
            "lam": 0.95,
            "clip_param": 0.2,
            "entropy_coef": 0.0,
            "value_loss_coef": 1.0,
            "max_grad_norm": 1.0,
            "hidden_dims": [128, 128],
            "activation": "elu",
            "init_std": 0.4,
            "save_interval": 50,
        },
    },
}


def defaults(agent: str, robot: str, **overrides: Any) -> dict[str, Any]:
    """Hyperparameters of ``agent`` for ``robot``, with ``overrides`` applied.

    Raises:
        KeyError: an unknown agent or an override that is no hyperparameter of it.
    """
    table = HYPERPARAMS[agent]
    params = copy.deepcopy(table.get(robot, table["*"]))
    unknown = set(overrides) - set(params)
    if unknown:
        raise KeyError(f"unknown {agent} hyperparameters {sorted(unknown)}; have {sorted(params)}")
    params.update({k: v for k, v in overrides.items() if v is not None})
    return params
