"""Value networks V: rotated rows (B, N, D) -> (B,), one module per method (reference §9).

Rows are the agents in order humans, then other robots; each row is the rotated joint state of
reference §8.2 (columns 0..5 the robot's self part, the rest the agent's). D = 13 single-robot,
14 multi-robot (category flag last), 13 for the multi *-nocate* ablations. ST2 takes three
stacked frames (B, 3, N, D).

    build_model("her-drl", "multi", humans=5, other_robots=2)
"""
from __future__ import annotations

from torch import nn

from herdrl.sim.variants import VARIANTS

METHODS: tuple[str, ...] = ("her-drl", "her-drl-nocate", "hor-drl", "hor-drl-nocate",
                            "lm-sarl", "lstm-rl", "st2", "gat-drl")
MULTI_ONLY: tuple[str, ...] = ("her-drl-nocate", "hor-drl-nocate")
# Methods whose multi variant splits rows positionally into humans then other robots.
POSITIONAL: tuple[str, ...] = ("her-drl", "her-drl-nocate", "hor-drl", "hor-drl-nocate")
# Constructor options a method accepts besides the agent counts (kept in checkpoint meta).
OPTIONS: dict[str, tuple[str, ...]] = {"st2": ("authors_attention",)}
FRAMES: dict[str, int] = {"st2": 3}  # stacked frames per input; 1 for every other method


def input_dim(method: str, variant: str) -> int:
    """D, the row length the method's `variant` takes."""
    check_names(method, variant)
    return 13 if variant == "single" or method.endswith("-nocate") else 14


def check_names(method: str, variant: str) -> None:
    """Raise ValueError unless `method` has a `variant` variant."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; accepted methods: {', '.join(METHODS)}")
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; expected one of {', '.join(VARIANTS)}")
    if variant == "single" and method in MULTI_ONLY:
        raise ValueError(f"{method} has no single-robot variant (the category flag exists "
                         "only in the multi-robot state)")


def check_method(method: str, variant: str, humans: int, other_robots: int) -> None:
    """Raise ValueError unless (method, variant, humans, other_robots) can be built."""
    check_names(method, variant)
    if int(humans) != humans or humans < 1:
        raise ValueError(f"{method} needs at least one human, got humans={humans!r}")
    if int(other_robots) != other_robots or other_robots < 0:
        raise ValueError(f"other_robots must be a non-negative integer, got {other_robots!r}")
    if variant == "single" and other_robots:
        raise ValueError(f"{method} single: the single-robot variant has no other robots "
                         f"(got other_robots={other_robots}); use variant 'multi'")
    if variant == "multi" and method in POSITIONAL and other_robots < 1:
        raise ValueError(f"{method} multi needs at least one other robot "
                         "(use the single variant for humans only)")


def build_model(method: str, variant: str, humans: int, other_robots: int,
                **options) -> nn.Module:
    """A freshly initialised value network for `method` ('single' or 'multi' variant).

    options: st2 takes authors_attention (default True). The returned module has
    `herdrl_config` = dict(method, variant, humans, other_robots, **options).
    """
    check_method(method, variant, humans, other_robots)
    unknown = set(options) - set(OPTIONS.get(method, ()))
    if unknown:
        raise ValueError(f"{method} takes no option(s) {sorted(unknown)}; "
                         f"accepted: {list(OPTIONS.get(method, ())) or 'none'}")
    humans, other_robots = int(humans), int(other_robots)
    base = method.removesuffix("-nocate")
    category = not method.endswith("-nocate")
    if base == "her-drl":
        from herdrl.models.her_drl import HeRDRL
        model = HeRDRL(variant, humans, other_robots, category=category)
    elif base == "hor-drl":
        from herdrl.models.hor_drl import HoRDRL
        model = HoRDRL(variant, humans, other_robots, category=category)
    elif method == "lm-sarl":
        from herdrl.models.lm_sarl import LMSARL
        model = LMSARL(variant, humans, other_robots)
    elif method == "lstm-rl":
        from herdrl.models.lstm_rl import LSTMRL
        model = LSTMRL(variant, humans, other_robots)
    elif method == "gat-drl":
        from herdrl.models.gat_drl import GATDRL
        model = GATDRL(variant, humans, other_robots)
    else:
        from herdrl.models.st2 import ST2
        options = {"authors_attention": True, **options}
        model = ST2(variant, humans, other_robots, **options)
    model.herdrl_config = dict(method=method, variant=variant, humans=humans,
                               other_robots=other_robots, **options)
    return model


def num_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
