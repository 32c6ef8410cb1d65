"""herdrl: a fast, faithful reproduction of HeR-DRL (heterogeneous relational deep RL for
decentralized multi-robot crowd navigation).

Docstrings and comments cite "reference §N": section N of docs/reference_behaviour.md, the
project's description of the behaviour it reproduces (seeding, ORCA, reward, actions,
observations, networks, metrics, and where herdrl departs from the authors' code on purpose).
"""

__version__ = "0.1.0"
