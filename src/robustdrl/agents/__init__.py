"""Agents: one file per algorithm, TQC and SAC on the soft actor-critic core of
:mod:`robustdrl.agents.soft_actor_critic`. ``ALGOS`` maps the CLI's ``--algo`` names to classes."""

from robustdrl.agents.base import Agent, OffPolicyAgent
from robustdrl.agents.ppo import PPO, PPOConfig
from robustdrl.agents.qrdqn import QRDQN, QRDQNConfig
from robustdrl.agents.sac import SAC, SACConfig
from robustdrl.agents.tqc import TQC, TQCConfig
from robustdrl.registry import ALGOS, register_algo

for _name, _cls in (("qrdqn", QRDQN), ("tqc", TQC), ("sac", SAC), ("ppo", PPO)):
    register_algo(_name, _cls)

__all__ = ["ALGOS", "PPO", "PPOConfig", "QRDQN", "SAC", "TQC", "Agent", "OffPolicyAgent", "QRDQNConfig", "SACConfig", "TQCConfig"]
