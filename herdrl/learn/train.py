"""Value-network DQN training with the paper's schedule (reference §10), top to bottom.

    python -m herdrl train --policy her-drl --scenario 5H2O --seed 0

One loop (CleanRL's dqn.py is the model): `num_envs` environments step together; every step
the robot acts greedily on Q(s, a) = r(s, a) + gamma^(dt v_pref) V(s'_a) over the 81 actions
(one batched forward over envs x actions) or, with probability epsilon, uniformly at random.
Each transition (rotated state s_t, reward r_t, terminal flag, rotated s_{t+1}) enters a ring
buffer. After every finished episode: 50 minibatches of 100, each one Adam step on

    MSE( V(s_t),  r_t + gamma^(dt v_pref) * V_target(s_{t+1}) * (1 - terminal_t) ).

Every 500 finished episodes the target network becomes a copy of V, and V is validated greedily
on the 100 validation cases; the weights with the best validation average return are `best.pt`.

Schedule per episode, not per step: episode e (numbered in the order episodes start) explores
with epsilon(e); every finished episode triggers its 50 updates (in the order episodes finish;
envs finishing on the same step in env order). So num_envs changes only the ordering.

Inferred choices (the authors released no trainer; reference §10 lists what is unknown):
1. TD target r + gamma^(dt v_pref) V_target(s') with gamma = 0.9, dt v_pref = 0.25, and the
   bootstrap masked by (1 - terminal) where terminal = goal or collision. A timeout is *not*
   terminal (the authors store done = False for it). Upstream VNRL does not mask; the issue asks
   for the mask; `TrainConfig.mask_terminal` switches it.
2. Loss = mean squared error over the minibatch (nn.MSELoss), Adam(lr 1e-3), no gradient
   clipping, no weight decay. (How the step is computed is not a choice of the method:
   herdrl/learn/updates.py uses a hand-written backward for HeR/HoR-DRL, checked against autograd,
   and by default runs it as one compiled call that gives the same bits.)
3. Minibatches are drawn uniformly with replacement from the buffer (the authors' DataLoader
   shuffles without replacement; with thousands of samples the two are indistinguishable). While
   the buffer holds fewer than 100 transitions, a minibatch is the whole buffer.
4. V_target(s') is evaluated for each transition once per target network (when it enters the
   buffer, and for the whole buffer right after each target copy) instead of once per minibatch:
   the target weights are fixed in between, so the targets are the same numbers (up to float32
   batch-order rounding), and a minibatch costs one forward+backward instead of two forwards.
5. epsilon(e) = 0.5 + (0.1 - 0.5) e / 4000 for e < 4000, then 0.1 (the SG-D3QN formula whose log
   lines the authors' logs match). No imitation learning (the authors ran none).
6. Validation runs at episode 0, every 500 episodes and at the end, on validation cases 0..99
   (seeds 10..109), greedily, with the training environment settings.
7. Training cases: episode e of seed k uses case k * 10^6 + e of phase "train" (numpy seed
   100000 + k * 10^6 + e), disjoint from every validation and test seed. The authors trained on
   the test cases themselves (reference §1); we do not.
8. The episode counts: 10,000 single-robot, 15,000 multi-robot (the authors' data.txt lengths).
9. Frame-stacking models (ST2) store stacks of the last 3 rotated states, padded at the start
   of an episode with its first state (the authors' explorer_st).

Outputs in the run folder: config.json, train_log.csv (every 100 episodes: the authors'
data.txt columns plus SR/CR/TO, epsilon, loss, wall time), val_log.csv, best.pt, last.pt (the
resume point: model, target, optimizer, replay buffer, RNG states, counters; written atomically
every `checkpoint_every` episodes).
"""
from __future__ import annotations

