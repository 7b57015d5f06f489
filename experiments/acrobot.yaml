# Acrobot-v1: QR-DQN with the std penalty against PPO, trained at link_length_1 = 1.0 m and
# tested on 0.5 to 2.0 m (paper: appendix B.2, ablation in appendix C, hyperparameters in appendix D).
name: acrobot
description: QR-DQN (alpha in {0,0.5,1,2,3}, full penalization; ablation train/test at alpha 1 and 2) vs PPO, link_length_1 0.5-2.0
envs: [Acrobot-v1]
seeds: [0, 1, 2]
steps: 100000
evaluation:
  param: link_length_1
  values: "0.5:2.0:16"
  episodes: 20
algos:
  - algo: ppo
    config: ppo-acrobot
  - algo: qrdqn
    config: acrobot
    alpha: [0, 1, 2, 0.5, 3]       # the main contrasts (0 against 1 and 2) run first
    penalize: [both]
  - algo: qrdqn
    config: acrobot
    alpha: [1, 2]
    penalize: [train, test]
quick:
  seeds: [0, 1]
  steps: 30000
  alpha: [0, 1, 2]
  penalize: [both]
  values: [0.5, 0.7, 0.9, 1.0, 1.2, 1.4, 1.7, 2.0]
  episodes: 10
