"""SAC, the paper's continuous baseline (Haarnoja et al. 2018, with the learned temperature).

The same actor, temperature loss, update order and training loop as TQC (:mod:`robustdrl.agents.tqc`),
with twin *mean* critics instead of quantile critics: a :class:`~robustdrl.agents.tqc.CriticEnsemble`
with one atom per critic, the clipped double-Q target

    y = r + γ (1 − terminated) (min_c Q_ψ̄c(s', a') − η log π_φ(a'|s')),   a' ~ π_φ(s'),

the critic loss ½ Σ_c E[(Q_ψc(s, a) − y)²] and the actor loss E[η log π_φ(a|s) − min_c Q_ψc(s, a)]
(Stable-Baselines3's SAC). SAC has no return distribution, so it takes no risk penalty: α must be 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym

from robustdrl.agents.tqc import (
    CriticHead,
    SoftActorCriticAgent,
    SoftActorCriticConfig,
    default_config_for,
)
from robustdrl.configs import check_alpha
from robustdrl.errors import InvalidInputError


@dataclass(frozen=True)
class SACConfig(SoftActorCriticConfig):
    """Hyperparameters of SAC (the fields shared with TQC; ``n_critics`` twin critics by default).

    Named configs (:data:`CONFIGS`):

    - ``continuous-paper``: the paper's continuous table, SAC column (lr decaying linearly from
      7.3e-4, buffer 1e6, batch 256, actor and critics 256:256, γ 0.99, β 0.005, 1 gradient step per
      env step, H = −dim(A)); learning starts 10 000 as for TQC (RL Zoo's MuJoCo setting).
    - ``sac-default``: Stable-Baselines3's ``SAC`` defaults (lr 3e-4, learning starts 100, twin
      critics of 256:256, otherwise as above).
    """


CONFIGS: dict[str, SACConfig] = {
    "sac-default": SACConfig(),
    "continuous-paper": SACConfig(learning_rate=7.3e-4, lr_schedule="linear", learning_starts=10_000),
}


def sac_head() -> CriticHead:
    """Twin mean critics: one atom per critic, min-over-critics target and actor value, MSE loss."""
    return CriticHead(n_quantiles=1, n_keep=1, kind="sac")


class SAC(SoftActorCriticAgent):
    """SAC with a learned temperature, in Stable-Baselines3's shape.

    >>> model = SAC("Pendulum-v1", seed=0, learning_rate=1e-3)
    >>> model.learn(20_000)

    Args:
      env: a Gymnasium env id or an env instance with a bounded 1-D ``Box`` action space.
      alpha: must be 0 (SAC's critics are means; there is no std to penalise).
      seed: seeds the network initialisation, the actor's sampling, replay sampling and env resets.
      config: a name in :data:`CONFIGS`, a :class:`SACConfig`, or None (``continuous-paper`` for the
        paper's Hopper, Walker2d and HalfCheetah, otherwise ``sac-default``).
      **kwargs: overrides of any :class:`SACConfig` field.
    """

    algo = "sac"
    algo_label = "SAC"
    config_class = SACConfig
    named_configs = CONFIGS
    uses_risk = False

    def __init__(self, env: str | gym.Env | None, alpha: float = 0.0, penalize: str = "both", seed: int = 0,
                 config: str | SACConfig | None = None, **kwargs: Any) -> None:
        if check_alpha(alpha) != 0:
            raise InvalidInputError(f"SAC has mean critics and no risk penalty: alpha must be 0, got {alpha!r} "
                                    "(use --algo tqc for mean - alpha*std)")
        super().__init__(env, alpha=alpha, penalize=penalize, seed=seed, config=config, **kwargs)

    @staticmethod
    def default_config_name(env_id: str | None) -> str:
        return default_config_for(env_id, "sac-default")

    def _head(self) -> CriticHead:
        return sac_head()


__all__ = ["CONFIGS", "SAC", "SACConfig", "sac_head"]