import gc
import json
import multiprocessing
import os
import signal
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from herdrl.learn.updates import BACKWARDS, make_update, squeeze_frames
from herdrl.models import FRAMES, METHODS, build_model
from herdrl.policies.checkpoints import FORMAT, load_torch_file, save_checkpoint
from herdrl.policies.observation import ObservationSpec, current_rows
from herdrl.policies.value_policy import FrameStackValuePolicy, ValuePolicy
from herdrl.sim.config import TRAIN_CASE_CAPACITY, EnvConfig, Scenario
from herdrl.sim.env import VecCrowdEnv
from herdrl.sim.metrics import GAMMA, EpisodeRecorder, summarize
from herdrl.sim.rollout import run_episodes
from herdrl.util.atomic import atomic_write
from herdrl.util.provenance import git_revision, package_versions

TRAIN_CASES_PER_SEED = 1_000_000


@dataclass(frozen=True)
class TrainConfig:
    """Everything that defines a run (the paper's / the authors' defaults, reference §10)."""

    method: str = "her-drl"
    scenario: str = "5H2O"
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
    val_workers: int = 1  # validate in a second process (0: in this one); same results
    threads: int = 1
    env: EnvConfig = field(default_factory=EnvConfig)

    def __post_init__(self) -> None:
        sc = Scenario.parse(self.scenario)
        object.__setattr__(self, "scenario", str(sc))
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

    @property
    def variant(self) -> str:
        return "multi" if Scenario.parse(self.scenario).multi_robot else "single"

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


class ReplayBuffer:
    """Ring buffer of (s, r, terminal, s') with the TD target y kept beside each transition.

    states / next_states: (capacity, F, M, D) float32 (F = 1, or 3 stacked frames for ST2).
    """

    def __init__(self, capacity: int, frame_shape: tuple[int, ...]):
        self.capacity = capacity
        self.states = torch.zeros((capacity, *frame_shape))
        self.next_states = torch.zeros((capacity, *frame_shape))
        self.rewards = torch.zeros(capacity)
        self.terminal = torch.zeros(capacity)
        self.targets = torch.zeros(capacity)
        self.position = 0  # next slot to write
        self.size = 0
        self.stale_from = 0  # slots written since the last target computation start here
        self.stale = 0

    def push(self, states, rewards, terminal, next_states) -> None:
        n = states.shape[0]
        idx = (self.position + torch.arange(n)) % self.capacity
        self.states[idx] = states
        self.next_states[idx] = next_states
        self.rewards[idx] = rewards
        self.terminal[idx] = terminal
        if self.stale == 0:
            self.stale_from = self.position
        self.stale = min(self.stale + n, self.capacity)
        self.position = (self.position + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    @torch.no_grad()
    def refresh_targets(self, target_net: nn.Module, discount: float, mask: bool,
                        everything: bool = False, chunk: int = 4096) -> None:
        """y = r + discount * V_target(s') * (1 - terminal) for the stale (or all) slots."""
        if everything:
            idx = torch.arange(self.size)
        else:
            idx = (self.stale_from + torch.arange(self.stale)) % self.capacity
        for part in idx.split(chunk) if len(idx) else ():  # nothing stale: no forward at all
            value = target_net(squeeze_frames(self.next_states[part]))
            keep = 1.0 - self.terminal[part] if mask else 1.0
            self.targets[part] = self.rewards[part] + discount * value * keep
        self.stale = 0

    def state_dict(self) -> dict:
        n = self.size
        return {"states": self.states[:n].clone(), "next_states": self.next_states[:n].clone(),
                "rewards": self.rewards[:n].clone(), "terminal": self.terminal[:n].clone(),
                "targets": self.targets[:n].clone(), "position": self.position, "size": n,
                "stale_from": self.stale_from, "stale": self.stale}

    def load_state_dict(self, state: dict) -> None:
        n = state["size"]
        for name in ("states", "next_states", "rewards", "terminal", "targets"):
            getattr(self, name)[:n] = state[name]
        self.position, self.size = state["position"], n
        self.stale_from, self.stale = state["stale_from"], state["stale"]


def _write_csv(path: Path, rows: list[dict]) -> None:
    def write(fh):
        text = ",".join(rows[0]) + "\n" + "".join(
            ",".join(_fmt(v) for v in row.values()) + "\n" for row in rows)
        fh.write(text.encode())
    if rows:
        atomic_write(path, write)


def _fmt(value) -> str:
    return f"{value:.6g}" if isinstance(value, float) else str(value)


LOG_COLUMNS = ("episode", "total_reward", "average_return", "discomfort_steps", "nav_time",
               "steps", "success_rate", "collision_rate", "timeout_rate", "epsilon", "loss",
               "wall_time_s")
VAL_COLUMNS = ("episode", "success_rate", "collision_rate", "timeout_rate", "nav_time",
               "average_return", "total_reward", "best")


def authors_log_row(records) -> dict:
    """The authors' data.txt columns over a window of training episodes (reference §10): mean total
    reward, mean average return, mean discomfort steps, mean nav time with a collision or timeout
    counted as 30 s, mean step count with a timeout counted as 120 steps."""
    success = np.array([r.status == "success" for r in records])
    timeout = np.array([r.status == "timeout" for r in records])
    return {
        "total_reward": float(np.mean([r.total_reward for r in records])),
        "average_return": float(np.mean([r.average_return for r in records])),
        "discomfort_steps": float(np.mean([r.discomfort_steps for r in records])),
        "nav_time": float(np.mean(np.where(success, [r.nav_time for r in records], 30.0))),
        "steps": float(np.mean(np.where(timeout, 120, [r.steps for r in records]))),
        "success_rate": float(success.mean()),
        "collision_rate": float(np.mean([r.status == "collision" for r in records])),
        "timeout_rate": float(timeout.mean()),
    }


def acting_policy(cfg: TrainConfig, model: nn.Module) -> ValuePolicy:
    """The greedy lookahead policy of `model` with the run's observation profile (frame
    stacks for ST2): what training acts with and validation evaluates."""
    spec = ObservationSpec(cfg.profile, multi=(cfg.variant == "multi"),
                           category=not cfg.method.endswith("-nocate"))
    cls = FrameStackValuePolicy if FRAMES.get(cfg.method, 1) > 1 else ValuePolicy
    return cls(model, spec, name=cfg.method)


def _worker_init(parent_pid: int) -> None:
    """The validation process dies with the trainer, even a SIGKILLed one (a forked worker
    holds its own copy of the task pipe, so it would otherwise wait forever)."""
    if sys.platform.startswith("linux"):
        import ctypes

        PR_SET_PDEATHSIG = 1
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL))
    if os.getppid() != parent_pid:  # the trainer died before prctl took effect
        os._exit(0)
    # Ctrl-C reaches the whole process group: the trainer handles it (one line, exit 130) and
    # shuts this process down; here it would only print a traceback
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # one thread: it has the second core to itself, and a forked child must not enter the
    # OpenMP pool its parent may have started (--threads > 1)
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)


