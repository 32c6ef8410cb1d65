"""herdrl: a fast, faithful reproduction of HeR-DRL (heterogeneous relational deep RL for
decentralized multi-robot crowd navigation)."""

__version__ = "0.1.0"
