"""TQC with the std-penalised actor: the mathematics of docs/design.md §1 on constructed cases."""

import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from robustdrl import ALGOS, TQC, InvalidInputError, TQCConfig
from robustdrl.agents import actor_critic as sac_core
from robustdrl.agents import tqc
from robustdrl.cli import main
from robustdrl.losses import quantile_huber_loss
from robustdrl.replay import Transition
from robustdrl.risk import quantile_fractions

UPDATE = jax.jit(sac_core.update, static_argnames=("config", "head", "action_dim"))
INIT = jax.jit(sac_core.init, static_argnums=(1, 2, 3, 4))
TARGETS = jax.jit(sac_core.critic_targets, static_argnames=("config", "head", "action_dim"))

TINY = TQCConfig(batch_size=8, n_critics=2, n_quantiles=5, drop_per_critic=1, actor_hidden=(8,),
                 critic_hidden=(8,), learning_starts=50)


def random_batch(key, batch=8, obs_dim=3, action_dim=2, terminated=None):
    k = jax.random.split(key, 4)
    return Transition(
        obs=jax.random.normal(k[0], (batch, obs_dim)),
        action=jax.random.uniform(k[1], (batch, action_dim), minval=-1, maxval=1),
        reward=jax.random.normal(k[2], (batch,)),
        next_obs=jax.random.normal(k[3], (batch, obs_dim)),
        terminated=jnp.zeros(batch, bool) if terminated is None else jnp.asarray(terminated),
        truncated=jnp.ones(batch, bool),  # a time limit everywhere: must not stop the bootstrap
    )


def test_truncation_keeps_exactly_the_lowest_pooled_atoms():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(16, 3, 7)).astype(np.float32)
    kept = np.asarray(tqc.truncated_atoms(jnp.asarray(q), 3 * (7 - 2)))
    expected = np.sort(q.reshape(16, -1), axis=1)[:, :15]
    np.testing.assert_array_equal(kept, expected)
    # Every dropped atom is at least as large as every kept one, row by row.
    dropped = np.sort(q.reshape(16, -1), axis=1)[:, 15:]
    assert np.all(dropped.min(1) >= kept.max(1))
    assert TQCConfig(n_critics=5, n_quantiles=25, drop_per_critic=2).n_target_atoms == 115


def test_target_is_the_truncated_soft_bellman_backup():
    config, head = TINY, tqc.tqc_head(TINY)
    state = INIT(jax.random.PRNGKey(0), 3, 2, config, head)
    batch = random_batch(jax.random.PRNGKey(1), terminated=[True] + [False] * 7)
    key = jax.random.PRNGKey(2)
    y = np.asarray(TARGETS(state, batch, key, config=config, head=head, action_dim=2))
    assert y.shape == (8, 2 * (5 - 1))
    a2, logp2 = sac_core.sample_action(state.actor_params, batch.next_obs, key, config=config, action_dim=2)
    z = sac_core.make_critic(config, head).apply(state.target_critic_params, batch.next_obs, a2)
    z = np.sort(np.asarray(z).reshape(8, -1), 1)[:, :8]
    eta = float(jnp.exp(state.log_temperature))
    expected = np.asarray(batch.reward)[:, None] + 0.99 * (z - eta * np.asarray(logp2)[:, None])
    expected[0] = np.asarray(batch.reward)[0]  # terminated: no bootstrap; truncated rows bootstrap
    np.testing.assert_allclose(y, expected, rtol=1e-5, atol=1e-5)


def test_fast_pairwise_loss_equals_the_reference_loss_and_gradient():
    rng = np.random.default_rng(1)
    q = jnp.asarray(rng.normal(size=(32, 10)).astype(np.float32))
    y = jnp.asarray(3 * rng.normal(size=(32, 8)).astype(np.float32))
    taus = jnp.tile(quantile_fractions(5), 2)
    for kappa in (1.0, 0.5, 0.0):
        ref_value, ref_grad = jax.value_and_grad(lambda q, k=kappa: quantile_huber_loss(q, y, taus, k, "mean"))(q)
        value, grad = jax.value_and_grad(lambda q, k=kappa: tqc.pairwise_quantile_huber(q, y, taus, k))(q)
        np.testing.assert_allclose(value, ref_value, rtol=1e-6)
        np.testing.assert_allclose(grad, ref_grad, rtol=1e-5, atol=1e-9)


