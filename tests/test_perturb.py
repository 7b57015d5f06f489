"""Action and observation perturbations as evaluation axes (robustdrl.perturb): each wrapper's
effect on constructed cases, reproducibility, the PGD attack against uniform noise, the refusals."""

from __future__ import annotations

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest
from scipy import stats

from robustdrl.agents.m2td3 import M2TD3
from robustdrl.agents.ppo import PPO
from robustdrl.agents.qrdqn import QRDQN
from robustdrl.agents.rarl import RARL
from robustdrl.agents.sac import SAC
from robustdrl.agents.td3 import TD3
from robustdrl.agents.tqc import TQC
from robustdrl.cli import run
from robustdrl.errors import InvalidInputError
from robustdrl.evaluation import evaluate_policy, evaluate_robustness
from robustdrl.perturb import (
    PERTURBATIONS,
    ActionMix,
    ActionNoise,
    ActionReplace,
    ObservationAttack,
    ObservationNoise,
    ObservationUniform,
    check_attack,
    observation_attack,
    perturb_env,
)
from robustdrl.plots import heatmap_figure


class Recorder(gym.Env):
    """Observations always ``obs``; records every action it executes; never ends."""

    def __init__(self, action_space: gym.Space, obs: np.ndarray | None = None) -> None:
        self.action_space = action_space
        self.obs = np.zeros(3) if obs is None else np.asarray(obs, np.float64)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, self.obs.shape, np.float64)
        self.executed: list[np.ndarray] = []

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.executed = []
        return self.obs.copy(), {}

    def step(self, action):
        self.executed.append(np.array(action, copy=True))
        return self.obs.copy(), 0.0, False, False, {}


BOX = gym.spaces.Box(np.array([-2.0, -1.0], np.float32), np.array([2.0, 1.0], np.float32))


def executed(wrapper: gym.Env, action, steps: int, seed: int = 0) -> np.ndarray:
    wrapper.reset(seed=seed)
    for _ in range(steps):
        wrapper.step(action)
    return np.stack(wrapper.unwrapped.executed)


def pendulum_policy(obs):
    return np.array([-2.0 * obs[2] - 0.5 * obs[1]], np.float32)


def cartpole_policy(obs):
    return int(obs[2] + 0.5 * obs[3] > 0)


# ----------------------------------------------------------------------------------------------
# Strength 0 is the unperturbed env, bit for bit
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("env_id", "policy", "names"), [
    ("Pendulum-v1", pendulum_policy, ["action_noise", "action_mix", "action_replace_prob", "obs_noise", "obs_uniform"]),
    ("CartPole-v1", cartpole_policy, ["action_replace_prob", "obs_noise", "obs_uniform"]),
])
def test_strength_zero_gives_the_unperturbed_episodes_bit_for_bit(env_id, policy, names):
    clean = evaluate_policy(policy, env_id, episodes=2, seed=3)["returns"]
    for name in names:
        table = evaluate_robustness(policy, env_id, name, [0.0], episodes=2, seed=3)
        assert table["param"].unique().tolist() == [name] and table["value"].tolist() == [0.0, 0.0]
        assert table["return"].tolist() == clean, name  # exact float equality


def test_strength_zero_adds_no_wrapper_and_passes_values_through():
    env = Recorder(BOX)
    assert perturb_env(env, {name: 0.0 for name in ("action_noise", "action_mix", "obs_noise")}) is env
    action = np.array([5.0, -7.0], np.float32)  # outside the box: not even clipped at 0
    for wrapper in (ActionNoise(env, 0.0), ActionMix(env, 0.0), ActionReplace(env, 0.0)):
        wrapper.reset(seed=0)
        assert wrapper._act(action) is action
    obs = np.array([0.1, 0.2, 0.3])
    for wrapper in (ObservationNoise(env, 0.0), ObservationUniform(env, 0.0)):
        wrapper.reset(seed=0)
        assert wrapper._observe(obs) is obs


# ----------------------------------------------------------------------------------------------
# Action perturbations
# ----------------------------------------------------------------------------------------------


