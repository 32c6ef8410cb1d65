"""Tests for herdrl.sim.orca against canonical RVO2 fixtures and the pyrvo bindings."""
from __future__ import annotations

import collections
import json
import sys

import numpy as np
import pytest

from herdrl.sim.orca import OrcaParams, _neighbors_and_lines, compute_velocities

VEL_TOL = 1e-4  # m/s per component (fixtures README, "Suggested tolerances")


def _params(p: dict) -> OrcaParams:
    return OrcaParams(p["time_step"], p["neighbor_dist"], p["max_neighbors"], p["time_horizon"])


@pytest.fixture(scope="module")
def single_step(orca_fixtures):
    with open(orca_fixtures / "single_step.json") as f:
        return json.load(f)["cases"]


@pytest.fixture(scope="module")
def rollouts(orca_fixtures):
    with open(orca_fixtures / "rollouts.json") as f:
        return json.load(f)["rollouts"]


def _pyrvo_or_skip():
    return pytest.importorskip("pyrvo", reason="pyrvo (RVO2 bindings) not installed: "
                                               "pip install --no-deps pyrvo==0.4.3")


# ------------------------------------------------------------------------------- single step

def test_single_step_fixture(single_step):
    """Every unflagged agent within 1e-4 of RVO2; >= 97 % of all agents."""
    groups = collections.defaultdict(list)
    for case in single_step:
        key = (len(case["pos"]),) + tuple(sorted(case["params"].items()))
        groups[key].append(case)

    failures, n_total, n_match, n_flagged, n_flagged_match, n_exact = [], 0, 0, 0, 0, 0
    for cases in groups.values():
        params = _params(cases[0]["params"])
        stack = lambda key: np.array([c[key] for c in cases], dtype=np.float64)  # noqa: E731
        got = compute_velocities(stack("pos"), stack("vel"), stack("radius"),
                                 stack("max_speed"), stack("pref_vel"), params=params)
        want = np.array([c["expected"]["new_vel"] for c in cases], np.float32).astype(np.float64)
        err = np.abs(got - want).max(axis=-1)
        for c, case in enumerate(cases):
            flags = case["agent_info"]["precision_sensitive"]
            for a, e in enumerate(err[c]):
                ok = bool(e <= VEL_TOL)
                n_total += 1
                n_match += ok
                n_exact += bool(e == 0)
                if flags[a]:
                    n_flagged += 1
                    n_flagged_match += ok
                elif not ok:
                    failures.append(f"case {case['id']} ({case['kind']}/{case.get('sub')}) "
                                    f"agent {a}: got {got[c, a]}, RVO2 {want[c, a]}, err {e:.2e}")
    print(f"\nsingle step: {n_match}/{n_total} within {VEL_TOL} ({100 * n_match / n_total:.2f} %), "
          f"{n_exact} bit-exact; flagged precision_sensitive matching: "
          f"{n_flagged_match}/{n_flagged}")
    assert not failures, f"{len(failures)} unflagged agents differ:\n" + "\n".join(failures[:50])
    assert n_match / n_total >= 0.97


def test_diag_neighbours_and_lines(orca_fixtures, single_step):
    """Neighbour lists and ORCA lines equal RVO2's (7-digit fixture) for unflagged agents."""
    with open(orca_fixtures / "single_step_diag.json") as f:
        diag = {c["id"]: c for c in json.load(f)["cases"]}
    failures, n_checked = [], 0
    for case in single_step:
        ref = diag[case["id"]]
        got = _neighbors_and_lines(case["pos"], case["vel"], case["radius"],
                                   params=_params(case["params"]))
        for a, (nbrs, lines) in enumerate(got):
            if case["agent_info"]["precision_sensitive"][a]:
                continue
            n_checked += 1
            where = f"case {case['id']} ({case['kind']}) agent {a}"
            if nbrs.tolist() != ref["neighbors"][a]:
                failures.append(f"{where}: neighbours {nbrs.tolist()} != {ref['neighbors'][a]}")
                continue
            want = np.array([[np.nan if x is None else x for x in line]
                             for line in ref["orca_lines"][a]], dtype=np.float64).reshape(-1, 4)
            if not np.allclose(lines, want, rtol=1e-6, atol=1e-6, equal_nan=True):
                failures.append(f"{where}: lines {lines.tolist()} != {want.tolist()}")
    assert n_checked > 19000
    assert not failures, f"{len(failures)} agents differ:\n" + "\n".join(failures[:30])


def test_nan_lines_are_ignored(single_step):
    """Cases tagged nan_orca_line: our lines carry NaNs too, and the velocities match."""
    cases = [c for c in single_step if "nan_orca_line" in c["tags"]]
    assert cases
    for case in cases:
        got_lines = _neighbors_and_lines(case["pos"], case["vel"], case["radius"],
                                         params=_params(case["params"]))
        assert any(np.isnan(lines).any() for _, lines in got_lines), case["id"]
        got = compute_velocities(case["pos"], case["vel"], case["radius"], case["max_speed"],
                                 case["pref_vel"], params=_params(case["params"]))
        np.testing.assert_allclose(got, case["expected"]["new_vel"], atol=VEL_TOL, rtol=0)


