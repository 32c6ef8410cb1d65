"""The campaign runner (herdrl/campaign.py): plan files, run status, and a tiny plan run end to
end through submitit's local executor, killed mid-way and resumed."""
from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from herdrl import campaign
from herdrl.campaign import PlanError, Run, parse_plan, read_plan, run_status
from herdrl.cli import build_parser, main
from herdrl.policies import registry
from herdrl.sim.config import Scenario
from herdrl.sim.settings import EvalSettings
from herdrl.util.atomic import folder_lock

ROOT = Path(__file__).resolve().parents[1]
PLAN = ROOT / "campaign" / "plan.toml"
FAST = ("her-drl", "hor-drl", "her-drl-nocate", "hor-drl-nocate")


def test_the_committed_plan_is_the_papers_campaign():
    plan = read_plan(PLAN)
    runs = plan.runs
    assert len(runs) == 48 and len(set(runs)) == 48  # the paper's 42 and GAT-DRL's 6
    count = {}
    for r in runs:
        count[r.scenario, r.profile] = count.get((r.scenario, r.profile), set()) | {r.method}
        assert r.seed in (0, 1, 2) and r.settings == ()  # the full schedule, trainer defaults
    assert count["5H", "paper"] == {"lstm-rl", "lm-sarl", "st2", "hor-drl", "her-drl",
                                    "gat-drl"}
    assert count["5H2O", "paper"] == {"lstm-rl", "lm-sarl", "st2", "hor-drl-nocate", "hor-drl",
                                      "her-drl-nocate", "her-drl", "gat-drl"}
    assert count["5H2O", "authors"] == {"her-drl", "hor-drl"}
    # the fast methods first, ST2 last
    first_slow = next(i for i, r in enumerate(runs) if r.method not in FAST)
    assert all(r.method not in FAST for r in runs[first_slow:])
    assert {r.method for r in runs[-6:]} == {"st2"}
    for r in runs:
        if r.profile == "paper":  # the trainer's default folder, where the tables find "ours"
            assert r.folder == registry.run_dir(r.method, r.scenario, r.seed) and r.registered
        else:  # out of registry.find's sight (data/runs/<scenario>/<method>/seed*)
            assert r.folder == (registry.RUNS_DIR / r.scenario / r.method / "authors-profile"
                                / f"seed{r.seed}") and not r.registered
    ev = plan.evaluation
    assert (ev.cases, ev.st2_cases, ev.settings, ev.table2) == (1000, 1000,
                                                                ("new-goal", "stop"), True)
    multi = next(r for r in runs if r.scenario == "5H2O" and r.method == "her-drl")
    assert len(ev.targets(multi)) == 14
    assert EvalSettings(Scenario(8, 2), "stop", cases=1000) in ev.targets(multi)
    st2 = next(r for r in runs if r.scenario == "5H" and r.method == "st2")
    assert ev.targets(st2) == [EvalSettings(Scenario(5), "new-goal", cases=1000),
                               EvalSettings(Scenario(5), "stop", cases=1000)]


def test_a_runs_train_arguments_are_the_train_command():
    run = Run("her-drl", "5H2O", 1, "authors", Path("/x/seed1"), (("episodes", 40),),
              (("checkpoint_every", 5),))
    args = build_parser().parse_args(run.train_args())
    assert (args.command, args.policy, str(args.scenario), args.seed, args.profile) == \
        ("train", "her-drl", "5H2O", 1, "authors")
    assert (args.episodes, args.checkpoint_every, args.out, args.resume, args.no_progress) == \
        (40, 5, "/x/seed1", True, True)


GOOD = """
runs_dir = "runs"
[[group]]
scenario = "3H1O"
methods = ["her-drl"]
seeds = [0]
"""


