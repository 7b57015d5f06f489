"""Where one TQC update spends its time (Hopper-v5 shapes: 11 observations, 3 actions).

    python bench/tqc_update_profile.py                       # continuous-paper, all cores
    python bench/tqc_update_profile.py --config tqc-default

Times, each jitted on its own (median of ``--repeats`` calls, dispatch included, which is
negligible at these sizes): the whole update, then its parts in order — the target atoms (actor
sample at s', target critics, truncation), the critics' loss and gradient, Adam on the critics,
the actor's loss and gradient (through the critics to the action), Adam on the actor, the Polyak
step of the target critics — and, inside the critic gradient, the pairwise quantile-loss gradient
alone. Beside them: each part's matmul FLOPs from XLA's cost analysis, its GFLOP/s, and the
machine's 256×512×512 (or 256×256×256) matmul GFLOP/s in the same process.
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax
import jax.numpy as jnp
import optax

from robustdrl.agents import actor_critic as sac_core
from robustdrl.agents import tqc
from robustdrl.replay import Transition
from robustdrl.risk import quantile_fractions

OBS_DIM, ACTION_DIM = 11, 3


def timed(f, *args, repeats: int) -> tuple[float, float]:
    """(median seconds, XLA's flop count) of ``f`` compiled for ``args`` (compiled once, run as is)."""
    compiled = jax.jit(f).lower(*args).compile()
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    jax.block_until_ready(compiled(*args))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - start)
    return statistics.median(times), float((cost or {}).get("flops", float("nan")))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", default="continuous-paper", choices=sorted(tqc.CONFIGS))
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args()
    config = tqc.CONFIGS[args.config]
    head = tqc.tqc_head(config)
    state = sac_core.init(jax.random.PRNGKey(0), OBS_DIM, ACTION_DIM, config, head, alpha=1.0)
    keys = jax.random.split(jax.random.PRNGKey(1), 4)
    b = config.batch_size
    batch = Transition(
        obs=jax.random.normal(keys[0], (b, OBS_DIM)), action=jax.random.uniform(keys[1], (b, ACTION_DIM), minval=-1),
        reward=jax.random.normal(keys[2], (b,)), next_obs=jax.random.normal(keys[3], (b, OBS_DIM)),
        terminated=jnp.zeros(b, bool), truncated=jnp.zeros(b, bool))
    lr = jnp.float32(config.learning_rate)
    kw = dict(config=config, head=head)
    targets = sac_core.critic_targets(state, batch, keys[0], action_dim=ACTION_DIM, **kw)
    critic_grad = jax.grad(lambda p: sac_core.critic_loss_fn(p, batch, targets, **kw)[0])
    grads = critic_grad(state.critic_params)
    temperature = jnp.exp(state.log_temperature)
    actor_grad = jax.grad(lambda p: sac_core.actor_loss_fn(p, state.critic_params, batch.obs, keys[1], temperature,
                                                      state.alpha, action_dim=ACTION_DIM, **kw)[0])
    a_grads = actor_grad(state.actor_params)
    q = sac_core.make_critic(config, head).apply(state.critic_params, batch.obs, batch.action)
    taus = jnp.tile(quantile_fractions(head.n_quantiles), config.n_critics)
    flat_q = q.reshape(b, -1)

    parts = [
        ("whole update", lambda s, bt: sac_core.update(s, bt, lr, action_dim=ACTION_DIM, **kw)[0], (state, batch)),
        ("target atoms", lambda s, bt: sac_core.critic_targets(s, bt, keys[0], action_dim=ACTION_DIM, **kw), (state, batch)),
        ("critic loss + grad", lambda p, y: jax.value_and_grad(lambda p: sac_core.critic_loss_fn(p, batch, y, **kw)[0])(p),
         (state.critic_params, targets)),
        ("  of which quantile-loss grad", lambda x, y: jax.grad(
            lambda x: tqc.pairwise_quantile_huber(x, y, taus, head.kappa))(x), (flat_q, targets)),
        ("critic Adam", lambda g, o, p: sac_core.apply_adam(config, g, o, p, lr), (grads, state.critic_opt_state,
                                                                              state.critic_params)),
        ("actor loss + grad", lambda p, c: jax.value_and_grad(lambda p: sac_core.actor_loss_fn(
            p, c, batch.obs, keys[1], temperature, state.alpha, action_dim=ACTION_DIM, **kw)[0])(p),
         (state.actor_params, state.critic_params)),
        ("actor Adam", lambda g, o, p: sac_core.apply_adam(config, g, o, p, lr), (a_grads, state.actor_opt_state,
                                                                             state.actor_params)),
        ("Polyak target step", lambda c, t: optax.incremental_update(c, t, config.tau),
         (state.critic_params, state.target_critic_params)),
    ]
    width = max(config.critic_hidden)
    x = jax.random.normal(keys[0], (b, width))
    w = jax.random.normal(keys[1], (width, width)) / jnp.sqrt(width)
    matmul_s, _ = timed(lambda x: jax.lax.fori_loop(0, 50, lambda i, y: jnp.maximum(y @ w, 0.0), x), x,
                        repeats=args.repeats)
    matmul_gflops = 50 * 2 * b * width * width / matmul_s / 1e9
    print(f"{args.config}: {config.n_critics} critics of {config.critic_hidden}, batch {b}; "
          f"{jax.device_count()} {jax.devices()[0].platform} device(s); {b}x{width}x{width} matmul "
          f"{matmul_gflops:.1f} GFLOP/s in this process")
    whole = None
    for name, f, inputs in parts:
        seconds, flops = timed(f, *inputs, repeats=args.repeats)
        whole = whole or seconds
        print(f"  {name:30s} {seconds * 1e3:8.2f} ms  {100 * seconds / whole:5.1f}%  "
              f"{flops / 1e9:6.3f} GFLOP  {flops / seconds / 1e9:6.1f} GFLOP/s", flush=True)


if __name__ == "__main__":
    main()
