"""The command line: JSON cases, evaluation output files, one-line errors on bad input."""
import csv
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from herdrl.cli import main


def run_cli(*args):
    proc = subprocess.run([sys.executable, "-m", "herdrl", *args], capture_output=True,
                          text=True, timeout=300)
    return proc.returncode, proc.stdout, proc.stderr


def test_cases_json(capsys):
    assert main(["cases", "--scenario", "5H2O", "--phase", "test", "--first", "0",
                 "--count", "2"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert [c["seed"] for c in data["cases"]] == [2100, 2101]
    case0 = data["cases"][0]
    assert case0["robot"] == {"start": [0.0, -4.0], "goal": [0.0, 4.0]}
    assert len(case0["humans"]) == 5 and len(case0["other_robots"]) == 2
    assert case0["humans"][0]["start"] == pytest.approx([1.817673, -3.689622], abs=1e-6)
    assert case0["other_robots"][1]["start"] == pytest.approx([-2.787531, 3.083873], abs=1e-6)


@pytest.mark.parametrize("args,message", [
    (["cases", "--scenario", "5X"], "cannot parse scenario '5X'"),
    (["cases", "--scenario", "0H0O"], "scenario '0H0O' has no humans: expected '<h>H'"),
    (["cases", "--scenario=-1H2O"], "cannot parse scenario '-1H2O'"),
    (["cases", "--scenario", "5H2O", "--first", "999", "--count", "2"], "out of range"),
    (["cases", "--scenario", "5H2O", "--count", "0"],
     "argument --count: expected a positive integer, got '0'"),
    (["cases", "--scenario", "5H40O"], "cannot be placed"),
    (["evaluate", "--policy", "orca", "--scenario", "5H", "--cases", "1001"], "out of range"),
    (["evaluate", "--policy", "sarl", "--scenario", "5H"], "invalid choice"),
    (["evaluate", "--policy", "orca", "--scenario", "5H", "--num-envs", "-3"],
     "argument --num-envs: expected a positive integer, got '-3'"),
])
def test_bad_input_gives_one_line_error(capsys, args, message):
    with pytest.raises(SystemExit) as exc:
        sys.exit(main(args))
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("herdrl: error: ") and message in err


def test_evaluate_orca_writes_results(tmp_path):
    out = tmp_path / "res.csv"
    code, stdout, stderr = run_cli("evaluate", "--policy", "orca", "--scenario", "5H2O",
                                   "--cases", "12", "--first", "5", "--num-envs", "4",
                                   "--humans-after-goal", "stop", "--out", str(out))
    assert code == 0, stderr
    assert "SR" in stdout and "12 episodes" in stdout
    rows = list(csv.DictReader(out.open()))
    assert [int(r["case"]) for r in rows] == list(range(5, 17))
    for col in ("case", "seed", "status", "nav_time", "total_reward", "discounted_return",
                "discomfort_steps", "min_separation", "path_length"):
        assert col in rows[0]
    assert {r["status"] for r in rows} <= {"success", "collision", "timeout"}
    assert [int(r["seed"]) for r in rows] == list(range(2105, 2117))
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["humans_after_goal"] == "stop" and meta["config"]["humans_after_goal"] == "stop"
    assert meta["git"] and meta["summary"]["episodes"] == 12
    assert meta["summary"]["success_rate"] == pytest.approx(
        sum(r["status"] == "success" for r in rows) / 12)


def test_import_authors_then_evaluate_checkpoint(shared_dir, tmp_path):
    ref = json.loads((Path(__file__).parent / "data" / "authors_reference.json").read_text())
    code, stdout, stderr = run_cli("import-authors", str(shared_dir / "authors_release"),
                                   "--out", str(tmp_path / "ck"))
    assert code == 0, stderr
    written = sorted(p.relative_to(tmp_path / "ck").as_posix() for p in
                     (tmp_path / "ck").rglob("*.pt"))
    assert len(written) == 14 and "multi/HeR_DRL.pt" in written
    out = tmp_path / "her.csv"
    code, stdout, stderr = run_cli("evaluate", "--checkpoint",
                                   str(tmp_path / "ck/multi/HeR_DRL.pt"),
                                   "--cases", "5", "--humans-after-goal", "stop", "--backend",
                                   "rvo2", "--profile", "authors", "--out", str(out))
    assert code == 0, stderr
    rows = list(csv.DictReader(out.open()))
    for row, want in zip(rows, ref["released_stop_humans"]["multi/HeR_DRL"]["cases"]):
        assert row["status"] == want["status"] and float(row["nav_time"]) == want["time"]
        assert float(row["total_reward"]) == pytest.approx(want["total_reward"], abs=1e-4)
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["method"] == "her-drl" and meta["profile"] == "authors"
    assert meta["scenario"] == "5H2O"
    # a positional multi-robot model is rebuilt for other counts where its weights fit them
    six = tmp_path / "six.csv"
    code, _, stderr = run_cli("evaluate", "--checkpoint", str(tmp_path / "ck/multi/HeR_DRL.pt"),
                              "--scenario", "6H2O", "--cases", "2", "--out", str(six))
    assert code == 0, stderr
    meta = json.loads(six.with_suffix(".json").read_text())
    assert (meta["scenario"], meta["trained_on"], meta["rebuilt_for"]) == ("6H2O", "5H2O", "6H2O")
    code, _, stderr = run_cli("evaluate", "--checkpoint", str(tmp_path / "ck/multi/HeR_DRL.pt"),
                              "--scenario", "5H1O", "--cases", "2")
    assert code == 2 and "cannot run scenario '5H1O'" in stderr  # no ORORI edge type


EVAL = ["evaluate", "--policy", "orca", "--scenario", "5H", "--cases", "2", "--num-envs", "1",
        "--no-progress"]


def _error_line(capsys, argv) -> str:
    """The one stderr line of a command that must fail with exit status 2."""
    with pytest.raises(SystemExit) as exc:
        sys.exit(main(argv))
    captured = capsys.readouterr()
    assert exc.value.code == 2 and captured.out == ""
    assert captured.err.count("\n") == 1 and captured.err.startswith("herdrl: error: ")
    return captured.err.removeprefix("herdrl: error: ").rstrip("\n")


def _files(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


@pytest.mark.parametrize("out,message", [
    ("adir", "argument --out: {tmp}/adir is a directory; expected a file path"),
    ("afile/r.csv", "argument --out: {tmp}/afile is a file, not a folder"),
    ("afile/deeper/r.csv", "argument --out: {tmp}/afile is a file, not a folder"),
    ("new/r.json", ("argument --out: expected the per-case .csv path (the .json with config and "
                    "summary is written beside it), got {tmp}/new/r.json")),
    ("new/", "argument --out: '{tmp}/new/' names a folder; expected a file path"),
    ("x" * 300 + ".csv", "argument --out: file name too long (304 bytes, at most 255)"),
    ("clash.csv", "argument --out: {tmp}/clash.json (where the summary .json goes) is a directory"),
])
def test_evaluate_rejects_an_unwritable_out_before_running(capsys, tmp_path, out, message):
    (tmp_path / "adir").mkdir()
    (tmp_path / "clash.json").mkdir()
    (tmp_path / "afile").write_text("keep")
    before = _files(tmp_path)
    err = _error_line(capsys, [*EVAL, "--out", f"{tmp_path}/{out}"])
    assert err.startswith(message.format(tmp=tmp_path))
    assert _files(tmp_path) == before and (tmp_path / "afile").read_text() == "keep"


@pytest.mark.skipif(not Path("/sys/kernel").is_dir(), reason="needs Linux sysfs")
def test_out_on_a_pseudo_file_system_is_refused_up_front(capsys):
    # root passes os.access there; only creating a file tells
    assert _error_line(capsys, [*EVAL, "--out", "/sys/r.csv"]) == (
        "argument --out: cannot write to /sys (Permission denied)")


def test_record_rejects_a_directory_out(capsys, tmp_path):
    assert _error_line(capsys, ["record", "--policy", "orca", "--scenario", "5H",
                                "--out", str(tmp_path)]) == (
        f"argument --out: {tmp_path} is a directory; expected a file path")
    assert _files(tmp_path) == []


@pytest.mark.parametrize("args,message", [
    (["--cases", "abc"], "argument --cases: expected a positive integer, got 'abc'"),
    (["--first", "-1"], "argument --first: expected an integer >= 0, got '-1'"),
    (["--safety-space", "nan"], ("argument --safety-space: expected a finite number >= 0 "
                                 "(metres, at most 10), got 'nan'")),
    (["--safety-space", "-0.1"], ("argument --safety-space: expected a finite number >= 0 "
                                  "(metres, at most 10), got '-0.1'")),
    (["--torch-seed", "x"], "argument --torch-seed: expected an integer in 0..9223372036854775807"),
    (["--cases", "100000"], ("argument --cases: out of range: the test phase has 1000 cases "
                             "(ids 0..999); from --first 0 at most 1000 fit, got 100000")),
    (["--first", "1000"], ("argument --first: out of range: the test phase has 1000 cases "
                           "(ids 0..999), got 1000")),
    (["--first", "990", "--cases", "20"], ("argument --cases: out of range: the test phase has "
                                           "1000 cases (ids 0..999); from --first 990 at most "
                                           "10 fit, got 20")),
])
def test_numbers_are_explained_in_the_flags_terms(capsys, args, message):
    err = _error_line(capsys, ["evaluate", "--policy", "orca", "--scenario", "5H", *args])
    assert err.startswith(message) and "_positive" not in err


def test_orca_without_a_scenario_names_the_flag(capsys):
    assert _error_line(capsys, ["evaluate", "--policy", "orca"]) == (
        "argument --scenario: required with --policy orca")


@pytest.mark.parametrize("content,reason", [
    (b"", "is not a herdrl checkpoint (empty file)"),
    (b"hello, not a checkpoint" * 20, ("is not a herdrl checkpoint (not a torch file: neither a "
                                       "zip archive nor a pickle)")),
    (b"PK\x03\x04" + b"\x00" * 100, ("is not a readable herdrl checkpoint (truncated or corrupt: "
                                     "its zip archive cannot be read)")),
    (b"\x80\x04\x95" + bytes(range(256)), ("is not a readable herdrl checkpoint (corrupt or not "
                                           "a torch file: ")),
])
def test_an_unreadable_checkpoint_is_one_line_with_the_reason(capsys, tmp_path, content,
                                                              reason):
    path = tmp_path / "model.pt"
    path.write_bytes(content)
    err = _error_line(capsys, ["evaluate", "--checkpoint", str(path), "--cases", "2",
                               "--out", str(tmp_path / "r.csv")])
    assert err.startswith(f"argument --checkpoint: {path} {reason}")
    assert "weights_only" not in err and _files(tmp_path) == ["model.pt"]


def test_a_training_state_given_as_checkpoint_is_explained(capsys, tmp_path):
    import numpy as np
    import torch

    path = tmp_path / "last.pt"
    torch.save({"rng": np.zeros(3)}, path)  # pickled objects, as in a last.pt
    err = _error_line(capsys, ["evaluate", "--checkpoint", str(path)])
    assert err.startswith(f"argument --checkpoint: {path} is not a readable herdrl checkpoint "
                          "(it holds pickled Python objects that a weights-only load refuses, "
                          "e.g. numpy.")
    assert "weights_only" not in err


TRACKED_CHECKPOINT = Path(__file__).resolve().parents[1] / "data/runs/5H2O/her-drl/seed0/best.pt"


@pytest.mark.skipif(not TRACKED_CHECKPOINT.is_file(), reason="the committed HeR-DRL run is absent")
def test_ctrl_c_is_one_line_exit_130_and_no_partial_file(tmp_path):
    out = tmp_path / "res" / "r.csv"
    child = subprocess.Popen(
        [sys.executable, "-m", "herdrl", "evaluate", "--checkpoint", str(TRACKED_CHECKPOINT),
         "--no-progress", "--out", str(out)],  # 1000 cases of a learned policy: ~30 s
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        # a shell that started pytest in the background may have left SIGINT ignored
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # noqa: PLW1509
    time.sleep(5)  # started and running episodes
    assert child.poll() is None, child.communicate()
    child.send_signal(signal.SIGINT)
    stdout, stderr = child.communicate(timeout=60)
    assert child.returncode == 130 and stderr == "herdrl: interrupted\n" and stdout == ""
    assert _files(tmp_path) == []


def test_atomic_writers_leave_the_old_file_or_the_new_one(tmp_path):
    from herdrl.util.atomic import atomic_path, atomic_write, atomic_write_text

    target = tmp_path / "f.csv"
    atomic_write_text(target, "old\n")

    def half_then_ctrl_c(fh):
        fh.write(b"new, but only ha")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(target, half_then_ctrl_c)
    with pytest.raises(KeyboardInterrupt), atomic_path(target) as tmp:
        tmp.write_text("new, but only ha")
        raise KeyboardInterrupt
    assert target.read_text() == "old\n" and _files(tmp_path) == ["f.csv"]
    with atomic_path(tmp_path / "new" / "g.rrd") as tmp:
        assert tmp.parent == tmp_path / "new" and tmp.name.startswith(".g.rrd.")
        tmp.write_text("whole")
    assert (tmp_path / "new" / "g.rrd").read_text() == "whole"
    long_name = tmp_path / ("y" * 250)  # the temp name stays within NAME_MAX
    atomic_write_text(long_name, "x")
    assert long_name.read_text() == "x" and len(_files(tmp_path)) == 4


def test_a_read_only_mount_is_refused_up_front(capsys, tmp_path, monkeypatch):
    import errno
    import tempfile

    def read_only(*args, **kwargs):  # what creating a file on a read-only mount raises
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(tempfile, "mkstemp", read_only)
    assert _error_line(capsys, [*EVAL, "--out", str(tmp_path / "r.csv")]) == (
        f"argument --out: cannot write to {tmp_path} (Read-only file system)")
