"""The DQN trainer: schedule, TD targets, determinism, kill-and-resume, CLI."""
from __future__ import annotations

import csv
import datetime
import importlib.util
import json
import os
import pickle
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from herdrl import cli
from herdrl.learn.config import saved_config
from herdrl.learn.replay import ReplayBuffer
from herdrl.learn.run_folder import STATE_FORMAT, load_training_state
from herdrl.learn.train import TrainConfig, Trainer
from herdrl.learn.validation import Validations
from herdrl.models import relational_fused
from herdrl.policies.value_policy import epsilon_greedy
from herdrl.sim.config import EnvConfig
from herdrl.sim.env import VecCrowdEnv
from herdrl.sim.metrics import EpisodeRecorder
from herdrl.sim.scenarios import case_seed
from herdrl.util.provenance import machine
from tests.training_helpers import copy_run_at

ROOT = Path(__file__).resolve().parent.parent

# A tiny but complete schedule: every mechanism (validation, target copy, logs, checkpoints)
# fires several times within 16 episodes.
TINY = {"method": "her-drl", "scenario": "3H1O", "episodes": 16, "num_envs": 3,
        "batches_per_episode": 4, "val_every": 8, "val_cases": 3, "log_every": 4,
        "checkpoint_every": 4, "target_update_episodes": 6, "epsilon_decay_episodes": 10}


def tiny(**kw) -> TrainConfig:
    return TrainConfig(**{**TINY, **kw})


def log_rows(path: Path, name: str = "train_log.csv") -> list[dict]:
    with open(path / name) as fh:
        return [{k: v for k, v in row.items() if k != "wall_time_s"} for row in csv.DictReader(fh)]


def test_epsilon_schedule_is_linear_then_constant():
    cfg = TrainConfig()
    assert cfg.epsilon(0) == 0.5
    assert cfg.epsilon(2000) == pytest.approx(0.3)
    assert cfg.epsilon(3999) == pytest.approx(0.5 - 0.4 * 3999 / 4000)
    assert cfg.epsilon(4000) == 0.1 and cfg.epsilon(14999) == 0.1


def test_defaults_follow_the_authors_logs():
    assert TrainConfig(scenario="5H").episodes == 10_000
    assert TrainConfig(scenario="5H2O").episodes == 15_000
    cfg = TrainConfig()
    assert (cfg.batch_size, cfg.batches_per_episode, cfg.capacity) == (100, 50, 100_000)
    assert (cfg.target_update_episodes, cfg.val_every, cfg.val_cases) == (500, 500, 100)
    assert cfg.learning_rate == 1e-3 and cfg.gamma == 0.9


def test_training_cases_are_disjoint_from_validation_and_test():
    val_test = {case_seed("val", c) for c in range(1000)} | {case_seed("test", c)
                                                             for c in range(1000)}
    for seed in (0, 1, 7):
        cfg = TrainConfig(seed=seed)
        train = {case_seed("train", cfg.train_case(e)) for e in (0, 1, 14_999)}
        assert not train & val_test
    assert TrainConfig(seed=0).train_case(5) != TrainConfig(seed=1).train_case(5)


class Constant(nn.Module):
    def __init__(self, value: float):
        super().__init__()
        self.value = value

    def forward(self, x):
        return torch.full((x.shape[0],), self.value)


def test_td_target_masks_terminal_transitions_only():
    buf = ReplayBuffer(10, (1, 2, 3))
    rewards = torch.tensor([0.1, -0.25, 0.25, 0.0])
    terminal = torch.tensor([0.0, 1.0, 1.0, 0.0])  # the last one stands for a timeout step
    buf.push(torch.zeros(4, 1, 2, 3), rewards, terminal, torch.zeros(4, 1, 2, 3))
    buf.refresh_targets(Constant(2.0), discount=0.9 ** 0.25, mask=True)
    expected = rewards + 0.9 ** 0.25 * 2.0 * (1 - terminal)
    assert torch.allclose(buf.targets[:4], expected)
    buf.refresh_targets(Constant(2.0), discount=0.9 ** 0.25, mask=False, everything=True)
    assert torch.allclose(buf.targets[:4], rewards + 0.9 ** 0.25 * 2.0)


def test_replay_buffer_is_a_ring():
    buf = ReplayBuffer(5, (1, 1, 1))
    for k in range(7):
        buf.push(torch.full((1, 1, 1, 1), float(k)), torch.tensor([float(k)]), torch.zeros(1),
                 torch.zeros(1, 1, 1, 1))
    assert (buf.size, buf.position) == (5, 2)
    assert sorted(buf.rewards.tolist()) == [2.0, 3.0, 4.0, 5.0, 6.0]
    assert buf.states[0, 0, 0, 0] == 5.0  # slot 0 overwritten by the 6th push


