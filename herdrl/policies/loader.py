"""A checkpoint file as the policy that acts in one scenario: the only place that decides
whether a checkpoint may run agent counts other than those it was trained on.

The rule follows from the models (herdrl.models):
- a single-robot model runs only scenarios without other robots, a multi-robot model only
  scenarios with some (its rows carry the category flag / the other robots' block);
- LSTM-RL, LM-SARL, ST2 and GAT-DRL read any number of rows, so they run any counts as they are;
- the multi-robot HeR-DRL / HoR-DRL models (and their -nocate ablations, herdrl.models.POSITIONAL)
  split their rows by position into H humans then O other robots, so they are rebuilt for the
  scenario's counts and the same state dict is loaded into them strictly. That works where the
  counts give the same weights (HeR-DRL's HHI / ORORI edge types exist only with more than one
  human / other robot); elsewhere it is a ValueError naming the scenario.

Table II evaluates the multi-robot checkpoints trained on 5H2O on 5H3O..8H2O this way, and the
CLI, the replays, Figure 5's trajectories and the results cache all load through `load_policy`.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from herdrl.models import OPTIONS, POSITIONAL, build_model
from herdrl.models.compiled_step import EVALUATION_COMPILED, use_compiled_inference
from herdrl.models.fast_dropout import use_fast_dropout
from herdrl.models.graph_conv import RelationalValueNet
from herdrl.models.relational_fused import use_chunked_inference
from herdrl.policies.checkpoints import read_checkpoint
from herdrl.policies.value_policy import ValuePolicy, value_policy_for
from herdrl.sim.config import Scenario
from herdrl.util.cores import check_threads


# top-2 Q gaps below this are settled with torch's layers (ValuePolicy.tie_margin): twice
# the compiled-vs-torch tolerance of tests/test_loader.py (1e-5 on random rows; on the released
# LM-SARL's evaluation inputs the largest difference seen was 1.3e-6). About 1 % of the
# environment-steps fall under it.
TIE_MARGIN = 2e-5


class CannotRun(ValueError):
    """A readable checkpoint that cannot run the scenario asked for (wrong variant, or weights
    that do not fit its agent counts)."""


@dataclass(frozen=True)
class LoadedPolicy:
    """What `load_policy` gives back: the acting policy and the facts about its checkpoint."""

    policy: ValuePolicy
    meta: dict  # the checkpoint's metadata (method, variant, humans, other_robots, profile, ...)
    scenario: Scenario  # the scenario the policy was loaded for
    trained_on: Scenario  # the counts the checkpoint was trained (or imported) with
    rebuilt: bool  # True: the model was rebuilt for `scenario`'s counts
    # a policy with dropout at test time (the authors' ST2): "hashed" (fast_dropout's masks,
    # through the compiled forward) or "torch" (torch's own Bernoulli masks); None: no dropout
    dropout_masks: str | None = None

    @property
    def rebuilt_for(self) -> str | None:
        """The scenario the model was rebuilt for, None where it runs as trained."""
        return str(self.scenario) if self.rebuilt else None


def _variant_fits(meta: dict, scenario: Scenario, what: str) -> None:
    multi = meta["variant"] == "multi"
    if multi != scenario.multi_robot:
        raise CannotRun(f"{what} is a {meta['variant']}-robot model; scenario '{scenario}' "
                         f"{'has no' if multi else 'has'} other robots")


def _first_line(err: BaseException) -> str:
    """The line of an error that says what is wrong (for torch's load_state_dict errors the
    first detail, not the 'Error(s) in loading state_dict' header)."""
    lines = [line.strip() for line in str(err).strip().splitlines() if line.strip()] or [""]
    if len(lines) > 1 and lines[0].startswith("Error(s) in loading state_dict"):
        return lines[1][:200]
    return lines[0][:200]


def load_policy(checkpoint: Path | str, scenario: Scenario | str | None = None,
                profile: str | None = None, *, what: str | None = None,
                compiled: bool = True, threads: int = 1) -> LoadedPolicy:
    """Load `checkpoint` (a herdrl .pt file) as the greedy value policy for `scenario` (None:
    the scenario it was trained on) with the observation `profile` (None: the checkpoint's).

    `compiled` (default): LM-SARL, GAT-DRL, LSTM-RL and ST2 compute their values through the
    compiled float32 forward (herdrl.models.compiled_step.EVALUATION_COMPILED, 1.5-3x faster
    evaluation than torch's layers on 2 threads, benchmarks/eval_speed.py; it agrees with
    torch's to ~1e-5, tests/test_loader.py). For a
    deterministic policy the environments whose two best actions are within TIE_MARGIN are
    recomputed with torch's layers, so the choices are torch's (ValuePolicy.tie_margin). The
    authors' ST2, which keeps dropout on at test time, then draws its masks from
    fast_dropout's hash (seeded from torch's generator) instead of torch's Bernoulli sampler:
    the same dropout, other random draws (dropout_masks "hashed"; ~4x faster evaluation).
    False keeps torch's layers and torch's masks. Other methods always use torch's.
    `threads`: how many threads share out the compiled forward's chunks (the values are the
    same bits whatever the count; ~1.5-1.8x faster with 2 on a 2-core machine). HeR/HoR-DRL's
    compiled forward (bitwise torch's) then runs in chunks too, where that gives one call's
    bits (relational_fused.chunks_exact).

    See the module docstring for which counts a model can run. A file that is not a complete
    herdrl checkpoint, a variant that does not match the scenario, or weights that do not fit
    its counts raise ValueError (FileNotFoundError for a missing file; CannotRun, a ValueError,
    for the last two); `what` names the checkpoint in those messages (default
    'checkpoint <path>').
    """
    threads = check_threads(threads)
    path = Path(checkpoint)
    what = what or f"checkpoint {path}"
    payload = read_checkpoint(path)
    meta = payload["meta"]
    method, variant = meta["method"], meta["variant"]
    try:
        trained = Scenario(int(meta["humans"]), int(meta["other_robots"]))
    except (TypeError, ValueError) as err:
        raise ValueError(f"{path}: its meta gives no valid agent counts ({_first_line(err)})") \
            from None
    target = trained if scenario is None else Scenario.parse(scenario)
    _variant_fits(meta, target, what)
    rebuild = method in POSITIONAL and variant == "multi" and target != trained
    counts = target if rebuild else trained
    try:
        options = {k: meta[k] for k in OPTIONS.get(method, ()) if k in meta}
        model = build_model(method, variant, counts.humans, counts.other_robots, **options)
        model.load_state_dict(payload["state_dict"], strict=True)
    except (TypeError, KeyError, RuntimeError, ValueError) as err:
        if rebuild:
            raise CannotRun(f"{what}: {method} splits its input rows by position and its "
                             f"weights trained on {trained} do not fit {target}, so it cannot "
                             f"run scenario '{target}' ({_first_line(err)})") from None
        raise ValueError(f"{path}: its weights do not rebuild a {method} {variant}-robot model "
                         f"({type(err).__name__}: {_first_line(err)})") from None
    profile = profile or meta.get("profile", "paper")
    # The authors never call eval(): their ST2 keeps dropout on at test time (reference §9.7). No
    # other model has dropout or batch norm, so the mode matters for ST2 only.
    model.train(method == "st2" and profile == "authors")
    policy = value_policy_for(model, method, variant, profile)
    masks = None
    if model.training:  # stochastic: a near-tie is settled by the draw, not by torch's layers
        masks = "torch"
        if compiled and use_compiled_inference(model, "float32", EVALUATION_COMPILED,
                                               threads=threads):
            use_fast_dropout(model)  # a forward with gradients (torch's layers) draws the same
            masks = "hashed"
    elif compiled and use_compiled_inference(model, "float32", EVALUATION_COMPILED,
                                             threads=threads):
        policy.tie_margin = TIE_MARGIN
    elif compiled and isinstance(model, RelationalValueNet):  # one call's bits (chunks_exact)
        use_chunked_inference(model, threads)
    return LoadedPolicy(policy, dict(meta), target, trained, rebuild, masks)