def test_action_noise_is_gaussian_in_half_widths_and_clipped_to_the_box():
    steps = 20_000
    seen = executed(ActionNoise(Recorder(BOX), 0.1), np.zeros(2, np.float32), steps)
    assert seen.dtype == np.float32
    half = np.array([2.0, 1.0])
    assert np.allclose(seen.std(0), 0.1 * half, rtol=0.03)
    assert np.all(np.abs(seen.mean(0)) < 4 * 0.1 * half / np.sqrt(steps))
    assert stats.normaltest(seen[:, 0] / 0.2).pvalue > 1e-3
    wide = executed(ActionNoise(Recorder(BOX), 10.0), np.zeros(2, np.float32), 2000)
    assert np.all(wide >= BOX.low) and np.all(wide <= BOX.high)
    assert np.mean(wide[:, 0] == 2.0) > 0.4  # most of a σ = 10 half-widths draw lands on the bounds


def test_action_noise_draws_are_common_random_numbers_along_the_axis():
    small = executed(ActionNoise(Recorder(BOX), 0.01), np.zeros(2, np.float32), 50, seed=7)
    double = executed(ActionNoise(Recorder(BOX), 0.02), np.zeros(2, np.float32), 50, seed=7)
    assert np.allclose(double, 2 * small, rtol=1e-5)


def test_replace_prob_one_always_executes_a_uniform_action():
    discrete = gym.spaces.Discrete(5, start=2)
    seen = executed(ActionReplace(Recorder(discrete), 1.0), 2, 5000).astype(int)
    counts = np.bincount(seen - 2, minlength=5)
    assert seen.min() >= 2 and seen.max() <= 6 and stats.chisquare(counts).pvalue > 1e-3
    boxed = executed(ActionReplace(Recorder(BOX), 1.0), np.zeros(2, np.float32), 5000)
    assert np.all(boxed != 0.0) and np.all(boxed >= BOX.low) and np.all(boxed <= BOX.high)
    assert np.allclose(boxed.var(0), (BOX.high - BOX.low) ** 2 / 12, rtol=0.08)
    assert stats.kstest((boxed[:, 1] + 1) / 2, "uniform").pvalue > 1e-3


def test_replace_prob_replaces_that_fraction_and_nests_along_the_axis():
    action = np.zeros(2, np.float32)
    replaced = {p: np.any(executed(ActionReplace(Recorder(BOX), p), action, 4000, seed=1) != 0, axis=1)
                for p in (0.3, 0.6)}
    assert abs(replaced[0.3].mean() - 0.3) < 0.03 and abs(replaced[0.6].mean() - 0.6) < 0.03
    assert np.all(replaced[0.6][replaced[0.3]])  # the same draws: every step replaced at 0.3 is at 0.6


def test_action_mix_one_executes_the_uniform_draw_and_mixes_below():
    stream = PERTURBATIONS["action_mix"].stream
    rng = np.random.default_rng([stream, 4])
    uniform = np.stack([rng.uniform(BOX.low.astype(np.float64), BOX.high.astype(np.float64)) for _ in range(20)])
    action = np.array([1.0, -0.5], np.float32)
    assert np.array_equal(executed(ActionMix(Recorder(BOX), 1.0), action, 20, seed=4), uniform.astype(np.float32))
    half = executed(ActionMix(Recorder(BOX), 0.25), action, 20, seed=4)
    assert np.allclose(half, 0.75 * action + 0.25 * uniform, atol=1e-6)


@pytest.mark.parametrize("name", ["action_noise", "action_mix"])
def test_box_only_perturbations_refuse_discrete_actions_in_one_line(name):
    with pytest.raises(InvalidInputError, match="use action_replace_prob") as info:
        evaluate_robustness(cartpole_policy, "CartPole-v1", name, [0.0, 0.1], episodes=1)
    assert "\n" not in str(info.value)


# ----------------------------------------------------------------------------------------------
# Observation perturbations
# ----------------------------------------------------------------------------------------------


