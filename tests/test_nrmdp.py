"""NR-MDP: the executed action is the mixture (1 − α)·π(s) + α·π̄(s) (the protagonist's at α = 0,
the adversary's at α = 1), the critics' target mixes both players' smoothed target actions, the
protagonist ascends the critic at the mixture and the adversary descends it, in the paper's
alternation; the agent on both loops, save/load, an exact resume (PR-MDP's too), and bad input
refused."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from robustdrl import ALGOS, InvalidInputError
from robustdrl.agents import nrmdp, td3
from robustdrl.agents.nrmdp import NRMDP, PRMDP, NRMDPConfig
from robustdrl.checkpoint import CHECKPOINT_FILE
from robustdrl.replay import Transition
from robustdrl.runs import flatten_pytree

OBS_DIM, ACTION_DIM = 3, 2
SMALL = NRMDPConfig(actor_hidden=(8,), critic_hidden=(4,), batch_size=8, policy_delay=1, activation="relu")
# The host-loop agents: the default `nrmdp` config (100 env steps, then 50 updates) with small networks.
TINY = dict(actor_hidden=[16], critic_hidden=[16], batch_size=16, learning_starts=100)


def batch_of(key, n=8):
    k = jax.random.split(key, 4)
    return Transition(jax.random.normal(k[0], (n, OBS_DIM)), jax.random.uniform(k[1], (n, ACTION_DIM), minval=-1, maxval=1),
                      jax.random.normal(k[2], (n,)), jax.random.normal(k[3], (n, OBS_DIM)), jnp.arange(n) == 0,
                      jnp.zeros(n, bool))


def moved(before, after, name):
    return any(not np.array_equal(a, b) for a, b in zip(jax.tree.leaves(getattr(before, name)),
                                                        jax.tree.leaves(getattr(after, name)), strict=True))


def test_the_executed_action_is_the_mixture():
    a, b = np.array([0.5, -1.0, 0.2], np.float32), np.array([-0.3, 1.0, 0.9], np.float32)
    np.testing.assert_array_equal(nrmdp.mixed_action(a, b, 0.0), a)
    np.testing.assert_array_equal(nrmdp.mixed_action(a, b, 1.0), b)
    np.testing.assert_allclose(nrmdp.mixed_action(a, b, 0.25), [0.3, -0.5, 0.375], rtol=1e-6)
    state = nrmdp.init(jax.random.PRNGKey(0), OBS_DIM, ACTION_DIM, SMALL)
    obs = jax.random.normal(jax.random.PRNGKey(1), (16, OBS_DIM))
    key = jax.random.PRNGKey(2)
    protagonist_key, adversary_key = jax.random.split(key)
    mine = td3.behaviour_action(state.actor_params, obs, protagonist_key, config=SMALL, action_dim=ACTION_DIM)
    theirs = td3.behaviour_action(state.adversary_params, obs, adversary_key, config=SMALL, action_dim=ACTION_DIM)
    assert not np.allclose(mine, theirs)  # two players with their own networks and noise
    for alpha, expected in ((0.0, mine), (1.0, theirs), (0.1, 0.9 * mine + 0.1 * theirs)):
        config = dataclasses.replace(SMALL, mix_alpha=alpha)
        executed = nrmdp.behaviour_action(state.actor_params, state.adversary_params, obs, key, config=config,
                                          action_dim=ACTION_DIM)
        np.testing.assert_allclose(executed, expected, rtol=1e-6, atol=1e-7)
        assert float(jnp.abs(executed).max()) <= 1.0
    # The evaluation policy is the protagonist alone; the mixture is its noise-free executed action.
    alone = td3.policy_action(state.actor_params, obs, config=SMALL, action_dim=ACTION_DIM)
    adversary = td3.policy_action(state.adversary_params, obs, config=SMALL, action_dim=ACTION_DIM)
    np.testing.assert_allclose(nrmdp.policy_mixture(state.actor_params, state.adversary_params, obs, config=SMALL,
                                                    action_dim=ACTION_DIM), 0.9 * alone + 0.1 * adversary, rtol=1e-6)


def test_the_target_mixes_both_players_target_actions():
    config = dataclasses.replace(SMALL, target_policy_noise=0.0, mix_alpha=0.3)
    state = nrmdp.init(jax.random.PRNGKey(0), OBS_DIM, ACTION_DIM, config)
    state = state.replace(target_adversary_params=jax.tree.map(lambda x: x + 0.3, state.target_adversary_params))
    batch = batch_of(jax.random.PRNGKey(1))
    mine = td3.policy_action(state.target_actor_params, batch.next_obs, config=config, action_dim=ACTION_DIM)
    theirs = td3.policy_action(state.target_adversary_params, batch.next_obs, config=config, action_dim=ACTION_DIM)
    np.testing.assert_allclose(nrmdp.target_action(state, batch, jax.random.PRNGKey(2), config=config,
                                                   action_dim=ACTION_DIM), 0.7 * mine + 0.3 * theirs, rtol=1e-6)


def linear_critic(state):
    """The critics made Q(s, a) = a₀ + 10 on [−1, 1]: relu(a₀ + 10) through one unit, the others off."""
    params = state.critic_params["params"]["VmapQuantileCritic_0"]["MLP_0"]
    first, last = params["Dense_0"], params["Dense_1"]
    kernel = jnp.zeros_like(first["kernel"]).at[:, OBS_DIM, 0].set(1.0)  # input row of a₀, unit 0
    bias = jnp.zeros_like(first["bias"]).at[:, 0].set(10.0)
    out = jnp.zeros_like(last["kernel"]).at[:, 0, 0].set(1.0)
    mlp = {"Dense_0": {"kernel": kernel, "bias": bias}, "Dense_1": {"kernel": out, "bias": jnp.zeros_like(last["bias"])}}
    return state.replace(critic_params={"params": {"VmapQuantileCritic_0": {"MLP_0": mlp}}})


def test_the_protagonist_ascends_the_critic_at_the_mixture_and_the_adversary_descends_it():
    state = linear_critic(nrmdp.init(jax.random.PRNGKey(0), OBS_DIM, ACTION_DIM, SMALL))
    obs = jax.random.normal(jax.random.PRNGKey(1), (32, OBS_DIM))
    kw = dict(config=SMALL, action_dim=ACTION_DIM)

    def mixture_q(s):
        mixture = nrmdp.policy_mixture(s.actor_params, s.adversary_params, obs, **kw)
        return float(mixture[:, 0].mean()) + 10.0  # the constructed critic's value

    np.testing.assert_allclose(-float(nrmdp.protagonist_loss(state.actor_params, state, obs, **kw)), mixture_q(state),
                               rtol=1e-5)
    np.testing.assert_allclose(float(nrmdp.adversary_loss(state.adversary_params, state, obs, **kw)), mixture_q(state),
                               rtol=1e-5)
    lr = jnp.float32(1e-2)
    up = nrmdp.protagonist_step(state, obs, lr, **kw)
    down = nrmdp.adversary_step(state, obs, lr, **kw)
    assert mixture_q(up) > mixture_q(state) > mixture_q(down)
    # Each moves its own actor only, the protagonist's a₀ up and the adversary's down.
    assert moved(state, up, "actor_params") and not moved(state, up, "adversary_params")
    assert moved(state, down, "adversary_params") and not moved(state, down, "actor_params")
    action = lambda s, name: float(td3.policy_action(getattr(s, name), obs, **kw)[:, 0].mean())  # noqa: E731
    assert action(up, "actor_params") > action(state, "actor_params")
    assert action(down, "adversary_params") < action(state, "adversary_params")
    # With α = 0 the mixture does not depend on the adversary: its gradient is 0 and it stays put.
    blind = dataclasses.replace(SMALL, mix_alpha=0.0)
    still = nrmdp.adversary_step(state, obs, lr, config=blind, action_dim=ACTION_DIM)
    assert not moved(state, still, "adversary_params")


UPDATE = jax.jit(nrmdp.update, static_argnames=("config", "action_dim"))


def test_the_players_alternate_as_the_paper_says():
    # policy_delay 1: an actor step at every update; N = 2: protagonist, protagonist, adversary, ...
    config = dataclasses.replace(SMALL, protagonist_steps=2)
    state = nrmdp.init(jax.random.PRNGKey(0), OBS_DIM, ACTION_DIM, config)
    turns = []
    for i in range(6):
        new, metrics = UPDATE(state, batch_of(jax.random.PRNGKey(10 + i)), jnp.float32(1e-3), config=config,
                              action_dim=ACTION_DIM)
        turns.append((moved(state, new, "actor_params"), moved(state, new, "adversary_params")))
        assert moved(state, new, "critic_params") and moved(state, new, "target_critic_params")
        assert moved(state, new, "target_actor_params") and moved(state, new, "target_adversary_params")
        state = new
    assert turns == [(True, False), (True, False), (False, True)] * 2
    assert {"loss", "mean_q", "protagonist_q", "mixture_q"} == set(metrics)
    assert int(state.actor_opt_state.count) == 4 and int(state.adversary_opt_state.count) == 2
    assert [nrmdp.adversary_turn(n, NRMDPConfig(protagonist_steps=10)) for n in (2, 20, 22, 44)] == [False, False, True, True]
    # N = 0: both players at every actor step.
    both = dataclasses.replace(SMALL, protagonist_steps=0)
    state = nrmdp.init(jax.random.PRNGKey(0), OBS_DIM, ACTION_DIM, both)
    new, _ = UPDATE(state, batch_of(jax.random.PRNGKey(3)), jnp.float32(1e-3), config=both, action_dim=ACTION_DIM)
    assert moved(state, new, "actor_params") and moved(state, new, "adversary_params")


def test_actor_learning_rate_scales_both_actors_on_the_critics_schedule():
    config = NRMDPConfig(learning_rate=1e-3, actor_learning_rate=1e-4)
    np.testing.assert_allclose(float(nrmdp.actor_rate(config, jnp.float32(5e-4))), 5e-5, rtol=1e-6)  # half-way, linear
    assert nrmdp.actor_rate(NRMDPConfig(actor_learning_rate=None), 0.25) == 0.25


def test_learn_save_load_and_metrics(tmp_path):
    assert ALGOS["nrmdp"] is NRMDP and NRMDP.default_config_name("Hopper-v5") == "nrmdp"
    model = NRMDP("Pendulum-v1", seed=0, **TINY).learn(400)
    # Phases end every 100 steps; those past step 100 train: 3 × 50 updates, 75 actor steps, the
    # protagonist's and the adversary's in turn (N = 1), the protagonist first.
    assert int(model.state.n_updates) == 150
    assert int(model.state.actor_opt_state.count) == 38 and int(model.state.adversary_opt_state.count) == 37
    obs = np.random.default_rng(0).normal(size=(5, 3)).astype(np.float32)
    before = model.predict(obs)[0]
    assert before.shape == (5, 1) and np.all(np.abs(before) <= 2.0)
    mixture = model.mixture_action(obs)
    np.testing.assert_allclose(mixture, 0.9 * before + 0.1 * model.adversary_action(obs), rtol=1e-5, atol=1e-6)
    model.save(tmp_path / "run")
    loaded = NRMDP.load(tmp_path / "run")
    np.testing.assert_array_equal(loaded.predict(obs)[0], before)
    for name, value in flatten_pytree(model.state).items():
        np.testing.assert_array_equal(value, flatten_pytree(loaded.state)[name], err_msg=name)
    assert loaded.config == model.config and loaded.config_name == "nrmdp" and loaded.algo == "nrmdp"
    assert json.loads((tmp_path / "run" / "config.json").read_text())["config"]["mix_alpha"] == 0.1
    import pandas as pd

    metrics = pd.read_csv(tmp_path / "run" / "metrics.csv")
    for column in NRMDP.extra_metric_fields:
        assert metrics[column].notna().iloc[-1], column


@pytest.mark.parametrize("cls", [NRMDP, PRMDP], ids=["nrmdp", "prmdp"])
def test_an_interrupted_run_resumes_exactly(cls, tmp_path, monkeypatch):
    def build():
        return cls("Pendulum-v1", seed=5, **TINY)

    reference = build().learn(600)

    class Interrupted(Exception):
        pass

    original, written = cls.save_checkpoint, []

    def save_then_die(self, path, loop):
        original(self, path, loop)
        written.append(self.num_timesteps)
        if len(written) == 2:  # killed right after its second checkpoint
            raise Interrupted

    monkeypatch.setattr(cls, "save_checkpoint", save_then_die)
    with pytest.raises(Interrupted):
        build().learn(600, log_dir=tmp_path, checkpoint_every=150)
    monkeypatch.setattr(cls, "save_checkpoint", original)
    resumed = cls.from_checkpoint(tmp_path / CHECKPOINT_FILE)
    assert isinstance(resumed, cls)
    assert 0 < resumed.num_timesteps == written[-1] < 600
    resumed.learn(600)
    left, right = flatten_pytree(reference.state), flatten_pytree(resumed.state)
    assert left.keys() == right.keys()
    for name in left:
        np.testing.assert_array_equal(left[name], right[name], err_msg=name)
    strip = lambda rows: [{k: v for k, v in r.items() if k != "time"} for r in rows]  # noqa: E731
    assert json.dumps(strip(reference.metrics)) == json.dumps(strip(resumed.metrics))


def test_fast_path_trains_on_native_pendulum():
    from robustdrl.envs.native import make_native
    from robustdrl.fastpath import FAST_ALGOS, _policy, train_many

    assert "nrmdp" in FAST_ALGOS
    result = train_many("nrmdp", "Pendulum-v1", seeds=[0], total_timesteps=1000, **TINY)
    # Phases of 100 steps, those ending past step 100 train: 9 × 50 updates, 225 actor steps in turn.
    state = result.state(0)
    assert int(state.n_updates) == 450
    assert int(state.actor_opt_state.count) == 113 and int(state.adversary_opt_state.count) == 112
    assert np.isfinite(result.curve_returns[0][~np.isnan(result.curve_returns[0])]).all()
    agent = result.to_agent(0)
    assert isinstance(agent, NRMDP) and agent.config_name == "nrmdp" and len(agent.metrics) == 5
    assert np.isfinite(agent.metrics[-1]["mixture_q"])
    obs = np.random.default_rng(2).normal(size=(4, 3)).astype(np.float32)
    policy = _policy("nrmdp", make_native("Pendulum-v1"), result.config)
    native = np.stack([np.asarray(policy(state, o)) for o in obs])
    np.testing.assert_allclose(agent.predict(obs)[0], native, rtol=1e-6)  # the protagonist alone


@pytest.mark.parametrize("kwargs, message", [
    ({"mix_alpha": 1.5}, r"mix_alpha .* must be in \[0, 1\], got 1.5"),
    ({"mix_alpha": -0.1}, r"must be in \[0, 1\], got -0.1"),
    ({"mix_alpha": float("nan")}, "mix_alpha"),
    ({"protagonist_steps": -1}, "protagonist_steps must be >= 0"),
    ({"actor_learning_rate": 0.0}, "actor_learning_rate must be > 0"),
    ({"alpha": 0.1}, "NR-MDP has no return distribution and takes no risk penalty: got alpha 0.1.*mix_alpha"),
    ({"risk": "cvar"}, "takes no risk penalty"),
    ({"uncertainty": "pendulum-2d"}, "unknown NRMDPConfig field"),
])
def test_bad_input_is_refused_in_one_line(kwargs, message):
    with pytest.raises(InvalidInputError, match=message) as info:
        NRMDP("Pendulum-v1", **kwargs)
    assert "\n" not in str(info.value)


def test_discrete_envs_are_refused():
    from robustdrl.fastpath import train_many

    with pytest.raises(InvalidInputError, match="NR-MDP needs a continuous"):
        NRMDP("CartPole-v1")
    with pytest.raises(InvalidInputError, match="continuous"):
        train_many("nrmdp", "CartPole-v1", total_timesteps=200)
    assert set(nrmdp.CONFIGS) == {"nrmdp", "nrmdp-sb3"}
