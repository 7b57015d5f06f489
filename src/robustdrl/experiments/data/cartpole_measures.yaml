# CartPole-v1: the paper's mean - alpha*std against the field's risk measures and the standard
# robust-RL baseline, on the protocol of experiments/cartpole.yaml (train at pole length 1.0 m,
# test at 0.5-2.0 m), with 20 seeds per variant because one CartPole seed's final policy is close
# to a coin flip between 500 and a collapse. Domain randomisation trains over the test range itself
# (pole length drawn uniformly from 0.5-2.0 m each episode): it sees the test physics in training.
name: cartpole_measures
description: "QR-DQN: mean - alpha*std (alpha 0, 3), CVaR (beta 0.1, 0.25), Wang (eta -0.75), domain randomisation over 0.5-2.0 m at alpha 0; PPO; 20 seeds; pole_length 0.5-2.0"
envs: [CartPole-v1]
seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19]
steps: 50000
evaluation:
  param: pole_length
  values: "0.5:2.0:16"
  episodes: 20
algos:
  - algo: qrdqn
    config: cartpole
    alpha: [0, 3]               # risk-neutral, and the shipped study's best penalty
  - algo: qrdqn
    config: cartpole
    risk: cvar
    alpha: [0.1, 0.25]          # beta: the mean of the lowest 10% / 25% of the return distribution
  - algo: qrdqn
    config: cartpole
    risk: wang
    alpha: [-0.75]              # eta < 0: risk-averse (Dabney et al. 2018's Wang(-0.75))
  - algo: qrdqn
    config: cartpole
    label: cartpole-dr
    alpha: [0]
    randomize: {pole_length: "0.5:2.0"}
  - algo: ppo
    config: ppo-cartpole
    steps: 100000
quick:
  seeds: [0, 1]
  steps: 30000
  values: [0.5, 0.7, 0.9, 1.0, 1.2, 1.4, 1.7, 2.0]
  episodes: 10
