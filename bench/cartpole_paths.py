"""Do the fast path and the Gymnasium host loop learn equally well? QR-DQN on CartPole, many seeds.

    python bench/cartpole_paths.py --seeds 20 --alpha 1.0

Both paths run the same agent code (``qrdqn.act`` / ``qrdqn.train_phase``) on the same physics,
but their random streams differ (exploration, replay sampling, resets), and QR-DQN's final policy on
CartPole is chaotic in them: one seed's final 20-episode return is close to a coin flip between
500 and a collapse. So five seeds cannot tell the paths apart; this script trains ``--seeds``
seeds on each path, side by side (the fast path in one process pinned to core 0 with
single-threaded XLA, the host loop in another pinned to core 1), and prints per seed:

- the final 20-episode evaluation return (threshold 475, Gymnasium's reward threshold for CartPole-v1), and
- the mean training-episode return over the last 10k env steps (less noisy than one snapshot),

then, per path, how many seeds reach 475, with Fisher's exact test of the two proportions and a
Welch t-test / bootstrap CI of the difference in the late training return.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SINGLE_THREAD_XLA = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
THRESHOLD = 475.0


def late_return_fast(steps, returns, episodes, late_from: int) -> float:
    import numpy as np

    mask = (steps > late_from) & (episodes > 0)  # phases without an episode end hold NaN
    return float(np.sum(returns[mask] * episodes[mask]) / max(np.sum(episodes[mask]), 1))


def run_fast(seeds: list[int], alpha: float, total: int, late_from: int) -> list[dict]:
    import numpy as np

    from robustdrl.fastpath import evaluate_many, train_many

    result = train_many("qrdqn", "CartPole-v1", "cartpole", seeds=seeds, alphas=[alpha], total_timesteps=total,
                        group_size=1)
    table = evaluate_many(result, None, episodes=20)
    finals = table.groupby("seed")["return"].mean()
    rows = []
    for i, seed in enumerate(seeds):
        rows.append({"path": "fast", "seed": seed, "final": float(finals[seed]),
                     "late": late_return_fast(np.asarray(result.curve_steps), result.curve_returns[i],
                                              result.curve_episodes[i], late_from)})
    return rows


def run_host(seeds: list[int], alpha: float, total: int, late_from: int) -> list[dict]:
    from robustdrl import QRDQN

    rows = []
    for seed in seeds:
        model = QRDQN("CartPole-v1", alpha=alpha, penalize="both", seed=seed, config="cartpole")
        model.learn(total)
        late = [m["episode_return"] for m in model.metrics if m["step"] > late_from]
        final = model.evaluate(episodes=20, seed=10_000 + seed)["mean"]
        rows.append({"path": "host", "seed": seed, "final": float(final), "late": float(sum(late) / max(len(late), 1))})
        print(f"  host seed {seed}: final {final:.1f}", flush=True)
    return rows


def summarise(rows: list[dict]) -> None:
    import numpy as np
    import pandas as pd
    from scipy import stats

    table = pd.DataFrame(rows).pivot(index="seed", columns="path", values=["final", "late"])
    print("\nper seed: final 20-episode return and mean training return over the last 10k steps")
    print(table.round(1).to_string())
    success = {p: int((table["final"][p] >= THRESHOLD).sum()) for p in ("fast", "host")}
    n = len(table)
    _, p_fisher = stats.fisher_exact([[success["fast"], n - success["fast"]], [success["host"], n - success["host"]]])
    print(f"\nfinal >= {THRESHOLD:.0f}: fast {success['fast']}/{n}, host {success['host']}/{n}; "
          f"Fisher exact p = {p_fisher:.2f}")
    fast, host = table["late"]["fast"].to_numpy(), table["late"]["host"].to_numpy()
    rng = np.random.default_rng(0)
    boot = [rng.choice(fast, n).mean() - rng.choice(host, n).mean() for _ in range(10_000)]
    low, high = np.percentile(boot, [2.5, 97.5])
    print(f"late training return: fast {fast.mean():.1f} ± {fast.std(ddof=1):.1f}, host {host.mean():.1f} ± "
          f"{host.std(ddof=1):.1f}; difference {fast.mean() - host.mean():+.1f}, bootstrap 95% CI "
          f"[{low:+.1f}, {high:+.1f}], Welch p = {stats.ttest_ind(fast, host, equal_var=False).pvalue:.2f}")
    final_f, final_h = table["final"]["fast"].to_numpy(), table["final"]["host"].to_numpy()
    print(f"final return: fast mean {final_f.mean():.1f}, host mean {final_h.mean():.1f}; Welch p = "
          f"{stats.ttest_ind(final_f, final_h, equal_var=False).pvalue:.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=20, help="seeds 0..N-1 on each path")
    parser.add_argument("--alpha", type=float, default=1.0)
    parser.add_argument("--steps", type=int, default=50_000)
    parser.add_argument("--json", help="write every row here")
    parser.add_argument("--path", choices=["fast", "host"], help=argparse.SUPPRESS)
    parser.add_argument("--out", help=argparse.SUPPRESS)
    args = parser.parse_args()
    seeds = list(range(args.seeds))
    late_from = args.steps - 10_000
    if args.path:
        run = run_fast if args.path == "fast" else run_host
        rows = run(seeds, args.alpha, args.steps, late_from)
        Path(args.out).write_text(json.dumps(rows))
        return

    with tempfile.TemporaryDirectory() as tmp:
        started = time.perf_counter()
        procs = []
        for core, path in enumerate(("fast", "host")):
            env = dict(os.environ, XLA_FLAGS=(os.environ.get("XLA_FLAGS", "") + " " + SINGLE_THREAD_XLA).strip())
            cmd = [sys.executable, __file__, "--path", path, "--out", f"{tmp}/{path}.json", "--seeds", str(args.seeds),
                   "--alpha", str(args.alpha), "--steps", str(args.steps)]
            cores = sorted(os.sched_getaffinity(0))
            preexec = (lambda c=cores[core % len(cores)]: os.sched_setaffinity(0, {c}))  # noqa: E731
            procs.append(subprocess.Popen(cmd, env=env, preexec_fn=preexec))
        codes = [p.wait() for p in procs]
        if any(codes):
            sys.exit(f"a path failed: exit codes {codes}")
        rows = [row for path in ("fast", "host") for row in json.loads(Path(f"{tmp}/{path}.json").read_text())]
    print(f"\nQR-DQN cartpole config, alpha {args.alpha}, {args.steps} steps, seeds 0-{args.seeds - 1} on each path; "
          f"{time.perf_counter() - started:.0f} s wall")
    summarise(rows)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
