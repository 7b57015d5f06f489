"""Agents: one file per algorithm, TQC, SAC, TD3, M2TD3, RARL, NR-MDP and PR-MDP on the actor-critic core of
:mod:`robustdrl.agents.actor_critic`. ``ALGOS`` maps the CLI's ``--algo`` names to classes."""

from robustdrl.agents.base import Agent, DistributionalAgent
from robustdrl.agents.m2td3 import M2TD3, M2TD3Config
from robustdrl.agents.nrmdp import NRMDP, PRMDP, NRMDPConfig, PRMDPConfig
from robustdrl.agents.off_policy import OffPolicyAgent
from robustdrl.agents.ppo import PPO, PPOConfig
from robustdrl.agents.qrdqn import QRDQN, QRDQNConfig
from robustdrl.agents.rarl import RARL, RARLConfig
from robustdrl.agents.sac import SAC, SACConfig
from robustdrl.agents.td3 import TD3, TD3Config
from robustdrl.agents.tqc import TQC, TQCConfig
from robustdrl.registry import ALGOS

__all__ = ["ALGOS", "M2TD3", "M2TD3Config", "NRMDP", "NRMDPConfig", "PRMDP", "PRMDPConfig", "PPO", "PPOConfig", "QRDQN", "RARL", "RARLConfig", "SAC", "TQC", "Agent", "DistributionalAgent", "OffPolicyAgent", "QRDQNConfig", "SACConfig", "TD3", "TD3Config", "TQCConfig"]