def test_refreshing_with_nothing_stale_runs_no_forward():
    """Two episodes finishing on one step refresh twice; the second has nothing to refresh
    (ST2 cannot take an empty batch, so the old code crashed there)."""
    buf = ReplayBuffer(8, (3, 2, 13))
    buf.push(torch.zeros(2, 3, 2, 13), torch.ones(2), torch.zeros(2), torch.zeros(2, 3, 2, 13))

    class Net(nn.Module):
        def forward(self, x):
            if len(x) == 0:
                raise AssertionError("forward on an empty batch")
            return torch.full((len(x),), 2.0)

    buf.refresh_targets(Net(), 0.5, mask=True)
    buf.refresh_targets(Net(), 0.5, mask=True)
    assert buf.targets[:2].tolist() == [2.0, 2.0]


def test_a_frame_stacking_model_trains_and_resumes(tmp_path):
    """ST2 trains; its last.pt holds plain data only (weights_only=True loads it), and a run
    resumed from one taken mid-episode (frame history in the policy and in the replay rows)
    ends as the straight run does."""
    straight, resumed = tmp_path / "straight", tmp_path / "resumed"
    trainer = Trainer(tiny(method="st2", episodes=4, num_envs=4, val_every=4, val_cases=2,
                           checkpoint_every=2, val_workers=0), straight, progress=False)
    copy_run_at(trainer, straight, resumed, 2)
    trainer.run()
    assert trainer.finished == 4 and trainer.buffer.states.shape[1] == 3
    assert [int(r["episode"]) for r in log_rows(straight)] == [4]
    payload = torch.load(resumed / "last.pt", weights_only=True)
    assert payload["finished"] == 2 and payload["policy"]["_prev_pos"].shape == (4, 4, 2)
    again = Trainer.resume(resumed, progress=False)
    assert isinstance(again.policy._prev_pos, np.ndarray) and again.running.sum() == 2
    again.run()
    assert log_rows(resumed) == log_rows(straight)
    assert log_rows(resumed, "val_log.csv") == log_rows(straight, "val_log.csv")
    assert all(torch.equal(a, b) for a, b in zip(trainer.model.state_dict().values(),
                                                 again.model.state_dict().values()))


@pytest.mark.parametrize("profile,authors_attention", [("paper", False), ("authors", True)])
def test_st2_attention_follows_the_profile(tmp_path, profile, authors_attention):
    """docs/methods.md: ST2 trained under the paper profile has real multi-head attention, under
    the authors' one their uniform attention; the trainer's networks, validation's and best.pt's
    recorded options agree."""
    cfg = tiny(method="st2", profile=profile, episodes=2, num_envs=2, val_every=2, val_cases=1,
               val_workers=0)
    assert cfg.model_options == {"authors_attention": authors_attention}
    trainer = Trainer(cfg, tmp_path, progress=False)
    assert trainer.model.authors_attention is authors_attention
    assert trainer.target.authors_attention is authors_attention
    trainer.run()
    from herdrl.policies.loader import load_policy

    loaded = load_policy(tmp_path / "best.pt")
    assert loaded.policy.model.authors_attention is authors_attention
    assert tiny(method="her-drl").model_options == {}


def test_a_run_follows_the_schedule(tmp_path):
    cfg = tiny()
    trainer = Trainer(cfg, tmp_path, progress=False)
    steps = []
    original = trainer.learner.step_rows  # what the trainer calls for each minibatch

    def counting_step(*args, **kwargs):
        steps.append(trainer.finished)
        return original(*args, **kwargs)

    trainer.learner.step_rows = counting_step
    trainer.run()
    # 4 updates after each of the 16 episodes, taken once that episode has finished
    assert len(steps) == 16 * 4
    assert [steps.count(e) for e in range(1, 17)] == [4] * 16
    # terminal flags: one per goal/collision episode, none for timeouts
    train = log_rows(tmp_path)
    assert [int(r["episode"]) for r in train] == [4, 8, 12, 16]
    val = log_rows(tmp_path, "val_log.csv")
    assert [int(r["episode"]) for r in val] == [0, 8, 16]
    assert sum(int(r["best"]) for r in val) >= 1 and (tmp_path / "best.pt").is_file()
    ended = sum(round(float(r["success_rate"]) * 4) + round(float(r["collision_rate"]) * 4)
                for r in train)
    assert int(trainer.buffer.terminal[:trainer.buffer.size].sum()) == ended
    assert float(train[0]["epsilon"]) == pytest.approx(cfg.epsilon(3))
    config = json.loads((tmp_path / "config.json").read_text())
    assert config["train"]["episodes"] == 16 and config["profile"] == "paper"
    assert "git" in config and "torch" in config["versions"]
    assert config["machine"] == machine()  # the wall times depend on it
    # best.pt is an ordinary herdrl checkpoint the evaluator can load
    from herdrl.policies.loader import load_policy

    meta = load_policy(tmp_path / "best.pt").meta
    assert (meta["method"], meta["humans"], meta["other_robots"]) == ("her-drl", 3, 1)


