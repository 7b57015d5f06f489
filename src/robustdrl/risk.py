"""Risk measures over a quantile representation of the return.

A critic represents the return distribution Z(s, a) by M equally weighted atoms θ_1..θ_M at the
quantile fractions τ_m = (2m − 1) / (2M). The risk-adjusted value used by the paper is

    ξ_α(θ) = mean(θ) − α · std(θ)

with ``std`` the *population* standard deviation of the M atoms (1/M, the std of the distribution
the critic represents). The paper's printed formula omits the 1/M and the authors' code used the
unbiased 1/(M − 1) form; we use 1/M and say so here.

Why this is robust (paper §3, appendix A): for a χ² ball of radius ρ around the nominal dynamics
P0, min_{P: χ²(P‖P0) ≤ ρ} E_P[Z] ≥ E_P0[Z] − sqrt(ρ) · std_P0[Z], with equality when
ρ ≤ Var[Z] / ‖Z − E Z‖²_∞. α therefore plays the role of sqrt(ρ) (the paper writes α where the bound
has sqrt(ρ); the algorithms only use α as a coefficient). α = 0 is the risk-neutral mean exactly.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array


def quantile_fractions(n_quantiles: int) -> Array:
    """τ_m = (2m − 1) / (2M) for m = 1..M, the midpoints of M equal probability bins."""
    if n_quantiles < 1:
        raise ValueError(f"n_quantiles must be >= 1, got {n_quantiles}")
    return (2.0 * jnp.arange(1, n_quantiles + 1, dtype=jnp.float32) - 1.0) / (2.0 * n_quantiles)


def quantile_mean(quantiles: Array, axis: int = -1) -> Array:
    """Mean of equally weighted atoms along ``axis``."""
    return jnp.mean(quantiles, axis=axis)


def quantile_std(quantiles: Array, axis: int = -1) -> Array:
    """Population standard deviation (1/M) of equally weighted atoms along ``axis``."""
    return jnp.std(quantiles, axis=axis, ddof=0)


def risk_adjusted_value(quantiles: Array, alpha: float | Array, axis: int = -1) -> Array:
    """ξ_α(θ) = mean(θ) − α · std(θ) over the quantile axis.

    With α = 0 the std is not evaluated into the result at all (the product is exactly zero), so
    α = 0 gives the plain mean bit for bit.
    """
    mean = quantile_mean(quantiles, axis=axis)
    return mean - alpha * quantile_std(quantiles, axis=axis)
