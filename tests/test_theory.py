"""The χ² robustness bound (paper appendix A), checked against the exact worst case and scipy's SLSQP."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robustdrl.errors import InvalidInputError
from robustdrl.theory import (
    chi2_divergence,
    closed_form_bound,
    lower_tightness_threshold,
    mean_std,
    point_mass_radius,
    tightness_threshold,
    worst_case_distribution,
    worst_case_mean,
    worst_case_mean_slsqp,
)


def random_distributions(count: int = 12, seed: int = 0):
    """Mixed shapes: exponential (long upper tail), reflected exponential (long lower tail), normal."""
    rng = np.random.default_rng(seed)
    for i in range(count):
        n = int(rng.integers(3, 15))
        shape = i % 3
        if shape == 0:
            returns = rng.exponential(10.0, n)
        elif shape == 1:
            returns = 500.0 - rng.exponential(50.0, n)
        else:
            returns = rng.normal(0.0, 3.0, n)
        yield returns, rng.dirichlet(np.ones(n))


def right_skewed():
    """Most mass low, one high atom: the upper tail is the longer one, so ρ* is exact."""
    return np.array([0.0, 1.0, 2.0, 10.0]), np.array([0.4, 0.3, 0.2, 0.1])


def test_exact_equals_closed_form_up_to_the_papers_threshold():
    for returns, probs in random_distributions():
        rho_star = tightness_threshold(returns, probs)
        scale = np.ptp(returns)
        for rho in np.linspace(0.0, rho_star, 7):
            assert worst_case_mean(returns, probs, rho) == pytest.approx(closed_form_bound(returns, probs, rho),
                                                                         abs=1e-9 * scale)


def test_exact_equals_closed_form_up_to_the_one_sided_threshold_and_not_beyond():
    """The exact tightness radius for the minimum is Var/(max R − E R)² ≥ the paper's Var/‖R − E R‖²∞."""
    for returns, probs in random_distributions():
        rho_lower = lower_tightness_threshold(returns, probs)
        assert rho_lower >= tightness_threshold(returns, probs) - 1e-15
        scale = np.ptp(returns)
        assert worst_case_mean(returns, probs, rho_lower) == pytest.approx(
            closed_form_bound(returns, probs, rho_lower), abs=1e-9 * scale)
        beyond = 1.5 * rho_lower
        assert worst_case_mean(returns, probs, beyond) > closed_form_bound(returns, probs, beyond) + 1e-6 * scale


def test_the_papers_threshold_is_conservative_for_a_long_lower_tail():
    # CartPole-like: usually the 500 cap, sometimes an early failure. ‖R − E R‖∞ is the failure's
    # distance, but the adversary never clips the failures, so the bound stays tight far beyond ρ*.
    returns, probs = np.array([20.0, 300.0, 500.0]), np.array([0.05, 0.15, 0.80])
    rho_star, rho_lower = tightness_threshold(returns, probs), lower_tightness_threshold(returns, probs)
    assert rho_lower > 10 * rho_star
    rho = 0.5 * rho_lower
    assert worst_case_mean(returns, probs, rho) == pytest.approx(closed_form_bound(returns, probs, rho), abs=1e-9)


def test_exact_is_at_least_the_bound_and_strictly_above_it_for_a_skewed_distribution():
    for returns, probs in [*random_distributions(), right_skewed()]:
        for rho in np.geomspace(1e-3, 1e3, 25):
            assert worst_case_mean(returns, probs, rho) >= closed_form_bound(returns, probs, rho) - 1e-9 * np.ptp(returns)
    returns, probs = right_skewed()
    rho_star = tightness_threshold(returns, probs)
    assert rho_star == pytest.approx(lower_tightness_threshold(returns, probs))
    for factor in (1.01, 2.0, 10.0):
        rho = factor * rho_star
        assert worst_case_mean(returns, probs, rho) > closed_form_bound(returns, probs, rho) + 1e-4


