"""herdrl: a fast, faithful reproduction of HeR-DRL (heterogeneous relational deep RL for
decentralized multi-robot crowd navigation).

Docstrings and comments cite "reference §N": section N of docs/reference_behaviour.md, the
project's description of the behaviour it reproduces (seeding, ORCA, reward, actions,
observations, networks, metrics, and where herdrl departs from the authors' code on purpose).
"""

__version__ = "0.1.0"

# Before anything imports torch: on AMD CPUs with AVX-512, let MKL use its AVX-512 kernels
# (herdrl/util/mkl_on_amd.py says how, and when it does nothing).
from herdrl.util import mkl_on_amd as _mkl_on_amd  # noqa: E402

_mkl_on_amd.apply()
