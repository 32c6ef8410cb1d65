"""Value-network DQN training with the paper's schedule (reference §10), top to bottom.

    python -m herdrl train --policy her-drl --scenario 5H2O --seed 0

One loop, `Trainer._run` (CleanRL's dqn.py is the model): `num_envs` environments step together; every step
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
every `checkpoint_every` episodes; snapshot.py packs it without the buffer into a committable
portable.pt, which --resume also continues from, refilling the buffer first). Beside the
loop: herdrl/learn/config.py (TrainConfig), replay.py (the buffer), validation.py (the
validation process, results in episode order), run_folder.py (the files, and the declared
state last.pt holds).
"""
from __future__ import annotations

import gc
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from herdrl.learn.config import (  # noqa: F401 - TrainConfig's home; imported from here too
    RESUME_OVERRIDES,
    TRAIN_CASES_PER_SEED,
    TrainConfig,
    check_resume_overrides,
    max_train_seed,
    saved_config,
)
from herdrl.learn.diagnostics import dead_head_message, dead_value_head, recent_states
from herdrl.learn.replay import ReplayBuffer
from herdrl.learn.run_folder import (
    LOG_COLUMNS,
    VAL_COLUMNS,
    RunFolder,
    TrainingState,
    load_training_state,
)
from herdrl.learn.snapshot import PORTABLE, dropped_replay
from herdrl.learn.updates import CompiledUpdate, make_update
from herdrl.learn.validation import (  # noqa: F401 - benchmarks import validation_summary here
    Validations,
    acting_policy,
    validation_summary,
)
from herdrl.models import FRAMES, METHODS, build_model
from herdrl.models.compiled_step import use_compiled_inference
from herdrl.models.fast_dropout import use_fast_dropout
from herdrl.policies.observation import current_rows
from herdrl.policies.value_policy import ValuePolicy, epsilon_greedy
from herdrl.sim.config import EnvConfig, Scenario
from herdrl.sim.env import VecCrowdEnv
from herdrl.sim.metrics import EpisodeRecord, EpisodeRecorder
from herdrl.util.memory import keep_freed_memory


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