def test_same_seed_and_num_envs_give_the_same_log(tmp_path):
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    Trainer(tiny(episodes=8), a, progress=False).run()
    Trainer(tiny(episodes=8), b, progress=False).run()
    Trainer(tiny(episodes=8, seed=1), c, progress=False).run()
    assert log_rows(a) == log_rows(b)
    assert log_rows(a, "val_log.csv") == log_rows(b, "val_log.csv")
    assert log_rows(a) != log_rows(c)


def test_validation_in_a_second_process_changes_nothing(tmp_path):
    a, b = tmp_path / "here", tmp_path / "there"
    Trainer(tiny(val_workers=0), a, progress=False).run()
    trainer = Trainer(tiny(val_workers=1), b, progress=False)
    trainer.run()
    assert trainer.validations.pool is None and not trainer.validations.pending  # all recorded
    assert log_rows(a) == log_rows(b)
    assert log_rows(a, "val_log.csv") == log_rows(b, "val_log.csv")
    assert [int(r["episode"]) for r in log_rows(b, "val_log.csv")] == [0, 8, 16]
    pa = torch.load(a / "best.pt", weights_only=True)
    pb = torch.load(b / "best.pt", weights_only=True)
    assert pa["meta"]["episode"] == pb["meta"]["episode"]
    assert all(torch.equal(pa["state_dict"][k], pb["state_dict"][k]) for k in pa["state_dict"])


@pytest.mark.skipif(not relational_fused.fused_available(),
                    reason="this torch build exports no BLAS sgemm_ (no fused step)")
def test_the_fused_step_trains_exactly_like_the_torch_kernel(tmp_path):
    """Same bits per step, so the same run: logs, validations and best.pt weights."""
    a, b = tmp_path / "kernel", tmp_path / "fused"
    Trainer(tiny(backward="kernel", val_workers=0), a, progress=False).run()
    trainer = Trainer(tiny(backward="fused", val_workers=0), b, progress=False)
    assert type(trainer.learner).__name__ == "FusedUpdate"
    trainer.run()
    assert log_rows(a) == log_rows(b)
    assert log_rows(a, "val_log.csv") == log_rows(b, "val_log.csv")
    pa = torch.load(a / "best.pt", weights_only=True)["state_dict"]
    pb = torch.load(b / "best.pt", weights_only=True)["state_dict"]
    assert all(torch.equal(pa[k], pb[k]) for k in pa)


@pytest.mark.skipif(not relational_fused.chunks_exact(),
                    reason="chunked HeR/HoR-DRL forwards are off here (their probe saw other bits)")
def test_acting_in_chunks_trains_exactly_like_one_call(tmp_path, monkeypatch):
    """4 environments x 81 actions = 324 samples: acting's forward runs in two chunks."""
    assert 4 * 81 > relational_fused.EVAL_CHUNK
    a, b = tmp_path / "chunks", tmp_path / "one-call"
    Trainer(tiny(num_envs=4, val_workers=0), a, progress=False).run()
    monkeypatch.setattr(relational_fused, "chunks_exact", lambda: False)
    Trainer(tiny(num_envs=4, val_workers=0), b, progress=False).run()
    assert log_rows(a) == log_rows(b)
    assert log_rows(a, "val_log.csv") == log_rows(b, "val_log.csv")
    pa = torch.load(a / "best.pt", weights_only=True)["state_dict"]
    pb = torch.load(b / "best.pt", weights_only=True)["state_dict"]
    assert all(torch.equal(pa[k], pb[k]) for k in pa)


