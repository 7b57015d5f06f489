"""Draw docs/chi2_bound.png: the exact χ² worst-case mean against the paper's mean − sqrt(ρ)·std.

Run from the repository root: ``python docs/chi2_bound.py``. Each panel is the return distribution a
quantile critic represents (M = 25 equally weighted atoms at τ_m = (2m − 1)/2M) for one shape.
It also prints, per panel, where the bound is tight and how far below the exact value it falls.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from scipy import stats

from robustdrl.runs import atomic_write_bytes
from robustdrl.theory import (
    closed_form_bound,
    lower_tightness_threshold,
    mean_std,
    point_mass_radius,
    tightness_threshold,
    worst_case_mean,
    worst_case_mean_slsqp,
)

M = 25
TAUS = (2 * np.arange(1, M + 1) - 1) / (2 * M)
EXAMPLES = {
    # A return with a long upper tail: the ∞-norm is the upper spread, so the paper's ρ* is exact.
    "long upper tail (100 · Exp(1))": 100.0 * stats.expon.ppf(TAUS),
    # CartPole-like: near the 500 cap with rare early failures. The ∞-norm is the *lower* spread, which
    # the adversary never clips, so the bound stays tight well past the paper's ρ*.
    "long lower tail (500 − 60 · Exp(1))": 500.0 - 60.0 * stats.expon.ppf(TAUS),
    "symmetric (N(0, 1))": stats.norm.ppf(TAUS),
}


def main(out: Path = Path(__file__).with_name("chi2_bound.png")) -> Path:
    probs = np.full(M, 1.0 / M)
    radii = np.geomspace(1e-3, 100.0, 400)
    fig = Figure(figsize=(15.0, 4.4), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(EXAMPLES))
    for ax, (name, returns) in zip(axes, EXAMPLES.items(), strict=True):
        exact = np.array([worst_case_mean(returns, probs, rho) for rho in radii])
        bound = np.array([closed_form_bound(returns, probs, rho) for rho in radii])
        checks = np.geomspace(2e-3, 50.0, 12)
        slsqp = [worst_case_mean_slsqp(returns, probs, rho) for rho in checks]
        rho_star = tightness_threshold(returns, probs)
        rho_lower = lower_tightness_threshold(returns, probs)
        rho_point = point_mass_radius(returns, probs)
        mean, std = mean_std(returns, probs)

        ax.plot(radii, exact, color="C0", linewidth=2.0, label="exact worst case  min_P E_P[Z]")
        ax.plot(radii, bound, color="C3", linestyle="--", linewidth=1.5, label="closed form  E[Z] − √ρ·std[Z]")
        ax.plot(checks, slsqp, "o", color="C0", markersize=4, markerfacecolor="none", label="scipy SLSQP")
        ax.axhline(returns.min(), color="grey", linestyle=":", linewidth=1.0, label="lowest atom")
        ax.axvline(rho_star, color="black", linewidth=1.0, label=f"paper's ρ* = Var/‖R−ER‖²∞ = {rho_star:.3g}")
        if rho_lower > rho_star * 1.001:
            ax.axvline(rho_lower, color="black", linestyle="-.", linewidth=1.0,
                       label=f"exact tightness Var/(max R−ER)² = {rho_lower:.3g}")
        ax.axvline(rho_point, color="grey", linestyle="--", linewidth=1.0, label=f"point mass 1/p_min − 1 = {rho_point:.3g}")
        ax.set_xscale("log")
        low = returns.min() - 0.6 * (mean - returns.min())
        ax.set_ylim(low, mean + 0.15 * (mean - returns.min()))
        ax.set_title(name)
        ax.set_xlabel("χ² radius ρ   (the paper's α = √ρ)")
        ax.set_ylabel("worst-case mean return")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="x-small", loc="lower left")

        gap = (exact - bound) / std
        for rho in (rho_star, 2 * rho_star, 1.0, 4.0, rho_point):
            i = int(np.argmin(np.abs(radii - rho)))
            print(f"{name}: rho={radii[i]:.3g}  exact={exact[i]:.4g}  bound={bound[i]:.4g}  gap={gap[i]:.3g} std")
        print(f"{name}: rho*={rho_star:.4g} exact-tightness={rho_lower:.4g} point-mass={rho_point:.4g} "
              f"max |exact - slsqp| = {np.max(np.abs(np.array(slsqp) - [worst_case_mean(returns, probs, r) for r in checks])):.2e}")
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=130)
    atomic_write_bytes(out, buffer.getvalue())
    return out


if __name__ == "__main__":
    print(f"wrote {main()}")