def test_observation_noise_statistics_and_the_true_state_untouched():
    true_obs = np.array([1.0, -2.0, 0.5])
    env = ObservationNoise(Recorder(BOX, true_obs), 0.3)
    seen = [env.reset(seed=0)[0]] + [env.step(np.zeros(2, np.float32))[0] for _ in range(20_000)]
    noise = np.stack(seen) - true_obs
    assert np.allclose(noise.std(0), 0.3, rtol=0.03) and np.all(np.abs(noise.mean(0)) < 0.01)
    assert np.array_equal(env.unwrapped.obs, true_obs)
    env = ObservationUniform(Recorder(BOX, true_obs), 0.2)
    seen = np.stack([env.reset(seed=0)[0]] + [env.step(np.zeros(2, np.float32))[0] for _ in range(20_000)])
    offset = seen - true_obs
    assert np.all(np.abs(offset) <= 0.2) and np.allclose(offset.var(0), 0.04 / 3, rtol=0.05)


def test_same_seed_same_perturbed_episode_and_other_seeds_differ():
    axes = {"mass": [1.0, 1.5], "action_noise": [0.0, 0.4], "obs_noise": [0.05]}
    first = evaluate_robustness(pendulum_policy, "Pendulum-v1", axes, episodes=2, seed=5)
    again = evaluate_robustness(pendulum_policy, "Pendulum-v1", axes, episodes=2, seed=5)
    pd.testing.assert_frame_equal(first, again)
    other = evaluate_robustness(pendulum_policy, "Pendulum-v1", axes, episodes=2, seed=6)
    assert not np.array_equal(first["return"], other["return"])
    assert {"mass", "action_noise", "obs_noise"} <= set(first.columns) and first["param"].iloc[0] == "mass,action_noise,obs_noise"


def test_a_perturbation_beside_physics_keeps_the_physics_episodes():
    table = evaluate_robustness(pendulum_policy, "Pendulum-v1", {"mass": [1.0, 2.0], "action_noise": [0.0, 0.3]},
                                episodes=2)
    physics = evaluate_robustness(pendulum_policy, "Pendulum-v1", "mass", [1.0, 2.0], episodes=2)
    at_zero = table[table["action_noise"] == 0.0]
    assert at_zero["return"].tolist() == physics["return"].tolist()
    assert not np.array_equal(table[table["action_noise"] == 0.3]["return"], physics["return"])


def test_heatmap_of_a_physics_axis_and_a_perturbation(tmp_path):
    table = evaluate_robustness(cartpole_policy, "CartPole-v1", {"pole_length": [1.0, 2.0],
                                                                  "action_replace_prob": [0.0, 0.5]}, episodes=1)
    fig = heatmap_figure(table, "pole_length", "action_replace_prob")
    panel = next(ax for ax in fig.axes if ax.collections)
    assert panel.get_xlabel() == "pole_length" and "probability" in panel.get_ylabel()
    star = [line for line in panel.get_lines() if line.get_marker() == "*"]
    assert star and tuple(star[0].get_xydata()[0]) == (1.0, 0.0)  # nominal physics, no perturbation


# ----------------------------------------------------------------------------------------------
# The PGD attack
# ----------------------------------------------------------------------------------------------


def known_qrdqn() -> QRDQN:
    """θ(s, a0) = s_0 and θ(s, a1) = −s_0 (one quantile; |s_0| < 10): greedy a0 iff s_0 > 0, so the
    critic's value of the greedy action is |s_0|, and −|s_0| once an attack flips it."""
    agent = QRDQN("CartPole-v1", seed=0, hidden=(2,), n_quantiles=1)
    kernel = np.zeros((4, 2), np.float32)
    kernel[0] = [1.0, -1.0]
    params = {"params": {"MLP_0": {
        "Dense_0": {"kernel": jnp.asarray(kernel), "bias": jnp.full((2,), 10.0)},
        "Dense_1": {"kernel": jnp.eye(2), "bias": jnp.full((2,), -10.0)},
    }}}
    agent.state = agent.state.replace(params=jax.tree.map(jnp.asarray, params))
    return agent


def test_the_attack_flips_a_constructed_qrdqn_exactly_where_it_can():
    agent, eps = known_qrdqn(), 0.3
    obs = np.zeros((9, 4), np.float32)
    obs[:, 0] = [-0.9, -0.5, -0.25, -0.1, 0.05, 0.15, 0.28, 0.6, 1.2]
    attack = observation_attack(agent)
    adversarial = attack.batch(obs, eps)
    assert np.all(np.abs(adversarial - obs) <= eps + 1e-6)
    reachable = np.abs(obs[:, 0]) < eps
    assert np.allclose(attack.value(obs, adversarial), np.where(reachable, -np.abs(obs[:, 0]), np.abs(obs[:, 0])))
    uniform = obs + np.random.default_rng(0).uniform(-eps, eps, obs.shape).astype(np.float32)
    assert attack.value(obs, adversarial).mean() < attack.value(obs, uniform).mean()


