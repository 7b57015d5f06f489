# CartPole-v1: QR-DQN with the std penalty against PPO, trained at pole length 1.0 m and tested
# on pole lengths 0.5 to 2.0 m (paper: appendix B.2, ablation in appendix C, hyperparameters in
# appendix D). Run: robustdrl sweep experiments/cartpole.yaml --out results/cartpole [--quick]
name: cartpole
description: QR-DQN (alpha in {0,1,3,5,7}, full penalization; ablation train/test at alpha 1 and 3) vs PPO, pole_length 0.5-2.0
envs: [CartPole-v1]
seeds: [0, 1, 2, 3, 4]
steps: 50000
evaluation:
  param: pole_length
  values: "0.5:2.0:16"          # 0.5, 0.6, ..., 2.0 m; the agents train at 1.0
  episodes: 20
algos:
  - algo: ppo                   # no distributional critic: once per seed, alpha 0, penalize none
    config: ppo-cartpole
    steps: 100000
  - algo: qrdqn
    config: cartpole
    alpha: [0, 1, 3, 5, 7]
    penalize: [both]            # the paper's algorithm ("full penalization")
  - algo: qrdqn
    config: cartpole
    alpha: [1, 3]
    penalize: [train, test]     # the ablation (appendix C)
quick:                          # --quick: about a minute on 2 cores
  description: >-
    2 of 5 seeds; alpha in {0, 1, 3} of {0, 1, 3, 5, 7}, full penalization only (no train/test
    ablation); 30k env steps for QR-DQN (50k) and PPO (100k); QR-DQN and PPO with 64x64 hidden
    layers (configs cartpole-small, ppo-cartpole-small) instead of 256x256; 8 pole lengths x 10
    episodes instead of 16 x 20; everything on the fast path, the six QR-DQN cells in one vmapped
    program.
  seeds: [0, 1]
  steps: 30000
  alpha: [0, 1, 3]
  penalize: [both]
  configs: {qrdqn: cartpole-small, ppo: ppo-cartpole-small}
  loop: jax                     # PPO too: both programs compile once, on the two workers
  batch: entry                  # QR-DQN's 6 cells in one program
  values: [0.5, 0.7, 0.9, 1.0, 1.2, 1.4, 1.7, 2.0]
  episodes: 10