def validation_summary(cfg: TrainConfig, state_dict: dict) -> dict:
    """Greedy episodes of the given weights on validation cases 0..val_cases-1 (seeds 10..):
    the summary of herdrl.sim.metrics. Runs in the validation process (or in the trainer's, with
    its thread settings)."""
    sc = Scenario.parse(cfg.scenario)
    model = build_model(cfg.method, cfg.variant, sc.humans, sc.other_robots)
    model.load_state_dict(state_dict)
    model.eval()
    records = run_episodes(acting_policy(cfg, model), cfg.scenario, range(cfg.val_cases),
                           phase="val", num_envs=min(100, cfg.val_cases), config=cfg.env,
                           progress=False)
    return summarize(records, cfg.env)


class Trainer:
    """One run. `run()` trains until `config.episodes` episodes have finished; `save()` /
    `Trainer.resume()` checkpoint and restore everything, so a resumed run continues exactly
    where the checkpoint was taken (the same log as an uninterrupted run)."""

    def __init__(self, config: TrainConfig, out_dir: Path, progress: bool = True):
        self.cfg = cfg = config
        self.out = Path(out_dir)
        self.progress = progress
        torch.set_num_threads(cfg.threads)
        torch.set_flush_denormal(True)  # denormals slowed Adam's kernel ~6x (README, Training)
        torch.manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)  # exploration and minibatch draws
        sc = Scenario.parse(cfg.scenario)
        self.model = build_model(cfg.method, cfg.variant, sc.humans, sc.other_robots)
        self.target = build_model(cfg.method, cfg.variant, sc.humans, sc.other_robots)
        self.target.load_state_dict(self.model.state_dict())
        self.target.requires_grad_(False)
        self.learner = make_update(self.model, cfg.learning_rate, cfg.backward)
        self.optimizer = self.learner.optimizer
        self.policy = acting_policy(cfg, self.model)
        self.spec = self.policy.spec
        self.discount = cfg.gamma ** (cfg.env.dt * cfg.env.robot_v_pref)
        self.frames = FRAMES.get(cfg.method, 1)
        self.buffer = ReplayBuffer(cfg.capacity, (self.frames, sc.num_agents - 1, self.spec.dim))
        E = cfg.num_envs
        self.env = VecCrowdEnv(E, sc, cfg.env)
        self.recorder = EpisodeRecorder(E, cfg.env, test_phase=False)
        self.epsilon = np.zeros(E)  # epsilon of the episode running in each env
        self.running = np.zeros(E, dtype=bool)
        self.history: torch.Tensor | None = None  # (E, F, M, D) current (stacked) states
        self.started = 0  # episodes started (= the next episode's number)
        self.finished = 0  # episodes finished (each triggered its updates)
        self.best_return = -np.inf
        self.best_episode = -1
        self.wall_before = 0.0  # training wall time spent before this process (resumed runs)
        self.window: list = []  # records finished since the last log row
        self.window_losses: list[float] = []
        self.log_rows: list[dict] = []
        self.val_rows: list[dict] = []
        self._scratch = build_model(cfg.method, cfg.variant, sc.humans, sc.other_robots)
        self._pending: list[list] = []  # [episode, weights, future] of unrecorded validations
        self._pool: ProcessPoolExecutor | None = None
        self._bar = None
        self.saved_episode: int | None = None  # episode count in the last last.pt written

    # ---------------------------------------------------------------- learning
    def update(self) -> float:
        """One Adam step on a minibatch of stored transitions; returns its loss."""
        buf = self.buffer
        n = min(self.cfg.batch_size, buf.size)
        return self.learner.step_rows(buf.states, buf.targets, self.rng.integers(0, buf.size, n))

    def _learn_after_episode(self) -> None:
        cfg = self.cfg
        self.buffer.refresh_targets(self.target, self.discount, cfg.mask_terminal)
        losses = [self.update() for _ in range(cfg.batches_per_episode)]
        self.window_losses.append(float(np.mean(losses)))
        if self.finished % cfg.target_update_episodes == 0:
            self.target.load_state_dict(self.model.state_dict())
            self.buffer.refresh_targets(self.target, self.discount, cfg.mask_terminal,
                                        everything=True)

    # ---------------------------------------------------------------- acting
    def _rows_now(self) -> torch.Tensor:
        """(E, M, D) rotated current states of all environments."""
        return current_rows(self.env.observe(), self.spec)

    def _act(self) -> np.ndarray:
        state, look = self.env.observe(), self.env.lookahead()
        actions = self.policy.values(state, look).argmax(dim=1).numpy().astype(np.int64)
        explore = self.rng.random(self.cfg.num_envs) < self.epsilon
        if explore.any():
            actions[explore] = self.rng.integers(0, len(self.env.action_set), explore.sum())
        return actions

    def _start(self, env_ids: np.ndarray) -> None:
        """Start the next episodes (in number order) in env_ids."""
        episodes = self.started + np.arange(len(env_ids))
        cases = [self.cfg.train_case(int(e)) for e in episodes]
        self.env.reset(cases, phase="train", env_ids=env_ids)
        self.recorder.start(env_ids, episodes, self.env.seeds[env_ids], self.env.pos[:, 0],
                            self.env.theta)
        self.epsilon[env_ids] = [self.cfg.epsilon(int(e)) for e in episodes]
        self.running[env_ids] = True
        self.policy.reset(env_ids)
        rows = self._rows_now()[env_ids]
        self.history[env_ids] = rows[:, None].expand(-1, self.frames, -1, -1)
        self.started += len(env_ids)

    # ---------------------------------------------------------------- validation, logs
    def validate(self) -> None:
        """Validate the current weights: a snapshot goes to the validation process (or is
        validated here, val_workers = 0); `_collect` records the results in episode order."""
        snapshot = {k: v.detach().clone() for k, v in self.model.state_dict().items()}
        future = self._pool.submit(validation_summary, self.cfg, snapshot) if self._pool else None
        self._pending.append([self.finished, snapshot, future])
        if future is None:
            self._collect(wait=True)

    def _collect(self, wait: bool = False) -> None:
        """Record the validations that have finished (all of them if `wait`), oldest first."""
        while self._pending:
            episode, snapshot, future = self._pending[0]
            if future is None:
                summary = validation_summary(self.cfg, snapshot)
            elif wait or future.done():
                summary = future.result()
            else:
                return
            self._pending.pop(0)
            best = summary["average_return"] > self.best_return
            if best:
                self.best_return, self.best_episode = summary["average_return"], episode
                self._scratch.load_state_dict(snapshot)
                save_checkpoint(self.out / "best.pt", self._scratch, self._meta(episode))
            self.val_rows.append({"episode": episode, **{
                k: summary[k] for k in VAL_COLUMNS[1:-1]}, "best": int(best)})
            _write_csv(self.out / "val_log.csv", self.val_rows)
            if self._bar is not None:
                self._bar.set_postfix(val_sr=f"{summary['success_rate']:.2f}",
                                      best=f"{self.best_return:.3f}")

    def _meta(self, episode: int) -> dict:
        sc = Scenario.parse(self.cfg.scenario)
        return {"method": self.cfg.method, "variant": self.cfg.variant, "humans": sc.humans,
                "other_robots": sc.other_robots, "profile": self.cfg.profile,
                "source": f"herdrl train ({_shown_path(self.out)})", "train_seed": self.cfg.seed,
                "episode": episode, "val_average_return": float(self.best_return),
                "git": git_revision()}

    def wall_time(self) -> float:
        return self.wall_before + (time.perf_counter() - self._clock)

    def _log_row(self) -> None:
        row = {"episode": self.finished, **authors_log_row(self.window),
               "epsilon": self.cfg.epsilon(self.finished - 1),
               "loss": float(np.mean(self.window_losses)), "wall_time_s": self.wall_time()}
        self.log_rows.append({k: row[k] for k in LOG_COLUMNS})
        _write_csv(self.out / "train_log.csv", self.log_rows)
        self.window, self.window_losses = [], []

    # ---------------------------------------------------------------- the loop
    def run(self) -> None:
        """Train to cfg.episodes; validations run beside training in a forked process."""
        if self.cfg.val_workers:
            context = multiprocessing.get_context(
                "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn")
            self._pool = ProcessPoolExecutor(1, mp_context=context, initializer=_worker_init,
                                             initargs=(os.getpid(),))
            for entry in self._pending:  # restored from last.pt: validate them again
                entry[2] = self._pool.submit(validation_summary, self.cfg, entry[1])
        try:
            self._run()
        finally:
            if self._pool is not None:
                self._pool.shutdown(cancel_futures=True)
                self._pool = None

    def _run(self) -> None:
        cfg = self.cfg
        gc.freeze()  # the long-lived objects built so far need no more cyclic-GC passes
        self._clock = time.perf_counter()
        self._write_config()
        if not self.val_rows and not self._pending:
            self.validate()  # episode 0, like the authors
        if self.history is None:  # a fresh run (a resumed one restores all of this)
            self.history = torch.zeros((cfg.num_envs, *self.buffer.states.shape[1:]))
            self._start(np.arange(min(cfg.num_envs, cfg.episodes)))
        bar = self._bar = tqdm(total=cfg.episodes, initial=self.finished, unit="ep",
                               smoothing=0.02, disable=not self.progress,
                               desc=f"{cfg.method} {cfg.scenario} seed {cfg.seed}")
        while self.finished < cfg.episodes:
            res = self.env.step(self._act())
            stepped = np.flatnonzero(res.active & self.running)
            nxt = self.history.roll(-1, dims=1)
            nxt[:, -1] = self._rows_now()
            self.buffer.push(self.history[stepped],
                             torch.from_numpy(res.reward[stepped].astype(np.float32)),
                             torch.from_numpy(res.terminated[stepped].astype(np.float32)),
                             nxt[stepped])
            self.history = nxt
            checkpoint_due = False
            for e, record in self.recorder.record(res):  # finished episodes, env order
                self.running[e] = False
                self.finished += 1
                self.window.append(record)
                self._learn_after_episode()
                bar.update(1)
                if self.finished % cfg.log_every == 0:
                    self._log_row()
                if self.finished % cfg.val_every == 0 or self.finished == cfg.episodes:
                    self.validate()
                self._collect()
                checkpoint_due |= self.finished % cfg.checkpoint_every == 0
                if self.started < cfg.episodes:
                    self._start(np.array([e]))
            if self.finished == cfg.episodes:
                self._collect(wait=True)
            if checkpoint_due or self.finished == cfg.episodes:
                self.save()
        self._collect(wait=True)
        bar.close()
        self._bar = None

    # ---------------------------------------------------------------- persistence
    def _write_config(self) -> None:
        """config.json: written when the run starts; a resume appends (episode, git hash)."""
        path = self.out / "config.json"
        if path.exists() and self.finished > 0:
            info = json.loads(path.read_text())
            info.setdefault("resumed", []).append({"episode": self.finished,
                                                   "git": git_revision()})
            atomic_write(path, lambda fh: fh.write((json.dumps(info, indent=2) + "\n").encode()))
            return
        info = {"train": asdict(self.cfg), "profile": self.cfg.profile,
                "action_set": f"{len(self.env.action_set)} actions "
                              f"({'holonomic' if self.env.action_set.holonomic else 'unicycle'})",
                "git": git_revision(), "versions": {**package_versions(),
                                                    "torch": torch.__version__},
                "inferred_choices": "see herdrl/learn/train.py module docstring"}
        atomic_write(path, lambda fh: fh.write((json.dumps(info, indent=2) + "\n").encode()))

    def save(self) -> None:
        """Write last.pt atomically: everything needed to continue exactly from here. The new
        file is written beside the old one and renamed over it once complete (herdrl.util.atomic),
        so a crash while saving keeps the previous last.pt: at most one interval is lost."""
        state = {
            "config": asdict(self.cfg), "model": self.model.state_dict(),
            "target": self.target.state_dict(), "optimizer": self.optimizer.state_dict(),
            "buffer": self.buffer.state_dict(), "numpy_rng": self.rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(), "env": self.env, "recorder": self.recorder,
            "epsilon": self.epsilon, "running": self.running, "history": self.history,
            "started": self.started, "finished": self.finished,
            "best_return": self.best_return, "best_episode": self.best_episode,
            "wall_time": self.wall_time(), "window": self.window,
            "window_losses": self.window_losses, "log_rows": self.log_rows,
            "val_rows": self.val_rows, "policy_state": _policy_state(self.policy),
            "pending_validations": [(ep, snap) for ep, snap, _ in self._pending],
        }
        atomic_write(self.out / "last.pt", lambda fh: torch.save(state, fh))
        self.saved_episode = self.finished

    @classmethod
    def resume(cls, out_dir: Path, progress: bool = True, state: dict | None = None,
               **overrides) -> Trainer:
        """The trainer saved in out_dir/last.pt (or `state`, from load_training_state). best.pt,
        train_log.csv and val_log.csv are rewritten from it as training goes on. `overrides`
        replace settings that change no result (RESUME_OVERRIDES: threads, val_workers,
        checkpoint_every) for the resumed process."""
        out_dir = Path(out_dir)
        unknown = set(overrides) - set(RESUME_OVERRIDES)
        if unknown:
            raise ValueError(f"a resumed run keeps its settings; only {RESUME_OVERRIDES} may "
                             f"change, not {sorted(unknown)}")
        if state is None:
            state = load_training_state(out_dir / "last.pt")
        for stale in out_dir.glob(".*.tmp"):  # a write cut short by a kill; the file it was
            stale.unlink()  # replacing is intact
        cfg_dict = dict(state["config"])
        cfg_dict["env"] = _env_config(cfg_dict["env"])
        cfg_dict.setdefault("backward", "autograd")  # runs saved before the kernel existed
        cfg_dict.update(overrides)
        trainer = cls(TrainConfig(**cfg_dict), out_dir, progress)
        trainer.model.load_state_dict(state["model"])
        trainer.target.load_state_dict(state["target"])
        trainer.optimizer.load_state_dict(state["optimizer"])
        trainer.buffer.load_state_dict(state["buffer"])
        trainer.rng.bit_generator.state = state["numpy_rng"]
        torch.set_rng_state(state["torch_rng"])
        for name in ("env", "recorder", "epsilon", "running", "history", "started", "finished",
                     "best_return", "best_episode", "window", "window_losses", "log_rows",
                     "val_rows"):
            setattr(trainer, name, state[name])
        trainer.wall_before = state["wall_time"]
        trainer._pending = [[ep, snap, None] for ep, snap in state.get("pending_validations", [])]
        trainer.policy.__dict__.update(state["policy_state"])
        trainer.saved_episode = trainer.finished
        return trainer