def test_exact_matches_scipy_slsqp_in_every_regime():
    for returns, probs in random_distributions(count=9, seed=1):
        radii = [0.5 * tightness_threshold(returns, probs), 2.0 * lower_tightness_threshold(returns, probs),
                 0.5 * point_mass_radius(returns, probs), 0.9 * point_mass_radius(returns, probs)]
        scale = np.ptp(returns)
        for rho in radii:
            assert worst_case_mean(returns, probs, rho) == pytest.approx(worst_case_mean_slsqp(returns, probs, rho),
                                                                         abs=1e-6 * scale)


def test_the_minimiser_is_feasible_attains_the_value_and_uses_the_whole_radius():
    for returns, probs in random_distributions(count=6, seed=2):
        for rho in (0.3 * tightness_threshold(returns, probs), 0.5 * point_mass_radius(returns, probs)):
            p = worst_case_distribution(returns, probs, rho)
            assert np.all(p >= 0) and p.sum() == pytest.approx(1.0)
            assert chi2_divergence(p, probs) == pytest.approx(rho, rel=1e-9)
            assert p @ returns == pytest.approx(worst_case_mean(returns, probs, rho), abs=1e-9 * np.ptp(returns))


def test_worst_case_is_non_increasing_in_rho_and_continuous():
    for returns, probs in random_distributions():
        radii = np.concatenate([[0.0], np.geomspace(1e-4, 2 * point_mass_radius(returns, probs), 400)])
        worst = np.array([worst_case_mean(returns, probs, rho) for rho in radii])
        assert np.all(np.diff(worst) <= 1e-9 * np.ptp(returns))
        assert worst[0] == pytest.approx(mean_std(returns, probs)[0])
        assert np.max(np.abs(np.diff(worst))) < 0.2 * np.ptp(returns)  # no jump between close radii


def test_large_radius_gives_the_minimum_atom():
    for returns, probs in random_distributions():
        radius = point_mass_radius(returns, probs)
        assert radius == pytest.approx(1.0 / probs[np.argmin(returns)] - 1.0)
        for rho in (radius, 1.5 * radius, math.inf):
            assert worst_case_mean(returns, probs, rho) == pytest.approx(returns.min(), abs=1e-12 * np.ptp(returns))
        assert worst_case_mean(returns, probs, 0.99 * radius) > returns.min()


def test_ties_and_zero_mass_atoms():
    # Tied atoms act as one; an atom without nominal mass cannot receive any (χ² would be infinite).
    returns, probs = np.array([1.0, 1.0, 3.0, -50.0]), np.array([0.25, 0.25, 0.5, 0.0])
    assert point_mass_radius(returns, probs) == pytest.approx(1.0)
    assert worst_case_mean(returns, probs, 5.0) == pytest.approx(1.0)
    assert worst_case_mean(returns, probs, 0.5) == pytest.approx(worst_case_mean([1.0, 3.0], [0.5, 0.5], 0.5))
    assert chi2_divergence([0.0, 0.0, 0.0, 1.0], probs) == math.inf
    assert worst_case_mean([7.0], [1.0], 3.0) == 7.0
    assert tightness_threshold([7.0, 7.0], [0.5, 0.5]) == math.inf


def test_bad_inputs_are_refused():
    with pytest.raises(InvalidInputError, match="sum to 1"):
        worst_case_mean([0.0, 1.0], [0.5, 0.6], 0.1)
    with pytest.raises(InvalidInputError, match="non-negative"):
        worst_case_mean([0.0, 1.0], [1.5, -0.5], 0.1)
    with pytest.raises(InvalidInputError, match="shape"):
        worst_case_mean([0.0, 1.0], [1.0], 0.1)
    with pytest.raises(InvalidInputError, match="rho"):
        worst_case_mean([0.0, 1.0], [0.5, 0.5], -1.0)
    with pytest.raises(InvalidInputError, match="finite"):
        closed_form_bound([0.0, np.nan], [0.5, 0.5], 0.1)
