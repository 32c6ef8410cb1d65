"""Property-based fuzzing of the command line (Hypothesis): whatever the arguments, a command
either succeeds (exit 0, with whole, valid outputs) or fails with exactly one line
`herdrl: error: ...` (exit 2) having written nothing.

Only cheap commands are drawn: `cases`, `evaluate --policy orca` on at most 2 cases,
`evaluate --checkpoint` on a file of random bytes, and `train --resume` on a last.pt of random
bytes (which must fail before training); output paths are drawn among good and bad ones
(a directory, a path under a file, a .json, /sys, names too long, random names) inside a fresh
temporary folder. The main function runs in-process (no interpreter start per example).
"""
from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import tempfile
from pathlib import Path

from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st

from herdrl.cli import main

EXAMPLES = 52  # drawn, besides the 8 explicit examples below

# Half of the examples draw every argument from its valid values, the others one argument
# from its bad values; --out is drawn good or bad independently: examples both succeed and
# fail, on every argument.
GOOD_SCENARIOS = st.builds(
    lambda h, o, form: form.format(h=h, o=o).replace("0O", "").replace("0o", ""),
    st.integers(1, 12), st.integers(0, 4), st.sampled_from(["{h}H{o}O", "{h}h{o}o", " {h}H{o}O "]))
BAD_SCENARIOS = st.one_of(
    st.sampled_from(["0H", "0H0O", "5X", "-1H2O", "5H40O", "", "H", "5H2", "5h-2o", "1e3H",
                     "٣H", "-h"]),
    st.text(alphabet="0123456789HOho x-.", max_size=3),
)
BAD_NUMBERS = st.one_of(
    st.sampled_from(["abc", "", " ", "1e3", "nan", "inf", "-inf", "-0", "+2", " 3", "0x10",
                     "1_0", "2.5", "٣", "99999999999999999999999", "-1", "0", "100000", "-h"]),
    st.text(alphabet="0123456789.-+e nai", max_size=4),
    st.integers(-3, 10**6).map(str),
)
# for counts of cases: never a valid large count (a long run); int() also reads '٣' and ' 1'
BAD_COUNTS = st.one_of(
    st.sampled_from(["0", "-1", "abc", "", " ", "2.5", "nan", "inf", "1e3", "-h", "+2", " 1",
                     "0x10", "٣", "99999999999999999999999", "1001"]),
    st.text(alphabet=".-+e nai", max_size=3),
    st.integers(-3, 0).map(str),
)
BAD_FLOATS = st.one_of(st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=False).map(repr), BAD_NUMBERS)
# where --out points, relative to the example's folder (None: no --out)
OUTS = st.one_of(
    st.sampled_from([None, "r.csv", "sub/dir/r.csv", "r", " b.CSV",  # good
                     "adir", "afile/r.csv", "afile/x/r.csv", "r.json", "r.JSON", "new/",  # bad
                     "", "x" * 300 + ".csv", "/sys/r.csv", "clash.csv"]),
    # mostly good, sometimes a folder ("a/", "a/.")
    st.text(alphabet="ab./ _", min_size=1, max_size=8).filter(lambda t: ".." not in t))


def _flag(name: str, value) -> list[str]:
    """--name value, or --name=value for a value argparse would take for an option."""
    if value is None:
        return []
    value = str(value)
    return [f"{name}={value}"] if value.startswith("-") else [name, value]


def _out_flag(folder: Path, out) -> list[str]:
    if out is None:
        return []
    if out.startswith("/sys"):
        return ["--out", out]
    return _flag("--out", f"{folder}/{out}" if out else "")


def _optional(values):
    return st.one_of(st.none(), values)


OPTIONAL_INT = _optional(st.integers(0, 998))


def _options(draw, fields: dict) -> dict:
    """A value per flag: all valid half of the time, else one flag drawn from its bad values."""
    bad = draw(st.sampled_from([None] * len(fields) + list(fields)))
    return {flag: draw(pair[1] if flag == bad else pair[0]) for flag, pair in fields.items()}


def _argv(values: dict) -> list[str]:
    return [token for flag, value in values.items() for token in _flag(flag, value)]


