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
tiers:
  # What a 2-core CPU finishes: the paper's critics (five of 512:512:512) at 1M steps run at about
  # 7 train steps/s here, some 40 hours per cell. This tier keeps the protocol (the same masses,
  # episodes and evaluation) and the paper's penalties, on sb3-contrib's default sizes.
  cpu:
    description: >-
      tqc-default critics (sb3-contrib's TQC defaults: 2 critics of 256:256, 25 atoms, lr 3e-4)
      instead of the paper's five 512:512:512 critics, SAC on sb3's defaults (sac-default), and
      150k steps instead of 1M, so that a cell takes under an hour on one CPU core; TQC at
      alpha in [0, 2, 5] only.
    steps: 150000
    alpha: [0, 2, 5]
    configs: {tqc: tqc-default, sac: sac-default}
