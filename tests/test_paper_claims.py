"""herdrl.repro.paper_match (which setting made the paper's rows) and herdrl.repro.claims on hand-made
records, plus the claims against the paper's own tables."""
from __future__ import annotations

import pytest

from herdrl.repro import claims as cl
from herdrl.repro import paper_match as pm
from herdrl.repro import paper_values as pv
from herdrl.repro.stats import CaseArrays
from herdrl.sim.metrics import EpisodeRecord


def _records(n_success, n_collision, n_timeout, steps=44, heading=1.0, disc_every=0):
    out, case = [], 0
    for status, count in (("success", n_success), ("collision", n_collision),
                          ("timeout", n_timeout)):
        for _ in range(count):
            disc = 1 if disc_every and case % disc_every == 0 else 0
            out.append(EpisodeRecord(
                case=case, seed=2100 + case, status=status, steps=steps, nav_time=steps * 0.25,
                total_reward=0.0, discounted_return=0.0, average_return=0.0,
                discomfort_steps=disc, discomfort_count=disc, danger_dist_sum=0.1 * disc,
                min_separation=0.5, min_other_robot_dist=1.0, path_length=8.0,
                heading_change=heading, mean_abs_accel=0.0, mean_abs_jerk=0.1))
            case += 1
    return out


def test_paper_rates_imply_timeouts():
    entry = pv.paper_entry("II", "lstm-rl", "5H3O")  # 83.3 + 7.8: 8.9 % timeouts
    assert pm.paper_rates(entry)["timeout_rate"] == (8.9, 1)
    st2 = pv.paper_entry("I", "st2", "5H")  # 98.9 + 1.1 = 100: no -0.0
    assert str(pm.paper_rates(st2)["timeout_rate"][0]) == "0.0"


def test_setting_fit_exact_fits_and_neither():
    entry = pv.paper_entry("II", "lstm-rl", "5H3O")  # 83.3 / 7.8 / 8.9
    same = CaseArrays.from_records(_records(833, 78, 89, steps=int(11.672 / 0.25)))
    fit = pm.fit_setting(entry, "stop", same)
    assert fit.fits and fit.mean_abs_rate_diff == pytest.approx(0.0, abs=1e-9)
    walk = CaseArrays.from_records(_records(880, 115, 5))  # no timeouts: far off
    far = pm.fit_setting(entry, "new-goal", walk)
    assert not far.fits and far.diff["timeout_rate"] == pytest.approx(-8.4)
    match = pm.match_rows([entry], {("lstm-rl", "5H3O", "stop"): same,
                                    ("lstm-rl", "5H3O", "new-goal"): walk})[0]
    assert match.closer == "stop" and match.verdict == "fits stop only"
    both_far = pm.match_rows([entry], {("lstm-rl", "5H3O", s): walk for s in pm.SETTINGS})[0]
    assert both_far.verdict.startswith("fits neither")
    half = pm.match_rows([entry], {("lstm-rl", "5H3O", "stop"): same})[0]
    assert half.verdict == "not evaluated under new-goal"
    summary = pm.summary_by_table([match])
    assert [s["closer_rows"] for s in summary] == [0, 1]
    assert summary[1]["mean_abs_d_timeout_rate"] == pytest.approx(0.0, abs=1e-9)


def test_exact_needs_every_printed_digit():
    entry = pv.paper_entry("I", "her-drl", "5H")  # 99 / 1 / 10.415
    recs = _records(990, 10, 0, steps=42)  # 10.5 s: not 10.415
    assert not pm.fit_setting(entry, "new-goal", CaseArrays.from_records(recs)).exact


def test_claims_on_the_papers_own_tables():
    src = cl.PaperSource()
    verdicts = {c.key: cl.check(c, src).verdict for c in cl.CLAIMS}
    # what ../shared/paper/README.md works out from the tables
    assert verdicts["best-single"] == cl.CONTRADICTED  # HoR-DRL's DR, others' MD are better
    assert verdicts["best-multi"] == cl.SUPPORTED
    assert verdicts["at-gap-single"] == cl.CONTRADICTED  # 0.248 is the gap to LSTM-RL
    assert verdicts["at-gap-multi"] == cl.SUPPORTED
    assert verdicts["dr-single"] == verdicts["dr-multi"] == cl.SUPPORTED
    assert verdicts["at-lag"] == cl.SUPPORTED  # 0.772
    assert verdicts["decline"] == cl.CONTRADICTED  # LSTM-RL 5H3O -> 5H4O rises
    assert verdicts["her-vs-hor"] == cl.SUPPORTED
    assert verdicts["smooth-single"] == cl.NOT_EVALUATED
    text = cl.check(cl.CLAIMS[2], src).text
    assert "ST2" in text and "+0.377" in text