@pytest.mark.parametrize("text, message", [
    ('[[group]]\nscenario = "5H"\nmethods = ["her-drll"]\nseeds = [0]\n',
     "group 1: unknown method 'her-drll'"),
    ('[[group]]\nscenario = "5X2"\nmethods = ["her-drl"]\nseeds = [0]\n',
     "group 1: bad scenario '5X2'"),
    ('[[group]]\nscenarios = ["5H", "5h"]\nmethods = ["her-drl"]\nseeds = [0]\n',
     "group 1: duplicate run 5H her-drl seed0 (already in group 1)"),
    (('[[group]]\nscenario = "5H"\nmethods = ["her-drl"]\nseeds = [0]\n'
      '[[group]]\nscenario = "5H"\nmethods = ["lm-sarl", "her-drl"]\nseeds = [1, 0]\n'),
     "group 2: duplicate run 5H her-drl seed0 (already in group 1)"),
    ('[[group]]\nscenario = "5H"\nmethods = ["her-drl-nocate"]\nseeds = [0]\n',
     "group 1: her-drl-nocate on 5H"),
    ('[[group]]\nscenario = "5H"\nmethods = ["her-drl"]\nseeds = [0]\nseed = 1\n',
     "group 1: unknown key 'seed'"),
    ('[[group]]\nprofile = "author"\nscenario = "5H"\nmethods = ["her-drl"]\nseeds = [0]\n',
     "group 1: unknown profile 'author'"),
    ('[[group]]\nscenario = "5H"\nmethods = ["her-drl"]\nseeds = [-1]\n',
     "group 1: seeds must be integers >= 0"),
    ('[[group]]\nscenario = "5H"\nmethods = []\nseeds = [0]\n',
     "group 1: methods must be a non-empty list"),
    ('[[group]]\nscenario = "5H"\nmethods = ["her-drl"]\nseeds = [0]\nepisodes = "10"\n',
     "group 1: episodes must be an integer"),
    ('[[group]]\nscenario = "5H"\nmethods = ["her-drl"]\nseeds = [0]\nepisodes = 50\n',
     "episodes = 50 differ from the trainer's defaults"),
    (('[defaults]\nhumans_after_goal = "stop"\n'
      '[[group]]\nscenario = "5H"\nmethods = ["her-drl"]\nseeds = [0]\n'),
     "humans_after_goal = 'stop' differ from the trainer's defaults"),
    (('[evaluate]\nsettings = ["go"]\n[[group]]\nscenario = "5H"\nmethods = ["her-drl"]\n'
      'seeds = [0]\n'), "[evaluate]: settings must list some of new-goal, stop"),
    ('runs = 3\n', "unknown key 'runs'"),
    ('runs_dir = "x"\n', "no [[group]] of runs"),
    ('[[group]\n', "not valid TOML"),
])
def test_plan_mistakes_are_named(text, message):
    with pytest.raises(PlanError, match="^plan.toml") as err:
        parse_plan(text, "plan.toml")
    assert message in str(err.value)


def test_settings_off_the_defaults_need_a_runs_dir_of_their_own(tmp_path):
    plan = parse_plan(GOOD + "episodes = 8\nval_cases = 2\nthreads = 1\n", tmp_path / "p.toml")
    (run,) = plan.runs
    assert run.folder == tmp_path / "runs" / "3H1O" / "her-drl" / "seed0"
    assert run.settings == (("episodes", 8), ("val_cases", 2)) and not run.registered
    assert run.options == (("threads", 1),)


