"""SHA-256 of the trained state of each algorithm on both loops, for comparing two versions of the
library bit for bit (run it on each and compare the lines).

    python bench/bit_identity.py

Each run is short (a few training phases past learning_starts) and deterministic on one machine:
QR-DQN and PPO on CartPole-v1, TQC (α = 2), SAC and TD3 on Pendulum-v1, each on the Gymnasium host
loop (``learn``) and on the fast path (``train_many``).
"""

from __future__ import annotations

import hashlib

import numpy as np

from robustdrl.agents.base import agent_class
from robustdrl.fastpath import train_many
from robustdrl.runs import flatten_pytree

SMALL = {"actor_hidden": [32, 32], "critic_hidden": [32, 32], "batch_size": 32, "learning_starts": 100}
CASES = {
    "qrdqn": ("CartPole-v1", "cartpole", 1.0, 600, {"learning_starts": 200, "hidden": [32, 32]}),
    "tqc": ("Pendulum-v1", "tqc-default", 2.0, 400, SMALL),
    "sac": ("Pendulum-v1", "sac-default", 0.0, 400, SMALL),
    "td3": ("Pendulum-v1", "td3-default", 0.0, 400, SMALL),
    "ppo": ("CartPole-v1", "ppo-cartpole", 0.0, 512, {"n_steps": 64}),
}


def digest(state) -> str:
    h = hashlib.sha256()
    for name, value in sorted(flatten_pytree(state).items()):
        h.update(name.encode())
        h.update(np.ascontiguousarray(np.asarray(value)).tobytes())
    return h.hexdigest()[:16]


def main() -> None:
    for algo, (env, config, alpha, steps, overrides) in CASES.items():
        cls = agent_class(algo)
        kwargs = {"alpha": alpha} if getattr(cls, "uses_risk", True) else {}
        host = cls(env, seed=3, config=config, **kwargs, **overrides).learn(steps)
        fast = train_many(algo, env, config, seeds=[3], alphas=[alpha], total_timesteps=steps, **overrides)
        print(f"{algo:6s} host {digest(host.state)}  fast {digest(fast.state(0))}")


if __name__ == "__main__":
    main()
