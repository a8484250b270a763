"""PPO on Trunk-Proxy-v0 with both learners: wall time, timesteps, env steps/s, held-out
success (50 seeded goals, cube within 8 mm), beside the random and scripted baselines.

    python benchmarks/train_trunk.py [--timesteps N] [--n-envs N] [--out DIR] [--ship]
    python benchmarks/train_trunk.py --from-scratch [--seed S ...] [--log-std-init L ...]
        [--out DIR] [--plot PNG] [--reuse]

Writes ``DIR/{sb3-ppo,rsl-ppo}/`` (policies, cards, TensorBoard logs, curve.csv),
``DIR/curves.png`` and prints a markdown table. ``--ship`` copies the best policy (and its
card) into ``agents/policies/`` as the shipped strategy.

``--from-scratch``: sb3-ppo with no warm start (no behaviour cloning, no DAgger) and the
generic hyperparameters (the ``"*"`` set of ``agents/hyperparams.py``: lr 3e-4, log σ₀
−0.5, clip 0.2, 10 epochs, γ 0.99, rewards normalized, no KL stop), 2 envs, 100 000 steps
by default, one run per ``--seed`` and ``--log-std-init`` value, in
``DIR/logstd<L>/seed<S>/sb3-ppo/`` (default DIR: ``out/train_trunk_scratch``). The LAST
policy is kept (no model selection). The checkpoints, every ``--val-every`` env steps, are
evaluated afterwards on ``--val-episodes`` validation goals (seeds 20000 …, disjoint from
the held-out ones) → ``val_curve.csv`` and the figure ``--plot`` (default
``DIR/scratch_curve.png``); the final policies are then evaluated on the held-out goals
beside random, scripted, the shipped policy and the cube left alone, with the median final
distance and the diverged episodes. ``--reuse`` evaluates runs that already have their
policy file instead of training them again.
"""

from __future__ import annotations

import argparse
import collections
import csv
import json
import shutil
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from softproxy_bench.agents.common import EVAL_EPISODES, EVAL_SEED, VALIDATION_SEED

from softproxy_bench import registry
from softproxy_bench.evaluation import evaluate, make_env, markdown_table

ID = "Trunk-Proxy-v0"
AGENTS = ("sb3-ppo", "rsl-ppo")