def constructed_critic_params(n_critics: int, n_quantiles: int, spread: float):
    """Critic params (hidden (1,)) whose atoms are θ_m(s, a) = a + spread·z_m·(a + 1) for a 1-D
    action, z = the standardised atom offsets: mean a (higher at a = +1), std spread·(a + 1)
    (lower at a = −1)."""
    config = TQCConfig(n_critics=n_critics, n_quantiles=n_quantiles, drop_per_critic=0, critic_hidden=(1,),
                       actor_hidden=(8,), batch_size=8)
    head = tqc.tqc_head(config)
    params = sac_core.make_critic(config, head).init(jax.random.PRNGKey(0), jnp.zeros((1, 2)), jnp.zeros((1, 1)))
    z = np.linspace(-1, 1, n_quantiles)
    z = (z - z.mean()) / z.std()
    slope = 1.0 + spread * z  # θ_m = slope_m · (a + 10) + (spread·z_m − 10·slope_m)
    offset = spread * z - 10.0 * slope
    inner = params["params"]["VmapQuantileCritic_0"]["MLP_0"]
    w0 = np.zeros(inner["Dense_0"]["kernel"].shape, np.float32)
    w0[:, 2, 0] = 1.0  # hidden = relu(a + 10): obs weights zero, action weight one
    new = {
        "Dense_0": {"kernel": w0, "bias": np.full(inner["Dense_0"]["bias"].shape, 10.0, np.float32)},
        "Dense_1": {"kernel": np.tile(slope[None, None, :], (n_critics, 1, 1)).astype(np.float32),
                    "bias": np.tile(offset[None, :], (n_critics, 1)).astype(np.float32)},
    }
    return config, head, {"params": {"VmapQuantileCritic_0": {"MLP_0": jax.tree.map(jnp.asarray, new)}}}


@pytest.mark.parametrize("alpha, direction", [(0.0, +1), (2.0, -1)])
def test_actor_moves_to_higher_mean_or_lower_spread(alpha, direction):
    config, head, critic_params = constructed_critic_params(2, 9, spread=1.0)
    q = sac_core.make_critic(config, head).apply(critic_params, jnp.zeros((2, 2)), jnp.array([[-0.5], [0.5]]))
    np.testing.assert_allclose(q.mean(-1), [[-0.5, -0.5], [0.5, 0.5]], atol=1e-5)
    np.testing.assert_allclose(q.std(-1), [[0.5, 0.5], [1.5, 1.5]], atol=1e-5)
    # ξ_α = a − α (a + 1): dξ/da = 1 − α, so α = 0 pushes a up, α = 2 pushes it down.
    actor = sac_core.make_actor(config, 1)
    actor_params = actor.init(jax.random.PRNGKey(1), jnp.zeros((1, 2)))
    obs = jax.random.normal(jax.random.PRNGKey(2), (64, 2))
    grad_fn = jax.jit(jax.grad(lambda p, k: sac_core.actor_loss_fn(p, critic_params, obs, k, jnp.float32(0.0),
                                                                 jnp.float32(alpha), config=config, head=head,
                                                                 action_dim=1)[0]))
    before = float(sac_core.deterministic_action(actor_params, obs, config=config, action_dim=1).mean())
    params = actor_params
    for i in range(20):
        grads = grad_fn(params, jax.random.PRNGKey(10 + i))
        params = jax.tree.map(lambda p, g: p - 0.05 * g, params, grads)
    after = float(sac_core.deterministic_action(params, obs, config=config, action_dim=1).mean())
    assert direction * (after - before) > 0.05


