"""The authors' released checkpoints in our simulator reproduce their per-case outcomes.

References (tests/data/authors_reference.json) are the outcomes of the authors' released code
run unmodified (reference §14.2): test cases 0-4 of all 14 checkpoints, released config =
humans stop at their goal; first 12 actions of cases 0 and 1; single LSTM-RL, cases 1-20, the
authors' own log; HeR-DRL with non-stop humans (reference §5).
`authors` profile, the real RVO2 backend.
"""
import json
from dataclasses import replace
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from herdrl.policies.observation import ObservationSpec  # noqa: E402
from herdrl.policies.value_policy import ValuePolicy  # noqa: E402
from herdrl.sim.config import EnvConfig  # noqa: E402
from herdrl.sim.env import VecCrowdEnv  # noqa: E402
from herdrl.sim.rollout import run_episodes  # noqa: E402

REF = json.loads((Path(__file__).parent / "data" / "authors_reference.json").read_text())
STOP = replace(EnvConfig(), humans_after_goal="stop")
NONSTOP = replace(EnvConfig(), humans_after_goal="new-goal")


def authors_policy(shared_dir, key):
    authors = pytest.importorskip("herdrl.policies.authors")
    variant, folder = key.split("/")
    method = authors.AUTHORS_MODELS[(variant, folder)]
    path = shared_dir / "authors_release" / variant / folder / "best_val.pth"
    model = authors.load_authors_model(path, method, variant).eval()
    spec = ObservationSpec("authors", multi=(variant == "multi"),
                           category=not method.endswith("nocate"))
    return ValuePolicy(model, spec, name=key), ("5H2O" if variant == "multi" else "5H")


DETERMINISTIC = [k for k, v in REF["released_stop_humans"].items() if not v["stochastic"]]


@pytest.mark.parametrize("key", DETERMINISTIC)
def test_released_checkpoints_cases_0_to_4(shared_dir, key):
    policy, scenario = authors_policy(shared_dir, key)
    records = run_episodes(policy, scenario, range(5), config=STOP, orca_backend="rvo2",
                           num_envs=5, progress=False)
    for rec, ref in zip(records, REF["released_stop_humans"][key]["cases"]):
        got = (rec.status, rec.nav_time, rec.discomfort_steps)
        assert got == (ref["status"], ref["time"], ref["discomfort_steps"]), (key, rec.case)
        assert rec.total_reward == pytest.approx(ref["total_reward"], abs=1e-4), (key, rec.case)
        assert rec.discounted_return == pytest.approx(ref["discounted_return"], abs=1e-4)


def first_actions(policy, scenario, case, config, steps=12):
    env = VecCrowdEnv(1, scenario, config, orca_backend="rvo2")
    env.reset([case], phase="test")
    actions = []
    while len(actions) < steps and not env.done.all():
        a = policy.act(env.observe(), env.lookahead())
        env.step(a)
        actions.append(int(a[0]))
    return actions


@pytest.mark.parametrize("key", DETERMINISTIC)
def test_released_checkpoints_first_actions(shared_dir, key):
    policy, scenario = authors_policy(shared_dir, key)
    for case in ("0", "1"):
        want = REF["first_actions"][key][case]
        assert first_actions(policy, scenario, int(case), STOP, len(want)) == want, (key, case)


def test_single_lstm_cases_1_to_20_match_the_authors_log(shared_dir):
    policy, scenario = authors_policy(shared_dir, "single/LSTM_RL")
    ref = REF["single_lstm_cases_1_20"]
    records = run_episodes(policy, scenario, range(1, 21), config=STOP, orca_backend="rvo2",
                           num_envs=20, progress=False)
    for rec in records:
        r = ref[str(rec.case)]
        assert (rec.status, rec.nav_time) == (r["status"], r["time"]), rec.case
        assert rec.discounted_return == pytest.approx(r["discounted_return"], abs=1e-5)


@pytest.mark.parametrize("key", ["single/HeR_DRL", "multi/HeR_DRL"])
def test_nonstop_humans_outcomes(shared_dir, key):
    policy, scenario = authors_policy(shared_dir, key)
    ref = REF["nonstop_her_cases_0_19"][key]
    records = run_episodes(policy, scenario, range(20), config=NONSTOP, orca_backend="rvo2",
                           num_envs=20, progress=False)
    for rec in records:
        r = ref[str(rec.case)]
        assert (rec.status, rec.nav_time) == (r["status"], r["time"]), (key, rec.case)
        assert rec.total_reward == pytest.approx(r["total_reward"], abs=1e-4), (key, rec.case)


COMPILED = [k for k in DETERMINISTIC if k.split("/")[1] in ("SARL", "GAT_DRL", "LSTM_RL")]
FOLDERS_CSV = Path(__file__).resolve().parents[1] / "data" / "results" / "authors_release"


@pytest.mark.parametrize("key", COMPILED)
def test_compiled_forward_keeps_the_released_outcomes(shared_dir, key):
    """Evaluation's default compiled float32 forward with near-ties settled by torch's layers
    (load_policy) gives the released checkpoints the reference outcomes of cases 0-4 and,
    under the results' setting (numba ORCA, new-goal humans), the committed per-case results
    of the first 64 test cases, which torch's layers produced."""
    import csv

    from herdrl.models.compiled_step import (
        EVALUATION_COMPILED,
        compiled_available,
        use_compiled_inference,
    )
    from herdrl.policies.loader import TIE_MARGIN

    policy, scenario = authors_policy(shared_dir, key)
    if not compiled_available(policy.model):
        pytest.skip("this torch build's sgemm_ cannot serve the compiled forward")
    assert use_compiled_inference(policy.model, methods=EVALUATION_COMPILED, threads=2)
    policy.tie_margin = TIE_MARGIN
    records = run_episodes(policy, scenario, range(5), config=STOP, orca_backend="rvo2",
                           num_envs=5, progress=False)
    for rec, ref in zip(records, REF["released_stop_humans"][key]["cases"]):
        got = (rec.status, rec.nav_time, rec.discomfort_steps)
        assert got == (ref["status"], ref["time"], ref["discomfort_steps"]), (key, rec.case)
    variant, folder = key.split("/")
    with open(FOLDERS_CSV / f"{variant}_{folder}_new-goal_numba.csv") as fh:
        committed = list(csv.DictReader(fh))[:64]
    records = run_episodes(policy, scenario, range(64), config=NONSTOP, num_envs=64,
                           progress=False)
    for rec, row in zip(records, committed):
        assert (rec.status, rec.steps) == (row["status"], int(row["steps"])), (key, rec.case)
        assert rec.total_reward == pytest.approx(float(row["total_reward"]), abs=1e-9)