def test_the_command_line_names_a_bad_plan_in_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[[group]]\nscenario = "5H"\nmethods = ["nope"]\nseeds = [0]\n')
    assert main(["campaign", str(bad), "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("herdrl: error: bad.toml group 1: unknown method 'nope'")
    assert err.count("\n") == 1
    assert main(["campaign", str(tmp_path / "missing.toml")]) == 2
    assert "no plan file" in capsys.readouterr().err


def _write(folder: Path, config_episodes=None, train=(), val=(), best=False, last=False):
    folder.mkdir(parents=True, exist_ok=True)
    if config_episodes:
        (folder / "config.json").write_text(json.dumps({"train": {"episodes": config_episodes}}))
    if train:
        (folder / "train_log.csv").write_text(
            "episode,wall_time_s\n" + "".join(f"{e},{w}\n" for e, w in train))
    if val:
        (folder / "val_log.csv").write_text("episode,best\n" + "".join(f"{e},1\n" for e in val))
    for name, want in (("best.pt", best), ("last.pt", last)):
        if want:
            (folder / name).write_bytes(b"x")


def test_run_status_and_eta(tmp_path):
    run = Run("her-drl", "5H2O", 0, "paper", tmp_path / "r")
    assert run_status(run).state == "not started" and run_status(run).total == 15_000
    _write(run.folder, 15_000, train=[(100, 50.0), (200, 100.0)], val=[0], best=True,
           last=True)
    status = run_status(run)
    assert (status.state, status.episode, status.resumable) == ("partial", 200, True)
    assert status.eta_s() == pytest.approx(14_800 * 0.5)
    assert status.describe() == "episode 200 of 15000"
    _write(run.folder, 15_000, val=[0, 500, 15_000])
    assert run_status(run).state == "finished"
    assert campaign._duration(7400) == "2h03m" and campaign._duration(59) == "59s"


def test_the_slurm_script_is_one_array_of_at_most_workers_jobs(tmp_path):
    slurm = campaign.Slurm(partition="cpu", time_min=600, cpus=2, mem_gb=6,
                           setup=("module load python",), extra=(("account", "proj"),))
    text = campaign.sbatch_preview(tmp_path, slurm, workers=3, count=42)
    for line in ("#SBATCH --array=0-41%3", "#SBATCH --partition=cpu", "#SBATCH --time=600",
                 "#SBATCH --cpus-per-task=2", "#SBATCH --mem=6GB", "#SBATCH --account=proj",
                 "#SBATCH --signal=USR2@90", "module load python", "submitit.core._submit"):
        assert line in text, line


def test_a_rerun_watches_the_slurm_jobs_still_queued(tmp_path, monkeypatch):
    import submitit

    states = {"7_0": "PENDING", "7_1": "COMPLETED", "7_2": "CANCELLED by 12"}

    class FakeJob:
        def __init__(self, folder, job_id):
            self.job_id, self.state = job_id, states[job_id]

    monkeypatch.setattr(submitit, "SlurmJob", FakeJob)
    runs = [Run("her-drl", "5H", k, "paper", tmp_path / f"seed{k}") for k in range(4)]
    campaign._record_submitted(tmp_path, {runs[0]: FakeJob(None, "7_0"),
                                          runs[1]: FakeJob(None, "7_1")})
    campaign._record_submitted(tmp_path, {runs[2]: FakeJob(None, "7_2")})  # merged
    found = [campaign._slurm_job_still_there(tmp_path, r) for r in runs]
    assert found[0].job_id == "7_0" and found[1:] == [None, None, None]


def test_a_job_trains_once_and_names_a_plan_that_contradicts_its_run(tmp_path):
    tiny = (("episodes", 2), ("log_every", 2), ("num_envs", 2), ("val_cases", 1),
            ("val_every", 2))
    run = Run("her-drl", "3H1O", 0, "paper", tmp_path / "seed0", tiny, (("val_workers", 0),))
    off = campaign.Evaluation(enabled=False)
    assert campaign.execute(run, off, log=lambda text: None)["outcome"] == "trained"
    assert run_status(run).state == "finished"
    assert campaign.execute(run, off, log=lambda text: None)["outcome"] == "already trained"
    with folder_lock(run.folder):  # another process on it: the job leaves it alone
        assert campaign.execute(run, off)["outcome"] == "busy"
    (run.folder / "val_log.csv").unlink()  # no longer finished: it would resume ...
    longer = Run(run.method, run.scenario, 0, "paper", run.folder,
                 (("episodes", 4), *tiny[1:]), run.options)
    with pytest.raises(RuntimeError, match="training failed: herdrl: error: argument "
                                           "--episodes: the run in .* was started with "
                                           "--episodes 2"):
        campaign.execute(longer, off, log=lambda text: None)  # ... but not with other settings


# -- end to end: submitit's local executor, killed and resumed ------------------------------

TINY_PLAN = """
runs_dir = "runs"
[defaults]
num_envs = 2
val_every = 4
val_cases = 2
log_every = 2
checkpoint_every = 2
val_workers = 0
[evaluate]
cases = 2
settings = ["new-goal"]
table2 = false
[[group]]
scenario = "3H1O"
methods = ["her-drl"]
seeds = [0]
episodes = 4
[[group]]
scenario = "3H1O"
methods = ["her-drl"]
seeds = [1]
episodes = 30
"""


def _rows(folder: Path) -> list[dict]:
    with (folder / "train_log.csv").open() as fh:
        return list(csv.DictReader(fh))


def test_a_tiny_campaign_killed_and_resumed(tmp_path, monkeypatch):
    plan_path = tmp_path / "plan.toml"
    plan_path.write_text(TINY_PLAN)
    plan = read_plan(plan_path)
    short, long = plan.runs
    monkeypatch.setenv("HERDRL_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.delenv("HERDRL_CACHE_READ", raising=False)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OMP_WAIT_POLICY": "PASSIVE"}
    cmd = [sys.executable, "-m", "herdrl", "campaign", str(plan_path), "--workers", "2",
           "--cluster", "local", "--jobs-dir", str(tmp_path / "jobs"), "--poll", "0.3"]
    with (tmp_path / "first.out").open("w") as out:
        child = subprocess.Popen(cmd, env=env, cwd=tmp_path, stdout=out,
                                 stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while not (run_status(short, check_lock=False).state == "finished"
                   and (long.folder / "last.pt").is_file()
                   and run_status(long, check_lock=False).episode >= 4):
            assert child.poll() is None, (tmp_path / "first.out").read_text()
            assert time.monotonic() < deadline, "the campaign made no progress in 120 s"
            time.sleep(0.1)
        # the whole campaign at once: itself, submitit's controllers, the jobs (trainers)
        os.killpg(child.pid, signal.SIGKILL)
    finally:
        child.wait()
    first = (tmp_path / "first.out").read_text()
    assert "2 running" in first  # both jobs ran side by side (--workers 2)
    assert run_status(long, check_lock=False).state == "partial", "killed too late"
    deadline = time.monotonic() + 10
    while campaign.folder_locked(long.folder):  # every process of the jobs is gone
        assert time.monotonic() < deadline
        time.sleep(0.1)
    before = _rows(long.folder)
    kept = {name: (short.folder / name).read_bytes()
            for name in ("best.pt", "config.json", "train_log.csv", "val_log.csv")}

    again = subprocess.run(cmd, env=env, cwd=tmp_path, capture_output=True, text=True,
                           timeout=180, check=False)
    (tmp_path / "second.out").write_text(again.stdout + again.stderr)
    assert again.returncode == 0, again.stdout + again.stderr
    assert "campaign finished: 2 of 2 runs done" in again.stdout
    assert f"started {long.name} (episode " in again.stdout
    # the finished run was not trained again
    assert {n: (short.folder / n).read_bytes() for n in kept} == kept
    if f"started {short.name}" in again.stdout:  # killed before its evaluation: only that
        assert f"done {short.name} (already trained, 1 evaluations computed)" in again.stdout
    # the killed run continued from its last.pt: the rows up to it are the ones written
    # before the kill (wall times included), and it ran to its end
    config = json.loads((long.folder / "config.json").read_text())
    (resumed,) = config["resumed"]
    assert 2 <= resumed["episode"] < 30
    after = _rows(long.folder)
    assert [int(r["episode"]) for r in after] == list(range(2, 31, 2))
    upto = [r for r in before if int(r["episode"]) <= resumed["episode"]]
    assert upto and after[:len(upto)] == upto
    assert run_status(long).state == run_status(short).state == "finished"
    # both evaluated into the (temporary) results cache
    entries = sorted(p.name for p in (tmp_path / "cache").glob("*_3H1O_paper_numba_new-goal_"
                                                               "test0-1.json"))
    assert len(entries) == 2
    assert [campaign.missing_evaluations(r, plan.evaluation) for r in plan.runs] == [[], []]


STOPPABLE_PLAN = """
runs_dir = "runs"
[defaults]
num_envs = 2
val_every = 1000
val_cases = 2
log_every = 2
checkpoint_every = 2
val_workers = 0
[evaluate]
enabled = false
[[group]]
scenario = "3H1O"
methods = ["her-drl"]
seeds = [0]
episodes = 100000
"""


def _processes_naming(text: str) -> list[int]:
    """Live (not zombie) processes whose command line contains `text` (Linux /proc)."""
    pids = []
    for proc in Path("/proc").iterdir():
        try:
            if not proc.name.isdigit() or text not in (proc / "cmdline").read_text():
                continue
            if (proc / "stat").read_text().rsplit(")", 1)[1].split()[0] != "Z":
                pids.append(int(proc.name))
        except OSError:
            continue
    return pids


@pytest.mark.skipif(not Path("/proc/self/cmdline").is_file(), reason="needs Linux /proc")
def test_a_sigterm_stops_the_jobs_of_a_campaign_started_with_sigint_ignored(tmp_path,
                                                                           monkeypatch):
    """`nohup python -m herdrl campaign PLAN &` in a script starts the campaign with SIGINT
    ignored, which its jobs would inherit; a SIGTERM to the campaign alone must still stop
    every job, and say so only if it did."""
    plan_path = tmp_path / "plan.toml"
    plan_path.write_text(STOPPABLE_PLAN)
    (run,) = read_plan(plan_path).runs
    jobs = tmp_path / "jobs"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OMP_WAIT_POLICY": "PASSIVE",
           "HERDRL_CACHE_DIR": str(tmp_path / "cache")}
    cmd = [sys.executable, "-m", "herdrl", "campaign", str(plan_path), "--workers", "1",
           "--cluster", "local", "--jobs-dir", str(jobs), "--poll", "0.3"]

    def ignore_sigint():
        signal.signal(signal.SIGINT, signal.SIG_IGN)

    with (tmp_path / "out.txt").open("w") as out:
        child = subprocess.Popen(cmd, env=env, cwd=tmp_path, stdout=out, stderr=subprocess.STDOUT,
                                 start_new_session=True, preexec_fn=ignore_sigint)
    try:
        deadline = time.monotonic() + 120
        while run_status(run, check_lock=False).episode < 4:
            assert child.poll() is None, (tmp_path / "out.txt").read_text()
            assert time.monotonic() < deadline, "the campaign made no progress in 120 s"
            time.sleep(0.1)
        assert _processes_naming(str(jobs)), "no job process found"
        child.send_signal(signal.SIGTERM)  # the campaign's process only
        child.wait(timeout=60)
        deadline = time.monotonic() + 10
        while _processes_naming(str(jobs)) and time.monotonic() < deadline:
            time.sleep(0.1)
        left = _processes_naming(str(jobs))
    finally:
        if child.poll() is None:
            os.killpg(child.pid, signal.SIGKILL)
        for pid in _processes_naming(str(jobs)):
            os.kill(pid, signal.SIGKILL)
    text = (tmp_path / "out.txt").read_text()
    assert left == [], f"job processes still running after the campaign stopped:\n{text}"
    assert "the running jobs were stopped" in text
    assert not campaign.folder_locked(run.folder)
    assert run_status(run, check_lock=False).state == "partial"  # and it can resume


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux /proc")
def test_the_process_tree_of_a_job_holds_its_grandchildren():
    """What a stuck job's SIGKILL reaches: the controller and the training it started."""
    parent = subprocess.Popen([sys.executable, "-c", "import subprocess, sys; "
                               "subprocess.run([sys.executable, '-c', 'import time; "
                               "time.sleep(60)'])"])
    try:
        deadline = time.monotonic() + 30
        while len(tree := campaign._process_tree(parent.pid)) < 2:
            assert time.monotonic() < deadline, "the grandchild never started"
            time.sleep(0.05)
        assert tree[0] == parent.pid and len(tree) == 2
        assert "time.sleep(60)" in Path(f"/proc/{tree[1]}/cmdline").read_text()
    finally:
        for pid in reversed(campaign._process_tree(parent.pid)):
            os.kill(pid, signal.SIGKILL)
        parent.wait()


def test_the_runs_table_reports_state_wall_time_and_best_validation(tmp_path, capsys):
    plan_file = tmp_path / "p.toml"
    plan_file.write_text('runs_dir = "runs"\n[[group]]\nscenario = "3H1O"\n'
                         'methods = ["her-drl", "hor-drl"]\nseeds = [0, 1]\n')
    plan = read_plan(plan_file)
    done, partial = plan.runs[0], plan.runs[1]
    _write(done.folder, 15_000, train=[(7500, 1800.0), (15_000, 3725.0)], best=True)
    (done.folder / "val_log.csv").write_text(
        "episode,average_return,best\n0,-0.1,1\n7500,0.7,1\n15000,0.69,0\n")
    _write(partial.folder, 15_000, train=[(3000, 600.0)], last=True)
    table = campaign.runs_table(plan)
    rows = [line for line in table.splitlines() if line.startswith("| 3H1O")]
    assert len(rows) == 4
    assert rows[0] == ("| 3H1O her-drl seed 0 | paper | finished | 15000 / 15000 | 1h02m "
                       "| 248 | 7500: 0.7000 | not recorded |")
    assert rows[1] == (f"| 3H1O {partial.method} seed {partial.seed} | paper | partial "
                       "| 3000 / 15000 | 10m00s | 200 | – | not recorded |")
    assert rows[2].endswith("| not started | 0 / 15000 | – | – | – | – |")
    assert "1 of 4 runs finished; their training took 1h02m" in table
    out = tmp_path / "runs.md"
    assert main(["campaign", str(plan_file), "--table", str(out)]) == 0
    assert out.read_text().endswith(table)


def test_the_runs_table_names_the_machine_of_each_process_of_a_run(tmp_path):
    plan_file = tmp_path / "p.toml"
    plan_file.write_text('runs_dir = "runs"\n[[group]]\nscenario = "3H1O"\n'
                         'methods = ["her-drl"]\nseeds = [0]\n')
    run = read_plan(plan_file).runs[0]
    amd = {"cpu": "AMD EPYC", "vendor": "AuthenticAMD", "isa": "AVX-512", "cores": 2}
    intel = {"cpu": "Intel Xeon", "vendor": "GenuineIntel", "isa": "AMX", "cores": 2}
    run.folder.mkdir(parents=True)
    config = {"train": {"episodes": 15_000}, "machine": amd,
              "resumed": [{"episode": 100, "machine": amd}, {"episode": 900, "machine": intel},
                          {"episode": 1200}]}
    (run.folder / "config.json").write_text(json.dumps(config))
    assert campaign._machines(run.folder) == (
        "AMD EPYC, AVX-512, 2 cores → Intel Xeon, AMX, 2 cores → not recorded")
    config["resumed"] = []
    (run.folder / "config.json").write_text(json.dumps(config))
    assert campaign._machines(run.folder) == "AMD EPYC, AVX-512, 2 cores"
    assert campaign._machines(tmp_path / "nowhere") == "–"


def test_the_readme_grid_has_a_column_per_seed_and_the_mean_of_finished_runs(tmp_path):
    plan_file = tmp_path / "p.toml"
    plan_file.write_text('runs_dir = "runs"\n[[group]]\nscenario = "3H1O"\n'
                         'methods = ["her-drl", "hor-drl"]\nseeds = [0, 1, 2]\n')
    plan = read_plan(plan_file)
    her = [r for r in plan.runs if r.method == "her-drl"]
    hor = [r for r in plan.runs if r.method == "hor-drl"]
    _write(her[0].folder, 15_000, train=[(15_000, 1200.0)], val=[0, 15_000],
           best=True)
    _write(her[1].folder, 15_000, train=[(7500, 900.0), (15_000, 2400.0)], val=[0, 15_000],
           best=True)
    _write(her[2].folder, 15_000, train=[(3000, 600.0)], last=True)
    _write(hor[1].folder, 15_000, train=[(15_000, 3700.0)], val=[0, 15_000],
           best=True)
    grid = campaign.wall_time_grid(plan).splitlines()
    assert grid[0] == ("| scenario | method | profile | seed 0 | seed 1 | seed 2 "
                       "| mean of finished |")
    assert grid[2] == "| 3H1O | her-drl | paper | 20m00s | 40m00s | partial 3000 / 15000 | 30m00s |"
    assert grid[3] == "| 3H1O | hor-drl | paper | – | 1h01m | – | 1h01m |"
    assert len(grid) == 4


def test_replace_block_rewrites_only_between_its_markers():
    text = "# title\n<!-- x:begin -->\nold\nrows\n<!-- x:end -->\nafter\n"
    assert campaign.replace_block(text, "x", "new") == (
        "# title\n<!-- x:begin -->\nnew\n<!-- x:end -->\nafter\n")
    for broken in ("no markers\n", "<!-- x:end -->\n<!-- x:begin -->\n",
                   "<!-- x:begin -->\n<!-- x:begin -->\n<!-- x:end -->\n"):
        with pytest.raises(ValueError, match="expected one line"):
            campaign.replace_block(broken, "x", "new")


def test_table_with_readme_writes_the_grid_into_the_readme(tmp_path, capsys):
    plan_file = tmp_path / "p.toml"
    plan_file.write_text('runs_dir = "runs"\n[[group]]\nscenario = "3H1O"\n'
                         'methods = ["her-drl"]\nseeds = [0]\n')
    folder = read_plan(plan_file).runs[0].folder
    _write(folder, 15_000, train=[(15_000, 90.0)], best=True)
    (folder / "val_log.csv").write_text("episode,average_return,best\n0,-0.1,1\n15000,0.7,1\n")
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n<!-- {campaign.README_BLOCK}:begin -->\n"
                      f"<!-- {campaign.README_BLOCK}:end -->\nend\n")
    out = tmp_path / "runs.md"
    assert main(["campaign", str(plan_file), "--table", str(out), "--readme", str(readme)]) == 0
    assert "| 3H1O | her-drl | paper | 1m30s | 1m30s |" in readme.read_text()
    assert readme.read_text().startswith("intro\n") and readme.read_text().endswith("end\n")
    readme.write_text("no markers\n")
    out.unlink()
    capsys.readouterr()
    assert main(["campaign", str(plan_file), "--table", str(out), "--readme", str(readme)]) == 2
    assert "expected one line '<!-- campaign-wall-times:begin -->'" in capsys.readouterr().err
    assert not out.exists()  # nothing written when the README cannot take the grid
    assert main(["campaign", str(plan_file), "--readme", str(readme)]) == 2
    assert "--readme FILE goes with --table FILE" in capsys.readouterr().err


def test_the_readme_has_the_campaign_block_that_make_tables_rewrites():
    readme = (registry.ROOT / "README.md").read_text()
    assert "--readme README.md" in (registry.ROOT / "Makefile").read_text()
    campaign.replace_block(readme, campaign.README_BLOCK, "x")  # raises without its markers


def test_evaluate_only_evaluates_the_finished_runs_and_trains_nothing(tmp_path, monkeypatch):
    plan_file = tmp_path / "p.toml"
    plan_file.write_text('runs_dir = "runs"\n[[group]]\nscenario = "3H1O"\n'
                         'methods = ["her-drl", "hor-drl"]\nseeds = [0]\n')
    plan = read_plan(plan_file)
    done, partial = plan.runs
    _write(done.folder, 15_000, train=[(15_000, 100.0)], val=[0, 15_000], best=True)
    _write(partial.folder, 15_000, train=[(100, 10.0)], last=True)
    evaluated, missing = [], {done.name: ["one target"]}
    monkeypatch.setattr(campaign, "missing_evaluations", lambda run, ev: missing.get(run.name, []))
    monkeypatch.setattr(campaign, "evaluate_run",
                        lambda run, ev, log: evaluated.append(run.name) or 1)
    monkeypatch.setattr(campaign, "execute", lambda *a, **k: pytest.fail("nothing is trained"))
    assert main(["campaign", str(plan_file), "--evaluate-only"]) == 0
    assert evaluated == [done.name]
    missing.clear()  # all cached: nothing to do
    assert main(["campaign", str(plan_file), "--evaluate-only"]) == 0
    assert evaluated == [done.name]
    assert main(["campaign", str(plan_file), "--evaluate-only", "--no-eval"]) == 2
