r"""Risk measures over a quantile representation of the return.

A critic represents the return distribution Z(s, a) by M equally weighted atoms θ_1..θ_M at the
quantile fractions τ_m = (2m − 1) / (2M). The risk-adjusted value used by the paper is

    ξ_α(θ) = mean(θ) − α · std(θ)

with ``std`` the *population* standard deviation of the M atoms (1/M, the std of the distribution
the critic represents). The paper's printed formula omits the 1/M and the authors' code used the
unbiased 1/(M − 1) form; we use 1/M and say so here.

Why this is robust (paper §3, appendix A): for a χ² ball of radius ρ around the nominal dynamics
P0, \(\min_{P:\ \chi^2(P\|P_0) \le \rho} \mathbb{E}_P[Z] \ge \mathbb{E}_{P_0}[Z] - \sqrt{\rho}\,\mathrm{std}_{P_0}[Z]\),
with equality when \(\rho \le \mathrm{Var}[Z] / \|Z - \mathbb{E} Z\|_\infty^2\). α therefore plays the role of sqrt(ρ) (the paper writes α where the bound
has sqrt(ρ); the algorithms only use α as a coefficient). α = 0 is the risk-neutral mean exactly.

**Distortion risk measures** (Dabney et al. 2018, IQN §4; Ma et al. 2020, DSAC). IQN defines a
measure by a sampling distortion β: [0, 1] → [0, 1] and the value
\(\mathbb{E}_{\tau \sim U[0,1]}[F^{-1}_Z(\beta(\tau))]\).
The atoms define the step quantile function F⁻¹(u) = θ_(m) for u ∈ ((m − 1)/M, m/M] (θ_(1) ≤ … ≤
θ_(M) the sorted atoms: learned quantiles can cross), so the value is exact on M atoms:

    ρ_β(θ) = Σ_m w_m θ_(m),   w_m = g(m/M) − g((m − 1)/M),   g = β⁻¹,                  (D)

g being the distortion of the bin probabilities that β induces (the measure of {τ : β(τ) ∈ bin m}).
Every w_m ≥ 0 and Σ w_m = g(1) − g(0) = 1. Parameters follow IQN's and DSAC's sign conventions:

- ``cvar`` β ∈ (0, 1]: β(τ) = βτ, g(u) = min(u/β, 1): the mean of the lowest β fraction, the bin
  containing β weighted by the part of it below β. β = 1 is the mean; smaller is more averse.
- ``wang`` η: β(τ) = Φ(Φ⁻¹(τ) + η), g(u) = Φ(Φ⁻¹(u) − η). η = 0 is the mean, η < 0 risk-averse
  (IQN's Wang(−0.75)), η > 0 risk-seeking.
- ``power`` η: β(τ) = τ^{1/(1+|η|)} for η ≥ 0, 1 − (1 − τ)^{1/(1+|η|)} for η < 0, so g(u) =
  u^{1+|η|} or 1 − (1 − u)^{1+|η|}. η = 0 is the mean, η < 0 risk-averse, η > 0 risk-seeking.
- ``cpw`` η (Tversky and Kahneman's probability weighting, IQN's CPW(0.71)): β(τ) = τ^η / (τ^η +
  (1 − τ)^η)^{1/η}; g is β's inverse, found by bisection. η = 1 is the mean; η < 1 is inverse-S
  (β raises the low fractions and lowers the high ones), η > 1 S-shaped. β is increasing, so g
  exists, only for η ≥ 0.28; smaller η is refused.
- ``mean_std`` α ≥ 0: ξ_α above (not a distortion measure).
- ``mean_var`` γ ≥ 0: mean(θ) − γ · Var(θ), Var the population variance (1/M) of the atoms. It is
  the criterion of the authors' public QR-DQN code (variance, not the standard deviation the paper
  writes), for comparing the two; its γ is not the paper's α (γ·Var = α·std only where γ = α / std).

Every measure is a pure function ``value(quantiles, param) -> (...)`` over the last axis; the
measure's name is static (it selects the program), its parameter an array leaf (so sweeps vmap
over it). :data:`RISK_MEASURES` is the one registry; :func:`register_risk_measure` adds to it, and
:func:`distortion_measure` turns a bin-probability distortion g into such a function by (D).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import jax
import jax.numpy as jnp
from flax import struct
from jax import Array
from jax.scipy.special import ndtr, ndtri

from robustdrl.errors import InvalidInputError
from robustdrl.validation import show

DEFAULT_RISK = "mean_std"
CPW_MIN_ETA = 0.28  # below ≈ 0.279 the CPW distortion is not monotone (no inverse)


def quantile_fractions(n_quantiles: int) -> Array:
    """τ_m = (2m − 1) / (2M) for m = 1..M, the midpoints of M equal probability bins."""
    if n_quantiles < 1:
        raise ValueError(f"n_quantiles must be >= 1, got {n_quantiles}")
    return (2.0 * jnp.arange(1, n_quantiles + 1, dtype=jnp.float32) - 1.0) / (2.0 * n_quantiles)


def quantile_mean(quantiles: Array, axis: int = -1) -> Array:
    """Mean of equally weighted atoms along ``axis``."""
    return jnp.mean(quantiles, axis=axis)


def quantile_std(quantiles: Array, axis: int = -1) -> Array:
    """Population standard deviation (1/M) of equally weighted atoms along ``axis``.

    The values are ``jnp.std(quantiles, ddof=0)`` bit for bit; the gradient is finite where all
    atoms are equal (sqrt's derivative at a zero variance is taken as 0, not ∞·0 = NaN).
    """
    var = jnp.var(quantiles, axis=axis, ddof=0)
    positive = var > 0
    return jnp.where(positive, jax.lax.sqrt(jnp.where(positive, var, 1.0)), var)


def risk_adjusted_value(quantiles: Array, alpha: float | Array, axis: int = -1) -> Array:
    """ξ_α(θ) = mean(θ) − α · std(θ) over the quantile axis.

    With α = 0 the std is multiplied by an exact zero, so α = 0 gives the plain mean bit for bit.
    """
    mean = quantile_mean(quantiles, axis=axis)
    return mean - alpha * quantile_std(quantiles, axis=axis)


def mean_variance_value(quantiles: Array, gamma: float | Array, axis: int = -1) -> Array:
    """mean(θ) − γ · Var(θ) over the quantile axis (population variance; γ = 0 is the mean exactly)."""
    return quantile_mean(quantiles, axis=axis) - gamma * jnp.var(quantiles, axis=axis, ddof=0)


# ----------------------------------------------------------------------------------------------
# Distortion measures, eq. (D)
# ----------------------------------------------------------------------------------------------


def distortion_weights(g: Callable[[Array, Array], Array], param: Array, n_quantiles: int) -> Array:
    """w_m = g(m/M) − g((m − 1)/M) for m = 1..M (eq. D), with g(0) = 0 and g(1) = 1 pinned."""
    levels = jnp.arange(n_quantiles + 1, dtype=jnp.float32) / n_quantiles
    inner = jnp.clip(g(levels[1:-1], jnp.asarray(param, jnp.float32)), 0.0, 1.0)
    cdf = jnp.concatenate([jnp.zeros(1), inner, jnp.ones(1)])
    return jnp.maximum(jnp.diff(cdf), 0.0)


def distortion_measure(g: Callable[[Array, Array], Array]) -> Callable[[Array, Array], Array]:
    """The value ρ(θ) = Σ_m w_m θ_(m) of eq. (D) for a bin-probability distortion ``g(u, param)``."""

    def value(quantiles: Array, param: Array) -> Array:
        weights = distortion_weights(g, param, quantiles.shape[-1])
        return jnp.sum(jnp.sort(quantiles, axis=-1) * weights.astype(quantiles.dtype), axis=-1)

    return value


def cvar_distortion(u: Array, beta: Array) -> Array:
    """g(u) = min(u/β, 1): CVaR_β, the mean of the lowest β fraction."""
    return jnp.minimum(u / beta, 1.0)


def wang_distortion(u: Array, eta: Array) -> Array:
    """g(u) = Φ(Φ⁻¹(u) − η), the inverse of IQN's β(τ) = Φ(Φ⁻¹(τ) + η)."""
    return ndtr(ndtri(u) - eta)


def power_distortion(u: Array, eta: Array) -> Array:
    """g(u) = u^{1+|η|} (η ≥ 0) or 1 − (1 − u)^{1+|η|} (η < 0), the inverse of IQN's Pow(η)."""
    exponent = 1.0 + jnp.abs(eta)
    return jnp.where(eta >= 0, u ** exponent, 1.0 - (1.0 - u) ** exponent)


def cpw_sampling(tau: Array, eta: Array) -> Array:
    """IQN's β(τ) = τ^η / (τ^η + (1 − τ)^η)^{1/η}, in log space (no 0/0 for large η)."""
    log_tau, log_rest = jnp.log(tau), jnp.log1p(-tau)
    return jnp.exp(eta * log_tau - jnp.logaddexp(eta * log_tau, eta * log_rest) / eta)


def cpw_distortion(u: Array, eta: Array, iterations: int = 40) -> Array:
    """g = β⁻¹ for CPW(η), by bisection on (0, 1) (β is increasing for η ≥ :data:`CPW_MIN_ETA`)."""

    def step(bounds, _):
        low, high = bounds
        mid = 0.5 * (low + high)
        below = cpw_sampling(mid, eta) < u
        return (jnp.where(below, mid, low), jnp.where(below, high, mid)), None

    (low, high), _ = jax.lax.scan(step, (jnp.zeros_like(u), jnp.ones_like(u)), None, length=iterations)
    return 0.5 * (low + high)


# ----------------------------------------------------------------------------------------------
# Registry
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RiskMeasure:
    """A risk measure: ``value(quantiles (..., M), param) -> (...)``, pure and jittable.

    ``neutral`` is the parameter at which it is the mean (used where ``penalize`` does not apply);
    ``check(param)`` returns why a parameter is refused, or None; ``symbol`` names it in labels.
    """

    value: Callable[[Array, Array], Array]
    neutral: float
    check: Callable[[float], str | None]
    symbol: str = "η"


def _finite(p: float) -> str | None:
    return None if math.isfinite(p) else "must be finite"


RISK_MEASURES: dict[str, RiskMeasure] = {
    "mean_std": RiskMeasure(
        risk_adjusted_value, 0.0, lambda p: None if math.isfinite(p) and p >= 0 else "must be a finite number >= 0", "α"),
    "mean_var": RiskMeasure(
        mean_variance_value, 0.0, lambda p: None if math.isfinite(p) and p >= 0 else "must be a finite number >= 0", "γ"),
    "cvar": RiskMeasure(
        distortion_measure(cvar_distortion), 1.0, lambda p: None if 0.0 < p <= 1.0 else "must be in (0, 1]", "β"),
    "wang": RiskMeasure(distortion_measure(wang_distortion), 0.0, _finite),
    "power": RiskMeasure(distortion_measure(power_distortion), 0.0, _finite),
    "cpw": RiskMeasure(
        distortion_measure(cpw_distortion), 1.0,
        lambda p: None if math.isfinite(p) and p >= CPW_MIN_ETA else f"must be finite and >= {CPW_MIN_ETA} "
        "(the CPW distortion is not monotone below)"),
}


def register_risk_measure(name: str, measure: RiskMeasure) -> None:
    """Add a user's measure to :data:`RISK_MEASURES` (then ``risk=name`` works everywhere)."""
    RISK_MEASURES[name] = measure


def risk_measure(name: str) -> RiskMeasure:
    """The registered measure ``name``; an unknown name is an :class:`InvalidInputError`."""
    try:
        return RISK_MEASURES[name]
    except (KeyError, TypeError):
        raise InvalidInputError(f"unknown risk measure {show(name)}; allowed: {', '.join(sorted(RISK_MEASURES))}") from None


def check_risk_param(name: str, param: object) -> float:
    """``param`` as a float if measure ``name`` accepts it; otherwise an :class:`InvalidInputError`."""
    measure = risk_measure(name)
    try:
        value = float(param)  # type: ignore[arg-type]
    except (TypeError, ValueError, OverflowError):
        raise InvalidInputError(f"the {name} parameter {measure.symbol} must be a number, got {show(param)}") from None
    reason = measure.check(value)
    if reason is not None:
        raise InvalidInputError(f"the {name} parameter {measure.symbol} {reason}, got {show(param)}")
    return value


def risk_value(quantiles: Array, param: float | Array, risk: str = DEFAULT_RISK) -> Array:
    """The value of measure ``risk`` with parameter ``param`` over the last (atom) axis."""
    return risk_measure(risk).value(quantiles, param)


def neutral_param(risk: str) -> float:
    """The parameter at which measure ``risk`` is the mean."""
    return risk_measure(risk).neutral


# ----------------------------------------------------------------------------------------------
# Where the penalty applies
# ----------------------------------------------------------------------------------------------


@struct.dataclass
class RiskParams:
    """The risk measure's parameter per phase (α for mean − α·std): the parameter where ``penalize``
    applies, the measure's neutral one (α = 0) elsewhere. Leaves, so they vmap."""

    alpha_train: Array
    alpha_test: Array


def risk_params(alpha: float, penalize: str, risk: str = DEFAULT_RISK) -> RiskParams:
    """Per-phase parameters of measure ``risk`` at parameter ``alpha`` (checked for that measure):
    the one penalize → α mapping, for QR-DQN (greedy steps, target, evaluation), TQC (the actor's
    loss, its training phase) and the fast path of every algorithm."""
    from robustdrl.validation import check_penalize

    alpha = check_risk_param(risk, alpha)
    check_penalize(penalize)
    neutral = neutral_param(risk)
    return RiskParams(
        alpha_train=jnp.float32(alpha if penalize in ("train", "both") else neutral),
        alpha_test=jnp.float32(alpha if penalize in ("test", "both") else neutral),
    )


def risk_label(risk: str, param: float) -> str:
    """``α=1`` for mean − α·std (today's labels), ``cvar β=0.25`` for the others."""
    symbol = risk_measure(risk).symbol
    return f"α={param:g}" if risk == DEFAULT_RISK else f"{risk} {symbol}={param:g}"


__all__ = [
    "CPW_MIN_ETA", "DEFAULT_RISK", "RISK_MEASURES", "RiskMeasure", "RiskParams", "check_risk_param", "cpw_distortion",
    "cvar_distortion", "distortion_measure", "distortion_weights", "mean_variance_value", "neutral_param",
    "power_distortion",
    "quantile_fractions", "quantile_mean", "quantile_std", "register_risk_measure", "risk_adjusted_value",
    "risk_label", "risk_measure", "risk_params", "risk_value", "wang_distortion",
]
