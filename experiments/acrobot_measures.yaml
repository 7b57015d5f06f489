# Acrobot-v1: the measures of experiments/cartpole_measures.yaml on the protocol of
# experiments/acrobot.yaml (train at link_length_1 = 1.0 m, test at 0.5-2.0 m), 5 seeds per
# variant. Domain randomisation draws link_length_1 uniformly from the test range each episode.
name: acrobot_measures
description: "QR-DQN: mean - alpha*std (alpha 0, 0.5), CVaR (beta 0.1, 0.25), Wang (eta -0.75), domain randomisation over 0.5-2.0 m at alpha 0; PPO; 5 seeds; link_length_1 0.5-2.0"
envs: [Acrobot-v1]
seeds: [0, 1, 2, 3, 4]
steps: 100000
evaluation:
  param: link_length_1
  values: "0.5:2.0:16"
  episodes: 20
algos:
  - algo: qrdqn
    config: acrobot
    alpha: [0, 0.5]             # risk-neutral, and the shipped study's best penalty
  - algo: qrdqn
    config: acrobot
    risk: cvar
    alpha: [0.1, 0.25]
  - algo: qrdqn
    config: acrobot
    risk: wang
    alpha: [-0.75]
  - algo: qrdqn
    config: acrobot
    label: acrobot-dr
    alpha: [0]
    randomize: {link_length_1: "0.5:2.0"}
  - algo: ppo
    config: ppo-acrobot
quick:
  seeds: [0, 1]
  steps: 30000
  values: [0.5, 0.7, 0.9, 1.0, 1.2, 1.4, 1.7, 2.0]
  episodes: 10
