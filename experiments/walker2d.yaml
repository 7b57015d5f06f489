# Walker2d-v5: TQC with the std penalty (alpha = 0 is plain TQC) against SAC, trained at relative
# mass 1 and tested at relative masses 0.5 to 2.0 (paper: section 5, hyperparameters in appendix D).
# The paper states neither the training length nor the number of seeds: we use RL Zoo's 1M steps
# and 3 seeds. Expect hours per cell on a CPU; --quick is a smoke test, not a result.
name: walker2d
description: TQC (alpha in {0, 1, 2, 3, 4, 5}, continuous-paper config) vs SAC, mass_scale 0.5-2.0
envs: [Walker2d-v5]
seeds: [0, 1, 2]
steps: 1000000
evaluation:
  param: mass_scale
  values: "0.5:2.0:16"
  episodes: 20
algos:
  - algo: tqc
    config: continuous-paper
    alpha: [0, 1, 2, 3, 4, 5]
    penalize: [both]
  - algo: sac
    config: continuous-paper
quick:
  seeds: [0]
  steps: 11000                  # learning starts at 10000: about 1000 updates
  alpha: [0, 2]
  values: [0.5, 1.0, 1.5, 2.0]
  episodes: 3