def pendulum_agent(cls, **extra):
    agent = cls("Pendulum-v1", seed=0, actor_hidden=(32, 32), critic_hidden=(32, 32), **extra)
    # A random critic stands in for a trained one (a pretrained model's critics are refused).
    agent.state = agent.state.replace(n_updates=jnp.int32(1))
    return agent


@pytest.mark.parametrize(("cls", "extra"), [
    (TQC, {"n_quantiles": 5}), (SAC, {}), (TD3, {}), (M2TD3, {"uncertainty": "mass=0.5:2.0"}),
    (RARL, {"uncertainty": "mass=0.5:2.0"}),
])
def test_the_critic_attack_lowers_the_critic_more_than_uniform_noise(cls, extra):
    agent, eps = pendulum_agent(cls, **extra), 0.1
    obs = np.random.default_rng(1).normal(size=(64, 3)).astype(np.float32)
    attack = observation_attack(agent)
    assert attack.objective == "critic"
    adversarial = attack.batch(obs, eps)
    uniform = obs + np.random.default_rng(2).uniform(-eps, eps, obs.shape).astype(np.float32)
    assert np.all(np.abs(adversarial - obs) <= eps + 1e-6)
    clean, noisy, attacked = (attack.value(obs, x).mean() for x in (obs, uniform, adversarial))
    assert attacked <= noisy and attacked < clean
    assert np.all(attack.value(obs, adversarial) <= attack.value(obs, obs) + 1e-7)  # never worse than its start


@pytest.mark.parametrize("env_id", ["Pendulum-v1", "CartPole-v1"])
def test_ppo_attack_is_mad_and_moves_the_policy_more_than_uniform_noise(env_id):
    agent, eps = PPO(env_id, seed=0, hidden=(32, 32)), 0.1
    dim = agent.obs_shape[0]
    obs = np.random.default_rng(1).normal(size=(64, dim)).astype(np.float32)
    attack = observation_attack(agent)
    assert attack.objective == "mad" and attack.random_start
    start = obs + np.random.default_rng(3).uniform(-eps, eps, obs.shape).astype(np.float32)
    adversarial = attack.batch(obs, eps, start)
    uniform = obs + np.random.default_rng(2).uniform(-eps, eps, obs.shape).astype(np.float32)
    assert attack.value(obs, adversarial).mean() < attack.value(obs, uniform).mean()  # −KL: lower is larger KL


def test_attack_wrapper_keeps_within_eps_and_eps_zero_is_bit_identical():
    agent = known_qrdqn()
    true_obs = np.array([0.1, 0.02, -0.03, 0.04])
    attack = observation_attack(agent)
    env = ObservationAttack(Recorder(gym.spaces.Discrete(2), true_obs), 0.2, attack)
    seen = env.reset(seed=0)[0]
    assert seen.dtype == true_obs.dtype and np.all(np.abs(seen - true_obs) <= 0.2) and seen[0] < 0  # flipped
    assert attack(true_obs, 0.0, np.random.default_rng(0)) is true_obs
    clean = evaluate_policy(agent, "CartPole-v1", episodes=2)["returns"]
    table = evaluate_robustness(agent, "CartPole-v1", "obs_attack", [0.0, 0.5], episodes=2)
    assert table["return"].tolist()[:2] == clean
    assert table["return"].tolist()[2:] != clean  # θ attacked: pushed the wrong way from the start


class SB3Like:
    def predict(self, obs, deterministic=True):
        return np.zeros((len(obs), 1), np.float32), None


@pytest.mark.parametrize("policy", [pendulum_policy, SB3Like()])
def test_attack_on_a_policy_without_gradients_is_refused_naming_obs_noise(policy):
    with pytest.raises(InvalidInputError, match="use obs_noise") as info:
        evaluate_robustness(policy, "Pendulum-v1", "obs_attack", [0.0, 0.1], episodes=1)
    assert "\n" not in str(info.value)


