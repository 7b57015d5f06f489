# InvertedPendulum-v5 over M2TD3's InvertedPendulum-2 set (pole mass x cart mass, RRLS's
# rrls/envs/pendulum.py): the robust-RL field's methods beside the paper's penalty on a task where
# every method can reach its plateau on a CPU. This file is the pilot: one seed per agent, every
# agent at its own published defaults for the same number of steps, so that each method's learning
# curve (its cells' metrics.csv, one row per training episode) shows where its nominal return
# levels off. The comparison itself (10 seeds per agent, at the one budget where every curve has
# levelled off) is a tier of this file, added with the budget those curves give.
# Run: robustdrl sweep invertedpendulum --out results/invertedpendulum-pilot
name: invertedpendulum
description: TQC (alpha in {0, 2, 5}, and alpha = 2 with domain randomisation) vs SAC, TD3, TD3 + DR, M2TD3, RARL and NR-MDP over invertedpendulum-2d; the pilot's learning curves
envs: [InvertedPendulum-v5]
seeds: [0]
steps: 60000
checkpoint_every: 5000
evaluation:
  param: pole_mass_scale
  values: [0.2, 1.0, 3.0, 6.0]
  episodes: 5
algos:
  - algo: tqc
    config: tqc-default
    alpha: [0, 2, 5]
    penalize: [both]
  - algo: tqc
    config: tqc-default
    label: dr-invertedpendulum-2d
    alpha: [2]
    randomize: invertedpendulum-2d
  - algo: sac
    config: sac-default
  - algo: td3
    config: td3-default
  - algo: td3
    config: td3-default
    label: dr-invertedpendulum-2d
    randomize: invertedpendulum-2d
  # M2TD3's own defaults start learning at 100k steps: its TD3 settings from sb3 (m2td3-sb3).
  - algo: m2td3
    config: m2td3-sb3
    label: invertedpendulum-2d
    overrides: {uncertainty: invertedpendulum-2d}
  - algo: rarl
    config: rarl
    label: invertedpendulum-2d
    overrides: {uncertainty: invertedpendulum-2d}
  - algo: nrmdp
    config: nrmdp
quick:
  steps: 3000
  configs: {rarl: rarl-sb3}
  alpha: [0, 2]
  values: [1.0, 3.0]
  episodes: 2
tiers:
  # The pilot's 60k-step curves (docs/results/invertedpendulum.md): eight agents level off at
  # 1000; M2TD3 (m2td3-sb3) climbs to a rolling mean of about 470 near 24k steps and falls back to
  # about 80, RARL (TC-RMDP's settings: lr 3e-4, 25k uniform steps) is still near 50. This tier
  # runs the pilot at 150k steps (run it with --only for those two) to see where they level off.
  long:
    description: >-
      The pilot at 150k steps instead of 60k, for the agents whose 60k-step curves had not
      levelled off (M2TD3 and RARL).
    steps: 150000
  # The comparison: 10 seeds per agent at 100k steps, the same for all. Eight agents' curves level
  # off by 58k steps in the pilot; M2TD3 and RARL do not by 150k (long tier), so at any budget this
  # machine affords they are reported with their curves as not having learned.
  study:
    description: >-
      Ten seeds per agent at 100k steps (the pilot: one seed at 60k), evaluated at eight pole-mass
      scales with 20 episodes each; the field's protocol over invertedpendulum-2d follows with
      robustdrl protocol invertedpendulum-2d.
    seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
    steps: 100000
    values: [0.2, 0.6, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    episodes: 20