def _source(records_by_method, scenario="5H2O"):
    return cl.MeasuredSource("test", {(m, scenario): r for m, r in records_by_method.items()},
                             resamples=300)


def test_measured_pairwise_verdicts():
    her = _records(980, 20, 0, heading=0.5)
    hor = _records(900, 100, 0, heading=0.5)
    src = _source({"her-drl": her, "hor-drl": hor})
    claim = next(c for c in cl.CLAIMS if c.key == "her-vs-hor")
    found = cl.check(claim, src)
    # SR and CR resolved better; DR and MD have no discomfort steps at all: not better
    assert "SR: better than all" in found.text and "CR: better than all" in found.text
    assert found.verdict != cl.SUPPORTED
    reversed_src = _source({"her-drl": hor, "hor-drl": her})
    assert cl.check(claim, reversed_src).verdict == cl.CONTRADICTED
    close = _source({"her-drl": _records(951, 49, 0), "hor-drl": _records(950, 50, 0)})
    e = close.diff("her-drl", "hor-drl", "5H2O", "success_rate")
    assert not e.resolved and cl._direction(e, True) == cl.UNRESOLVED


def test_missing_method_is_not_evaluated():
    src = _source({"her-drl": _records(10, 0, 0)})
    found = cl.check(next(c for c in cl.CLAIMS if c.key == "her-vs-hor"), src)
    assert found.verdict == cl.NOT_EVALUATED and "HoR-DRL" in found.text


def test_a_method_the_source_may_leave_out_is_left_out_and_named():
    """Our sources have no ST2 yet: Table I's 'HeR-DRL has the best ...' is then checked
    against the other methods and says so; a claim about ST2 itself stays not evaluated."""
    her = [EpisodeRecord(**{**r.__dict__, "danger_dist_sum": 1.5 * r.danger_dist_sum})
           for r in _records(990, 10, 0, disc_every=20)]  # fewer and less close intrusions
    worse = {m: _records(950, 50, 0, disc_every=5) for m in cl.SINGLE if m != "st2"}
    records = {(m, "5H"): r for m, r in {"her-drl": her, **worse}.items()}
    best = next(c for c in cl.CLAIMS if c.key == "best-single")
    strict = cl.MeasuredSource("strict", records, resamples=300)
    assert cl.check(best, strict).verdict == cl.NOT_EVALUATED
    lenient = cl.MeasuredSource("lenient", records, resamples=300, may_leave_out=("st2",))
    found = cl.check(best, lenient)
    assert found.verdict == f"{cl.SUPPORTED} without ST2", found
    assert "ST2 left out: no ST2 result on 5H" in found.text
    # over seeds, ST2 with one seed (its others still training) is left out, saying why
    one_st2 = cl.SeedsSource("seeds", {**{k: [v, v] for k, v in records.items()},
                                       ("st2", "5H"): [_records(1000, 0, 0)]},
                             resamples=300, may_leave_out=("st2",))
    found = cl.check(best, one_st2)
    assert found.verdict == f"{cl.SUPPORTED} without ST2", found
    assert ("ST2 left out: 1 training seed(s) of ST2 on 5H; a seed-level estimate needs 2"
            in found.text)
    # the same claim, now with an ST2 better than HeR-DRL: not left out, and it decides
    records[("st2", "5H")] = _records(1000, 0, 0)
    with_st2 = cl.MeasuredSource("with", records, resamples=300, may_leave_out=("st2",))
    assert cl.check(best, with_st2).verdict == cl.CONTRADICTED
    # a method the source may not leave out is still missing; so is ST2 where it is the point
    del records[("st2", "5H")], records[("lm-sarl", "5H")]
    found = cl.check(best, cl.MeasuredSource("t", records, may_leave_out=("st2",)))
    assert found.verdict == cl.NOT_EVALUATED and "LM-SARL" in found.text
    second = next(c for c in cl.CLAIMS if c.key == "second-to-st2")
    assert cl.check(second, lenient).verdict == cl.NOT_EVALUATED
    seeds = cl.SeedsSource("seeds", {k: [v, v] for k, v in records.items()},
                           may_leave_out=("st2",))
    assert cl.check(best, seeds).verdict == cl.NOT_EVALUATED  # LM-SARL is missing there too


