"""The observation profiles a policy can build its input rows with (see observation.py).

Kept apart from observation.py, which needs torch, so that the command line can offer the
profiles as choices without importing torch.
"""
from __future__ import annotations

PROFILES: tuple[str, ...] = ("authors", "paper")
