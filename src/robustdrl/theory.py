"""The robustness argument behind ξ_α = mean − α·std, checked exactly on discrete distributions.

The paper (§3, appendix A) justifies acting on ``mean − α·std`` of the return distribution by a
χ² robustness bound: for every distribution P in the χ² ball of radius ρ around the nominal P0,

    E_P[Z] ≥ E_P0[Z] − sqrt(ρ) · std_P0[Z]                                     (Cauchy–Schwarz)

so α plays the role of sqrt(ρ) (the paper prints α where the bound has sqrt(ρ)). The bound is an
equality only while the Cauchy–Schwarz minimiser ``p = p0 (1 − c (R − E R))`` stays non-negative.
This module computes the *exact* worst case so that claim can be tested instead of trusted.

Exact solution (derived here, cross-checked against scipy's SLSQP in ``tests/test_theory.py``).
Write ``p = p0·w``. The problem ``min E0[w R]`` s.t. ``E0[(w − 1)²] ≤ ρ``, ``E0[w] = 1``, ``w ≥ 0``
is convex; its KKT conditions give ``w ∝ (η − R)_+`` for a threshold η: the adversary moves mass
onto the low returns linearly, and drops every atom above η. If S is the set of atoms below η, with
nominal mass P_S, conditional mean m_S and conditional variance v_S, the active χ² constraint
solves in closed form:

    η − m_S = sqrt(v_S / ((1 + ρ) P_S − 1)),      min_P E_P[Z] = m_S − sqrt(v_S · ((1 + ρ) P_S − 1)).

With S = every atom (P_S = 1) this is the paper's ``E R − sqrt(ρ Var R)``; it holds while η ≥ max R,
i.e. for ρ ≤ Var / (max R − E R)². The paper's condition ρ ≤ Var / ‖R − E R‖²∞ is sufficient but
conservative: the ∞-norm also counts the *lower* tail, which the minimiser never clips. For larger
ρ the set S shrinks atom by atom (the χ² radius at which each atom leaves is explicit), and once
ρ ≥ 1/P0(R = min R) − 1 the ball holds the point mass on the lowest return, which is then the
worst case. No iteration, no tolerance: the answer is exact up to floating point.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from robustdrl.errors import InvalidInputError

ArrayLike = Sequence[float] | np.ndarray


def _distribution(returns: ArrayLike, probs: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Validated float64 atoms and probabilities (probabilities renormalised, zero-mass atoms kept)."""
    values = np.asarray(returns, dtype=np.float64)
    weights = np.asarray(probs, dtype=np.float64)
    if values.ndim != 1 or values.size == 0:
        raise InvalidInputError(f"returns must be a non-empty 1-D array, got shape {values.shape}")
    if weights.shape != values.shape:
        raise InvalidInputError(f"probs must have the shape of returns {values.shape}, got {weights.shape}")
    if not (np.all(np.isfinite(values)) and np.all(np.isfinite(weights))):
        raise InvalidInputError("returns and probs must be finite")
    if np.any(weights < 0):
        raise InvalidInputError("probs must be non-negative")
    total = weights.sum()
    if not abs(total - 1.0) <= 1e-6:
        raise InvalidInputError(f"probs must sum to 1, got {total:.6g}")
    return values, weights / total


def _radius(rho: float) -> float:
    rho = float(rho)
    if math.isnan(rho) or rho < 0:
        raise InvalidInputError(f"the χ² radius rho must be >= 0, got {rho!r}")
    return rho


def mean_std(returns: ArrayLike, probs: ArrayLike) -> tuple[float, float]:
    """Mean and (population) standard deviation of the discrete distribution."""
    values, weights = _distribution(returns, probs)
    mean = float(weights @ values)
    return mean, float(math.sqrt(max(float(weights @ (values - mean) ** 2), 0.0)))


def chi2_divergence(p: ArrayLike, p0: ArrayLike) -> float:
    """D_χ²(P‖P0) = Σ (p_i − p0_i)² / p0_i; infinite when P puts mass where P0 has none."""
    p, p0 = np.asarray(p, np.float64), np.asarray(p0, np.float64)
    support = p0 > 0
    if np.any(p[~support] > 0):
        return math.inf
    return float(np.sum((p[support] - p0[support]) ** 2 / p0[support]))


def closed_form_bound(returns: ArrayLike, probs: ArrayLike, rho: float) -> float:
    """The paper's value ``E_P0[Z] − sqrt(ρ)·std_P0[Z]`` — a lower bound on the worst case for every ρ."""
    mean, std = mean_std(returns, probs)
    return mean - math.sqrt(_radius(rho)) * std


def tightness_threshold(returns: ArrayLike, probs: ArrayLike) -> float:
    """The paper's tightness condition ρ* = Var / ‖R − E R‖²∞ (appendix A); ∞ for a constant return.

    Sufficient for the bound to be an equality (for the minimum and, symmetrically, the maximum).
    """
    values, weights = _distribution(returns, probs)
    mean, std = mean_std(values, weights)
    spread = float(np.max(np.abs(values[weights > 0] - mean)))
    return math.inf if spread == 0 else std**2 / spread**2


def lower_tightness_threshold(returns: ArrayLike, probs: ArrayLike) -> float:
    """The exact radius up to which the worst-case mean equals the closed form: Var / (max R − E R)².

    Always ≥ :func:`tightness_threshold`; equal to it when the upper tail is the longer one.
    """
    values, weights = _distribution(returns, probs)
    mean, std = mean_std(values, weights)
    spread = float(np.max(values[weights > 0]) - mean)
    return math.inf if spread <= 0 else std**2 / spread**2