@st.composite
def command_lines(draw):
    """(kind, options, --out relative to the example's folder or None, bytes of the file the
    command reads: the checkpoint, or the run's last.pt)."""
    kind = draw(st.sampled_from(["cases", "orca", "orca", "orca", "checkpoint", "train"]))
    scenario = (GOOD_SCENARIOS, BAD_SCENARIOS)
    if kind == "cases":
        return kind, _argv(_options(draw, {
            "--scenario": scenario,
            "--phase": (st.sampled_from([None, "test", "val", "train"]),
                        st.sampled_from(["bogus", "TEST", ""])),
            "--first": (_optional(st.integers(0, 997)), BAD_NUMBERS),
            "--count": (_optional(st.integers(1, 3)), BAD_COUNTS)})), None, b""
    if kind == "train":
        return kind, _argv(_options(draw, {
            "--policy": (st.sampled_from(["her-drl", "lm-sarl"]),
                         st.sampled_from(["no-such-net", "", "-h"])),
            "--scenario": scenario,
            "--seed": (_optional(st.integers(0, 4294)), BAD_NUMBERS),
            "--episodes": (_optional(st.integers(1, 10**5)), BAD_NUMBERS)})), None, \
            draw(st.binary(max_size=64))
    fields = {
        "--scenario": scenario,
        "--cases": (st.integers(1, 2), st.one_of(st.just("100000"), BAD_COUNTS)),
        "--first": (OPTIONAL_INT, st.one_of(st.sampled_from(["999", "1000"]), BAD_NUMBERS)),
        "--phase": (st.sampled_from([None, "test", "val"]), st.sampled_from(["train", "bogus"])),
        "--num-envs": (_optional(st.integers(1, 4)), BAD_NUMBERS),
        "--humans-after-goal": (st.sampled_from([None, "stop", "new-goal"]),
                                st.sampled_from(["x", ""])),
        "--torch-seed": (_optional(st.integers(0, 2**63 - 1)),
                         st.one_of(st.just(2**63), BAD_NUMBERS))}
    if kind == "orca":
        fields["--safety-space"] = (_optional(st.floats(0, 10, allow_subnormal=False)), BAD_FLOATS)
    opts = _argv(_options(draw, fields))
    out = draw(OUTS)  # independently of the rest
    data = b"" if kind == "orca" else (
        draw(st.sampled_from([b"", b"PK\x03\x04", b"\x80\x02", b"\x80\x04\x95"]))
        + draw(st.binary(max_size=200)))  # random bytes: never a checkpoint
    return kind, opts, out, data


def _command(kind: str, opts: list[str], out, data: bytes, folder: Path) -> list[str]:
    """The argv of a drawn command line; writes the file it reads into `folder`."""
    if kind == "cases":
        return ["cases", *opts]
    if kind == "train":  # a last.pt that never loads: no training
        (folder / "run").mkdir()
        (folder / "run" / "last.pt").write_bytes(data)
        return ["train", *opts, "--out", str(folder / "run"), "--resume", "--no-progress"]
    if kind == "orca":
        who = ["--policy", "orca"]
    else:
        (folder / "model.pt").write_bytes(data)
        who = ["--checkpoint", str(folder / "model.pt")]
    return ["evaluate", *who, *opts, "--no-progress", *_out_flag(folder, out)]


def _tree(folder: Path) -> dict:
    return {str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else None)
            for p in folder.rglob("*")}


def _run(argv) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse
            code = exc.code
    return code, out.getvalue(), err.getvalue()


def _check_success(argv, folder: Path, before: dict, stdout: str) -> None:
    added = sorted(set(_tree(folder)) - set(before))
    if argv[0] == "cases":
        data = json.loads(stdout)
        count = int(argv[argv.index("--count") + 1]) if "--count" in argv else 1
        assert len(data["cases"]) == count and not added
        return
    assert stdout.splitlines()[1].endswith("episodes")
    cases = int(argv[argv.index("--cases") + 1])
    if "--out" not in argv:
        assert not added, added
        return
    path = Path(argv[argv.index("--out") + 1])
    rows = list(csv.DictReader(path.open()))
    assert len(rows) == cases
    meta = json.loads(path.with_suffix(".json").read_text())
    assert meta["summary"]["episodes"] == cases and meta["results_csv"] == path.name
    files = {p for p in added if (folder / p).is_file()}
    assert files == {str(path.relative_to(folder)), str(path.with_suffix(".json")
                                                        .relative_to(folder))}, added


GOOD_ORCA = ["--scenario", "5H", "--cases", "2", "--num-envs", "2"]


def _orca_out(out):
    return example(("orca", GOOD_ORCA, out, b""))


@settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(command_lines())
# each bad --out once (random draws cluster): they must fail before the evaluation runs
@_orca_out("adir")
@_orca_out("afile/x/r.csv")
@_orca_out("r.json")
@_orca_out("new/")
@_orca_out("x" * 300 + ".csv")
@_orca_out("/sys/r.csv")
@_orca_out("clash.csv")
@_orca_out("sub/dir/r.csv")
def test_any_command_line_succeeds_whole_or_fails_in_one_line(command):
    kind, opts, out, data = command
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        (folder / "adir").mkdir()
        (folder / "clash.json").mkdir()
        (folder / "afile").write_text("keep")
        argv = _command(kind, opts, out, data, folder)
        before = _tree(folder)
        cwd = os.getcwd()
        os.chdir(folder)  # a stray relative path would land here, and be seen
        try:
            code, stdout, stderr = _run(argv)
        finally:
            os.chdir(cwd)
        event(f"{kind}: exit {code}")  # pytest --hypothesis-show-statistics
        if code == 0:
            assert kind in ("cases", "orca"), (argv, stdout, stderr)
            _check_success(argv, folder, before, stdout)
        else:
            assert code == 2, (argv, code, stderr)
            assert stderr.count("\n") == 1 and stderr.startswith("herdrl: error: "), (argv,
                                                                                      stderr)
            assert "Traceback" not in stderr and "weights_only" not in stderr
            assert _tree(folder) == before, (argv, stderr)