def test_a_checkpoint_keeps_validations_still_running(tmp_path):
    """A last.pt written while validations are still running holds their weights; resuming
    from it records them exactly as an uninterrupted run does."""
    reference = tmp_path / "reference"
    Trainer(tiny(val_workers=0), reference, progress=False).run()
    assert torch.load(reference / "last.pt", weights_only=True)["pending_validations"] == []

    out = tmp_path / "run"
    early = Trainer(tiny(val_workers=1), out, progress=False)
    collect = early._collect
    early._collect = lambda wait=False: collect(True) if wait else None  # results stay pending
    save = early.save

    def save_then_die():
        save()
        if early.finished >= 8:
            raise KeyboardInterrupt  # a kill right after the checkpoint

    early.save = save_then_die
    with pytest.raises(KeyboardInterrupt):
        early.run()
    saved = torch.load(out / "last.pt", weights_only=True)
    assert [ep for ep, _ in saved["pending_validations"]] == [0, 8]
    Trainer.resume(out, progress=False).run()
    assert log_rows(out, "val_log.csv") == log_rows(reference, "val_log.csv")
    assert log_rows(out) == log_rows(reference)


_CHILD = """
import json, sys
from herdrl.sim.config import EnvConfig
from herdrl.models import relational_fused
from herdrl.learn.train import TrainConfig, Trainer
kw = json.loads(sys.argv[1]); kw["env"] = EnvConfig()
Trainer(TrainConfig(**kw), sys.argv[2], progress=False).run()
"""


def _last_checkpoint_episode(out: Path) -> int:
    path = out / "last.pt"
    if not path.exists():
        return -1
    return torch.load(path, map_location="cpu", weights_only=True)["finished"]


def _processes_mentioning(text: str) -> list[int]:
    pids = []
    for proc in Path("/proc").glob("[0-9]*"):
        try:
            if text in (proc / "cmdline").read_bytes().decode(errors="replace"):
                pids.append(int(proc.name))
        except OSError:
            continue
    return pids


def test_sigkill_then_resume_gives_the_uninterrupted_log(tmp_path, monkeypatch):
    cfg = tiny(episodes=20)
    reference = tmp_path / "reference"
    # the uninterrupted run's weights at each checkpoint, and those each validation was given
    saved, submitted = {}, {}
    save, submit = Trainer.save, Validations.submit

    def recording_save(self):
        saved[self.finished] = {k: v.clone() for k, v in self.model.state_dict().items()}
        save(self)

    def recording_submit(self, episode, model):
        submitted[episode] = {k: v.clone() for k, v in model.state_dict().items()}
        submit(self, episode, model)

    monkeypatch.setattr(Trainer, "save", recording_save)
    monkeypatch.setattr(Validations, "submit", recording_submit)
    Trainer(cfg, reference, progress=False).run()
    monkeypatch.setattr(Trainer, "save", save)
    monkeypatch.setattr(Validations, "submit", submit)

    killed = tmp_path / "killed"
    kw = {k: v for k, v in asdict(cfg).items() if k != "env"}
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    child = subprocess.Popen([sys.executable, "-c", _CHILD, json.dumps(kw), str(killed)],
                             env=env)
    try:
        deadline = time.monotonic() + 120
        while _last_checkpoint_episode(killed) < 8:
            assert child.poll() is None, "the training child exited before it was killed"
            assert time.monotonic() < deadline, "no checkpoint within 120 s"
            time.sleep(0.05)
        os.kill(child.pid, signal.SIGKILL)  # mid-run, while it keeps training and writing
    finally:
        child.wait()
    assert child.returncode == -signal.SIGKILL
    if Path("/proc").is_dir():  # its validation process (same command line) died with it
        deadline = time.monotonic() + 10
        while _processes_mentioning(str(killed)) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert _processes_mentioning(str(killed)) == []
    done = _last_checkpoint_episode(killed)
    assert 8 <= done < 20
    # every file left behind is whole (atomic writes), whatever moment the kill hit
    assert len(log_rows(killed)) >= 1
    if (killed / "best.pt").exists():  # under load the first validation may still be running
        torch.load(killed / "best.pt", map_location="cpu", weights_only=True)

    # the killed process trained exactly as the uninterrupted one: the same weights at its
    # last checkpoint, and each snapshot still waiting for validation there (which ones are
    # still waiting depends on timing) the weights the uninterrupted run validated
    state = load_training_state(killed / "last.pt")
    assert done in saved, f"the uninterrupted run saved no checkpoint at episode {done}"
    assert all(torch.equal(state.model[k], saved[done][k]) for k in saved[done]), \
        f"the killed run's weights at episode {done} differ from the uninterrupted run's"
    pending = [episode for episode, _ in state.pending_validations]
    for episode, theirs in state.pending_validations:
        ours = submitted[episode]
        assert all(torch.equal(theirs[k], ours[k]) for k in ours), (
            f"the snapshot of episode {episode} in the killed run's last.pt is not the weights "
            "the uninterrupted run validated there")

    resumed = Trainer.resume(killed, progress=False)
    assert resumed.finished == done
    resumed.run()
    assert log_rows(killed) == log_rows(reference)
    assert log_rows(killed, "val_log.csv") == log_rows(reference, "val_log.csv"), (
        f"killed at episode {done} with validations {pending} pending; "
        f"machine {machine()}")
    resumes = json.loads((killed / "config.json").read_text())["resumed"]
    assert [(r["episode"], r["machine"]) for r in resumes] == [(done, machine())]
    assert not list(killed.glob(".*.tmp"))
    a = torch.load(reference / "best.pt", weights_only=True)["state_dict"]
    b = torch.load(killed / "best.pt", weights_only=True)["state_dict"]
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_cli_refuses_to_overwrite_a_run_and_rejects_bad_input(tmp_path, capsys):
    out = tmp_path / "run"
    Trainer(tiny(episodes=4), out, progress=False).run()
    code = cli.main(["train", "--policy", "her-drl", "--scenario", "3H1O", "--out", str(out),
                     "--no-progress"])
    assert code == 2 and "already holds a run; pass --resume" in capsys.readouterr().err
    code = cli.main(["train", "--policy", "her-drl", "--scenario", "5H", "--out", str(out),
                     "--resume", "--no-progress"])
    assert code == 2 and "is a her-drl 3H1O run, not her-drl 5H" in capsys.readouterr().err
    code = cli.main(["train", "--policy", "no-such-net", "--scenario", "5H",
                     "--out", str(tmp_path / "x"), "--no-progress"])
    assert code == 2 and "unknown method 'no-such-net'" in capsys.readouterr().err
    with pytest.raises(ValueError, match="episodes must be >= 1"):
        TrainConfig(episodes=0)


