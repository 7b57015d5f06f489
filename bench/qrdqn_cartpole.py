"""Benchmark: QR-DQN with the std penalty on CartPole-v1 (the figures in docs/benchmarks.md).

    python bench/qrdqn_cartpole.py                      # seeds 0-4, alpha in {0, 1}, 50k steps
    python bench/qrdqn_cartpole.py --peer --seeds 0     # + sb3-contrib's QRDQN, side by side

Prints, per run: wall time of ``learn`` (JIT compilation included), env steps/s, and the
20-episode evaluation return. With ``--peer`` it also trains sb3-contrib's QRDQN with the same
hyperparameters on the same seeds in the same process and prints the wall-time ratio. The peer
needs the optional extra: ``pip install torch==2.13.0`` (CPU wheel) and then ``sb3-contrib``.

This is a benchmark, not a test: wall times depend on the machine and its load. Compare ratios
measured in the same run, not absolute times across runs.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

from robustdrl import QRDQN
from robustdrl.agents.qrdqn import CONFIGS


def train_ours(alpha: float, seed: int, steps: int, episodes: int, config: str) -> dict:
    model = QRDQN("CartPole-v1", alpha=alpha, penalize="both", seed=seed, config=config)
    started = time.perf_counter()
    model.learn(steps)
    wall = time.perf_counter() - started
    result = model.evaluate(episodes=episodes, seed=10_000 + seed)
    return {"impl": "robustdrl", "alpha": alpha, "seed": seed, "wall_s": wall, "steps_per_s": steps / wall,
            "return_mean": result["mean"], "return_std": result["std"]}


def train_peer(seed: int, steps: int, episodes: int, config: str, torch_threads: int) -> dict:
    import numpy as np
    import torch
    from sb3_contrib import QRDQN as SB3QRDQN

    from robustdrl.evaluation import evaluate_policy

    torch.set_num_threads(torch_threads)
    cfg = CONFIGS[config]
    model = SB3QRDQN(
        "MlpPolicy", "CartPole-v1", learning_rate=cfg.learning_rate, buffer_size=cfg.buffer_size,
        learning_starts=cfg.learning_starts, batch_size=cfg.batch_size, gamma=cfg.gamma, tau=cfg.tau,
        target_update_interval=cfg.target_update_interval, train_freq=cfg.train_freq,
        gradient_steps=cfg.gradient_steps, exploration_fraction=cfg.exploration_fraction,
        exploration_initial_eps=cfg.exploration_initial_eps, exploration_final_eps=cfg.exploration_final_eps,
        max_grad_norm=cfg.max_grad_norm,
        policy_kwargs={"net_arch": list(cfg.hidden), "n_quantiles": cfg.n_quantiles}, seed=seed, device="cpu",
    )
    started = time.perf_counter()
    model.learn(steps)
    wall = time.perf_counter() - started
    result = evaluate_policy(lambda obs: np.asarray(model.predict(obs, deterministic=True)[0]), "CartPole-v1",
                             episodes=episodes, seed=10_000 + seed)
    return {"impl": f"sb3-contrib/{torch_threads}t", "alpha": 0.0, "seed": seed, "wall_s": wall, "steps_per_s": steps / wall,
            "return_mean": result["mean"], "return_std": result["std"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--alphas", type=float, nargs="+", default=[0.0, 1.0])
    parser.add_argument("--steps", type=int, default=50_000)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--config", default="cartpole", choices=sorted(CONFIGS))
    parser.add_argument("--peer", action="store_true", help="also run sb3-contrib's QRDQN on the same seeds")
    parser.add_argument("--json-out", help="append one JSON line per run to this file")
    parser.add_argument("--cores", type=int, help="pin this process (both implementations) to its first N cores")
    parser.add_argument("--torch-threads", type=int, nargs="+", default=[2],
                        help="torch thread counts to run the peer with (one peer run each)")
    args = parser.parse_args()
    if args.cores:
        # Small networks on CPU: XLA's intra-op threads cost more than they give, and a pinned
        # process avoids thread migration (measured 1.5x on CartPole's 256:256 QR-DQN, 2 cores).
        allowed = sorted(os.sched_getaffinity(0))[: args.cores]
        os.sched_setaffinity(0, allowed)
        print(f"pinned to cores {allowed}", flush=True)

    rows = []
    for seed in args.seeds:
        for alpha in args.alphas:
            rows.append(train_ours(alpha, seed, args.steps, args.episodes, args.config))
            print(json.dumps(rows[-1]), flush=True)
        if args.peer:
            for threads in args.torch_threads:
                rows.append(train_peer(seed, args.steps, args.episodes, args.config, threads))
                print(json.dumps(rows[-1]), flush=True)
    if args.json_out:
        with open(args.json_out, "a") as handle:
            for row in rows:
                handle.write(json.dumps(row) + "\n")

    print(f"\n{'impl':<16} {'alpha':>5} {'seed':>4} {'wall s':>8} {'steps/s':>8} {'return':>14}")
    for r in rows:
        print(f"{r['impl']:<16} {r['alpha']:>5g} {r['seed']:>4} {r['wall_s']:>8.1f} {r['steps_per_s']:>8.0f} "
              f"{r['return_mean']:>8.1f} ± {r['return_std']:<5.1f}")
    for alpha in args.alphas:
        ours = [r for r in rows if r["impl"] == "robustdrl" and r["alpha"] == alpha]
        solved = sum(r["return_mean"] >= 475 for r in ours)
        print(f"robustdrl alpha={alpha:g}: {solved}/{len(ours)} seeds with 20-episode mean >= 475; "
              f"median wall {statistics.median(r['wall_s'] for r in ours):.1f} s")
    if args.peer:
        for seed in args.seeds:
            peers = [r for r in rows if r["impl"].startswith("sb3-contrib") and r["seed"] == seed]
            peer = min(peers, key=lambda r: r["wall_s"])  # the peer's best thread setting
            for r in rows:
                if r["impl"] == "robustdrl" and r["seed"] == seed:
                    print(f"seed {seed} alpha={r['alpha']:g}: {peer['impl']} (fastest peer) {peer['wall_s']:.1f} s / robustdrl "
                          f"{r['wall_s']:.1f} s = {peer['wall_s'] / r['wall_s']:.2f}x faster")


if __name__ == "__main__":
    main()