# ------------------------------------------------------------------------------- rollouts

def _rollout_tolerance(r):
    return np.maximum(1e-4, 3 * np.asarray(r["f32_f64_max_pos_dev"]))


def test_centralized_rollouts(rollouts):
    """One simulator for all agents, positions integrated in float32 like RVO2."""
    checked = 0
    for r in rollouts:
        if r["mode"] != "centralized" or max(r["f32_f64_max_pos_dev"]) > 1e-2:
            continue
        params = _params(r["params"])
        dt = np.float32(params.time_step)
        pos = np.array(r["init_pos"], np.float32)
        vel = np.array(r["init_vel"], np.float32)
        tol = _rollout_tolerance(r)
        for t in range(r["n_steps"]):
            vel = compute_velocities(pos, vel, r["radius"], r["max_speed"], r["pref_vel"][t],
                                     params=params).astype(np.float32)
            pos = pos + vel * dt  # float32 arithmetic
            err = np.abs(pos.astype(np.float64) - np.array(r["pos"][t], np.float32)).max()
            assert err <= tol[t], f"rollout {r['id']} step {t}: position error {err:.2e}"
        checked += 1
    assert checked >= 55


def test_decentralized_rollouts(rollouts):
    """CrowdNav per-agent simulators: equivalent to one all-visible call (others' pref and
    max speed do not affect the ego); positions integrated in float64."""
    checked = 0
    for r in rollouts:
        if r["mode"] != "decentralized" or max(r["f32_f64_max_pos_dev"]) > 1e-2:
            continue
        params = _params(r["params"])
        n = r["n_agents"]
        goals = np.array(r["goals"], np.float64)
        pos = np.array(r["init_pos"], np.float64)
        vel = np.array(r["init_vel"], np.float64)
        vmax = np.full(n, r["max_speed_ego"])
        tol = _rollout_tolerance(r)
        for t in range(r["n_steps"]):
            to_goal = goals - pos
            dist = np.linalg.norm(to_goal, axis=1, keepdims=True)
            pref = np.where(dist > 1, to_goal / np.maximum(dist, 1e-12), to_goal)
            np.testing.assert_allclose(pref, r["pref_vel"][t], atol=1e-6)
            vel = compute_velocities(pos, vel, r["radius"], vmax, pref, params=params)
            pos = pos + vel * params.time_step
            err = np.abs(pos - np.array(r["pos"][t])).max()
            assert err <= tol[t], f"rollout {r['id']} step {t}: position error {err:.2e}"
        checked += 1
    assert checked >= 25


# ------------------------------------------------------------------------------- vs pyrvo

def _random_scene(rng, n):
    half = rng.choice([1.0, 4.0])  # packed (overlaps, linearProgram3) or spread out
    pos = rng.uniform(-half, half, (n, 2))
    radii = np.where(rng.random(n) < 0.5, 0.31, rng.uniform(0.15, 0.5, n))
    vmax = np.where(rng.random(n) < 0.5, 1.0, rng.uniform(0.3, 2.0, n))
    ang = rng.uniform(0, 2 * np.pi, (2, n))
    vel = (rng.uniform(0, 1.3, n) * vmax)[:, None] * np.stack([np.cos(ang[0]), np.sin(ang[0])], 1)
    pref = rng.uniform(0, 1.5, n)[:, None] * np.stack([np.cos(ang[1]), np.sin(ang[1])], 1)
    pref[rng.random(n) < 0.2] = 0.0
    return pos, vel, radii, vmax, pref


def test_property_against_pyrvo():
    """Random scenes, with and without visibility masks: numba vs the real RVO2."""
    _pyrvo_or_skip()
    rng = np.random.default_rng(12345)
    n_total = n_match = 0
    mismatches = []
    for scene in range(200):
        n = int(rng.integers(2, 13))
        pos, vel, radii, vmax, pref = _random_scene(rng, n)
        params = OrcaParams(time_step=float(rng.choice([0.1, 0.25])),
                            neighbor_dist=float(rng.choice([3.0, 10.0])),
                            max_neighbors=int(rng.choice([3, 10])),
                            time_horizon=float(rng.choice([2.0, 5.0])))
        for visible in (None, rng.random((n, n)) < 0.6):
            a = compute_velocities(pos, vel, radii, vmax, pref, visible, params, "numba")
            b = compute_velocities(pos, vel, radii, vmax, pref, visible, params, "rvo2")
            err = np.abs(a - b).max(axis=-1)
            n_total += n
            n_match += int((err <= VEL_TOL).sum())
            mismatches += [(scene, visible is not None, i, float(err[i]))
                           for i in np.flatnonzero(err > VEL_TOL)]
    print(f"\nnumba vs pyrvo: {n_match}/{n_total} agents within {VEL_TOL}; "
          f"mismatches (scene, masked, agent, err): {mismatches[:20]}")
    assert n_match >= 0.99 * n_total


