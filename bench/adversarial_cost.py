"""Cost per env step of the robust-RL field's methods on the host loop, side by side: TD3, M2TD3
and RARL on Hopper-v5 over hopper-2d, each at its Hopper cpu-tier config.

    python bench/adversarial_cost.py --steps 3000 --repeats 3

Each agent trains ``--steps`` env steps past ``learning_starts`` (set to 500 for all, so that every
measured step includes its update); the time is that of the steps after the first training phase
(compilation excluded), by the wall clock around a second learn call. Prints the median over ``--repeats``
runs per agent, in ms per env step (env step, behaviour action and update), and the ratios to TD3.
"""

from __future__ import annotations

import argparse
import statistics
import time

from robustdrl.agents.base import agent_class

AGENTS = {
    "td3": ("td3-default", {}),
    "m2td3": ("m2td3-sb3", {"uncertainty": "hopper-2d"}),
    "rarl": ("rarl", {"uncertainty": "hopper-2d"}),
}


def ms_per_step(algo: str, config: str, overrides: dict, steps: int, seed: int) -> float:
    agent = agent_class(algo)("Hopper-v5", config=config, seed=seed, learning_starts=500, **overrides)
    agent.learn(600)  # learning starts, every function compiled
    started = time.perf_counter()
    agent.learn(steps)
    return 1000 * (time.perf_counter() - started) / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    results: dict[str, list[float]] = {algo: [] for algo in AGENTS}
    for repeat in range(args.repeats):  # interleaved, so drifts in the machine's speed hit every agent alike
        for algo, (config, overrides) in AGENTS.items():
            results[algo].append(ms_per_step(algo, config, overrides, args.steps, seed=repeat))
    base = statistics.median(results["td3"])
    for algo, values in results.items():
        median = statistics.median(values)
        print(f"{algo:6s} {median:6.2f} ms per env step (runs: {', '.join(f'{v:.2f}' for v in values)}); "
              f"{median / base:.2f}x TD3")


if __name__ == "__main__":
    main()
