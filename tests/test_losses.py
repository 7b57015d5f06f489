import jax
import jax.numpy as jnp
import numpy as np
import pytest

from robustdrl.losses import huber, quantile_huber_loss
from robustdrl.risk import quantile_fractions


def test_zeros_against_ones_with_ten_quantiles():
    taus = quantile_fractions(10)
    current, target = jnp.zeros((3, 10)), jnp.ones((3, 10))
    # u = 1 > 0 everywhere: weight τ_i, Huber 1/2 -> Σ_i τ_i / 2 = 2.5 summed, 0.25 averaged.
    assert float(quantile_huber_loss(current, target, taus, reduction="sum")) == pytest.approx(2.5)
    assert float(quantile_huber_loss(current, target, taus, reduction="mean")) == pytest.approx(0.25)


def test_kappa_switches_between_quadratic_and_linear():
    assert float(huber(jnp.asarray(0.5), 1.0)) == pytest.approx(0.125)
    assert float(huber(jnp.asarray(3.0), 1.0)) == pytest.approx(2.5)  # κ(|u| - κ/2)
    assert float(huber(jnp.asarray(3.0), 2.0)) == pytest.approx(4.0)  # 2(3 - 1)
    assert float(huber(jnp.asarray(-3.0), 0.0)) == pytest.approx(3.0)
    taus = jnp.asarray([0.5])
    # u = 3, κ = 2: 0.5 * 4 / 2 = 1.0 ; κ = 1: 0.5 * 2.5 / 1 = 1.25
    assert float(quantile_huber_loss(jnp.zeros((1, 1)), jnp.full((1, 1), 3.0), taus, kappa=2.0)) == pytest.approx(1.0)
    assert float(quantile_huber_loss(jnp.zeros((1, 1)), jnp.full((1, 1), 3.0), taus, kappa=1.0)) == pytest.approx(1.25)


def test_tau_asymmetry():
    taus = jnp.asarray([0.1])
    over = float(quantile_huber_loss(jnp.zeros((1, 1)), jnp.full((1, 1), -1.0), taus))  # u < 0: weight 0.9
    under = float(quantile_huber_loss(jnp.zeros((1, 1)), jnp.full((1, 1), 1.0), taus))  # u > 0: weight 0.1
    assert over == pytest.approx(0.45) and under == pytest.approx(0.05)


def test_loss_matches_a_direct_numpy_computation():
    rng = np.random.default_rng(1)
    current = rng.normal(size=(4, 5)).astype(np.float32)
    target = rng.normal(size=(4, 7)).astype(np.float32) * 3
    taus = np.asarray(quantile_fractions(5))
    u = target[:, None, :] - current[:, :, None]
    hub = np.where(np.abs(u) <= 1, 0.5 * u**2, np.abs(u) - 0.5)
    elem = np.abs(taus[None, :, None] - (u < 0)) * hub
    expected_sum = elem.mean(2).sum(1).mean()
    expected_mean = elem.mean((1, 2)).mean()
    got_sum = quantile_huber_loss(jnp.asarray(current), jnp.asarray(target), jnp.asarray(taus), reduction="sum")
    got_mean = quantile_huber_loss(jnp.asarray(current), jnp.asarray(target), jnp.asarray(taus), reduction="mean")
    assert float(got_sum) == pytest.approx(float(expected_sum), rel=1e-5)
    assert float(got_mean) == pytest.approx(float(expected_mean), rel=1e-5)


def test_no_gradient_through_the_target():
    taus = quantile_fractions(3)
    grad = jax.grad(lambda t: quantile_huber_loss(jnp.zeros((2, 3)), t, taus))(jnp.ones((2, 3)))
    np.testing.assert_array_equal(grad, 0.0)


def test_gradient_of_current_quantile_is_minus_tau_in_the_linear_region():
    # u = 10 > κ: d/dθ [τ (u - 1/2)] = -τ
    taus = jnp.asarray([0.3])
    grad = jax.grad(lambda c: quantile_huber_loss(c, jnp.full((1, 1), 10.0), taus))(jnp.zeros((1, 1)))
    assert float(grad[0, 0]) == pytest.approx(-0.3)


def test_bad_arguments():
    with pytest.raises(ValueError):
        quantile_huber_loss(jnp.zeros((1, 2)), jnp.zeros((1, 2)), quantile_fractions(2), reduction="max")
    with pytest.raises(ValueError):
        quantile_huber_loss(jnp.zeros((1, 2)), jnp.zeros((1, 2)), quantile_fractions(2), kappa=-1.0)