def test_resume_of_a_finished_run_is_a_no_op(tmp_path):
    cfg = tiny(episodes=4, env=replace(EnvConfig(), humans_after_goal="stop"))
    Trainer(cfg, tmp_path, progress=False).run()
    before = log_rows(tmp_path)
    resumed = Trainer.resume(tmp_path, progress=False)
    assert resumed.cfg.env.humans_after_goal == "stop"
    resumed.run()
    assert log_rows(tmp_path) == before and resumed.finished == 4


def _train_main(capsys, *args):
    code = cli.main(["train", "--policy", "her-drl", "--scenario", "3H1O", "--no-progress",
                     *args])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory) -> Path:
    """A finished 4-episode run (seed 0, 3 envs); tests that change it work on a copy."""
    out = tmp_path_factory.mktemp("finished")
    Trainer(tiny(episodes=4), out, progress=False).run()
    return out


def _no_training(seen: dict):
    """A stand-in for Trainer.run: notes the trainer's settings and trains nothing."""
    def run(self):
        seen.update(cfg=self.cfg, finished=self.finished)
        self._clock = time.perf_counter()
    return run


def _snapshot(folder: Path) -> dict:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


@pytest.mark.parametrize("flags,saved", [
    (["--seed", "3"], "--seed 0"),
    (["--episodes", "80"], "--episodes 4"),
    (["--num-envs", "5"], "--num-envs 3"),
    (["--humans-after-goal", "stop"], "--humans-after-goal new-goal"),
    (["--backward", "autograd"], "--backward auto"),
    (["--profile", "authors"], "--profile paper"),
])
def test_resume_refuses_options_that_contradict_the_saved_run(finished_run, capsys, flags,
                                                               saved):
    before = _snapshot(finished_run)
    code, out, err = _train_main(capsys, "--out", str(finished_run), "--resume", *flags)
    assert code == 2 and out == ""
    assert err.startswith(f"herdrl: error: argument {flags[0]}: the run in {finished_run} was "
                          f"started with {saved}; --resume continues it with its saved "
                          f"settings (leave {flags[0]} out") and err.count("\n") == 1
    assert _snapshot(finished_run) == before


def test_resume_accepts_the_saved_values_and_applies_process_options(finished_run, tmp_path,
                                                                      capsys, monkeypatch):
    out = tmp_path / "run"
    shutil.copytree(finished_run, out)
    seen = {}
    monkeypatch.setattr(Trainer, "run", _no_training(seen))
    code, stdout, err = _train_main(capsys, "--out", str(out), "--resume", "--seed", "0",
                                    "--episodes", "4", "--num-envs", "3",
                                    "--checkpoint-every", "7", "--val-workers", "0")
    assert code == 0 and err == "" and stdout.startswith(f"resuming {out} at episode 4/4\n")
    cfg = seen["cfg"]
    assert (cfg.seed, cfg.episodes, cfg.num_envs) == (0, 4, 3)
    assert (cfg.checkpoint_every, cfg.val_workers) == (7, 0)  # were 4 and 1