# Settings a resumed run may change: they change no result, only the speed or the resume points.
RESUME_OVERRIDES = ("threads", "val_workers", "checkpoint_every")
_STATE_KEYS = ("config", "model", "target", "optimizer", "buffer", "numpy_rng", "torch_rng",
               "env", "recorder", "finished", "started", "wall_time", "policy_state")


def load_training_state(path: Path) -> dict:
    """The contents of a last.pt (our own file: unpickled with weights_only=False, so only a
    torch zip file is opened). A missing, empty, truncated or foreign file is one ValueError
    (FileNotFoundError if missing) naming the file and the reason."""
    state = load_torch_file(path, weights_only=False, what="herdrl training state")
    if isinstance(state, dict) and state.get("format") == FORMAT:
        raise ValueError(f"{path} is a model checkpoint (like best.pt), not a herdrl training "
                         "state (last.pt)")
    missing = [k for k in _STATE_KEYS if k not in state] if isinstance(state, dict) else None
    if missing is None or missing:
        raise ValueError(f"{path} is not a herdrl training state (last.pt)"
                         + (f": it lacks {', '.join(missing[:3])}{', ...' * (len(missing) > 3)}"
                            if missing else ""))
    return state


def _shown_path(path: Path) -> str:
    """The run folder as checkpoints record it: relative to the project (data/runs/...) or the
    working directory when inside them, else its last three parts (<scenario>/<method>/seed<k>),
    never the machine's absolute path (herdrl.util.paths)."""
    from herdrl.util.paths import portable_path

    return portable_path(Path(path).resolve(), tail=3)