class Trainer:
    """One run. `run()` trains until `config.episodes` episodes have finished; `save()` /
    `Trainer.resume()` checkpoint and restore everything, so a resumed run continues exactly
    where the checkpoint was taken (the same log as an uninterrupted run)."""

    def __init__(self, config: TrainConfig, out_dir: Path, progress: bool = True):
        self.cfg = cfg = config
        self.out = Path(out_dir)
        self.folder = RunFolder(self.out)
        self.progress = progress
        torch.set_num_threads(cfg.threads)
        torch.set_flush_denormal(True)  # denormals slowed Adam's kernel ~6x (README, Training)
        keep_freed_memory()  # ST2's step faulted its buffers in anew each call (util/memory.py)
        torch.manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)  # exploration and minibatch draws
        sc = cfg.parsed_scenario
        self.model = build_model(cfg.method, cfg.variant, sc.humans, sc.other_robots,
                                 **cfg.model_options)
        self.target = build_model(cfg.method, cfg.variant, sc.humans, sc.other_robots,
                                 **cfg.model_options)
        self.target.load_state_dict(self.model.state_dict())
        self.target.requires_grad_(False)
        self.learner = make_update(self.model, cfg.learning_rate, cfg.backward, cfg.precision)
        if isinstance(self.learner, CompiledUpdate):  # acting and TD targets compiled too
            for net in (self.model, self.target):
                use_compiled_inference(net, cfg.precision)
        for net in (self.model, self.target):  # ST2: hashed dropout masks (fast_dropout.py)
            use_fast_dropout(net)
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
        self.window: list[EpisodeRecord] = []  # records finished since the last log row
        self.window_losses: list[float] = []
        self.log_rows: list[dict] = []
        self.val_rows: list[dict] = []
        self.validations = Validations(cfg, cfg.val_workers)
        self._scratch = build_model(cfg.method, cfg.variant, sc.humans, sc.other_robots,
                                 **cfg.model_options)
        self._bar = None
        self.saved_episode: int | None = None  # episode count in the last last.pt written
        self.dead_head_warned = False  # the warning of diagnostics.dead_value_head, once
        self.resume_note: dict | None = None  # what config.json's entry of this resume adds

    # ---------------------------------------------------------------- the loop
    def run(self) -> None:
        """Train to cfg.episodes; validations run beside training in a forked process."""
        self.validations.open()
        try:
            self._run()
        finally:
            self.validations.close()

    def _run(self) -> None:
        """The training loop: the schedule of the module docstring, top to bottom."""
        cfg, env, buffer = self.cfg, self.env, self.buffer
        gc.freeze()  # the long-lived objects built so far need no more cyclic-GC passes
        self._clock = time.perf_counter()
        self.folder.write_config(cfg, env.action_set, self.finished, self.resume_note)
        if not self.val_rows and not self.validations.pending:
            self.validate()  # episode 0, like the authors
        if self.history is None:  # a fresh run (a resumed one restores all of this)
            self.history = torch.zeros((cfg.num_envs, *buffer.states.shape[1:]))
            self._start(np.arange(min(cfg.num_envs, cfg.episodes)))
        bar = self._bar = tqdm(total=cfg.episodes, initial=self.finished, unit="ep",
                               smoothing=0.02, disable=not self.progress,
                               desc=f"{cfg.method} {cfg.scenario} seed {cfg.seed}")
        while self.finished < cfg.episodes:
            res = env.step(self._act())  # epsilon-greedy on r(s, a) + discount * V(s'_a)
            # store (s_t, r_t, terminal_t, s_t+1) of every environment that stepped
            stepped = np.flatnonzero(res.active & self.running)
            nxt = self.history.roll(-1, dims=1)
            nxt[:, -1] = current_rows(env.observe(), self.spec)
            buffer.push(self.history[stepped],
                        torch.from_numpy(res.reward[stepped].astype(np.float32)),
                        torch.from_numpy(res.terminated[stepped].astype(np.float32)), nxt[stepped])
            self.history = nxt
            checkpoint_due = False
            for e, record in self.recorder.add_step(res):  # finished episodes, env order
                self.running[e] = False
                self.finished += 1
                self.window.append(record)
                # learn: TD targets of the new transitions, then the minibatch steps
                buffer.refresh_targets(self.target, self.discount, cfg.mask_terminal)
                if buffer.ready:  # not ready: a run resumed from a snapshot refills first
                    losses = [self.update() for _ in range(cfg.batches_per_episode)]
                    self.window_losses.append(float(np.mean(losses)))
                if self.finished % cfg.target_update_episodes == 0:
                    self.target.load_state_dict(self.model.state_dict())
                    buffer.refresh_targets(self.target, self.discount, cfg.mask_terminal,
                                           everything=True)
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

    # ---------------------------------------------------------------- acting, learning
    def _act(self) -> np.ndarray:
        """(E,) action ids: greedy on Q(s, a), uniformly random with each env's epsilon."""
        state, look = self.env.observe(), self.env.lookahead()
        actions = self.policy.values(state, look).argmax(dim=1).numpy().astype(np.int64)
        return epsilon_greedy(actions, self.epsilon, self.rng, len(self.env.action_set))

    def update(self) -> float:
        """One Adam step on a minibatch of stored transitions; returns its loss."""
        buf = self.buffer
        n = min(self.cfg.batch_size, buf.size)
        return self.learner.step_rows(buf.states, buf.targets, self.rng.integers(0, buf.size, n))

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
        rows = current_rows(self.env.observe(), self.spec)[env_ids]
        self.history[env_ids] = rows[:, None].expand(-1, self.frames, -1, -1)
        self.started += len(env_ids)

    # ---------------------------------------------------------------- validation, logs
    def validate(self) -> None:
        """Validate the current weights: a snapshot goes to the validation process (or is
        validated here, val_workers = 0); `_collect` records the results in episode order."""
        self.validations.submit(self.finished, self.model)
        if self.validations.pool is None:
            self._collect(wait=True)

    def _collect(self, wait: bool = False) -> None:
        """Record the validations that have finished (all of them if `wait`), oldest first:
        a val_log.csv row each, and best.pt when one beats the best average return so far."""
        for episode, weights, summary in self.validations.results(wait):
            best = summary["average_return"] > self.best_return
            if best:
                self.best_return, self.best_episode = summary["average_return"], episode
                self._scratch.load_state_dict(weights)
                self.folder.write_best(self._scratch, self.cfg, episode, self.best_return)
            self.val_rows.append({"episode": episode, **{
                k: summary[k] for k in VAL_COLUMNS[1:-1]}, "best": int(best)})
            self.folder.write_val_log(self.val_rows)
            if self._bar is not None:
                self._bar.set_postfix(val_sr=f"{summary['success_rate']:.2f}",
                                      best=f"{self.best_return:.3f}")

    def wall_time(self) -> float:
        return self.wall_before + (time.perf_counter() - self._clock)

    def _log_row(self) -> None:
        row = {"episode": self.finished, **authors_log_row(self.window),
               "epsilon": self.cfg.epsilon(self.finished - 1),
               "loss": float(np.mean(self.window_losses)) if self.window_losses else np.nan,
               "wall_time_s": self.wall_time()}
        self.log_rows.append({k: row[k] for k in LOG_COLUMNS})
        self.folder.write_train_log(self.log_rows)
        self.window, self.window_losses = [], []
        self._check_value_head()

    def _check_value_head(self) -> None:
        """Warn once if a V >= 0 head (GAT-DRL's) is 0 on every recent stored state: such a
        run never learns (herdrl.learn.diagnostics). Reads the weights only."""
        if self.dead_head_warned or not getattr(self.model, "nonnegative_value", False):
            return
        buf = self.buffer
        recent = recent_states(buf.states, buf.position, buf.size) if buf.size else None
        if recent is not None and dead_value_head(self.model, recent):
            self.dead_head_warned = True
            message = dead_head_message(self.cfg.method, self.finished, len(recent))
            (tqdm.write if self._bar is not None else print)(message, file=sys.stderr)

    # ---------------------------------------------------------------- persistence
    def save(self) -> None:
        """Write last.pt atomically: everything needed to continue exactly from here
        (herdrl.learn.run_folder.TrainingState). A crash while saving keeps the previous
        last.pt: at most one interval is lost."""
        self.folder.save_state(TrainingState(
            config=asdict(self.cfg), model=self.model.state_dict(),
            target=self.target.state_dict(), optimizer=self.optimizer.state_dict(),
            buffer=self.buffer.state_dict(), numpy_rng=self.rng.bit_generator.state,
            torch_rng=torch.get_rng_state(), env=self.env.state_dict(),
            recorder=self.recorder.state_dict(), policy=_policy_memory(self.policy),
            epsilon=self.epsilon, running=self.running, history=self.history,
            started=self.started, finished=self.finished, best_return=float(self.best_return),
            best_episode=self.best_episode, wall_time=self.wall_time(),
            window=[record.as_row() for record in self.window],
            window_losses=list(self.window_losses), log_rows=self.log_rows,
            val_rows=self.val_rows, pending_validations=self.validations.snapshots()))
        self.saved_episode = self.finished
        (self.out / PORTABLE).unlink(missing_ok=True)  # a snapshot resumed from: superseded

    @classmethod
    def resume(cls, out_dir: Path, progress: bool = True, state: TrainingState | None = None,
               **overrides) -> Trainer:
        """The trainer saved in out_dir/last.pt (or `state`, from load_training_state). best.pt,
        train_log.csv and val_log.csv are rewritten from it as training goes on. `overrides`
        replace settings that change no result (RESUME_OVERRIDES: threads, val_workers,
        checkpoint_every) for the resumed process."""
        folder = RunFolder(out_dir)
        check_resume_overrides(overrides)
        if state is None:
            state = folder.load_state()
        folder.remove_interrupted_writes()
        trainer = cls(saved_config(state.config, **overrides), folder.path, progress)
        trainer.model.load_state_dict(state.model)
        trainer.target.load_state_dict(state.target)
        try:
            trainer.optimizer.load_state_dict(state.optimizer)
        except ValueError:  # Adam over other parameter tensors: another learning step
            saved = len(state.optimizer["param_groups"][0]["params"])
            raise ValueError(
                f"{folder.path}: this run's optimizer holds {saved} parameter tensor(s), but "
                f"its --backward {trainer.cfg.backward} now picks "
                f"{type(trainer.learner).__name__} "
                f"({len(trainer.optimizer.param_groups[0]['params'])}) for "
                f"{trainer.cfg.method}: the code that started the run chose another learning "
                f"step. Resume it with that code (its git commit is in config.json)") from None
        trainer.buffer.load_state_dict(state.buffer)
        if dropped_replay(state) is not None:
            trainer.resume_note = {"replay": f"dropped {dropped_replay(state)} transitions "
                                             f"(resumed from {PORTABLE}); no update until "
                                             f"{trainer.buffer.refill_until} were stored"}
        trainer.rng.bit_generator.state = state.numpy_rng
        torch.set_rng_state(state.torch_rng)
        trainer.env.load_state_dict(state.env)
        trainer.recorder.load_state_dict(state.recorder)
        trainer.policy.__dict__.update(state.policy)
        trainer.epsilon, trainer.running = state.epsilon, state.running
        trainer.history = state.history
        trainer.started, trainer.finished = state.started, state.finished
        trainer.best_return, trainer.best_episode = state.best_return, state.best_episode
        trainer.wall_before = state.wall_time
        trainer.window = [EpisodeRecord(**row) for row in state.window]
        trainer.window_losses = list(state.window_losses)
        trainer.log_rows, trainer.val_rows = state.log_rows, state.val_rows
        trainer.validations.restore(state.pending_validations)
        trainer.saved_episode = trainer.finished
        return trainer


