import jax.numpy as jnp
import numpy as np
import pytest

from robustdrl.risk import quantile_fractions, quantile_std, risk_adjusted_value


def test_quantile_fractions_are_bin_midpoints():
    np.testing.assert_allclose(quantile_fractions(4), [0.125, 0.375, 0.625, 0.875])
    taus = np.asarray(quantile_fractions(10))
    assert taus[0] == pytest.approx(0.05) and taus[-1] == pytest.approx(0.95)
    with pytest.raises(ValueError):
        quantile_fractions(0)


@pytest.mark.parametrize("alpha", [0.0, 0.5, 1.0, 3.0])
def test_risk_adjusted_value_matches_numpy(alpha):
    rng = np.random.default_rng(0)
    theta = rng.normal(size=(5, 3, 25)).astype(np.float32)
    expected = theta.mean(-1) - alpha * theta.std(-1, ddof=0)  # population std (1/M)
    np.testing.assert_allclose(risk_adjusted_value(jnp.asarray(theta), alpha), expected, rtol=1e-5, atol=1e-5)


def test_std_is_population_form():
    theta = jnp.asarray([0.0, 2.0])
    assert float(quantile_std(theta)) == pytest.approx(1.0)  # 1/M; the unbiased form would give sqrt(2)


def test_alpha_zero_is_the_mean_exactly():
    theta = jnp.asarray([[1.0, 2.0, 7.0], [3.0, 3.0, 3.0]])
    np.testing.assert_array_equal(risk_adjusted_value(theta, 0.0), theta.mean(-1))
