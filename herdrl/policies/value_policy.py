"""Greedy one-step-lookahead action selection with a state-value network (reference §7).

For every environment and every candidate action a at once:
    Q_a = r_env(s, a) + gamma^(dt * v_pref) * V(s'_a)
in float32 (the authors turn the rewards into a float32 tensor), then the first maximum wins
(torch.argmax). One forward pass covers all environments x actions. During training an
epsilon-greedy hook replaces the choice by a uniform random action with probability epsilon.

Evaluation computes V through the compiled float32 forward where a model has one
(herdrl.policies.loader); it differs from torch's layers by rounding (~1e-5), which can only
change the choice where the two best actions are that close. So a policy with `tie_margin`
set recomputes, with torch's layers, the values of every environment whose two best
compiled Q are less than tie_margin apart: its choices are torch's, at the compiled speed.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from herdrl.models import FRAMES
from herdrl.policies.observation import ObservationSpec, current_rows, lookahead_rows
from herdrl.sim.env import JointState, Lookahead
from herdrl.sim.metrics import GAMMA


class ValuePolicy:
    """A value network acting greedily through `VecCrowdEnv.lookahead()`.

    model: (B, N, D) -> (B,); spec: how rows are built; epsilon / rng: exploration (training).
    """

    needs_lookahead = True

    def __init__(self, model: torch.nn.Module, spec: ObservationSpec, name: str = "value",
                 gamma: float = GAMMA, dt: float = 0.25, epsilon: float = 0.0,
                 rng: np.random.Generator | None = None):
        self.model = model
        self.spec = spec
        self.name = name
        self.discount = gamma ** (dt * 1.0)  # v_pref = 1 for the robot (reference §2.1)
        self.epsilon = float(epsilon)
        self.rng = rng or np.random.default_rng(0)
        self.last_values: torch.Tensor | None = None  # (E, A) action values of the last call
        # with a compiled forward: recompute with torch's layers where the top-2 gap is smaller
        self.tie_margin: float | None = None
        self.torch_rechecks = 0  # environment-steps recomputed so (a diagnostic)

    def reset(self, env_ids) -> None:
        """Stateless between episodes (frame-stacking policies override this)."""

    def model_inputs(self, state: JointState, look: Lookahead) -> torch.Tensor:
        """(E, A, ...) network input of every candidate next state: rows (E, A, M, D)."""
        return lookahead_rows(state, look, self.spec)

    def values(self, state: JointState, look: Lookahead,
               active: np.ndarray | None = None) -> torch.Tensor:
        """(E, A) action values Q = r + discount * V(s'). With `active` (E,) bool, V is
        computed for those environments only; the others' Q are their rewards alone."""
        rows = self.model_inputs(state, look)
        rewards = torch.from_numpy(look.outcome.reward.astype(np.float32))
        if active is None or bool(np.all(active)):
            return self._values(rows, rewards)
        q = rewards.clone()
        ids = torch.from_numpy(np.flatnonzero(active))
        if ids.numel():
            q[ids] = self._values(rows[ids], rewards[ids])
        return q

    def state_values(self, rows: torch.Tensor) -> torch.Tensor:
        """V (E, A) of the candidate next states rows (E, A, ...), without gradients."""
        num_env, num_act = rows.shape[:2]
        with torch.no_grad():
            return self.model(rows.reshape(num_env * num_act, *rows.shape[2:])).reshape(
                num_env, num_act)

    def _values(self, rows: torch.Tensor, rewards: torch.Tensor) -> torch.Tensor:
        num_env, num_act = rows.shape[:2]
        q = rewards + self.state_values(rows) * self.discount
        if self.tie_margin is not None and getattr(self.model, "compiled_inference", False) \
                and num_act > 1:
            top2 = torch.topk(q, 2, dim=1).values
            close = torch.nonzero(top2[:, 0] - top2[:, 1] < self.tie_margin).flatten()
            if close.numel():
                self.torch_rechecks += int(close.numel())
                self.model.compiled_inference = False
                try:
                    with torch.no_grad():
                        v = self.model(rows[close].reshape(-1, *rows.shape[2:]))
                finally:
                    self.model.compiled_inference = True
                q[close] = rewards[close] + v.reshape(-1, num_act) * self.discount
        return q

    def act(self, state: JointState, look: Lookahead | None,
            active: np.ndarray | None = None) -> np.ndarray:
        """Greedy action ids (E,); `active`: see `values` (an inactive environment's id is
        the best reward's, and it is ignored by the environment)."""
        if look is None:
            raise ValueError(f"{self.name} needs the environment's lookahead()")
        q = self.values(state, look, active)
        self.last_values = q
        actions = q.argmax(dim=1).numpy().astype(np.int64)
        if self.epsilon > 0:
            epsilon_greedy(actions, self.epsilon, self.rng, q.shape[1])
        return actions


def epsilon_greedy(actions: np.ndarray, epsilon, rng: np.random.Generator,
                   num_actions: int) -> np.ndarray:
    """Replace, in place, each of the (E,) greedy action ids by a uniform random one with
    probability epsilon (a number, or one per environment); returns `actions`. The draws: one
    U[0,1) per environment, then one integer in [0, num_actions) per exploring environment, in
    environment order (none when no environment explores). The trainer explores with it."""
    explore = rng.random(actions.shape[0]) < epsilon
    if explore.any():
        actions[explore] = rng.integers(0, num_actions, explore.sum())
    return actions


class FrameStackValuePolicy(ValuePolicy):
    """ValuePolicy for 3-frame models (ST2, reference §9.7): the network sees, per action,
    [rows(s_robot,t + o_{t-1}), rows(s_robot,t + o_t), rows(s'_robot(a) + o'(a))], the two history
    frames paired with the current robot state and shared by all actions; at an episode's
    start o_{t-1} = o_t. The model takes (B, 3, N, D)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        # encode the history frames once per environment where the model can (state_values)
        self.share_history = True
        self._prev_pos: np.ndarray | None = None  # (E, M, 2) o_{t-1}
        self._prev_vel: np.ndarray | None = None
        self._fresh: np.ndarray | None = None  # (E,) True right after reset

    def reset(self, env_ids) -> None:
        if self._fresh is None:
            return
        ids = np.atleast_1d(env_ids)
        if ids.size and ids.max() >= self._fresh.shape[0]:
            self._fresh = None  # a new run with more environments: model_inputs starts afresh
        else:
            self._fresh[ids] = True

    def state_values(self, rows: torch.Tensor) -> torch.Tensor:
        """V (E, A) of the stacks rows (E, A, 3, M, D). A model with `value_with_history` (ST2)
        computes an environment's two history frames, the same for all its actions, once
        where it can (no dropout) unless share_history is False; otherwise each stack goes
        through the model whole."""
        shared = getattr(self.model, "value_with_history", None)
        if shared is not None and self.share_history:
            with torch.no_grad():
                v = shared(rows[:, 0, :-1], rows[:, :, -1])
            if v is not None:
                return v
        return super().state_values(rows)

    def model_inputs(self, state: JointState, look: Lookahead) -> torch.Tensor:
        """(E, A, 3, M, D): two history frames shared by all actions, then the lookahead."""
        num_env = state.agent_pos.shape[0]
        if self._fresh is None or self._fresh.shape[0] != num_env:
            self._fresh = np.ones(num_env, dtype=bool)
            self._prev_pos, self._prev_vel = state.agent_pos.copy(), state.agent_vel.copy()
        fresh = self._fresh
        self._prev_pos[fresh] = state.agent_pos[fresh]
        self._prev_vel[fresh] = state.agent_vel[fresh]
        self._fresh[:] = False
        previous = replace(state, agent_pos=self._prev_pos, agent_vel=self._prev_vel)
        history = torch.stack([current_rows(previous, self.spec), current_rows(state, self.spec)],
                              dim=1)  # (E, 2, M, D)
        nxt = lookahead_rows(state, look, self.spec)  # (E, A, M, D)
        num_act = nxt.shape[1]
        self._prev_pos, self._prev_vel = state.agent_pos.copy(), state.agent_vel.copy()
        return torch.cat([history[:, None].expand(-1, num_act, -1, -1, -1),
                          nxt[:, :, None]], dim=2)


def value_policy_for(model: torch.nn.Module, method: str, variant: str,
                     profile: str) -> ValuePolicy:
    """The greedy lookahead policy of `model` (a `method` network of `variant`) with the
    observation `profile`: frame stacks for the 3-frame models (ST2), the category flag unless
    the method is a -nocate ablation. The model's train/eval mode is left as the caller set it.
    herdrl.policies.loader.load_policy builds checkpoints' policies with it, the trainer its
    acting and validation policies."""
    spec = ObservationSpec(profile, multi=(variant == "multi"),
                           category=not method.endswith("-nocate"))
    cls = FrameStackValuePolicy if FRAMES.get(method, 1) > 1 else ValuePolicy
    return cls(model, spec, name=method)