def test_smoothness_pairs_successful_cases():
    her = _records(100, 0, 0, heading=1.0)
    other = {m: _records(100, 0, 0, heading=2.0) for m in cl.SINGLE}
    src = cl.MeasuredSource("t", {(m, "5H"): r for m, r in {"her-drl": her, **other}.items()},
                            resamples=200)
    claim = next(c for c in cl.CLAIMS if c.key == "smooth-single")
    assert cl.check(claim, src).verdict == cl.SUPPORTED
    e = src.smooth_diff("her-drl", "lstm-rl", "5H", "heading_change")
    assert e.value == pytest.approx(-1.0) and e.low == e.high == pytest.approx(-1.0)


def test_claims_markdown_and_csv():
    rows = cl.check_all([cl.PaperSource()])
    text = cl.to_markdown(rows, "Claims", ["a note"])
    assert text.count("\n| ") == len(cl.CLAIMS) + 1 and "- a note" in text
    assert "#### What each source shows" in text
    csv_rows = cl.to_csv_rows(rows)
    assert csv_rows[0]["paper's table: verdict"] == cl.CONTRADICTED


# -- several training seeds -----------------------------------------------------------------

def _seeded(n_success, n_collision, n_timeout, heading=1.0, shift=0):
    """One seed's records, its outcomes rotated by `shift` cases (a different training)."""
    recs = _records(n_success, n_collision, n_timeout, heading=heading, disc_every=3)
    statuses = [r.status for r in recs]
    statuses = statuses[shift:] + statuses[:shift]
    return [EpisodeRecord(**{**r.__dict__, "status": s}) for r, s in zip(recs, statuses)]


def _same(a: cl.Estimate, b: cl.Estimate) -> bool:
    """Equal up to the rounding of a mean of identical copies."""
    return all(x == pytest.approx(y, rel=1e-12, abs=1e-12)
               for x, y in ((a.value, b.value), (a.low, b.low), (a.high, b.high)))


def test_seeds_source_with_copies_of_one_run_equals_the_single_run():
    her, hor = _seeded(90, 6, 4), _seeded(82, 12, 6, heading=1.5, shift=5)
    single = cl.MeasuredSource("one", {("her-drl", "5H2O"): her, ("hor-drl", "5H2O"): hor,
                                       ("her-drl", "5H3O"): hor}, resamples=300)
    seeds = cl.SeedsSource("copies", {("her-drl", "5H2O"): [her, her],
                                      ("hor-drl", "5H2O"): [hor, hor, hor],
                                      ("her-drl", "5H3O"): [hor, hor]}, resamples=300)
    for metric in ("success_rate", "collision_rate", "nav_time", "danger_frequency"):
        assert seeds.value("her-drl", "5H2O", metric) == \
            pytest.approx(single.value("her-drl", "5H2O", metric), rel=1e-12)
        assert _same(seeds.diff("her-drl", "hor-drl", "5H2O", metric),
                     single.diff("her-drl", "hor-drl", "5H2O", metric))
    assert _same(seeds.reduction("her-drl", "hor-drl", "5H2O", "danger_frequency"),
                 single.reduction("her-drl", "hor-drl", "5H2O", "danger_frequency"))
    assert _same(seeds.step("her-drl", "5H2O", "5H3O", "success_rate"),
                 single.step("her-drl", "5H2O", "5H3O", "success_rate"))
    assert seeds.smooth_diff("her-drl", "hor-drl", "5H2O", "heading_change").value == \
        pytest.approx(single.smooth_diff("her-drl", "hor-drl", "5H2O", "heading_change").value)


def test_seeds_source_widens_with_disagreeing_seeds_and_needs_two():
    her = [_seeded(90, 6, 4, shift=k) for k in range(3)]
    spread = [_seeded(n, 100 - n - 2, 2, shift=k) for k, n in enumerate((70, 85, 97))]
    hor = [_seeded(84, 10, 6, shift=k + 1) for k in range(3)]
    alike = cl.SeedsSource("alike", {("her-drl", "5H2O"): her, ("hor-drl", "5H2O"): hor},
                           resamples=400)
    apart = cl.SeedsSource("apart", {("her-drl", "5H2O"): spread, ("hor-drl", "5H2O"): hor},
                           resamples=400)
    narrow = alike.diff("her-drl", "hor-drl", "5H2O", "success_rate")
    wide = apart.diff("her-drl", "hor-drl", "5H2O", "success_rate")
    assert narrow.low <= narrow.value <= narrow.high and wide.low <= wide.value <= wide.high
    assert wide.high - wide.low > 1.5 * (narrow.high - narrow.low)
    one = cl.SeedsSource("one", {("her-drl", "5H2O"): her[:1], ("hor-drl", "5H2O"): hor})
    finding = cl.check(cl.CLAIMS[12], one)
    assert finding.verdict == cl.NOT_EVALUATED and "1 training seed(s) of HeR-DRL" in finding.text