def test_actor_value_uses_all_atoms_and_alpha_zero_is_the_mean():
    head = tqc.tqc_head(TINY)
    q = jax.random.normal(jax.random.PRNGKey(0), (4, 2, 5))
    np.testing.assert_array_equal(head.actor_value(q, jnp.float32(0.0)), q.mean(-1).mean(-1))
    penalised = head.actor_value(q, jnp.float32(1.0))
    np.testing.assert_allclose(penalised, (q.mean(-1) - q.std(-1)).mean(-1), rtol=1e-6)


class PlainTQCHead(tqc.TQCHead):
    """Plain TQC's actor value, written without any risk machinery."""

    def actor_value(self, q, alpha):
        return q.mean(axis=(-2, -1))


def test_alpha_zero_update_is_plain_tqc():
    config = TINY
    head, plain = tqc.tqc_head(config), PlainTQCHead(**{f: getattr(tqc.tqc_head(config), f)
                                                        for f in ("n_quantiles", "n_keep", "kappa")})
    state = INIT(jax.random.PRNGKey(0), 3, 2, config, head, alpha=0.0)
    batch = random_batch(jax.random.PRNGKey(1))
    ours, m1 = UPDATE(state, batch, jnp.float32(1e-3), config=config, head=head, action_dim=2)
    ref, m2 = UPDATE(state, batch, jnp.float32(1e-3), config=config, head=plain, action_dim=2)
    for a, b in zip(jax.tree.leaves(ours), jax.tree.leaves(ref), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)
    penalised, _ = UPDATE(state.replace(alpha=jnp.float32(1.0)), batch, jnp.float32(1e-3), config=config,
                              head=head, action_dim=2)
    np.testing.assert_allclose(m1["actor_loss"], m2["actor_loss"], rtol=1e-6)
    _, m3 = UPDATE(state.replace(alpha=jnp.float32(1.0)), batch, jnp.float32(1e-3), config=config, head=head,
                       action_dim=2)
    assert float(m3["actor_loss"]) > float(m1["actor_loss"])  # the std penalty lowers the value
    # The critics and the temperature do not see α in the same step.
    np.testing.assert_array_equal(jax.tree.leaves(penalised.critic_params)[0], jax.tree.leaves(ours.critic_params)[0])


@pytest.mark.parametrize("log_std_bias, sign", [(-10.0, +1), (0.0, -1)])
def test_temperature_moves_toward_the_entropy_target(log_std_bias, sign):
    # H = -dim(A) = -2. A near-deterministic policy (σ = e^-10, entropy ≈ -17 < H) must raise η;
    # a wide one (σ ≈ 1, entropy ≈ +1.4 > H) must lower it.
    config, head = TINY, tqc.tqc_head(TINY)
    state = INIT(jax.random.PRNGKey(0), 3, 2, config, head)
    actor = jax.tree.map(lambda x: x, state.actor_params)
    actor["params"]["Dense_1"]["bias"] = jnp.full_like(actor["params"]["Dense_1"]["bias"], log_std_bias)
    actor["params"]["Dense_1"]["kernel"] = jnp.zeros_like(actor["params"]["Dense_1"]["kernel"])
    state = state.replace(actor_params=actor)
    new, metrics = UPDATE(state, random_batch(jax.random.PRNGKey(1)), jnp.float32(1e-2), config=config, head=head,
                          action_dim=2)
    assert sign * (float(metrics["entropy"]) - (-2.0)) < 0
    assert sign * (float(new.log_temperature) - float(state.log_temperature)) > 0
    grad = jax.grad(sac_core.temperature_loss_fn)(jnp.float32(0.3), -jnp.ones(4) * 5.0, -2.0)  # entropy 5 > 2
    assert float(grad) > 0  # gradient descent lowers η


def test_targets_are_polyak_averaged_and_train_phase_runs_updates():
    config, head = TINY, tqc.tqc_head(TINY)
    state = INIT(jax.random.PRNGKey(0), 3, 2, config, head)
    batch = random_batch(jax.random.PRNGKey(1))
    new, metrics = UPDATE(state, batch, jnp.float32(1e-2), config=config, head=head, action_dim=2)
    for online, target, old in zip(jax.tree.leaves(new.critic_params), jax.tree.leaves(new.target_critic_params),
                                   jax.tree.leaves(state.target_critic_params), strict=True):
        np.testing.assert_allclose(target, 0.005 * online + 0.995 * old, rtol=1e-6, atol=1e-7)
    assert set(metrics) >= {"loss", "actor_loss", "temperature", "entropy"}
    assert np.isclose(float(sac_core.learning_rate(TQCConfig(lr_schedule="linear", learning_rate=1.0), 0.25)), 0.25)


