"""The settings of one training run (`TrainConfig`), and how a saved run's settings come back.

Seed k's episode e trains on case k * 10^6 + e of phase "train" (herdrl.learn.train's module
docstring, choice 7), so a seed's episodes and its seed number are bounded together.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

from herdrl.learn.updates import BACKWARDS, PRECISIONS
from herdrl.sim.config import TRAIN_CASE_CAPACITY, EnvConfig, RewardConfig, Scenario
from herdrl.sim.metrics import GAMMA

TRAIN_CASES_PER_SEED = 1_000_000


@dataclass(frozen=True)
class TrainConfig:
    """Everything that defines a run (the paper's / the authors' defaults, reference §10)."""

    method: str = "her-drl"
    scenario: str = "5H2O"  # given as text or a Scenario; kept as text (asdict, last.pt)
    seed: int = 0
    episodes: int | None = None  # None: 10,000 single-robot, 15,000 multi-robot
    num_envs: int = 16
    profile: str = "paper"
    gamma: float = GAMMA
    learning_rate: float = 1e-3
    batch_size: int = 100
    batches_per_episode: int = 50
    capacity: int = 100_000
    epsilon_start: float = 0.5
    epsilon_end: float = 0.1
    epsilon_decay_episodes: int = 4000
    target_update_episodes: int = 500
    val_every: int = 500
    val_cases: int = 100
    log_every: int = 100
    checkpoint_every: int = 100
    mask_terminal: bool = True
    backward: str = "auto"  # herdrl.learn.updates: "fused" (else "kernel") for HeR/HoR under "auto"
    # the learning step's (and the trainer's acting) matrix products: "bfloat16" (float32
    # accumulation and master weights) exists for LM-SARL's and ST2's compiled steps only
    precision: str = "float32"
    val_workers: int = 1  # validate in a second process (0: in this one); same results
    threads: int = 1
    env: EnvConfig = field(default_factory=EnvConfig)

    def __post_init__(self) -> None:
        sc = Scenario.parse(self.scenario)  # a Scenario (the command line's) passes through
        object.__setattr__(self, "scenario", str(sc))
        self.__dict__["parsed_scenario"] = sc  # cached_property's slot: parsed only here
        if self.episodes is None:
            object.__setattr__(self, "episodes", 15_000 if sc.multi_robot else 10_000)
        for name in ("episodes", "num_envs", "batch_size", "capacity", "val_every", "log_every",
                     "checkpoint_every", "target_update_episodes", "threads"):
            if getattr(self, name) < 1:
                raise ValueError(f"TrainConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.episodes >= TRAIN_CASES_PER_SEED:
            raise ValueError(f"at most {TRAIN_CASES_PER_SEED - 1} episodes per seed")
        if not 0 <= self.seed <= max_train_seed(self.episodes):
            raise ValueError(f"TrainConfig.seed must be in 0..{max_train_seed(self.episodes)} "
                             f"(training cases run out), got {self.seed}")
        if not 1 <= self.val_cases <= 1000:
            raise ValueError(f"val_cases must be in 1..1000, got {self.val_cases}")
        if self.val_workers not in (0, 1):
            raise ValueError(f"TrainConfig.val_workers must be 0 or 1, got {self.val_workers}")
        if self.backward not in BACKWARDS:
            raise ValueError(f"TrainConfig.backward must be one of {BACKWARDS}, "
                             f"got {self.backward!r}")
        if self.precision not in PRECISIONS:
            raise ValueError(f"TrainConfig.precision must be one of {PRECISIONS}, "
                             f"got {self.precision!r}")
        if self.precision != "float32" and (self.method not in ("lm-sarl", "st2")
                                            or self.backward not in ("auto", "compiled")):
            raise ValueError(f"precision {self.precision!r} exists for LM-SARL's and ST2's "
                             f"compiled steps only, not {self.method} with backward "
                             f"{self.backward!r}")

    @property
    def model_options(self) -> dict:
        """build_model options of this run's network. ST2's attention follows the profile
        (docs/methods.md, reference §9.7): the authors' uniform attention under 'authors', real
        multi-head attention under 'paper'."""
        return {"authors_attention": self.profile == "authors"} if self.method == "st2" else {}

    @cached_property
    def parsed_scenario(self) -> Scenario:
        """The scenario as a Scenario (parsed once, in __post_init__)."""
        return Scenario.parse(self.scenario)

    @property
    def variant(self) -> str:
        return "multi" if self.parsed_scenario.multi_robot else "single"

    def epsilon(self, episode: int) -> float:
        if episode >= self.epsilon_decay_episodes:
            return self.epsilon_end
        frac = episode / self.epsilon_decay_episodes
        return self.epsilon_start + (self.epsilon_end - self.epsilon_start) * frac

    def train_case(self, episode: int) -> int:
        return self.seed * TRAIN_CASES_PER_SEED + episode


def max_train_seed(episodes: int) -> int:
    """The largest seed whose training cases k * 10^6 + e, e < episodes, all exist."""
    return (TRAIN_CASE_CAPACITY - episodes) // TRAIN_CASES_PER_SEED


# Settings a resumed run may change: they change no result, only the speed or the resume points.
RESUME_OVERRIDES = ("threads", "val_workers", "checkpoint_every")


def check_resume_overrides(overrides: dict) -> None:
    """A ValueError unless every name in `overrides` is one of RESUME_OVERRIDES."""
    unknown = set(overrides) - set(RESUME_OVERRIDES)
    if unknown:
        raise ValueError(f"a resumed run keeps its settings; only {RESUME_OVERRIDES} may "
                         f"change, not {sorted(unknown)}")


def saved_config(saved: dict, **overrides) -> TrainConfig:
    """The TrainConfig of a saved run (asdict of it, as last.pt keeps it), with `overrides`
    (RESUME_OVERRIDES only) applied. A run saved before the learning-step choice existed
    trained with autograd."""
    check_resume_overrides(overrides)
    settings = dict(saved)
    env = dict(settings["env"])
    env["reward"] = RewardConfig(**env["reward"])
    settings["env"] = EnvConfig(**env)
    settings.setdefault("backward", "autograd")
    settings.setdefault("precision", "float32")  # saved before bfloat16 existed
    settings.update(overrides)
    return TrainConfig(**settings)