def test_resume_without_a_checkpoint_says_it_starts_from_scratch(tmp_path, capsys,
                                                                 monkeypatch):
    seen = {}
    monkeypatch.setattr(Trainer, "run", _no_training(seen))
    out = tmp_path / "run"
    code, stdout, err = _train_main(capsys, "--out", str(out), "--resume", "--seed", "2",
                                    "--episodes", "10")
    assert code == 0 and err == ""
    assert stdout.splitlines()[0] == (f"no checkpoint at {out / 'last.pt'}: training starts "
                                      "from scratch")
    assert (seen["cfg"].seed, seen["cfg"].episodes, seen["finished"]) == (2, 10, 0)


@pytest.mark.parametrize("damage,reason", [
    ("empty", "is not a herdrl training state (empty file)"),
    ("garbage", "is not a herdrl training state (not a torch file: not a zip archive)"),
    ("truncated", ("is not a readable herdrl training state (truncated or corrupt: its zip "
                  "archive cannot be read)")),
    ("best.pt", "is a model checkpoint (like best.pt), not a herdrl training state (last.pt)"),
    ("foreign", ("is not a readable herdrl training state (it holds pickled Python objects "
                 "that a weights-only load refuses, e.g. datetime.date)")),
    ("version 3", "is a herdrl training state of version 3; this code reads versions 1 to 2"),
])
def test_a_last_pt_that_does_not_load_is_one_line(finished_run, tmp_path, capsys, damage,
                                                  reason):
    out = tmp_path / "run"
    shutil.copytree(finished_run, out)
    last = out / "last.pt"
    data = last.read_bytes()
    if damage in ("foreign", "version 3"):  # a torch file, but not one this code wrote
        payload = torch.load(last, weights_only=True)
        payload.update({"foreign": {"when": datetime.date(2026, 1, 1)},
                        "version 3": {"version": 3}}[damage])
        torch.save(payload, last)
    else:
        last.write_bytes({"empty": b"", "garbage": bytes(range(256)) * 4,
                          "truncated": data[:len(data) // 2],
                          "best.pt": (out / "best.pt").read_bytes()}[damage])
    before = _snapshot(out)
    code, stdout, err = _train_main(capsys, "--out", str(out), "--resume")
    assert code == 2 and stdout == ""
    assert err == f"herdrl: error: argument --resume: {last} {reason}\n"
    assert "weights_only" not in err and _snapshot(out) == before


def test_a_crash_while_saving_keeps_the_previous_last_pt(tmp_path, monkeypatch):
    trainer = Trainer(tiny(episodes=4, val_workers=0), tmp_path, progress=False)
    trainer.run()
    before = (tmp_path / "last.pt").read_bytes()

    def dying_save(obj, fh):  # killed half-way through writing the new last.pt
        fh.write(before[:1000])
        raise KeyboardInterrupt

    monkeypatch.setattr(torch, "save", dying_save)
    with pytest.raises(KeyboardInterrupt):
        trainer.save()
    monkeypatch.undo()
    assert (tmp_path / "last.pt").read_bytes() == before
    assert not list(tmp_path.glob(".*.tmp"))
    assert Trainer.resume(tmp_path, progress=False).finished == 4


@pytest.mark.parametrize("flags,message", [
    (["--seed", "5000"], ("argument --seed: expected an integer in 0..4294 (seed k trains on "
                         "cases k * 10^6 + episode), got 5000")),
    (["--episodes", "1000000"], "argument --episodes: expected at most 999999"),
    (["--seed", "-1"], "argument --seed: expected an integer >= 0, got '-1'"),
    (["--checkpoint-every", "x"], ("argument --checkpoint-every: expected a positive integer, "
                                  "got 'x'")),
    (["--precision", "bfloat16"], ("precision 'bfloat16' exists for LM-SARL's and ST2's "
                                   "compiled steps only, not her-drl")),
])
def test_train_rejects_bad_values_before_any_work(tmp_path, capsys, flags, message):
    with pytest.raises(SystemExit) as exc:
        sys.exit(cli.main(["train", "--policy", "her-drl", "--scenario", "3H1O",
                           "--out", str(tmp_path / "run"), "--no-progress", *flags]))
    err = capsys.readouterr().err
    assert exc.value.code == 2 and err.startswith(f"herdrl: error: {message}")
    assert err.count("\n") == 1 and not list(tmp_path.iterdir())


TIMING = ROOT / "data" / "runs" / "timing"


@pytest.mark.parametrize("rerun", sorted(p.name for p in TIMING.glob("*")) if TIMING.is_dir()
                         else [])
def test_committed_timing_reruns_reproduce_the_committed_runs(rerun):
    """data/runs/timing/<scenario>_<method>_seed<k>_<commit>/ holds the logs of a later rerun of
    a committed run (to time a newer trainer): all columns but the wall time must be equal."""
    folder = TIMING / rerun
    config = json.loads((folder / "config.json").read_text())["train"]
    run = ROOT / "data" / "runs" / config["scenario"] / config["method"] / f"seed{config['seed']}"
    assert log_rows(folder) == log_rows(run)
    assert log_rows(folder, "val_log.csv") == log_rows(run, "val_log.csv")


LEGACY = ROOT / "tests" / "data" / "legacy_resume"


def _load_digest():
    """weights_digest as the fixture's script computes it (tests/data/legacy_resume/digest.py)."""
    spec = importlib.util.spec_from_file_location("legacy_digest", LEGACY / "digest.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.weights_digest


weights_digest = _load_digest()


def _cpu_vendor() -> str:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return "unknown"
    return next((line.split(":", 1)[1].strip() for line in text.splitlines()
                 if line.startswith("vendor_id")), "unknown")


def _same_kernels(expected: dict) -> bool:
    """Whether this CPU runs the kernels the fixture's weight digests were made with: on
    another instruction set (AVX2 against AVX-512), or another vendor's CPU with the same one
    (MKL picks its kernels by vendor too: an AMD EPYC with AVX-512 gave other last bits),
    torch's matrix products round differently in the last bits, so the weights' digest can
    differ while the logs stay identical."""
    return (torch.backends.cpu.get_cpu_capability() == expected.get("cpu_capability", "AVX512")
            and _cpu_vendor() == expected.get("cpu_vendor", "GenuineIntel"))


@pytest.mark.parametrize("case", sorted(p.name for p in LEGACY.iterdir() if p.is_dir()))
def test_a_last_pt_written_before_the_subpackages_resumes_exactly(tmp_path, case):
    """tests/data/legacy_resume/<case>/last.pt was saved at episode 4 by the trainer of commit
    f0ed951 (live objects pickled under the old module names); resumed here, the run finishes
    with the logs and weights of that old code's own continuation."""
    fixture = LEGACY / case
    with pytest.raises(pickle.UnpicklingError):  # it is the old format: objects pickled
        torch.load(fixture / "last.pt", weights_only=True)
    out = tmp_path / "run"
    out.mkdir()
    shutil.copy(fixture / "last.pt", out / "last.pt")
    trainer = Trainer.resume(out, progress=False)
    assert trainer.finished == 4 and trainer.env.rngs[0] is not None
    trainer.run()
    expected = json.loads((fixture / "expected" / "expected.json").read_text())
    assert log_rows(out) == log_rows(fixture / "expected")
    assert log_rows(out, "val_log.csv") == log_rows(fixture / "expected", "val_log.csv")
    assert (trainer.finished, trainer.best_episode) == (expected["finished"],
                                                        expected["best_episode"])
    if _same_kernels(expected):
        assert weights_digest(trainer.model.state_dict()) == expected["final_weights"]
    if expected["best_weights"] is None:  # the best came before the resume point
        assert not (out / "best.pt").exists()
    elif _same_kernels(expected):
        best = torch.load(out / "best.pt", weights_only=True)["state_dict"]
        assert weights_digest(best) == expected["best_weights"]
    # the state it saves now is the declared one, and resumes the same
    saved = torch.load(out / "last.pt", weights_only=True)
    assert (saved["format"], saved["version"], saved["finished"]) == (STATE_FORMAT, 2, 8)


def test_environment_and_recorder_state_continue_bitwise():
    """VecCrowdEnv / EpisodeRecorder state dicts taken mid-episode, loaded into fresh objects
    built the same way, step and record exactly as the originals (random goal draws too)."""
    env_cfg = EnvConfig()
    a = VecCrowdEnv(3, "5H", env_cfg)
    a.reset([0, 1, 2], phase="train")
    rec_a = EpisodeRecorder(3, env_cfg, test_phase=False)
    rec_a.start(np.arange(3), [0, 1, 2], a.seeds, a.pos[:, 0], a.theta)
    rng = np.random.default_rng(0)
    for _ in range(5):
        rec_a.add_step(a.step(rng.integers(0, len(a.action_set), 3)))
    b, rec_b = VecCrowdEnv(3, "5H", env_cfg), EpisodeRecorder(3, env_cfg, test_phase=False)
    b.load_state_dict({k: torch.from_numpy(v) if isinstance(v, np.ndarray) else v
                       for k, v in a.state_dict().items()})
    rec_b.load_state_dict(rec_a.state_dict())
    for _ in range(120):
        actions = rng.integers(0, len(a.action_set), 3)
        ra, rb = a.step(actions), b.step(actions)
        assert np.array_equal(ra.reward, rb.reward) and np.array_equal(ra.robot_pos, rb.robot_pos)
        assert rec_a.add_step(ra) == rec_b.add_step(rb)
    assert np.array_equal(a.goal, b.goal) and a.rngs[1].random_sample() == b.rngs[1].random_sample()
    with pytest.raises(ValueError, match="state 'pos' has shape"):
        VecCrowdEnv(2, "5H", env_cfg).load_state_dict(a.state_dict())
    with pytest.raises(ValueError, match="EpisodeRecorder state lacks 'rewards'"):
        rec_b.load_state_dict({})


def test_epsilon_greedy_draws_once_per_env_then_once_per_explorer():
    greedy = np.array([3, 3, 3, 3])
    rng, twin = np.random.default_rng(5), np.random.default_rng(5)
    actions = epsilon_greedy(greedy.copy(), np.array([0.0, 1.0, 0.0, 1.0]), rng, 81)
    assert actions[0] == actions[2] == 3
    u = twin.random(4)
    assert (u[[1, 3]] < 1.0).all() and list(actions[[1, 3]]) == list(twin.integers(0, 81, 2))
    assert rng.random() == twin.random()  # the same number of draws
    before = rng.bit_generator.state
    assert list(epsilon_greedy(greedy.copy(), 0.0, rng, 81)) == [3, 3, 3, 3]
    twin.random(4)
    assert rng.bit_generator.state == twin.bit_generator.state != before


@pytest.mark.parametrize("case", sorted(p.name for p in LEGACY.iterdir() if p.is_dir()))
def test_a_straight_run_trains_as_the_code_before_the_subpackages(tmp_path, case):
    """The same settings trained from scratch give the old code's logs and final weights (the
    weights' digest on the CPU kernels it was made with, see _same_kernels)."""
    cfg = saved_config(load_training_state(LEGACY / case / "last.pt").config)
    trainer = Trainer(cfg, tmp_path, progress=False)
    trainer.run()
    expected = LEGACY / case / "expected"
    assert log_rows(tmp_path) == log_rows(expected)
    assert log_rows(tmp_path, "val_log.csv") == log_rows(expected, "val_log.csv")
    digests = json.loads((expected / "expected.json").read_text())
    if _same_kernels(digests):
        assert weights_digest(trainer.model.state_dict()) == digests["final_weights"]


def test_the_command_line_parses_the_scenario_once(tmp_path, capsys, monkeypatch):
    """`herdrl train` parses --scenario where argparse reads it; the config, the trainer, its
    validation and best.pt take that Scenario (TrainConfig keeps it parsed)."""
    from herdrl.sim.config import Scenario

    parsed = []
    parse = Scenario.parse.__func__

    def counting(cls, text):
        if not isinstance(text, Scenario):
            parsed.append(text)
        return parse(cls, text)

    monkeypatch.setattr(Scenario, "parse", classmethod(counting))
    code = cli.main(["train", "--policy", "her-drl", "--scenario", "3h1o", "--no-progress",
                     "--episodes", "2", "--num-envs", "2", "--val-every", "2",
                     "--val-cases", "1", "--val-workers", "0", "--log-every", "1",
                     "--out", str(tmp_path / "run")])
    assert code == 0, capsys.readouterr().err
    assert (tmp_path / "run" / "best.pt").is_file()
    assert parsed == ["3h1o"]


def test_resume_refuses_a_run_whose_auto_learning_step_has_changed(tmp_path, monkeypatch):
    """A run started when `--backward auto` picked autograd for ST2 (the code before its
    compiled step) is not silently continued with another step: the resume says why."""
    import herdrl.learn.train as train_module
    from herdrl.learn.updates import AutogradUpdate

    real = train_module.make_update
    monkeypatch.setattr(train_module, "make_update",
                        lambda model, lr, backward, precision: AutogradUpdate(model, lr))
    trainer = Trainer(tiny(method="st2", episodes=2, num_envs=2, val_every=2, val_cases=2,
                           checkpoint_every=1, val_workers=0), tmp_path, progress=False)
    trainer.run()
    monkeypatch.setattr(train_module, "make_update", real)
    with pytest.raises(ValueError, match="chose another learning step"):
        Trainer.resume(tmp_path, progress=False)
