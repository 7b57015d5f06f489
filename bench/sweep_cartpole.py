"""Benchmark: a 25-agent QR-DQN sweep on CartPole plus its robustness grid, on the fast path.

    python bench/sweep_cartpole.py                    # 5 seeds x alpha {0,1,3,5,7}, 50k steps, 16 x 20 grid
    python bench/sweep_cartpole.py --gym-runs 1 --peer

The agents are split over ``--workers`` processes (default 2, one per core, each pinned to its
core with single-threaded XLA: on a 2-core CPU that is about twice the throughput of one process
using both cores, see docs/design.md §5). Each process trains its share with one vmapped
``train_many`` program and evaluates it with one ``evaluate_many`` program; tables come back as
CSV files. Printed: wall time, peak RSS, and every agent's nominal return (pole_length 1.0 is on
the grid). ``--gym-runs N`` times N of the same runs on the Gymnasium host loop, one after another,
and extrapolates to 25 (saying so); ``--peer`` does the same with one sb3-contrib QRDQN run.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SINGLE_THREAD_XLA = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


def update_flops(config) -> float:
    """Matmul FLOPs of one QR-DQN update of ``config`` on CartPole (4 observations, 2 actions).

    Per sample, a forward pass costs F = 2·Σ in·out over the layers. An update runs the target
    network forward on s' (F), the online network forward on s (F) and back (2F, less the first
    layer's gradient with respect to its input, which is not needed).
    """
    widths = [4, *config.hidden, 2 * config.n_quantiles]
    forward = 2 * sum(a * b for a, b in zip(widths[:-1], widths[1:], strict=False))
    return config.batch_size * (4 * forward - 2 * widths[0] * widths[1])


def matmul_gflops(seconds: float = 1.0) -> float:
    """This process's rate on the update's dominant product: chained 64×256×256 matmuls."""
    import jax
    import jax.numpy as jnp

    x = jax.random.normal(jax.random.PRNGKey(0), (64, 256))
    w = jax.random.normal(jax.random.PRNGKey(1), (256, 256)) / 16
    chain = jax.jit(lambda x: jax.lax.fori_loop(0, 200, lambda i, y: jnp.tanh(y @ w), x))
    jax.block_until_ready(chain(x))
    runs, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        jax.block_until_ready(chain(x))
        runs += 1
    return runs * 200 * 2 * 64 * 256 * 256 / (time.perf_counter() - start) / 1e9


def worker(args: argparse.Namespace) -> None:
    import numpy as np

    from robustdrl.agents.qrdqn import CONFIGS
    from robustdrl.fastpath import agent_grid, evaluate_many, train_many

    agents = agent_grid(args.seeds, args.alphas, "both")[args.worker_index :: args.workers]
    started = time.perf_counter()
    result = train_many("qrdqn", "CartPole-v1", "cartpole", agents=agents, total_timesteps=args.steps,
                        group_size=args.group_size or None)
    trained = time.perf_counter()
    values = list(np.linspace(args.grid_low, args.grid_high, args.grid_count))
    table = evaluate_many(result, "pole_length", values, episodes=args.episodes)
    done = time.perf_counter()
    out = Path(args.worker_dir)
    table.to_csv(out / f"table-{args.worker_index}.csv", index=False)
    config = CONFIGS["cartpole"]
    updates = int(np.asarray(result.states.n_updates).sum())
    (out / f"timing-{args.worker_index}.json").write_text(json.dumps(
        {"agents": len(agents), "train_s": trained - started, "eval_s": done - trained,
         "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
         "updates": updates, "update_flops": update_flops(config), "matmul_gflops": matmul_gflops()}))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--alphas", type=float, nargs="+", default=[0.0, 1.0, 3.0, 5.0, 7.0])
    parser.add_argument("--steps", type=int, default=50_000)
    parser.add_argument("--grid-low", type=float, default=0.5)
    parser.add_argument("--grid-high", type=float, default=2.0)
    parser.add_argument("--grid-count", type=int, default=16)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--group-size", type=int, default=1,
                        help="agents vmapped side by side within a worker (0: all of its agents at once)")
    parser.add_argument("--gym-runs", type=int, default=0, help="time N Gymnasium-path runs and extrapolate")
    parser.add_argument("--peer", action="store_true", help="time one sb3-contrib run and extrapolate")
    parser.add_argument("--csv", help="write the merged evaluation table here")
    parser.add_argument("--worker-index", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--worker-dir", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker_index is not None:
        worker(args)
        return

    import pandas as pd

    n_agents = len(args.seeds) * len(args.alphas)
    with tempfile.TemporaryDirectory() as tmp:
        started = time.perf_counter()
        procs = []
        for index in range(args.workers):
            env = dict(os.environ)
            if args.workers > 1:
                env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " " + SINGLE_THREAD_XLA).strip()
            cmd = [sys.executable, __file__, "--worker-index", str(index), "--worker-dir", tmp,
                   "--workers", str(args.workers), "--group-size", str(args.group_size),
                   "--steps", str(args.steps), "--episodes", str(args.episodes),
                   "--grid-low", str(args.grid_low), "--grid-high", str(args.grid_high),
                   "--grid-count", str(args.grid_count), "--seeds", *map(str, args.seeds),
                   "--alphas", *map(str, args.alphas)]
            cores = os.sched_getaffinity(0)
            preexec = None
            if args.workers > 1 and len(cores) >= args.workers:
                core = sorted(cores)[index]
                preexec = lambda core=core: os.sched_setaffinity(0, {core})  # noqa: E731
            procs.append(subprocess.Popen(cmd, env=env, preexec_fn=preexec))
        codes = [p.wait() for p in procs]
        wall = time.perf_counter() - started
        if any(codes):
            sys.exit(f"a worker failed: exit codes {codes}")
        table = pd.concat([pd.read_csv(Path(tmp) / f"table-{i}.csv") for i in range(args.workers)])
        timings = [json.loads((Path(tmp) / f"timing-{i}.json").read_text()) for i in range(args.workers)]
    peak_children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    if args.csv:
        table.to_csv(args.csv, index=False)

    print(f"\n{n_agents} agents x {args.steps} steps + {args.grid_count} pole lengths x {args.episodes} episodes, "
          f"{args.workers} worker process(es), group size {args.group_size or 'all'}")
    for i, t in enumerate(timings):
        print(f"  worker {i}: {t['agents']} agents, train {t['train_s']:.1f} s, grid {t['eval_s']:.1f} s, "
              f"peak RSS {t['rss_mb']:.0f} MB")
        floor = t["updates"] * t["update_flops"] / (t["matmul_gflops"] * 1e9)
        print(f"    {t['updates']} updates x {t['update_flops'] / 1e6:.1f} MFLOP of matmuls: "
              f"{t['updates'] * t['update_flops'] / t['train_s'] / 1e9:.1f} GFLOP/s achieved in training "
              f"(compilation and acting included) vs {t['matmul_gflops']:.1f} GFLOP/s for chained 64x256x256 "
              f"matmuls in the same process: the matmuls alone need >= {floor:.0f} s")
    print(f"wall time (sweep + grid, compilation included): {wall:.1f} s = {wall / n_agents:.1f} s per agent")
    print(f"peak RSS of the largest worker: {peak_children:.0f} MB")
    nominal = table[(table["value"] - 1.0).abs() < 1e-6]
    per_agent = nominal.groupby(["alpha", "seed"])["return"].mean().unstack("seed")
    print("\nnominal (pole_length 1.0) 20-episode mean return per alpha (rows) and seed (columns):")
    print(per_agent.round(1).to_string())
    for alpha, row in per_agent.iterrows():
        print(f"alpha={alpha:g}: {(row >= 475).sum()}/{len(row)} seeds >= 475")
    curve = table.groupby(["alpha", "value"])["return"].mean().unstack("value")
    print("\nmean return over seeds and episodes, per alpha (rows) and pole length (columns):")
    print(curve.round(0).to_string())

    if args.gym_runs:
        from robustdrl import QRDQN

        times = []
        for seed in args.seeds[: args.gym_runs]:
            model = QRDQN("CartPole-v1", alpha=args.alphas[0], seed=seed, config="cartpole")
            t0 = time.perf_counter()
            model.learn(args.steps)
            times.append(time.perf_counter() - t0)
        per_run = sum(times) / len(times)
        print(f"\nGymnasium host loop: {len(times)} run(s) timed, {per_run:.1f} s each; "
              f"x {n_agents} one after another = {per_run * n_agents:.0f} s (extrapolated; grid not included) "
              f"-> fast path is {per_run * n_agents / wall:.1f}x faster")
    if args.peer:
        import torch
        from sb3_contrib import QRDQN as SB3QRDQN

        from robustdrl.agents.qrdqn import CONFIGS

        torch.set_num_threads(2)
        cfg = CONFIGS["cartpole"]
        model = SB3QRDQN(
            "MlpPolicy", "CartPole-v1", learning_rate=cfg.learning_rate, buffer_size=cfg.buffer_size,
            learning_starts=cfg.learning_starts, batch_size=cfg.batch_size, gamma=cfg.gamma, tau=cfg.tau,
            target_update_interval=cfg.target_update_interval, train_freq=cfg.train_freq,
            gradient_steps=cfg.gradient_steps, exploration_fraction=cfg.exploration_fraction,
            exploration_final_eps=cfg.exploration_final_eps,
            policy_kwargs={"net_arch": list(cfg.hidden), "n_quantiles": cfg.n_quantiles}, seed=0, device="cpu")
        t0 = time.perf_counter()
        model.learn(args.steps)
        peer = time.perf_counter() - t0
        print(f"sb3-contrib: one run timed, {peer:.1f} s; x {n_agents} = {peer * n_agents:.0f} s (extrapolated; "
              f"sb3-contrib has no std penalty, alpha = 0) -> fast path is {peer * n_agents / wall:.1f}x faster")


if __name__ == "__main__":
    main()