def test_critic_attack_on_untrained_critics_is_refused_and_mad_is_offered():
    agent = TD3("Pendulum-v1", seed=0, actor_hidden=(8,), critic_hidden=(8,))  # as a pretrained model: no critics
    with pytest.raises(InvalidInputError, match="use obs_attack_mad"):
        check_attack(agent, "obs_attack")
    assert check_attack(agent, "obs_attack_mad") == "mad"
    table = evaluate_robustness(agent, None, "obs_attack_mad", [0.0, 0.1], episodes=1)
    assert table["value"].tolist() == [0.0, 0.1]


# ----------------------------------------------------------------------------------------------
# Refusals and the command line
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("axis", "values", "match"), [
    ("action_noise", [0.0, -0.1], r"action_noise=-0.1 is outside its valid range \[0, inf\)"),
    ("action_replace_prob", [0.5, 1.5], r"action_replace_prob=1.5 is outside its valid range \[0, 1\]"),
    ("action_mix", [-0.2], r"action_mix=-0.2 is outside"),
    ("obs_uniform", [float("nan")], "finite"),
    ("obs_noize", [0.1], r"unknown parameter 'obs_noize' for Pendulum-v1; valid: mass .*; or a perturbation: action_noise"),
])
def test_bad_values_and_names_are_refused_in_one_line(axis, values, match):
    with pytest.raises(InvalidInputError, match=match) as info:
        evaluate_robustness(pendulum_policy, "Pendulum-v1", axis, values, episodes=1)
    assert "\n" not in str(info.value)


def test_perturbations_take_the_gymnasium_loop():
    with pytest.raises(InvalidInputError, match="Gymnasium loop only"):
        evaluate_robustness(pendulum_policy, "Pendulum-v1", "obs_noise", [0.1], episodes=1, loop="jax")


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    return QRDQN("CartPole-v1", seed=0, hidden=(16,)).save(tmp_path_factory.mktemp("runs") / "cartpole")


