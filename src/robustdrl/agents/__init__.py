"""Agents: one file per algorithm. ``ALGOS`` maps the CLI's ``--algo`` names to classes."""

from robustdrl.agents.base import Agent, OffPolicyAgent
from robustdrl.agents.qrdqn import QRDQN, QRDQNConfig

ALGOS: dict[str, type[Agent]] = {"qrdqn": QRDQN}

__all__ = ["ALGOS", "QRDQN", "Agent", "OffPolicyAgent", "QRDQNConfig"]