def point_mass_radius(returns: ArrayLike, probs: ArrayLike) -> float:
    """The radius 1/P0(R = min R) − 1 from which the ball holds the point mass on the lowest return."""
    values, weights = _distribution(returns, probs)
    support = weights > 0
    lowest = values[support].min()
    return 1.0 / float(weights[support & (values == lowest)].sum()) - 1.0


def _lower_sets(values: np.ndarray, weights: np.ndarray):
    """Distinct atoms ascending, with mass, mean and variance of every lower set {the k lowest atoms}.

    Variances come from a weighted running (West) update on centred values, not from E[R²] − E[R]²,
    so they stay accurate for returns like 500 ± 1e-3.
    """
    support = weights > 0
    atoms, inverse = np.unique(values[support], return_inverse=True)
    mass = np.bincount(inverse, weights=weights[support])
    centre = float(mass @ atoms)
    x = atoms - centre
    n = len(atoms)
    cum_p, cum_m, cum_v = np.empty(n), np.empty(n), np.empty(n)
    p_acc, m_acc, s_acc = 0.0, 0.0, 0.0
    for k in range(n):
        p_new = p_acc + mass[k]
        delta = x[k] - m_acc
        m_acc += delta * mass[k] / p_new
        s_acc += mass[k] * delta * (x[k] - m_acc)
        p_acc = p_new
        cum_p[k], cum_m[k], cum_v[k] = p_acc, m_acc + centre, max(s_acc / p_acc, 0.0)
    cum_p[-1] = 1.0  # exact: the whole support
    return atoms, cum_p, cum_m, cum_v


def _solve(returns: ArrayLike, probs: ArrayLike, rho: float) -> tuple[float, float, np.ndarray, np.ndarray]:
    """(worst-case mean, threshold η, atoms, p0) for the χ² ball of radius ρ; η = inf when ρ = 0."""
    values, weights = _distribution(returns, probs)
    rho = _radius(rho)
    atoms, cum_p, cum_m, cum_v = _lower_sets(values, weights)
    n = len(atoms)
    if rho == 0 or n == 1:
        return float(weights @ values), math.inf, values, weights
    # lo[k-1] = the smallest radius at which the lower set of the k lowest atoms is the active one
    # (η at atoms[k], where atom k+1 is about to enter); lo decreases with k and lo[n-1] = 0.
    lo = np.zeros(n)
    for k in range(1, n):
        gap = atoms[k] - cum_m[k - 1]
        lo[k - 1] = (cum_v[k - 1] / gap**2 + 1.0) / cum_p[k - 1] - 1.0
    k = int(np.argmax(lo <= rho)) + 1  # size of the active lower set
    if k == 1:
        return float(atoms[0]), float(atoms[0]), values, weights
    p_s, m_s, v_s = cum_p[k - 1], cum_m[k - 1], cum_v[k - 1]
    excess = (1.0 + rho) * p_s - 1.0  # > 0 because rho >= lo[k-1] > 1/p_s - 1
    worst = m_s - math.sqrt(v_s * excess)
    eta = m_s + math.sqrt(v_s / excess)
    return float(worst), float(eta), values, weights


def worst_case_mean(returns: ArrayLike, probs: ArrayLike, rho: float) -> float:
    """Exact ``min {E_P[Z] : D_χ²(P‖P0) ≤ ρ}`` over distributions on the same atoms (closed form, see module doc)."""
    return _solve(returns, probs, rho)[0]


def worst_case_distribution(returns: ArrayLike, probs: ArrayLike, rho: float) -> np.ndarray:
    """A minimiser p of the χ² worst case: ``p ∝ p0 · (η − R)_+`` (the point mass on min R for large ρ)."""
    _, eta, values, weights = _solve(returns, probs, rho)
    if math.isinf(eta):
        return weights.copy()
    lowest = values[weights > 0].min()
    if eta == lowest:
        mass = np.where(values == lowest, weights, 0.0)
    else:
        mass = weights * np.maximum(eta - values, 0.0)
    return mass / mass.sum()


def worst_case_mean_slsqp(returns: ArrayLike, probs: ArrayLike, rho: float) -> float:
    """The same worst case by scipy's SLSQP on the probabilities: an independent numerical reference.

    Slower and only accurate to ~1e-7 of the return scale; exists to check :func:`worst_case_mean`.
    """
    from scipy.optimize import minimize

    values, weights = _distribution(returns, probs)
    rho = _radius(rho)
    keep = weights > 0
    values, weights = values[keep], weights[keep]
    mean = float(weights @ values)
    scale = float(np.max(np.abs(values - mean))) or 1.0
    x = (values - mean) / scale  # unit scale keeps SLSQP's tolerances meaningful
    constraints = [
        {"type": "eq", "fun": lambda p: p.sum() - 1.0, "jac": lambda p: np.ones_like(p)},
        {"type": "ineq", "fun": lambda p: rho - np.sum((p - weights) ** 2 / weights),
         "jac": lambda p: -2.0 * (p - weights) / weights},
    ]
    result = minimize(lambda p: p @ x, weights.copy(), jac=lambda p: x, method="SLSQP",
                      bounds=[(0.0, 1.0)] * len(x), constraints=constraints,
                      options={"ftol": 1e-14, "maxiter": 1000})
    p = np.clip(result.x, 0.0, None)
    return mean + scale * float(p @ x / p.sum())


__all__ = [
    "chi2_divergence", "closed_form_bound", "lower_tightness_threshold", "mean_std", "point_mass_radius",
    "tightness_threshold", "worst_case_distribution", "worst_case_mean", "worst_case_mean_slsqp",
]