def test_rvo2_backend_matches_fixture_sample(single_step):
    """The rvo2 backend itself reproduces the canonical outputs (sample of cases)."""
    _pyrvo_or_skip()
    for case in single_step[::25]:
        got = compute_velocities(case["pos"], case["vel"], case["radius"], case["max_speed"],
                                 case["pref_vel"], params=_params(case["params"]),
                                 backend="rvo2")
        np.testing.assert_allclose(got, case["expected"]["new_vel"], atol=VEL_TOL, rtol=0,
                                   err_msg=f"case {case['id']}")


# ------------------------------------------------------------------------------- API

def test_batch_shapes_and_visibility():
    """Leading batch dims, no batch dim, visible=None == all-True, mask broadcasting."""
    rng = np.random.default_rng(0)
    scenes = [_random_scene(rng, 5) for _ in range(6)]
    pos, vel, radii, vmax, pref = (np.stack(x).reshape((2, 3) + x[0].shape) for x in zip(*scenes))
    out = compute_velocities(pos, vel, radii, vmax, pref)
    assert out.shape == (2, 3, 5, 2) and out.dtype == np.float64
    np.testing.assert_array_equal(out, out.astype(np.float32))
    single = compute_velocities(pos[1, 2], vel[1, 2], radii[1, 2], vmax[1, 2], pref[1, 2])
    np.testing.assert_array_equal(single, out[1, 2])
    all_true = compute_velocities(pos, vel, radii, vmax, pref, visible=np.ones((5, 5), bool))
    np.testing.assert_array_equal(all_true, out)
    # An agent that sees nobody just takes its (clipped) preferred velocity.
    alone = compute_velocities(pos, vel, radii, vmax, pref, visible=np.zeros((5, 5), bool))
    speed = np.linalg.norm(pref, axis=-1)
    clipped = pref * np.minimum(1, vmax / np.maximum(speed, 1e-12))[..., None]
    np.testing.assert_allclose(alone, clipped, atol=1e-6)


def test_exact_symmetric_head_on_breaks_to_the_right():
    """Perfect head-on: both agents sidestep to their own right (det == 0 -> right leg)."""
    out = compute_velocities([[-2.0, 0.0], [2.0, 0.0]], [[1.0, 0.0], [-1.0, 0.0]],
                             [0.31, 0.31], [1.0, 1.0], [[1.0, 0.0], [-1.0, 0.0]])
    assert out[0, 1] < 0 < out[1, 1]
    np.testing.assert_array_equal(out[0], -out[1])


@pytest.mark.parametrize("kwargs, match", [
    (dict(radii=np.ones((3, 4))), r"radii has shape \(3, 4\)"),
    (dict(velocities=np.zeros((3, 5, 3))), r"velocities has shape \(3, 5, 3\)"),
    (dict(positions=np.zeros((3, 5))), r"expected \(\.\.\., N, 2\)"),
    (dict(positions=np.zeros((3, 0, 2)), velocities=np.zeros((3, 0, 2)),
          pref_velocities=np.zeros((3, 0, 2)), radii=np.zeros((3, 0)),
          max_speeds=np.zeros((3, 0))), "at least one agent"),
    (dict(visible=np.ones((3, 4, 4), bool)), "visible has shape"),
    (dict(visible=np.ones((3, 5, 5), int)), "boolean"),
    (dict(backend="cuda"), "unknown backend 'cuda'"),
    (dict(params=OrcaParams(time_step=0.0)), "time_step"),
    (dict(params=OrcaParams(max_neighbors=-1)), "max_neighbors"),
    (dict(radii=-np.ones((3, 5))), "radii must be >= 0"),
    (dict(pref_velocities=np.full((3, 5, 2), np.nan)), "pref_velocities contains non-finite"),
    (dict(positions=np.full((3, 5, 2), np.inf)), "positions contains non-finite"),
])
def test_bad_input_raises_value_error(kwargs, match):
    args = dict(positions=np.zeros((3, 5, 2)) + np.arange(5)[:, None],
                velocities=np.zeros((3, 5, 2)), radii=np.full((3, 5), 0.3),
                max_speeds=np.ones((3, 5)), pref_velocities=np.zeros((3, 5, 2)))
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        compute_velocities(**args)


def test_missing_pyrvo_message(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrvo", None)  # makes `import pyrvo` raise ImportError
    with pytest.raises(ImportError, match=r"pip install --no-deps pyrvo==0\.4\.3"):
        compute_velocities([[0.0, 0.0]], [[0.0, 0.0]], [0.3], [1.0], [[1.0, 0.0]],
                           backend="rvo2")
