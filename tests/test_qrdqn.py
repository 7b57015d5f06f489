import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from robustdrl import QRDQN
from robustdrl.agents import qrdqn
from robustdrl.agents.qrdqn import CONFIGS, QRDQNConfig
from robustdrl.errors import InvalidInputError
from robustdrl.replay import Transition, replay_add, replay_gather, replay_init, replay_sample_indices

CFG = QRDQNConfig(n_quantiles=4, hidden=(8,), batch_size=4)
N_ACTIONS = 2

# Action 0: mean 1.0, std 5.0 (wide). Action 1: mean 0.8, std 0.1 (narrow).
WIDE = np.array([-4.0, -4.0, 6.0, 6.0]) + 0.0
NARROW = np.array([0.7, 0.7, 0.9, 0.9])
QUANTILES = np.stack([WIDE, NARROW])  # (A, M)


def constant_params(state, quantiles):
    """Network parameters whose output is ``quantiles`` for every observation."""
    params = jax.tree.map(lambda x: x, state.params)
    last = params["params"]["MLP_0"][f"Dense_{len(CFG.hidden)}"]
    last["kernel"] = jnp.zeros_like(last["kernel"])
    last["bias"] = jnp.asarray(quantiles, jnp.float32).reshape(-1)
    return params


def make_state(alpha=0.0, penalize="both", quantiles=QUANTILES, config=CFG):
    state = qrdqn.init(jax.random.PRNGKey(0), (3,), N_ACTIONS, config, alpha, penalize)
    params = constant_params(state, quantiles)
    return state.replace(params=params, target_params=jax.tree.map(jnp.copy, params))


def one_batch(terminated, truncated, reward=1.0, action=0):
    n = len(terminated)
    return Transition(
        obs=jnp.zeros((n, 3)), action=jnp.full((n,), action, jnp.int32), reward=jnp.full((n,), reward),
        next_obs=jnp.ones((n, 3)), terminated=jnp.asarray(terminated), truncated=jnp.asarray(truncated),
    )


def test_greedy_action_flips_with_the_penalty():
    q = jnp.asarray(QUANTILES)[None]
    assert int(qrdqn.greedy_action(q, 0.0)[0]) == 0  # higher mean wins risk-neutrally
    assert int(qrdqn.greedy_action(q, 1.0)[0]) == 1  # 1 - 5 < 0.8 - 0.1


@pytest.mark.parametrize(
    "penalize, behaviour, evaluation", [("none", 0, 0), ("train", 1, 0), ("test", 0, 1), ("both", 1, 1)]
)
def test_penalize_modes_pick_the_phase(penalize, behaviour, evaluation):
    state = make_state(alpha=1.0, penalize=penalize)
    obs = jnp.zeros((1, 3))
    kw = dict(config=CFG, n_actions=N_ACTIONS)
    key = jax.random.PRNGKey(1)
    assert int(qrdqn.act(state, obs, key, explore=True, epsilon=0.0, **kw)[0]) == behaviour
    assert int(qrdqn.act(state, obs, key, explore=False, **kw)[0]) == evaluation


def test_target_uses_the_penalised_greedy_action_only_in_the_train_phase():
    batch = one_batch([False], [False], reward=1.0)
    gamma = CFG.gamma
    for penalize, atoms in [("train", NARROW), ("both", NARROW), ("test", WIDE), ("none", WIDE)]:
        state = make_state(alpha=1.0, penalize=penalize)
        target = qrdqn.td_target(state.target_params, batch, state.risk.alpha_train, CFG, N_ACTIONS)
        np.testing.assert_allclose(target[0], 1.0 + gamma * atoms, rtol=1e-6, err_msg=penalize)


def test_bootstraps_through_truncation_but_not_termination():
    state = make_state(alpha=0.0)
    batch = one_batch(terminated=[True, False, False, True], truncated=[False, True, False, True], reward=2.0)
    target = np.asarray(qrdqn.td_target(state.target_params, batch, state.risk.alpha_train, CFG, N_ACTIONS))
    np.testing.assert_allclose(target[0], 2.0)  # terminated: no bootstrap
    np.testing.assert_allclose(target[1], 2.0 + CFG.gamma * WIDE, rtol=1e-6)  # time limit: bootstrap
    np.testing.assert_allclose(target[2], 2.0 + CFG.gamma * WIDE, rtol=1e-6)
    np.testing.assert_allclose(target[3], 2.0)


