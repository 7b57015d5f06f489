"""Learning checks on real envs (minutes each): excluded by default, run with ``pytest -m slow``."""

import pytest

from robustdrl import QRDQN
from robustdrl.fastpath import evaluate_many, train_many

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("alpha", [0.0, 1.0])
def test_qrdqn_solves_cartpole_on_the_gymnasium_path(alpha):
    model = QRDQN("CartPole-v1", alpha=alpha, seed=0, config="cartpole")
    model.learn(50_000)
    assert model.evaluate(episodes=20)["mean"] >= 475


def test_qrdqn_solves_cartpole_on_the_fast_path():
    result = train_many("qrdqn", "CartPole-v1", "cartpole", seeds=[0, 1], alphas=[0.0, 1.0], total_timesteps=50_000)
    table = evaluate_many(result, episodes=20)
    means = table.groupby(["alpha", "seed"])["return"].mean()
    assert (means >= 475).sum() >= 3, means


def test_qrdqn_solves_acrobot():
    model = QRDQN("Acrobot-v1", alpha=0.0, seed=0, config="acrobot")
    model.learn(100_000)
    assert model.evaluate(episodes=20)["mean"] >= -100