def test_cli_evaluates_a_perturbation_axis(run_folder, tmp_path, capsys):
    out = tmp_path / "table.csv"
    code = run(["evaluate", str(run_folder), "--axis", "action_replace_prob=0,0.5", "--axis", "pole_length=1,2",
                "--episodes", "1", "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    table = pd.read_csv(out)
    assert table["action_replace_prob"].tolist() == [0.0, 0.0, 0.5, 0.5] and table["pole_length"].tolist() == [1, 2, 1, 2]
    assert "worst case" in capsys.readouterr().out


@pytest.mark.parametrize(("args", "match"), [
    (["--axis", "action_replace_prob=0,1.5"], "outside its valid range [0, 1]"),
    (["--axis", "action_noise=0:0.5:3"], "use action_replace_prob"),
    (["--axis", "obs_nois=0,1"], "or a perturbation: action_noise"),
    (["--param", "obs_uniform", "--values", "-1,0"], "outside its valid range"),
])
def test_cli_refuses_bad_perturbations_in_one_line_and_writes_nothing(run_folder, tmp_path, capsys, args, match):
    out = tmp_path / "table.csv"
    code = run(["evaluate", str(run_folder), *args, "--episodes", "1", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("error: ") and err.count("\n") == 1 and match in err
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------------------------
# A trained adversary on the action (NR-MDP, PR-MDP)
# ----------------------------------------------------------------------------------------------


def counting_adversary(calls: list):
    """ā = (obs₀, −obs₁) clipped by the wrapper: a known function of the true observation."""
    from robustdrl.perturb import ActionAdversary

    def act(batch):
        calls.append(np.array(batch, copy=True))
        return np.stack([batch[:, 0], -batch[:, 1]], axis=1)

    return ActionAdversary(act, (3,), (2,), "constructed")


def test_trained_adversary_axes_execute_its_action_at_the_true_observation():
    from robustdrl.perturb import AdversaryAction

    calls: list = []
    adversary = counting_adversary(calls)
    env = Recorder(BOX, obs=[0.5, 0.25, 9.0])
    action = np.array([1.0, 1.0], np.float32)
    for name in ("adversary_mix", "adversary_replace_prob"):
        wrapper = AdversaryAction(env, 0.0, adversary, name)
        wrapper.reset(seed=0)
        assert wrapper._act(action) is action  # strength 0: untouched, no call
    assert calls == [] and perturb_env(env, {"adversary_mix": 0.0}) is env
    # α = 1 and p = 1 execute ā exactly; the observation noise outside does not reach the adversary.
    for name in ("adversary_mix", "adversary_replace_prob"):
        wrapped = perturb_env(Recorder(BOX, obs=[0.5, 0.25, 9.0]), {name: 1.0, "obs_noise": 3.0}, adversary=adversary)
        np.testing.assert_allclose(executed(wrapped, action, 4), [[0.5, -0.25]] * 4, rtol=1e-6)
    assert all(np.array_equal(c, [[0.5, 0.25, 9.0]]) for c in calls)
    mixed = perturb_env(Recorder(BOX, obs=[0.5, 0.25, 9.0]), {"adversary_mix": 0.25}, adversary=adversary)
    np.testing.assert_allclose(executed(mixed, action, 2), [[0.875, 0.6875]] * 2, rtol=1e-6)
    replaced = perturb_env(Recorder(BOX, obs=[0.5, 0.25, 9.0]), {"adversary_replace_prob": 0.3}, adversary=adversary)
    rows = executed(replaced, action, 4000)
    by_adversary = np.all(np.isclose(rows, [0.5, -0.25]), axis=1)
    assert np.all(by_adversary | np.all(rows == action, axis=1))
    assert abs(by_adversary.mean() - 0.3) < 4 * np.sqrt(0.3 * 0.7 / 4000)


@pytest.fixture(scope="module")
def nrmdp_agent():
    from robustdrl.agents.nrmdp import NRMDP

    return NRMDP("Pendulum-v1", seed=0, actor_hidden=[16], critic_hidden=[16], batch_size=16,
                 learning_starts=100).learn(300)


def test_an_nr_mdp_agent_faces_its_own_adversary_and_others_take_it(nrmdp_agent, tmp_path):
    own = evaluate_robustness(nrmdp_agent, None, "adversary_mix", [0.0, 1.0], episodes=2, seed=1)
    clean = evaluate_policy(nrmdp_agent, "Pendulum-v1", episodes=2, seed=1)["returns"]
    assert own[own["value"] == 0.0]["return"].tolist() == clean
    # α = 1 hands the action to the adversary: any policy then returns what the adversary alone does.
    folder = nrmdp_agent.save(tmp_path / "nrmdp")
    others = evaluate_robustness(pendulum_policy, "Pendulum-v1", "adversary_mix", [1.0], episodes=2, seed=1,
                                 adversary=str(folder))
    assert others["return"].tolist() == own[own["value"] == 1.0]["return"].tolist()


@pytest.mark.parametrize(("policy", "adversary", "match"), [
    (pendulum_policy, None, "needs a trained action adversary"),
    (pendulum_policy, "td3", "must be an NR-MDP or PR-MDP agent"),
])
def test_trained_adversary_axes_refuse_what_is_not_one(policy, adversary, match):
    if adversary == "td3":
        adversary = TD3("Pendulum-v1", seed=0, actor_hidden=[8], critic_hidden=[8])
    with pytest.raises(InvalidInputError, match=match):
        evaluate_robustness(policy, "Pendulum-v1", "adversary_replace_prob", [0.1], episodes=1, adversary=adversary)


def test_an_adversary_of_other_spaces_is_refused(nrmdp_agent):
    from robustdrl.agents.nrmdp import PRMDP

    hopper = PRMDP("MountainCarContinuous-v0", seed=0, actor_hidden=[8], critic_hidden=[8])
    with pytest.raises(InvalidInputError, match=r"takes observations \(2,\).*Pendulum-v1 has \(3,\)"):
        evaluate_robustness(nrmdp_agent, None, "adversary_mix", [0.5], episodes=1, adversary=hopper)


def test_cli_adversary_needs_its_axis(run_folder, tmp_path, capsys):
    code = run(["evaluate", str(run_folder), "--axis", "pole_length=1,2", "--adversary", str(run_folder),
                "--episodes", "1", "--out", str(tmp_path / "t.csv")])
    err = capsys.readouterr().err
    assert code == 2 and "--adversary goes with an --axis adversary_mix" in err and err.count("\n") == 1
    assert list(tmp_path.iterdir()) == []