def test_loss_value_on_a_constructed_case():
    state = make_state()
    batch = one_batch([True] * 4, [False] * 4, reward=0.0, action=1)
    targets = jnp.zeros((4, CFG.n_quantiles))
    loss, _ = qrdqn.loss_fn(state.params, batch, targets, CFG, N_ACTIONS)
    # θ = NARROW for action 1, target atoms all 0: u = -θ < 0 -> weight (1 - τ_i), L(u) = θ²/2
    taus = (2 * np.arange(1, 5) - 1) / 8
    assert float(loss) == pytest.approx(float(((1 - taus) * NARROW**2 / 2).sum()), rel=1e-5)


def test_alpha_zero_is_plain_qrdqn_exactly():
    rng = np.random.default_rng(0)
    n = 64
    data = Transition(
        obs=rng.normal(size=(n, 3)).astype(np.float32), action=rng.integers(0, 2, n),
        reward=rng.normal(size=n).astype(np.float32), next_obs=rng.normal(size=(n, 3)).astype(np.float32),
        terminated=rng.random(n) < 0.2, truncated=rng.random(n) < 0.1,
    )
    buffer = replay_add(replay_init(n, (3,)), data)
    states = {}
    # One compilation for both agents: α and penalize are leaves of the state.
    phase = jax.jit(lambda state, buffer: qrdqn.train_phase(state, buffer, jnp.int32(1), n_updates=5, config=CFG,
                                                            n_actions=N_ACTIONS))
    for name, (alpha, penalize) in {"alpha0": (0.0, "both"), "none": (3.0, "none")}.items():
        state = qrdqn.init(jax.random.PRNGKey(3), (3,), N_ACTIONS, CFG, alpha, penalize)
        for _ in range(3):
            state, _ = phase(state, buffer)
        states[name] = state
    for a, b in zip(jax.tree.leaves(states["alpha0"].params), jax.tree.leaves(states["none"].params), strict=True):
        np.testing.assert_array_equal(a, b)
    # ... and plain QR-DQN picks the target action by the mean: same as a hand-written mean argmax.
    state = states["alpha0"]
    batch = replay_gather(buffer, jnp.arange(8))
    net = qrdqn.make_network(CFG, N_ACTIONS)
    next_q = net.apply(state.target_params, batch.next_obs)
    a_star = jnp.argmax(next_q.mean(-1), -1)
    manual = batch.reward[:, None] + CFG.gamma * (1 - batch.terminated[:, None]) * next_q[jnp.arange(8), a_star]
    np.testing.assert_allclose(qrdqn.td_target(state.target_params, batch, 0.0, CFG, N_ACTIONS), manual, rtol=1e-6)