def test_named_configs():
    paper, default = tqc.CONFIGS["continuous-paper"], tqc.CONFIGS["tqc-default"]
    assert (paper.learning_rate, paper.lr_schedule, paper.buffer_size, paper.batch_size, paper.actor_hidden,
            paper.critic_hidden, paper.n_quantiles, paper.drop_per_critic, paper.tau, paper.gamma,
            paper.n_critics) == (7.3e-4, "linear", 10**6, 256, (256, 256), (512, 512, 512), 25, 2, 0.005, 0.99, 5)
    assert (default.n_critics, default.critic_hidden, default.n_quantiles, default.drop_per_critic,
            default.learning_rate, default.batch_size, default.learning_starts, default.train_freq,
            default.gradient_steps) == (2, (256, 256), 25, 2, 3e-4, 256, 100, 1, 1)
    assert tqc.PAPER_ALPHAS["Hopper"] == (0, 1, 2, 3, 4, 5) and tqc.PAPER_ALPHAS["HalfCheetah"] == (0, 0.1, 0.5, 1, 1.5, 2)
    assert TQC.default_config_name("Hopper-v5") == "continuous-paper"
    assert TQC.default_config_name("Pendulum-v1") == "tqc-default"
    assert ALGOS["tqc"] is TQC


def test_learn_save_load_gives_identical_actions(tmp_path):
    model = TQC("Pendulum-v1", alpha=1.0, seed=1, config=TINY)
    model.learn(120)
    assert model.num_timesteps == 120 and int(model.state.n_updates) == 70
    obs = np.random.default_rng(0).normal(size=(16, 3)).astype(np.float32)
    before = model.predict(obs)[0]
    assert before.shape == (16, 1) and np.all(np.abs(before) <= 2.0)
    model.save(tmp_path / "run")
    loaded = TQC.load(tmp_path / "run")
    np.testing.assert_array_equal(loaded.predict(obs)[0], before)
    assert loaded.alpha == 1.0 and loaded.config == TINY
    act = np.zeros((16, 1), np.float32)
    np.testing.assert_array_equal(loaded.quantiles(obs, act), model.quantiles(obs, act))


def test_bad_inputs():
    with pytest.raises(InvalidInputError, match="continuous"):
        TQC("CartPole-v1")
    with pytest.raises(InvalidInputError, match="alpha"):
        TQC("Pendulum-v1", alpha=-0.5)
    with pytest.raises(InvalidInputError, match="penalize='test'"):
        TQC("Pendulum-v1", penalize="test")
    with pytest.raises(InvalidInputError, match="drop_per_critic"):
        TQC("Pendulum-v1", n_quantiles=5, drop_per_critic=5)
    with pytest.raises(InvalidInputError, match="lr_schedule"):
        TQC("Pendulum-v1", lr_schedule="cosine")
    with pytest.raises(InvalidInputError, match="unknown TQCConfig field"):
        TQC("Pendulum-v1", n_critic=3)
    with pytest.raises(InvalidInputError, match="unknown config"):
        TQC("Pendulum-v1", config="cartpole")
    with pytest.raises(InvalidInputError, match="n_critics"):
        TQC("Pendulum-v1", n_critics=0)


def test_cli_refuses_a_discrete_env_in_one_line(tmp_path, monkeypatch, capsys):
    # The console entry point in this process (a child interpreter would only add its start-up).
    monkeypatch.setattr(sys, "argv", ["robustdrl", "train", "--algo", "tqc", "--env", "CartPole-v1", "--steps", "10",
                                      "--out", str(tmp_path / "run")])
    with pytest.raises(SystemExit) as exit_info:
        main()
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "continuous" in lines[0] and "Traceback" not in err
    assert not (tmp_path / "run").exists()
