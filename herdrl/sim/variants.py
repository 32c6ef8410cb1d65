"""The two robot variants and the scenario each one is trained on.

A `single` robot shares the room with humans only; a `multi` robot also meets other robots.
Every trained model of a variant comes from one scenario, and Table I reports each variant on
that same scenario: 5 humans for single, 5 humans and 2 other robots for multi.
"""
from __future__ import annotations

VARIANTS: tuple[str, ...] = ("single", "multi")
TRAIN_SCENARIO: dict[str, str] = {"single": "5H", "multi": "5H2O"}