def _policy_memory(policy: ValuePolicy) -> dict:
    """The acting policy's per-env memory (the ST2 frame history; nothing for others)."""
    return {k: v for k, v in vars(policy).items() if k in ("_prev_pos", "_prev_vel", "_fresh")}


def default_run_dir(method: str, scenario: str, seed: int) -> Path:
    from herdrl.policies.registry import run_dir

    return run_dir(method, scenario, seed)


# train options that define a run: on --resume they may be left out or equal the saved value
_RUN_OPTIONS = {"seed": "--seed", "episodes": "--episodes", "num_envs": "--num-envs",
                "profile": "--profile", "backward": "--backward", "precision": "--precision",
                "humans_after_goal": "--humans-after-goal", "val_every": "--val-every",
                "val_cases": "--val-cases", "log_every": "--log-every"}
_PROCESS_OPTIONS = {"threads": "--threads", "val_workers": "--val-workers",
                    "checkpoint_every": "--checkpoint-every"}
_DEFAULTS = {"seed": 0, "num_envs": 16, "profile": "paper", "backward": "auto",
             "precision": "float32",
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
    saved.setdefault("precision", "float32")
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
    portable = out / PORTABLE  # a snapshot without the replay buffer (learn/snapshot.py)
    if args.resume and (last.exists() or portable.exists()):
        try:
            state = load_training_state(last if last.exists() else portable)
        except (ValueError, FileNotFoundError) as exc:
            raise ValueError(f"argument --resume: {exc}") from None
        _check_resume_options(args, out, state.config)
        overrides = {name: _given(args, name) for name in _PROCESS_OPTIONS
                     if _given(args, name) is not None}
        trainer = Trainer.resume(out, progress=not args.no_progress, state=state, **overrides)
        dropped = dropped_replay(state)
        del state
        print(f"resuming {out} at episode {trainer.finished}/{trainer.cfg.episodes}"
              + ("" if dropped is None else
                 f" from {PORTABLE}: its {dropped} stored transitions were not kept, so no "
                 f"minibatch update runs until {trainer.buffer.refill_until} are stored"))
    else:
        if args.resume:
            print(f"no checkpoint at {last}: training starts from scratch")
        elif last.exists() or (out / "train_log.csv").exists():
            raise ValueError(f"{out} already holds a run; pass --resume to continue it or "
                             "--out for a new folder")
        opts = {name: _given(args, name) if _given(args, name) is not None else default
                for name, default in _DEFAULTS.items()}
        episodes = _given(args, "episodes")
        sc = Scenario.parse(args.scenario)  # the command line's Scenario passes through
        if episodes is not None and episodes >= TRAIN_CASES_PER_SEED:
            raise ValueError(f"argument --episodes: expected at most "
                             f"{TRAIN_CASES_PER_SEED - 1} (the training cases of one seed), "
                             f"got {episodes}")
        top = max_train_seed(episodes or (15_000 if sc.multi_robot else 10_000))
        if opts["seed"] > top:
            raise ValueError(f"argument --seed: expected an integer in 0..{top} (seed k trains "
                             f"on cases k * 10^6 + episode), got {opts['seed']}")
        env = replace(EnvConfig(), humans_after_goal=opts["humans_after_goal"])
        cfg = TrainConfig(method=args.policy, scenario=sc, seed=opts["seed"],
                          episodes=episodes, num_envs=opts["num_envs"], profile=opts["profile"],
                          checkpoint_every=opts["checkpoint_every"], threads=opts["threads"],
                          backward=opts["backward"], precision=opts["precision"],
                          val_workers=opts["val_workers"],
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