def _policy_state(policy: ValuePolicy) -> dict:
    """The acting policy's per-env memory (the ST2 frame history; nothing for others)."""
    return {k: v for k, v in vars(policy).items() if k in ("_prev_pos", "_prev_vel", "_fresh")}


def _env_config(d: dict) -> EnvConfig:
    from herdrl.sim.config import RewardConfig

    d = dict(d)
    d["reward"] = RewardConfig(**d["reward"])
    return EnvConfig(**d)


def default_run_dir(method: str, scenario: str, seed: int) -> Path:
    from herdrl.policies.registry import run_dir

    return run_dir(method, scenario, seed)


# train options that define a run: on --resume they may be left out or equal the saved value
_RUN_OPTIONS = {"seed": "--seed", "episodes": "--episodes", "num_envs": "--num-envs",
                "profile": "--profile", "backward": "--backward",
                "humans_after_goal": "--humans-after-goal", "val_every": "--val-every",
                "val_cases": "--val-cases", "log_every": "--log-every"}
_PROCESS_OPTIONS = {"threads": "--threads", "val_workers": "--val-workers",
                    "checkpoint_every": "--checkpoint-every"}
_DEFAULTS = {"seed": 0, "num_envs": 16, "profile": "paper", "backward": "auto",
             "humans_after_goal": EnvConfig.humans_after_goal, "threads": 1, "val_workers": 1,
             "checkpoint_every": 100, "val_every": 500, "val_cases": 100, "log_every": 100}


