"""PR-MDP: the executed action is the adversary's with probability α and the protagonist's otherwise
(exactly one of them at α = 0 and 1), the critics' target is the expectation over who acts at s',
the protagonist ascends (1 − α)·Q(s, π(s)) and the adversary descends α·Q(s, π̄(s)); at α = 0 it
trains the same protagonist as NR-MDP; the agent on both loops, save/load and bad input refused
(its exact resume is tested beside NR-MDP's, tests/test_nrmdp.py)."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_nrmdp import ACTION_DIM, OBS_DIM, TINY, batch_of, linear_critic, moved

from robustdrl import ALGOS, InvalidInputError
from robustdrl.agents import nrmdp, td3
from robustdrl.agents.nrmdp import NRMDP, PRMDP, NRMDPConfig, PRMDPConfig

SMALL = PRMDPConfig(actor_hidden=(8,), critic_hidden=(4,), batch_size=8, policy_delay=1, activation="relu")


def test_the_executed_action_is_one_players_drawn_with_probability_alpha():
    a = jnp.zeros((4000, ACTION_DIM)) + jnp.array([0.5, -1.0])
    b = jnp.zeros((4000, ACTION_DIM)) + jnp.array([-0.3, 1.0])
    key = jax.random.PRNGKey(0)
    np.testing.assert_array_equal(nrmdp.replaced_action(a, b, key, 0.0), a)
    np.testing.assert_array_equal(nrmdp.replaced_action(a, b, key, 1.0), b)
    executed = np.asarray(nrmdp.replaced_action(a, b, key, 0.1))
    from_adversary = np.all(executed == np.asarray(b), axis=1)
    # Whole rows: each executed action is one player's, never a blend of both.
    assert np.all(from_adversary | np.all(executed == np.asarray(a), axis=1))
    assert abs(from_adversary.mean() - 0.1) < 4 * np.sqrt(0.1 * 0.9 / 4000)  # within 4 standard errors

    state = nrmdp.init(jax.random.PRNGKey(1), OBS_DIM, ACTION_DIM, SMALL)
    obs = jax.random.normal(jax.random.PRNGKey(2), (16, OBS_DIM))
    protagonist_key, adversary_key = jax.random.split(key)
    mine = td3.behaviour_action(state.actor_params, obs, protagonist_key, config=SMALL, action_dim=ACTION_DIM)
    theirs = td3.behaviour_action(state.adversary_params, obs, adversary_key, config=SMALL, action_dim=ACTION_DIM)
    for alpha, expected in ((0.0, mine), (1.0, theirs)):
        config = dataclasses.replace(SMALL, mix_alpha=alpha)
        np.testing.assert_array_equal(nrmdp.behaviour_action(state.actor_params, state.adversary_params, obs, key,
                                                             config=config, action_dim=ACTION_DIM), expected)


def test_the_target_is_the_expectation_over_who_acts_next():
    config = dataclasses.replace(SMALL, target_policy_noise=0.0, mix_alpha=0.3)
    state = linear_critic(nrmdp.init(jax.random.PRNGKey(0), OBS_DIM, ACTION_DIM, config))
    state = state.replace(target_critic_params=state.critic_params,
                          target_adversary_params=jax.tree.map(lambda x: x + 0.3, state.target_adversary_params))
    batch = batch_of(jax.random.PRNGKey(1))
    mine = td3.policy_action(state.target_actor_params, batch.next_obs, config=config, action_dim=ACTION_DIM)
    theirs = td3.policy_action(state.target_adversary_params, batch.next_obs, config=config, action_dim=ACTION_DIM)
    # The constructed critic is Q(s, a) = a₀ + 10, so each player's target is r + γ(1 − d)(a₀ + 10).
    not_done = 1.0 - np.asarray(batch.terminated, np.float32)
    expected = np.asarray(batch.reward) + 0.99 * not_done * (0.7 * (mine[:, 0] + 10) + 0.3 * (theirs[:, 0] + 10))
    np.testing.assert_allclose(nrmdp.expected_targets(state, batch, jax.random.PRNGKey(2), config=config,
                                                      action_dim=ACTION_DIM), expected, rtol=1e-5)


def test_each_player_steps_on_its_share_of_the_value():
    state = linear_critic(nrmdp.init(jax.random.PRNGKey(0), OBS_DIM, ACTION_DIM, SMALL))
    obs = jax.random.normal(jax.random.PRNGKey(1), (32, OBS_DIM))
    kw = dict(config=SMALL, action_dim=ACTION_DIM)

    def value(s, name):  # the constructed critic's value of one player's action
        return float(td3.policy_action(getattr(s, name), obs, **kw)[:, 0].mean()) + 10.0

    np.testing.assert_allclose(-float(nrmdp.protagonist_loss(state.actor_params, state, obs, **kw)),
                               0.9 * value(state, "actor_params"), rtol=1e-5)
    np.testing.assert_allclose(float(nrmdp.adversary_loss(state.adversary_params, state, obs, **kw)),
                               0.1 * value(state, "adversary_params"), rtol=1e-5)
    lr = jnp.float32(1e-2)
    up = nrmdp.protagonist_step(state, obs, lr, **kw)
    down = nrmdp.adversary_step(state, obs, lr, **kw)
    assert value(up, "actor_params") > value(state, "actor_params")
    assert value(down, "adversary_params") < value(state, "adversary_params")
    assert moved(state, up, "actor_params") and not moved(state, up, "adversary_params")
    assert moved(state, down, "adversary_params") and not moved(state, down, "actor_params")
    # At α = 0 the adversary never acts: no gradient, it stays put.
    still = nrmdp.adversary_step(state, obs, lr, config=dataclasses.replace(SMALL, mix_alpha=0.0),
                                 action_dim=ACTION_DIM)
    assert not moved(state, still, "adversary_params")


@pytest.mark.slow  # compiles several programs: the second tier (the default tier stays under 5 min cold)
def test_at_alpha_zero_it_trains_the_protagonist_nr_mdp_trains():
    """Neither game lets the adversary act at α = 0: the same seed gives the same protagonist and critics."""
    kw = dict(seed=3, mix_alpha=0.0, protagonist_steps=10, **TINY)
    pr, nr = PRMDP("Pendulum-v1", **kw).learn(400), NRMDP("Pendulum-v1", **kw).learn(400)
    for name in ("actor_params", "critic_params", "target_actor_params", "target_critic_params"):
        for left, right in zip(jax.tree.leaves(getattr(pr.state, name)), jax.tree.leaves(getattr(nr.state, name)),
                               strict=True):
            np.testing.assert_allclose(left, right, rtol=1e-5, atol=1e-6, err_msg=name)


def test_learn_save_load_and_metrics(tmp_path):
    assert ALGOS["prmdp"] is PRMDP and PRMDP.default_config_name("Hopper-v5") == "prmdp"
    assert PRMDP.display_name == "PR-MDP"
    model = PRMDP("Pendulum-v1", seed=0, **TINY).learn(400)
    assert model.config.protagonist_steps == 10 and model.config.action_robust == "probabilistic"
    # 3 × 50 updates, 75 actor steps: of every 11, ten the protagonist's and the last the adversary's.
    assert int(model.state.n_updates) == 150
    assert int(model.state.actor_opt_state.count) == 69 and int(model.state.adversary_opt_state.count) == 6
    obs = np.random.default_rng(0).normal(size=(5, 3)).astype(np.float32)
    before = model.predict(obs)[0]
    with pytest.raises(InvalidInputError, match="drawn, not mixed"):
        model.mixture_action(obs)
    model.save(tmp_path / "run")
    loaded = PRMDP.load(tmp_path / "run")
    assert isinstance(loaded, PRMDP) and loaded.config == model.config and loaded.config_name == "prmdp"
    np.testing.assert_array_equal(loaded.predict(obs)[0], before)
    np.testing.assert_array_equal(loaded.adversary_action(obs), model.adversary_action(obs))
    assert json.loads((tmp_path / "run" / "config.json").read_text())["algo"] == "prmdp"
    assert np.isfinite(model.metrics[-1]["mixture_q"])


@pytest.mark.slow  # compiles several programs: the second tier (the default tier stays under 5 min cold)
def test_fast_path_trains_on_native_pendulum():
    from robustdrl.fastpath import FAST_ALGOS, train_many

    assert "prmdp" in FAST_ALGOS
    result = train_many("prmdp", "Pendulum-v1", seeds=[0], total_timesteps=1000, **TINY)
    state = result.state(0)
    assert int(state.n_updates) == 450 and int(state.adversary_opt_state.count) == 20  # 225 actor steps, 1 in 11
    agent = result.to_agent(0)
    assert isinstance(agent, PRMDP) and agent.config_name == "prmdp" and len(agent.metrics) == 5


@pytest.mark.parametrize("kwargs, message", [
    ({"mix_alpha": 1.5}, r"mix_alpha .* must be in \[0, 1\], got 1.5"),
    ({"alpha": 0.1}, "PR-MDP has no return distribution and takes no risk penalty: got alpha 0.1.*mix_alpha"),
    ({"config": "nrmdp"}, "unknown config 'nrmdp'.*prmdp, prmdp-sb3"),
    ({"config": NRMDPConfig()}, "PRMDPConfig"),
    ({"action_robust": "noisy"}, "unknown PRMDPConfig field"),
])
def test_bad_input_is_refused_in_one_line(kwargs, message):
    with pytest.raises(InvalidInputError, match=message) as info:
        PRMDP("Pendulum-v1", **kwargs)
    assert "\n" not in str(info.value)
