"""Benchmark: the PPO baseline on CartPole-v1 and Acrobot-v1 (the figures in docs/benchmarks.md).

    python bench/ppo_classic.py                                  # both envs, default seeds and steps
    python bench/ppo_classic.py --envs cartpole --seeds 0 1      # a piece of it
    python bench/ppo_classic.py --peer --json-out ppo.jsonl      # + Stable-Baselines3's PPO, side by side
    python bench/ppo_classic.py --table ppo.jsonl                # the table from pieces run earlier

Defaults: CartPole-v1 with ``ppo-cartpole`` for 100k steps on seeds 0-4, Acrobot-v1 with
``ppo-acrobot`` for 200k steps on seeds 0-2. Prints, per run, the wall time of ``learn`` (JIT
compilation included) and the 20-episode evaluation return of the deterministic policy
(``agent.evaluate(20)``: episode i reset with seed i). With ``--peer`` it also trains SB3's PPO with
the same hyperparameters (same vectorized env size, rollout length, minibatch, epochs, schedules,
256:256 ReLU actor and critic with orthogonal init, VecNormalize for ``ppo-acrobot``) on the same
seeds in the same process, evaluates it on the same episodes, and prints wall-time ratios (torch
with ``--torch-threads`` intra-op threads, 1 by default; JAX uses its defaults). The peer
needs the optional extra: ``pip install torch==2.13.0`` (CPU wheel) and then ``stable-baselines3``.

This is a benchmark, not a test: wall times depend on the machine and its load. Compare ratios of
runs measured one after the other in the same process, not absolute times across machines or days.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from typing import Any

from robustdrl.agents.ppo import CONFIGS, PPO, PPOConfig

# env key -> (env id, config name, default steps, default seeds, "solved" threshold on the eval mean)
SUITE: dict[str, tuple[str, str, int, list[int], float]] = {
    "cartpole": ("CartPole-v1", "ppo-cartpole", 100_000, [0, 1, 2, 3, 4], 475.0),
    "acrobot": ("Acrobot-v1", "ppo-acrobot", 200_000, [0, 1, 2], -100.0),
}


def train_ours(env_key: str, seed: int, steps: int, episodes: int) -> dict[str, Any]:
    env_id, config, *_ = SUITE[env_key]
    model = PPO(env_id, seed=seed, config=config)
    started = time.perf_counter()
    model.learn(steps)
    wall = time.perf_counter() - started
    model.close()
    result = model.evaluate(episodes)
    recent = [row["episode_return"] for row in model.metrics[-100:]]
    return {"impl": "robustdrl", "env": env_key, "seed": seed, "steps": model.num_timesteps, "wall_s": wall,
            "return_mean": result["mean"], "return_std": result["std"],
            "train_return_last100": statistics.fmean(recent) if recent else float("nan")}


def sb3_kwargs(cfg: PPOConfig) -> dict[str, Any]:
    import torch

    def sched(initial: float, kind: str):
        return initial if kind == "constant" else (lambda progress_remaining: progress_remaining * initial)

    return dict(
        learning_rate=sched(cfg.learning_rate, cfg.lr_schedule), n_steps=cfg.n_steps, batch_size=cfg.batch_size,
        n_epochs=cfg.n_epochs, gamma=cfg.gamma, gae_lambda=cfg.gae_lambda,
        clip_range=sched(cfg.clip_range, cfg.clip_schedule), normalize_advantage=cfg.normalize_advantage,
        ent_coef=cfg.ent_coef, vf_coef=cfg.vf_coef,
        max_grad_norm=cfg.max_grad_norm if cfg.max_grad_norm is not None else float("inf"),
        policy_kwargs={
            "net_arch": {"pi": list(cfg.hidden), "vf": list(cfg.hidden)},
            "activation_fn": {"relu": torch.nn.ReLU, "tanh": torch.nn.Tanh, "elu": torch.nn.ELU,
                              "gelu": torch.nn.GELU}[cfg.activation],
            "ortho_init": cfg.ortho_init, "log_std_init": cfg.log_std_init,
            "optimizer_kwargs": {"eps": cfg.adam_eps},
        },
    )


def train_peer(env_key: str, seed: int, steps: int, episodes: int, torch_threads: int = 1) -> dict[str, Any]:
    import numpy as np
    import torch
    from stable_baselines3 import PPO as SB3PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    from robustdrl.envs import make_env
    from robustdrl.evaluation import evaluate_policy

    torch.set_num_threads(torch_threads)
    env_id, config, *_ = SUITE[env_key]
    cfg = CONFIGS[config]
    venv = make_vec_env(lambda: make_env(env_id), n_envs=cfg.n_envs, seed=seed)
    if cfg.normalize_obs or cfg.normalize_reward:
        venv = VecNormalize(venv, norm_obs=cfg.normalize_obs, norm_reward=cfg.normalize_reward,
                            clip_obs=cfg.clip_obs, clip_reward=cfg.clip_reward, gamma=cfg.gamma)
    model = SB3PPO("MlpPolicy", venv, seed=seed, device="cpu", **sb3_kwargs(cfg))
    started = time.perf_counter()
    model.learn(steps)
    wall = time.perf_counter() - started
    venv.close()

    class Policy:
        """Batched prediction through the frozen training statistics, as our agent uses its own."""

        def predict(self, obs: np.ndarray, deterministic: bool = True):
            if isinstance(venv, VecNormalize):
                obs = venv.normalize_obs(obs)
            return np.asarray(model.predict(obs, deterministic=deterministic)[0]), None

    result = evaluate_policy(Policy(), env_id, episodes=episodes)
    recent = [float(info["r"]) for info in model.ep_info_buffer]  # SB3's window: the last 100 episodes
    return {"impl": "sb3", "env": env_key, "seed": seed, "steps": int(model.num_timesteps), "wall_s": wall,
            "return_mean": result["mean"], "return_std": result["std"],
            "train_return_last100": statistics.fmean(recent) if recent else float("nan")}


def print_table(rows: list[dict[str, Any]]) -> None:
    print(f"\n{'env':<9} {'seed':>4} {'impl':<10} {'steps':>7} {'wall s':>8} {'eval return':>17} {'train last100':>13}")
    for r in sorted(rows, key=lambda r: (r["env"], r["seed"], r["impl"])):
        print(f"{r['env']:<9} {r['seed']:>4} {r['impl']:<10} {r['steps']:>7} {r['wall_s']:>8.1f} "
              f"{r['return_mean']:>8.1f} ± {r['return_std']:<6.1f} {r.get('train_return_last100', float('nan')):>13.1f}")
    print()
    for env_key in SUITE:
        threshold = SUITE[env_key][4]
        for impl in ("robustdrl", "sb3"):
            runs = [r for r in rows if r["env"] == env_key and r["impl"] == impl]
            if runs:
                solved = sum(r["return_mean"] >= threshold for r in runs)
                print(f"{env_key:<9} {impl:<10} {solved}/{len(runs)} seeds with 20-episode mean >= {threshold:g}; "
                      f"median wall {statistics.median(r['wall_s'] for r in runs):.1f} s")
    pairs = []
    for r in rows:
        if r["impl"] != "robustdrl":
            continue
        peer = next((p for p in rows if p["impl"] == "sb3" and p["env"] == r["env"] and p["seed"] == r["seed"]), None)
        if peer is not None:
            pairs.append((r, peer))
    if pairs:
        print(f"\n{'env':<9} {'seed':>4} {'robustdrl s':>11} {'sb3 s':>8} {'sb3/robustdrl':>13} "
              f"{'robustdrl ret':>13} {'sb3 ret':>8}")
        for ours, peer in sorted(pairs, key=lambda p: (p[0]["env"], p[0]["seed"])):
            print(f"{ours['env']:<9} {ours['seed']:>4} {ours['wall_s']:>11.1f} {peer['wall_s']:>8.1f} "
                  f"{peer['wall_s'] / ours['wall_s']:>12.2f}x {ours['return_mean']:>13.1f} {peer['return_mean']:>8.1f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", choices=sorted(SUITE), default=list(SUITE))
    parser.add_argument("--seeds", type=int, nargs="+", help="seeds for every chosen env (default: per env)")
    parser.add_argument("--steps", type=int, help="env steps for every chosen env (default: per env)")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--peer", action="store_true", help="also run Stable-Baselines3's PPO on the same seeds")
    parser.add_argument("--peer-only", action="store_true", help="run only Stable-Baselines3's PPO")
    parser.add_argument("--torch-threads", type=int, default=1,
                        help="torch intra-op threads for the peer (1: on a shared 2-core machine, 2 threads "
                             "oversubscribe and spin, ~10x slower)")
    parser.add_argument("--json-out", help="append one JSON line per run to this file")
    parser.add_argument("--table", nargs="+", metavar="JSONL", help="print the table from earlier --json-out files and exit")
    args = parser.parse_args()

    if args.table:
        rows = [json.loads(line) for path in args.table for line in open(path) if line.strip()]
        print_table(rows)
        return
    rows = []
    for env_key in args.envs:
        _, _, default_steps, default_seeds, _ = SUITE[env_key]
        steps = args.steps or default_steps
        for seed in args.seeds if args.seeds is not None else default_seeds:
            runs = [] if args.peer_only else ["robustdrl"]
            runs += ["sb3"] if args.peer or args.peer_only else []
            for impl in runs:
                if impl == "robustdrl":
                    row = train_ours(env_key, seed, steps, args.episodes)
                else:
                    row = train_peer(env_key, seed, steps, args.episodes, args.torch_threads)
                rows.append(row)
                print(json.dumps(row), flush=True)
                if args.json_out:
                    with open(args.json_out, "a") as handle:
                        handle.write(json.dumps(row) + "\n")
    print_table(rows)


if __name__ == "__main__":
    main()