def _given(args, name: str):
    """The value of a train option, None when it was left out."""
    return getattr(args, name, None)


def _check_resume_options(args, out: Path, saved: dict) -> None:
    """Every run-defining option given with --resume equals the run's saved value."""
    saved = dict(saved)
    saved["humans_after_goal"] = saved["env"]["humans_after_goal"]
    saved.setdefault("backward", "autograd")
    if saved["method"] != args.policy or saved["scenario"] != str(args.scenario):
        raise ValueError(f"{out}/last.pt is a {saved['method']} {saved['scenario']} run, not "
                         f"{args.policy} {args.scenario}")
    for name, flag in _RUN_OPTIONS.items():
        value = _given(args, name)
        if value is not None and value != saved[name]:
            raise ValueError(
                f"argument {flag}: the run in {out} was started with {flag} {saved[name]}; "
                f"--resume continues it with its saved settings (leave {flag} out, or train "
                f"with {flag} {value} in another --out)")


def train_cli(args) -> int:
    """`python -m herdrl train ...` (see herdrl/cli.py for the options). Options left out are
    None: a new run takes the defaults, a resumed one its saved settings."""
    if args.policy not in METHODS:
        raise ValueError(f"argument --policy: unknown method '{args.policy}': expected one of "
                         f"{', '.join(METHODS)}")
    seed = _given(args, "seed")
    out = Path(args.out) if args.out else default_run_dir(args.policy, str(args.scenario),
                                                          seed or 0)
    last = out / "last.pt"
    if args.resume and last.exists():
        try:
            state = load_training_state(last)
        except (ValueError, FileNotFoundError) as exc:
            raise ValueError(f"argument --resume: {exc}") from None
        _check_resume_options(args, out, state["config"])
        overrides = {name: _given(args, name) for name in _PROCESS_OPTIONS
                     if _given(args, name) is not None}
        trainer = Trainer.resume(out, progress=not args.no_progress, state=state, **overrides)
        del state
        print(f"resuming {out} at episode {trainer.finished}/{trainer.cfg.episodes}")
    else:
        if args.resume:
            print(f"no checkpoint at {last}: training starts from scratch")
        elif last.exists() or (out / "train_log.csv").exists():
            raise ValueError(f"{out} already holds a run; pass --resume to continue it or "
                             "--out for a new folder")
        opts = {name: _given(args, name) if _given(args, name) is not None else default
                for name, default in _DEFAULTS.items()}
        episodes = _given(args, "episodes")
        sc = Scenario.parse(args.scenario)
        if episodes is not None and episodes >= TRAIN_CASES_PER_SEED:
            raise ValueError(f"argument --episodes: expected at most "
                             f"{TRAIN_CASES_PER_SEED - 1} (the training cases of one seed), "
                             f"got {episodes}")
        top = max_train_seed(episodes or (15_000 if sc.multi_robot else 10_000))
        if opts["seed"] > top:
            raise ValueError(f"argument --seed: expected an integer in 0..{top} (seed k trains "
                             f"on cases k * 10^6 + episode), got {opts['seed']}")
        env = replace(EnvConfig(), humans_after_goal=opts["humans_after_goal"])
        cfg = TrainConfig(method=args.policy, scenario=str(sc), seed=opts["seed"],
                          episodes=episodes, num_envs=opts["num_envs"], profile=opts["profile"],
                          checkpoint_every=opts["checkpoint_every"], threads=opts["threads"],
                          backward=opts["backward"], val_workers=opts["val_workers"],
                          val_every=opts["val_every"], val_cases=opts["val_cases"],
                          log_every=opts["log_every"], env=env)
        trainer = Trainer(cfg, out, progress=not args.no_progress)
    try:
        trainer.run()
    except KeyboardInterrupt:
        where = (f"{last} holds episode {trainer.saved_episode}: continue with --resume"
                 if trainer.saved_episode is not None else "no checkpoint was written yet")
        raise KeyboardInterrupt(where) from None
    print(f"{trainer.finished} episodes in {trainer.wall_time():.0f} s; best validation "
          f"average return {trainer.best_return:.4f} at episode {trainer.best_episode}: "
          f"{out / 'best.pt'}")
    return 0
