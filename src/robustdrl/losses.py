"""Quantile Huber loss (Dabney et al. 2018), as used by QR-DQN and TQC.

For current atoms θ_i at fractions τ_i and target atoms y_j, with TD errors u_ij = y_j − θ_i:

    ρ^κ_τi(u) = |τ_i − 1{u < 0}| · L_κ(u) / κ,
    L_κ(u)    = u² / 2            if |u| ≤ κ
                κ (|u| − κ / 2)   otherwise.

Gradients never flow through the target atoms or through the indicator (the target is wrapped in
``stop_gradient`` and the indicator is a comparison, which has no gradient).
"""

from __future__ import annotations

from typing import Literal

import jax
import jax.numpy as jnp
from jax import Array

Reduction = Literal["sum", "mean"]


def huber(u: Array, kappa: float = 1.0) -> Array:
    """L_κ(u): quadratic within ±κ, linear outside; κ = 0 falls back to |u| (pure quantile loss)."""
    abs_u = jnp.abs(u)
    if kappa == 0.0:
        return abs_u
    return jnp.where(abs_u <= kappa, 0.5 * u**2, kappa * (abs_u - 0.5 * kappa))


def quantile_huber_loss(
    quantiles: Array,
    targets: Array,
    taus: Array,
    kappa: float = 1.0,
    reduction: Reduction = "sum",
) -> Array:
    """Quantile Huber loss between current atoms and target atoms, averaged over the batch.

    Args:
      quantiles: current atoms θ, shape ``(batch, M)``.
      targets: target atoms y, shape ``(batch, N)`` (N may differ from M, e.g. TQC's kept atoms).
      taus: quantile fractions of the current atoms, shape ``(M,)``.
      kappa: Huber threshold κ ≥ 0; κ = 0 is the plain quantile (pinball) loss.
      reduction: ``"sum"`` sums over the current quantiles i and averages over target atoms j
        (QR-DQN, sb3-contrib's ``sum_over_quantiles=True``); ``"mean"`` averages over both (TQC's
        J_Z).

    Returns:
      A scalar.
    """
    if reduction not in ("sum", "mean"):
        raise ValueError(f"reduction must be 'sum' or 'mean', got {reduction!r}")
    if kappa < 0:
        raise ValueError(f"kappa must be >= 0, got {kappa}")
    targets = jax.lax.stop_gradient(targets)
    # u[b, i, j] = y_j - θ_i
    u = targets[:, None, :] - quantiles[:, :, None]
    weight = jnp.abs(taus[None, :, None] - (u < 0).astype(quantiles.dtype))
    scale = kappa if kappa > 0 else 1.0
    elementwise = weight * huber(u, kappa) / scale
    per_sample = elementwise.mean(axis=2)  # average over target atoms j
    if reduction == "sum":
        per_sample = per_sample.sum(axis=1)
    else:
        per_sample = per_sample.mean(axis=1)
    return per_sample.mean()