def test_train_phase_equals_step_by_step_updates():
    rng = np.random.default_rng(1)
    n = 32
    data = Transition(
        obs=rng.normal(size=(n, 3)).astype(np.float32), action=rng.integers(0, 2, n),
        reward=rng.normal(size=n).astype(np.float32), next_obs=rng.normal(size=(n, 3)).astype(np.float32),
        terminated=rng.random(n) < 0.2, truncated=np.zeros(n, bool),
    )
    buffer = replay_add(replay_init(n, (3,)), data)
    state = qrdqn.init(jax.random.PRNGKey(5), (3,), N_ACTIONS, CFG, 1.0, "both")
    # Compiled, as the loops run them (op by op, the same arithmetic takes seconds to dispatch).
    phased, _ = jax.jit(functools.partial(qrdqn.train_phase, n_updates=4, config=CFG, n_actions=N_ACTIONS))(
        state, buffer, jnp.int32(0))
    _, sample_key = jax.random.split(state.key)
    indices = replay_sample_indices(buffer, sample_key, (4, CFG.batch_size))
    update = jax.jit(functools.partial(qrdqn.update, config=CFG, n_actions=N_ACTIONS))
    manual = state
    for k in range(4):
        manual, _ = update(manual, replay_gather(buffer, indices[k]))
    for a, b in zip(jax.tree.leaves(phased.params), jax.tree.leaves(manual.params), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    assert int(phased.n_updates) == 4


def test_target_update_composes_polyak_steps():
    state = make_state()
    moved = state.replace(params=jax.tree.map(lambda x: x + 1.0, state.params))
    leaf = lambda s: np.asarray(jax.tree.leaves(s.target_params)[0])  # noqa: E731
    base = leaf(moved)
    np.testing.assert_array_equal(leaf(qrdqn.update_target(moved, jnp.int32(0), CFG)), base)
    np.testing.assert_allclose(leaf(qrdqn.update_target(moved, jnp.int32(2), CFG)), base + 1.0)  # τ = 1: copy
    soft = QRDQNConfig(n_quantiles=4, hidden=(8,), tau=0.5)
    np.testing.assert_allclose(leaf(qrdqn.update_target(moved, jnp.int32(2), soft)), base + 0.75, rtol=1e-6)


def test_update_decreases_the_loss_on_a_fixed_batch():
    rng = np.random.default_rng(2)
    batch = Transition(
        obs=jnp.asarray(rng.normal(size=(16, 3)), jnp.float32), action=jnp.asarray(rng.integers(0, 2, 16)),
        reward=jnp.asarray(rng.normal(size=16), jnp.float32), next_obs=jnp.asarray(rng.normal(size=(16, 3)), jnp.float32),
        terminated=jnp.ones(16, bool), truncated=jnp.zeros(16, bool),
    )
    config = QRDQNConfig(n_quantiles=4, hidden=(32,))
    state = qrdqn.init(jax.random.PRNGKey(0), (3,), N_ACTIONS, config)
    update = jax.jit(functools.partial(qrdqn.update, config=config, n_actions=N_ACTIONS))
    losses = []
    for _ in range(50):
        state, metrics = update(state, batch)
        losses.append(float(metrics["loss"]))
    assert losses[-1] < 0.5 * losses[0]


def test_epsilon_greedy_and_schedule():
    state = make_state(alpha=0.0)
    obs = jnp.zeros((2000, 3))
    actions = qrdqn.act(state, obs, jax.random.PRNGKey(0), explore=True, epsilon=1.0, config=CFG, n_actions=N_ACTIONS)
    assert 0.45 < float(actions.mean()) < 0.55
    cfg = CONFIGS["cartpole"]
    assert float(qrdqn.epsilon_schedule(0, 50_000, cfg)) == pytest.approx(1.0)
    assert float(qrdqn.epsilon_schedule(4_000, 50_000, cfg)) == pytest.approx(1.0 - 0.5 * 0.96)
    assert float(qrdqn.epsilon_schedule(40_000, 50_000, cfg)) == pytest.approx(0.04)


def test_named_configs_follow_the_paper_tables():
    cp, ac = CONFIGS["cartpole"], CONFIGS["acrobot"]
    assert (cp.learning_rate, cp.n_quantiles, cp.batch_size, cp.hidden, cp.target_update_interval) == (
        2.3e-3, 10, 64, (256, 256), 10)
    assert (ac.learning_rate, ac.n_quantiles, ac.batch_size, ac.buffer_size, ac.target_update_interval,
            ac.gradient_steps) == (6.3e-4, 25, 128, 50_000, 250, 4)


def test_save_load_gives_identical_actions(tmp_path):
    model = QRDQN("CartPole-v1", alpha=1.0, seed=3, config="cartpole", learning_starts=100, train_freq=50,
                  gradient_steps=10, hidden=[32, 32])
    model.learn(400)
    obs = np.random.default_rng(0).normal(size=(64, 4)).astype(np.float32)
    before = model.predict(obs)[0]
    model.save(tmp_path / "run")
    loaded = QRDQN.load(tmp_path / "run")
    np.testing.assert_array_equal(loaded.predict(obs)[0], before)
    np.testing.assert_array_equal(loaded.quantiles(obs), model.quantiles(obs))
    assert loaded.alpha == 1.0 and loaded.config.hidden == (32, 32) and loaded.env_id == "CartPole-v1"
    assert loaded.num_timesteps == 400
    assert int(model.predict(obs[0])[0]) == int(before[0])


def test_same_seed_same_training(tmp_path):
    def train(seed):
        model = QRDQN("CartPole-v1", seed=seed, learning_starts=50, train_freq=50, gradient_steps=5, hidden=[16])
        model.learn(300)
        return [row["episode_return"] for row in model.metrics], jax.tree.leaves(model.state.params)[0]

    (r1, p1), (r2, p2), (_, p3) = train(0), train(0), train(1)
    assert r1 == r2
    np.testing.assert_array_equal(p1, p2)
    assert not np.array_equal(p1, p3)


def test_bad_inputs():
    with pytest.raises(InvalidInputError, match="discrete"):
        QRDQN("Pendulum-v1")
    with pytest.raises(InvalidInputError, match="alpha"):
        QRDQN("CartPole-v1", alpha=-1)
    with pytest.raises(InvalidInputError, match="alpha"):
        QRDQN("CartPole-v1", alpha=float("nan"))
    with pytest.raises(InvalidInputError, match="penalize"):
        QRDQN("CartPole-v1", penalize="always")
    with pytest.raises(InvalidInputError, match="unknown config"):
        QRDQN("CartPole-v1", config="atari")
    with pytest.raises(InvalidInputError, match="unknown QRDQNConfig field"):
        QRDQN("CartPole-v1", learning_rat=1e-3)
    with pytest.raises(InvalidInputError, match="gamma"):
        QRDQN("CartPole-v1", gamma=1.5)
    with pytest.raises(InvalidInputError, match="total_timesteps"):
        QRDQN("CartPole-v1").learn(0)
