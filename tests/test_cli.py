"""The command line: JSON cases, evaluation output files, one-line errors on bad input."""
import csv
import json
import subprocess
import sys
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
    (["cases", "--scenario", "5H2O", "--count", "0"], "argument --count: expected a positive integer, got '0'"),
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
    # a positional multi-robot model cannot run another agent count
    code, _, stderr = run_cli("evaluate", "--checkpoint", str(tmp_path / "ck/multi/HeR_DRL.pt"),
                              "--scenario", "6H2O", "--cases", "2")
    assert code == 2 and "cannot run scenario '6H2O'" in stderr