def plot(out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for agent in AGENTS:
        path = out / agent / "curve.csv"
        if not path.is_file():
            continue
        rows = list(csv.DictReader(path.open()))
        steps = [int(r["timesteps"]) for r in rows]
        for ax, key, scale in zip(
            axes,
            ("success_rate", "mean_final_distance", "mean_return"),
            (100, 1000, 1),
            strict=True,
        ):
            ax.plot(steps, [float(r[key]) * scale for r in rows], label=agent)
    for ax, title in zip(
        axes, ("success (%)", "final distance (mm)", "episode return"), strict=True
    ):
        ax.set_title(title + ", last 100 training episodes")
        ax.set_xlabel("env steps")
        ax.legend()
    axes[1].set_yscale("log")
    axes[2].set_yscale("symlog")
    fig.tight_layout()
    png = out / "curves.png"
    fig.savefig(png, dpi=100)
    return png


# PPO from scratch ------------------------------------------------------------------------
SCRATCH_COLUMNS = (
    "timesteps",
    "success_rate",
    "median_final_distance",
    "mean_final_distance",
    "mean_return",
    "mean_length",
    "diverged",
)


class FinalInfo(gym.Wrapper):
    """Keeps the last ``info`` of every episode, for the divergences' reasons."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.finals: list[dict[str, Any]] = []

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        if terminated or truncated:
            self.finals.append(dict(info))
        return obs, reward, terminated, truncated, info


def scored(env: FinalInfo, policy: Any, episodes: int, seed: int, name: str) -> dict[str, Any]:
    """:func:`evaluate`'s figures plus why the diverged episodes diverged."""
    env.finals = []
    result = evaluate(env, policy, episodes, seed, name=name)
    reasons = collections.Counter(
        str(f.get("diverged_reason", "?")) for f in env.finals if f.get("diverged")
    )
    return {
        "policy": name,
        "success_rate": result.success_rate,
        "median_final_distance": result.median_final_distance,
        "mean_final_distance": result.mean_final_distance,
        "mean_return": result.mean_return,
        "mean_length": result.mean_length,
        "diverged": result.diverged,
        "diverged_reasons": dict(reasons),
    }


def initial_distances(env: gym.Env, episodes: int, seed: int) -> dict[str, Any]:
    """The cube–goal distance at reset: what a policy that never touches the cube ends at."""
    d = np.array([env.reset(seed=seed + i)[1]["distance"] for i in range(episodes)])
    return {
        "policy": "cube left alone (distance at reset)",
        "success_rate": 0.0,
        "median_final_distance": float(np.median(d)),
        "mean_final_distance": float(np.mean(d)),
        "mean_return": 0.0,
        "mean_length": float("nan"),
        "diverged": 0,
        "diverged_reasons": {},
    }


def scratch_table(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| policy | success | median final distance (mm) | mean final distance (mm) "
        "| return | length | diverged |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        length = f"{r['mean_length']:.1f}" if np.isfinite(r["mean_length"]) else "–"
        lines.append(
            f"| {r['policy']} | {100 * r['success_rate']:.0f} % | "
            f"{1000 * r['median_final_distance']:.1f} | {1000 * r['mean_final_distance']:.1f} | "
            f"{r['mean_return']:.2f} | {length} | {r['diverged']} |"
        )
    return "\n".join(lines)


def checkpoint_policy(model_zip: Path, vecnormalize_pkl: Path) -> Any:
    """A training checkpoint (SB3 model + VecNormalize statistics) as the exported policy."""
    from softproxy_bench.agents.sb3 import export_policy
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    model = PPO.load(model_zip, device="cpu")
    dummy = DummyVecEnv([lambda: make_env(ID)])
    try:
        return export_policy(model, VecNormalize.load(str(vecnormalize_pkl), dummy))
    finally:
        dummy.close()


def validation_curve(run: Path, env: FinalInfo, episodes: int) -> list[dict[str, Any]]:
    """Every checkpoint of a run and its final policy on the validation goals."""
    agent = registry.load_agent("sb3-ppo")
    rows = []
    for model_zip in sorted(
        (run / "checkpoints").glob("ppo_*_steps.zip"), key=lambda p: int(p.stem.split("_")[1])
    ):
        steps = int(model_zip.stem.split("_")[1])
        pkl = model_zip.with_name(f"ppo_vecnormalize_{steps}_steps.pkl")
        policy = checkpoint_policy(model_zip, pkl)
        rows.append({"timesteps": steps, **scored(env, policy, episodes, VALIDATION_SEED, "val")})
    card = json.loads((run / "policy.json").read_text())
    final_steps = card["timesteps"]
    if not rows or rows[-1]["timesteps"] != final_steps:
        policy = agent.policy(env, path=run / "policy.npz")
        rows.append(
            {"timesteps": final_steps, **scored(env, policy, episodes, VALIDATION_SEED, "val")}
        )
    with (run / "val_curve.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(SCRATCH_COLUMNS)
        for r in rows:
            writer.writerow([r[k] for k in SCRATCH_COLUMNS])
    for r in rows:
        print(
            f"validation at {r['timesteps']} steps: {100 * r['success_rate']:.0f} % success, "
            f"median {1000 * r['median_final_distance']:.1f} mm, "
            f"mean {1000 * r['mean_final_distance']:.1f} mm, return {r['mean_return']:.2f}, "
            f"diverged {r['diverged']} {r['diverged_reasons'] or ''}"
        )
    return rows


def plot_scratch(
    curves: dict[tuple[float, int], list[dict[str, Any]]],
    training: dict[tuple[float, int], list[dict[str, str]]],
    baselines: list[dict[str, Any]],
    png: Path,
) -> Path:
    """Validation curves (deterministic policy, markers) per (log σ₀, seed), the training
    episodes' running means (stochastic policy, thin lines) and the baselines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    panels = (
        ("success_rate", 100, "success (%)"),
        ("median_final_distance", 1000, "median final distance (mm)"),
        ("mean_return", 1, "mean return"),
    )
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, ((log_std, seed), rows) in enumerate(curves.items()):
        colour = colours[i % len(colours)]
        label = f"PPO log σ₀ {log_std:g}, seed {seed}"
        steps = [r["timesteps"] for r in rows]
        for ax, (key, scale, _) in zip(axes, panels, strict=True):
            ax.plot(steps, [r[key] * scale for r in rows], "o-", ms=3, color=colour, label=label)
        train = training.get((log_std, seed), [])
        steps = [int(r["timesteps"]) for r in train]
        for ax, key, scale in ((axes[0], "success_rate", 100), (axes[2], "mean_return", 1)):
            values = [float(r[key]) * scale for r in train]
            ax.plot(steps, values, "-", lw=0.7, alpha=0.5, color=colour)
    for base, style in zip(baselines, ("k--", "g:", "b-."), strict=False):
        for ax, (key, scale, _) in zip(axes, panels, strict=True):
            ax.axhline(base[key] * scale, color=style[0], ls=style[1:], lw=1, label=base["policy"])
    n = baselines[0]["episodes"] if baselines else 0
    for ax, (_, _, title) in zip(axes, panels, strict=True):
        ax.set_title(f"{title}, {n} validation goals", fontsize=10)
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
    axes[1].set_yscale("log")
    axes[1].legend(fontsize=7, loc="center right")
    fig.suptitle(
        f"{ID}: sb3-ppo from scratch (no warm start). Markers: deterministic policy on the "
        "validation goals; thin lines: last 100 training episodes (stochastic policy)",
        fontsize=10,
    )
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=100)
    plt.close(fig)
    return png


def from_scratch(args: argparse.Namespace) -> None:
    from softproxy_bench.agents.hyperparams import HYPERPARAMS

    if set(args.agents) - {"sb3-ppo"}:
        raise SystemExit("--from-scratch trains sb3-ppo only")
    hp = {k: v for k, v in HYPERPARAMS["sb3-ppo"]["*"].items() if k not in ("timesteps", "n_envs")}
    hp.update(
        # "*" has no KL stop (None), but a None override keeps the Trunk entry's 0.02: a
        # bound that is never reached stands for it.
        target_kl=1e9,
        bc_episodes=0,
        bc_dagger_rounds=0,
        val_episodes=0,  # keep the last policy
        checkpoint_every=args.val_every,
    )
    out = Path(args.out)
    env = FinalInfo(make_env(ID))
    val_baselines = []
    for name in ("random", "scripted"):
        row = scored(
            env, registry.load_agent(name).policy(env), args.val_episodes, VALIDATION_SEED, name
        )
        val_baselines.append({**row, "episodes": args.val_episodes})
    val_baselines.append(
        {
            **initial_distances(env, args.val_episodes, VALIDATION_SEED),
            "episodes": args.val_episodes,
        }
    )
    curves, training, cards, finals = {}, {}, {}, []
    for log_std in args.log_std_init or [hp["log_std_init"]]:
        for seed in args.seed:
            key = (log_std, seed)
            run = out / f"logstd{log_std:g}" / f"seed{seed}" / "sb3-ppo"
            path = run / "policy.npz"
            if not (args.reuse and path.is_file() and path.with_suffix(".json").is_file()):
                path = registry.load_agent("sb3-ppo").train(
                    ID,
                    out=run,
                    timesteps=args.timesteps or 100_000,
                    seed=seed,
                    n_envs=args.n_envs or 2,
                    progress=False,
                    **{**hp, "log_std_init": log_std},
                )
            else:
                print(f"reusing {path}")
            cards[key] = json.loads(path.with_suffix(".json").read_text())
            curves[key] = validation_curve(run, env, args.val_episodes)
            training[key] = list(csv.DictReader((run / "curve.csv").open()))
            policy = registry.load_agent("sb3-ppo").policy(env, path=path)
            name = f"sb3-ppo scratch, log σ₀ {log_std:g}, seed {seed}"
            finals.append(scored(env, policy, EVAL_EPISODES, EVAL_SEED, name))
    held_out = [
        scored(env, registry.load_agent(name).policy(env), EVAL_EPISODES, EVAL_SEED, name)
        for name in ("random", "scripted")
    ]
    shipped = registry.load_agent("sb3-ppo").policy(env)
    held_out.append(scored(env, shipped, EVAL_EPISODES, EVAL_SEED, "sb3-ppo shipped (warm start)"))
    held_out.append(initial_distances(env, EVAL_EPISODES, EVAL_SEED))
    env.close()
    png = plot_scratch(
        curves,
        training,
        val_baselines,
        Path(args.plot) if args.plot else out / "scratch_curve.png",
    )
    print(f"\nHeld-out evaluation ({EVAL_EPISODES} goals, seeds {EVAL_SEED}…):\n")
    print(scratch_table(finals + held_out))
    for row in finals + held_out:
        if row["diverged"]:
            print(f"{row['policy']}: diverged {row['diverged_reasons']}")
    print(f"\nValidation ({args.val_episodes} goals, seeds {VALIDATION_SEED}…), baselines:\n")
    print(scratch_table(val_baselines))
    print("\n| log σ₀ | seed | env steps | wall time (s) | env steps/s |\n|---|---|---|---|---|")
    for (log_std, seed), card in cards.items():
        print(
            f"| {log_std:g} | {seed} | {card['timesteps']} | {card['wall_time_s']:.0f} | "
            f"{card['steps_per_s']:.0f} |"
        )
    first = next(iter(cards.values()))
    print(f"\nhyperparameters: {json.dumps(first['hyperparameters'])}")
    print(f"curves: {png}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=None, help="default: per task")
    parser.add_argument("--n-envs", type=int, default=None)
    parser.add_argument(
        "--seed", type=int, nargs="+", default=[0], help="several only with --from-scratch"
    )
    parser.add_argument("--out", default=None, help="default: out/train_trunk[_scratch]")
    parser.add_argument("--agents", nargs="+", default=None, help="default: both learners")
    parser.add_argument("--ship", action="store_true")
    parser.add_argument(
        "--from-scratch",
        action="store_true",
        help="sb3-ppo with no warm start and generic hyperparameters (see the docstring)",
    )
    parser.add_argument("--val-every", type=int, default=10_000, help="with --from-scratch")
    parser.add_argument("--val-episodes", type=int, default=50, help="with --from-scratch")
    parser.add_argument("--plot", default=None, help="with --from-scratch: the curve's PNG")
    parser.add_argument(
        "--log-std-init",
        type=float,
        nargs="+",
        default=None,
        help="with --from-scratch: one run per value and seed (default −0.5, the '*' set's)",
    )
    parser.add_argument(
        "--reuse",
        action="store_true",
        help="with --from-scratch: evaluate a run that has its policy file instead of training",
    )
    args = parser.parse_args()
    if args.from_scratch:
        if args.ship:
            parser.error("--from-scratch does not ship")
        args.agents = args.agents or ["sb3-ppo"]
        args.out = args.out or "out/train_trunk_scratch"
        from_scratch(args)
        return
    if len(args.seed) != 1:
        parser.error("several seeds only with --from-scratch")
    args.seed = args.seed[0]
    args.agents = args.agents or list(AGENTS)
    out = Path(args.out or "out/train_trunk")
    results, cards = [], {}
    env = make_env(ID)
    for name in ("random", "scripted"):
        policy = registry.load_agent(name).policy(env)
        results.append(evaluate(env, policy, EVAL_EPISODES, EVAL_SEED, name=name))
    for agent in args.agents:
        path = registry.load_agent(agent).train(
            ID,
            out=out / agent,
            timesteps=args.timesteps,
            seed=args.seed,
            n_envs=args.n_envs,
            progress=True,
        )
        cards[agent] = (path, json.loads(path.with_suffix(".json").read_text()))
        policy = registry.load_agent(agent).policy(env, path=path)
        results.append(evaluate(env, policy, EVAL_EPISODES, EVAL_SEED, name=agent))
    env.close()
    print(f"\nHeld-out evaluation ({EVAL_EPISODES} goals, seeds {EVAL_SEED}…):\n")
    print(markdown_table(results))
    print("\n| agent | timesteps | wall time (s) | env steps/s | n_envs |\n|---|---|---|---|---|")
    for agent, (_, card) in cards.items():
        print(
            f"| {agent} | {card['timesteps']} | {card['wall_time_s']:.0f} | "
            f"{card['steps_per_s']:.0f} | {card['hyperparameters']['n_envs']} |"
        )
    print(f"\ncurves: {plot(out)}")
    if args.ship and cards:
        best = max(
            cards,
            key=lambda a: (
                cards[a][1]["evaluation"]["success_rate"],
                -cards[a][1]["evaluation"]["mean_final_distance"],
            ),
        )
        path = cards[best][0]
        target = Path(__file__).resolve().parents[1] / "agents" / "policies"
        target.mkdir(exist_ok=True)
        stem = f"{ID}-{best}"
        shutil.copy(path, target / f"{stem}.npz")
        shutil.copy(path.with_suffix(".json"), target / f"{stem}.json")
        print(f"shipped {best} as {target / stem}.npz")


if __name__ == "__main__":
    main()
