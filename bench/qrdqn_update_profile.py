"""Where a vmapped QR-DQN gradient step spends its time (the fast path's inner loop).

    XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1" \\
        taskset -c 1 python bench/qrdqn_update_profile.py 1 13

For each number of vmapped agents N given: the time of one gradient step of the ``cartpole``
config (batch 64, 256:256, 10 quantiles) inside a 128-step ``lax.scan``, the same without Adam
(forward + backward only), and the achieved GFLOP/s of the step's dominant product, a
64×256×256 matmul per agent. Run on one core with single-threaded XLA, as the sweep workers do.
"""

from __future__ import annotations

import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from robustdrl.agents import qrdqn
from robustdrl.replay import Transition

CONFIG = qrdqn.CONFIGS["cartpole"]
STEPS = 128


def median_time(f, *args, repeats: int = 5) -> float:
    jax.block_until_ready(f(*args))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(f(*args))
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def batch(obs, action) -> Transition:
    zeros = jnp.zeros(obs.shape[0])
    return Transition(obs, action, zeros, obs, zeros.astype(bool), zeros.astype(bool))


def main(counts: list[int]) -> None:
    for n in counts:
        states = jax.vmap(lambda key: qrdqn.init(key, (4,), 2, CONFIG))(jax.random.split(jax.random.PRNGKey(0), n))
        obs = jax.random.normal(jax.random.PRNGKey(1), (n, STEPS, CONFIG.batch_size, 4))
        actions = jax.random.bernoulli(jax.random.PRNGKey(2), 0.5, (n, STEPS, CONFIG.batch_size)).astype(jnp.int32)
        targets = jax.random.normal(jax.random.PRNGKey(3), (n, STEPS, CONFIG.batch_size, CONFIG.n_quantiles))

        def steps(state, obs, actions, targets):
            def body(carry, xs):
                return qrdqn.gradient_step(carry, batch(xs[0], xs[1]), xs[2], CONFIG, 2)[0], None
            return jax.lax.scan(body, state, (obs, actions, targets))[0]

        def grads_only(state, obs, actions, targets):
            def body(params, xs):
                loss = lambda p: qrdqn.loss_fn(p, batch(xs[0], xs[1]), xs[2], CONFIG, 2)[0]  # noqa: E731
                return jax.tree.map(lambda p, g: p + 1e-9 * g, params, jax.grad(loss)(params)), None
            return jax.lax.scan(body, state.params, (obs, actions, targets))[0]

        step_s = median_time(jax.jit(jax.vmap(steps)), states, obs, actions, targets) / STEPS
        grad_s = median_time(jax.jit(jax.vmap(grads_only)), states, obs, actions, targets) / STEPS
        x = jax.random.normal(jax.random.PRNGKey(4), (n, CONFIG.batch_size, 256))
        w = jax.random.normal(jax.random.PRNGKey(5), (n, 256, 256))
        chain = jax.jit(lambda x, w: jax.lax.fori_loop(0, 100, lambda i, y: jnp.einsum("nbi,nij->nbj", y, w) * 0.01, x))
        matmul_s = median_time(chain, x, w) / 100
        print(f"N={n}: gradient step {step_s * 1e3:.3f} ms ({step_s / n * 1e3:.3f} per agent); "
              f"without Adam {grad_s * 1e3:.3f} ms ({grad_s / n * 1e3:.3f} per agent); "
              f"64x256x256 matmul {matmul_s / n * 1e6:.0f} us per agent = "
              f"{2 * n * CONFIG.batch_size * 256 * 256 / matmul_s / 1e9:.1f} GFLOP/s", flush=True)


if __name__ == "__main__":
    main([int(a) for a in sys.argv[1:]] or [1, 13])
