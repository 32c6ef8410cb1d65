"""ORCA (Optimal Reciprocal Collision Avoidance) as RVO2 2.0 computes it, in float32.

This is our own re-implementation of one RVO2 ``doStep`` velocity update
(``Agent::computeNewVelocity`` for every agent, obstacles not supported), written to reproduce
the canonical library's numbers: RVO2 stores and computes everything in C++ ``float``, so the
numba kernels below do the same, in the library's operation order, with its strict comparisons
(ties in exactly symmetric scenes then break the same way) and its NaN behaviour (a degenerate
ORCA line of NaNs is ignored because every comparison with NaN is false).

``compute_velocities`` is the public entry point. ``backend="rvo2"`` runs the real library
through the ``pyrvo`` bindings instead, for cross-checking and benchmarks.

Semantics (see ``shared/fixtures/orca/README.md`` for the full description):

* neighbours of agent i: agents j != i with ``visible[i, j]`` and float32 squared distance
  strictly below ``neighbor_dist**2``; the ``max_neighbors`` nearest are kept, nearest first,
  ties by agent index (RVO2's insertion into a sorted list, visiting agents in index order);
* one ORCA half-plane per neighbour (cut-off circle / left leg / right leg / overlap branch, the
  overlap branch using the time step instead of the time horizon);
* linearProgram2 from the preferred velocity inside the max-speed disc, and the
  linearProgram3 fallback when it is infeasible.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

__all__ = ["OrcaParams", "compute_velocities"]


@dataclass(frozen=True)
class OrcaParams:
    """Simulator-wide ORCA parameters (CrowdNav's values by default)."""

    time_step: float = 0.25
    neighbor_dist: float = 10.0
    max_neighbors: int = 10
    time_horizon: float = 5.0


# float32 constants: numba would promote a float32 expression to float64 on a Python float.
_F32 = np.float32
_ZERO = np.float32(0.0)
_HALF = np.float32(0.5)
_ONE = np.float32(1.0)
_EPS = np.float32(1e-5)  # RVO_EPSILON = 0.00001f

# Kernels use error_model="numpy": float division by zero gives inf/NaN as in C++ (RVO2 relies on
# that for its NaN lines) instead of raising ZeroDivisionError. No fastmath: it would allow FMA
# contraction and reassociation, which flip RVO2's tie-breaking in exactly symmetric scenes.
_BACKENDS = ("numba", "rvo2")
_NO_VIS = np.ones((1, 1, 1), dtype=np.bool_)  # placeholder mask when visible is None


# --------------------------------------------------------------------------------------------
# numba kernels (float32 throughout; every intermediate below is a float32 value)
# --------------------------------------------------------------------------------------------

@njit(cache=True, error_model="numpy")
def _select_neighbors(pos, vis, use_vis, i, range_sq, max_nb, nb_idx, nb_dsq):
    """Fill nb_idx/nb_dsq with agent i's neighbours, nearest first; return their count.

    pos (N, 2) float32, vis (N, N) bool (ignored unless use_vis). Mirrors RVO2's sorted
    insertion: candidates are visited in index order, a new one goes after equal distances, and
    once the list is full the search range shrinks to the farthest kept distance (strict <).
    """
    n = pos.shape[0]
    count = 0
    if max_nb <= 0:
        return 0
    for j in range(n):
        if j == i or (use_vis and not vis[i, j]):
            continue
        dx = pos[i, 0] - pos[j, 0]
        dy = pos[i, 1] - pos[j, 1]
        dsq = dx * dx + dy * dy
        if dsq < range_sq:
            if count < max_nb:
                count += 1
            k = count - 1
            while k != 0 and dsq < nb_dsq[k - 1]:
                nb_idx[k] = nb_idx[k - 1]
                nb_dsq[k] = nb_dsq[k - 1]
                k -= 1
            nb_idx[k] = j
            nb_dsq[k] = dsq
            if count == max_nb:
                range_sq = nb_dsq[count - 1]
    return count


@njit(cache=True, error_model="numpy")
def _build_lines(pos, vel, radius, i, nb_idx, count, inv_th, inv_ts, lines):
    """Write agent i's ORCA half-planes into lines[:count] as (point_x, point_y, dir_x, dir_y).

    pos/vel (N, 2) float32, radius (N,) float32; inv_th = 1/time_horizon and
    inv_ts = 1/time_step, both float32. Allowed velocities lie left of each direction.
    """
    for k in range(count):
        j = nb_idx[k]
        rpx = pos[j, 0] - pos[i, 0]
        rpy = pos[j, 1] - pos[i, 1]
        rvx = vel[i, 0] - vel[j, 0]
        rvy = vel[i, 1] - vel[j, 1]
        dist_sq = rpx * rpx + rpy * rpy
        comb_r = radius[i] + radius[j]
        comb_r_sq = comb_r * comb_r
        if dist_sq > comb_r_sq:
            # No overlap: velocity obstacle truncated at the time horizon.
            wx = rvx - inv_th * rpx
            wy = rvy - inv_th * rpy
            w_len_sq = wx * wx + wy * wy
            dot1 = wx * rpx + wy * rpy
            if dot1 < _ZERO and dot1 * dot1 > comb_r_sq * w_len_sq:
                # Closest boundary point is on the cut-off circle.
                w_len = np.sqrt(w_len_sq)
                inv_w = _ONE / w_len
                uwx = wx * inv_w
                uwy = wy * inv_w
                dir_x = uwy
                dir_y = -uwx
                s = comb_r * inv_th - w_len
                ux = s * uwx
                uy = s * uwy
            else:
                # Closest boundary point is on a leg of the cone (exact det 0 -> right leg).
                leg = np.sqrt(dist_sq - comb_r_sq)
                inv_d = _ONE / dist_sq
                if rpx * wy - rpy * wx > _ZERO:
                    dir_x = (rpx * leg - rpy * comb_r) * inv_d
                    dir_y = (rpx * comb_r + rpy * leg) * inv_d
                else:
                    dir_x = -(rpx * leg + rpy * comb_r) * inv_d
                    dir_y = -(-(rpx * comb_r) + rpy * leg) * inv_d
                dot2 = rvx * dir_x + rvy * dir_y
                ux = dot2 * dir_x - rvx
                uy = dot2 * dir_y - rvy
        else:
            # Overlap (touching included): resolve within one time step. w == 0 gives NaNs.
            wx = rvx - inv_ts * rpx
            wy = rvy - inv_ts * rpy
            w_len = np.sqrt(wx * wx + wy * wy)
            inv_w = _ONE / w_len
            uwx = wx * inv_w
            uwy = wy * inv_w
            dir_x = uwy
            dir_y = -uwx
            s = comb_r * inv_ts - w_len
            ux = s * uwx
            uy = s * uwy
        lines[k, 0] = vel[i, 0] + _HALF * ux
        lines[k, 1] = vel[i, 1] + _HALF * uy
        lines[k, 2] = dir_x
        lines[k, 3] = dir_y


@njit(cache=True, error_model="numpy")
def _lp1(lines, line_no, radius, opt_x, opt_y, direction_opt, res_x, res_y):
    """Optimise on line line_no subject to lines[:line_no] and the speed disc.

    Returns (ok, x, y); when not ok, (x, y) is the unchanged input result.
    """
    px = lines[line_no, 0]
    py = lines[line_no, 1]
    dx = lines[line_no, 2]
    dy = lines[line_no, 3]
    dot = px * dx + py * dy
    disc = dot * dot + radius * radius - (px * px + py * py)
    if disc < _ZERO:
        return False, res_x, res_y
    sqrt_disc = np.sqrt(disc)
    t_left = -dot - sqrt_disc
    t_right = -dot + sqrt_disc
    for k in range(line_no):
        kdx = lines[k, 2]
        kdy = lines[k, 3]
        denom = dx * kdy - dy * kdx
        numer = kdx * (py - lines[k, 1]) - kdy * (px - lines[k, 0])
        if abs(denom) <= _EPS:
            # (Nearly) parallel: infeasible if line k excludes this one, otherwise redundant.
            if numer < _ZERO:
                return False, res_x, res_y
            continue
        t = numer / denom
        if denom >= _ZERO:
            if t < t_right:  # std::min(t_right, t)
                t_right = t
        else:
            if t_left < t:  # std::max(t_left, t)
                t_left = t
        if t_left > t_right:
            return False, res_x, res_y
    if direction_opt:
        if opt_x * dx + opt_y * dy > _ZERO:
            return True, px + t_right * dx, py + t_right * dy
        return True, px + t_left * dx, py + t_left * dy
    t = dx * (opt_x - px) + dy * (opt_y - py)
    if t < t_left:
        return True, px + t_left * dx, py + t_left * dy
    if t > t_right:
        return True, px + t_right * dx, py + t_right * dy
    return True, px + t * dx, py + t * dy


@njit(cache=True, error_model="numpy")
def _lp2(lines, n_lines, radius, opt_x, opt_y, direction_opt):
    """Closest velocity to opt inside the disc and all lines[:n_lines] (incremental LP).

    Returns (fail_index, x, y); fail_index == n_lines on success, otherwise the first line
    that could not be satisfied, with (x, y) the last feasible result.
    """
    if direction_opt:
        res_x = opt_x * radius
        res_y = opt_y * radius
    elif opt_x * opt_x + opt_y * opt_y > radius * radius:
        inv_len = _ONE / np.sqrt(opt_x * opt_x + opt_y * opt_y)
        res_x = (opt_x * inv_len) * radius
        res_y = (opt_y * inv_len) * radius
    else:
        res_x = opt_x
        res_y = opt_y
    for k in range(n_lines):
        if lines[k, 2] * (lines[k, 1] - res_y) - lines[k, 3] * (lines[k, 0] - res_x) > _ZERO:
            ok, res_x, res_y = _lp1(lines, k, radius, opt_x, opt_y, direction_opt, res_x, res_y)
            if not ok:
                return k, res_x, res_y
    return n_lines, res_x, res_y


@njit(cache=True, error_model="numpy")
def _lp3(lines, n_lines, begin, radius, res_x, res_y, proj):
    """Fallback when lines are jointly infeasible: minimise the largest violation.

    Starts at line `begin` from result (res_x, res_y); proj is an (n_lines, 4) float32 scratch.
    Returns the new (x, y).
    """
    distance = _ZERO
    for i in range(begin, n_lines):
        pix = lines[i, 0]
        piy = lines[i, 1]
        dix = lines[i, 2]
        diy = lines[i, 3]
        if dix * (piy - res_y) - diy * (pix - res_x) > distance:
            n_proj = 0
            for j in range(i):
                pjx = lines[j, 0]
                pjy = lines[j, 1]
                djx = lines[j, 2]
                djy = lines[j, 3]
                determinant = dix * djy - diy * djx
                if abs(determinant) <= _EPS:
                    if dix * djx + diy * djy > _ZERO:
                        continue  # same direction: line j adds nothing
                    qx = _HALF * (pix + pjx)
                    qy = _HALF * (piy + pjy)
                else:
                    s = (djx * (piy - pjy) - djy * (pix - pjx)) / determinant
                    qx = pix + s * dix
                    qy = piy + s * diy
                ddx = djx - dix
                ddy = djy - diy
                inv_len = _ONE / np.sqrt(ddx * ddx + ddy * ddy)
                proj[n_proj, 0] = qx
                proj[n_proj, 1] = qy
                proj[n_proj, 2] = ddx * inv_len
                proj[n_proj, 3] = ddy * inv_len
                n_proj += 1
            fail, new_x, new_y = _lp2(proj, n_proj, radius, -diy, dix, True)
            if fail >= n_proj:
                res_x = new_x
                res_y = new_y
            distance = dix * (piy - res_y) - diy * (pix - res_x)
    return res_x, res_y


@njit(cache=True, error_model="numpy")
def _orca_batch(pos, vel, radius, max_speed, pref, vis, use_vis,
                time_step, neighbor_dist, max_neighbors, time_horizon, out):
    """New velocities for a batch of scenes, every agent from the same snapshot.

    pos/vel/pref (B, N, 2) float32, radius/max_speed (B, N) float32, vis (B, N, N) bool
    (ignored unless use_vis), scalar params float32 (max_neighbors int). Writes out (B, N, 2).
    """
    n_batch = pos.shape[0]
    n = pos.shape[1]
    cap = max(1, min(max_neighbors, n - 1))
    nb_idx = np.empty(cap, dtype=np.int64)
    nb_dsq = np.empty(cap, dtype=np.float32)
    lines = np.empty((cap, 4), dtype=np.float32)
    proj = np.empty((cap, 4), dtype=np.float32)
    range_sq0 = neighbor_dist * neighbor_dist
    inv_th = _ONE / time_horizon
    inv_ts = _ONE / time_step
    for b in range(n_batch):
        for i in range(n):
            count = _select_neighbors(pos[b], vis[b], use_vis, i, range_sq0, max_neighbors,
                                      nb_idx, nb_dsq)
            _build_lines(pos[b], vel[b], radius[b], i, nb_idx, count, inv_th, inv_ts, lines)
            vmax = max_speed[b, i]
            fail, vx, vy = _lp2(lines, count, vmax, pref[b, i, 0], pref[b, i, 1], False)
            if fail < count:
                vx, vy = _lp3(lines, count, fail, vmax, vx, vy, proj)
            out[b, i, 0] = vx
            out[b, i, 1] = vy


@njit(cache=True, error_model="numpy")
def _scene_lines(pos, vel, radius, vis, use_vis, time_step, neighbor_dist, max_neighbors,
                 time_horizon, nb_out, count_out, lines_out):
    """Debug kernel for one scene: neighbours (N, N) int64, counts (N,), lines (N, N, 4)."""
    n = pos.shape[0]
    cap = max(1, min(max_neighbors, n - 1))
    nb_dsq = np.empty(cap, dtype=np.float32)
    range_sq0 = neighbor_dist * neighbor_dist
    inv_th = _ONE / time_horizon
    inv_ts = _ONE / time_step
    for i in range(n):
        count = _select_neighbors(pos, vis, use_vis, i, range_sq0, max_neighbors,
                                  nb_out[i], nb_dsq)
        _build_lines(pos, vel, radius, i, nb_out[i], count, inv_th, inv_ts, lines_out[i])
        count_out[i] = count


# --------------------------------------------------------------------------------------------
# input handling
# --------------------------------------------------------------------------------------------

_VALUE_NAMES = ("positions", "velocities", "pref_velocities", "radii", "max_speeds")


@njit(cache=True, error_model="numpy")
def _first_bad_value(pos, vel, pref, rad, vmax):
    """0 if all inputs are fine, else 1 + index into _VALUE_NAMES of the first non-finite
    array, or 6 / 7 for a negative radius / max speed. Arrays flattened to 1-D float32."""
    for code, arr in ((1, pos), (2, vel), (3, pref), (4, rad), (5, vmax)):
        for k in range(arr.size):
            if not np.isfinite(arr[k]):
                return code
    for k in range(rad.size):
        if rad[k] < _ZERO:
            return 6
    for k in range(vmax.size):
        if vmax[k] < _ZERO:
            return 7
    return 0


def _as_f32(name, x):
    """x as a C-contiguous float32 array (values rounded to nearest, like the RVO2 binding)."""
    try:
        return np.ascontiguousarray(x, dtype=np.float32)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array ({exc})") from None


def _check_params(params):
    """Validate an OrcaParams; returns (time_step, neighbor_dist, max_neighbors, horizon)."""
    if not isinstance(params, OrcaParams):
        raise ValueError(f"params must be an OrcaParams, got {type(params).__name__}")
    try:
        ts, nd = float(params.time_step), float(params.neighbor_dist)
        th = float(params.time_horizon)
    except (TypeError, ValueError):
        raise ValueError(f"params must hold numbers, got {params}") from None
    mn = params.max_neighbors
    if not (math.isfinite(ts) and ts > 0):
        raise ValueError(f"params.time_step must be finite and > 0, got {params.time_step}")
    if not (math.isfinite(th) and th > 0):
        raise ValueError(f"params.time_horizon must be finite and > 0, got {params.time_horizon}")
    if not (math.isfinite(nd) and nd >= 0):
        raise ValueError(f"params.neighbor_dist must be finite and >= 0, got "
                         f"{params.neighbor_dist}")
    if isinstance(mn, bool) or not isinstance(mn, (int, np.integer)) or mn < 0:
        raise ValueError(f"params.max_neighbors must be an integer >= 0, got {mn!r}")
    return ts, nd, int(mn), th


def _prepare(positions, velocities, radii, max_speeds, pref_velocities, visible):
    """Validate shapes and values; return float32 arrays flattened to one batch axis.

    Returns (batch_shape, pos, vel, rad, vmax, pref, vis) with pos/vel/pref (B, N, 2),
    rad/vmax (B, N) float32 and vis (B, N, N) bool or None, all C-contiguous.
    """
    pos = _as_f32("positions", positions)
    vel = _as_f32("velocities", velocities)
    pref = _as_f32("pref_velocities", pref_velocities)
    rad = _as_f32("radii", radii)
    vmax = _as_f32("max_speeds", max_speeds)
    shape = pos.shape
    if pos.ndim < 2 or shape[-1] != 2:
        raise ValueError(f"positions has shape {shape}; expected (..., N, 2)")
    n = shape[-2]
    if n < 1:
        raise ValueError(f"positions has shape {shape}: need at least one agent (N >= 1)")
    for name, arr in (("velocities", vel), ("pref_velocities", pref)):
        if arr.shape != shape:
            raise ValueError(f"positions has shape {shape} but {name} has shape "
                             f"{arr.shape}; expected both (..., N, 2)")
    for name, arr in (("radii", rad), ("max_speeds", vmax)):
        if arr.shape != shape[:-1]:
            raise ValueError(f"positions has shape {shape} but {name} has shape "
                             f"{arr.shape}; expected (..., N, 2) and (..., N)")
    bad = _first_bad_value(pos.ravel(), vel.ravel(), pref.ravel(), rad.ravel(), vmax.ravel())
    if bad == 6 or bad == 7:
        raise ValueError(f"{_VALUE_NAMES[bad - 3]} must be >= 0")
    if bad:
        raise ValueError(f"{_VALUE_NAMES[bad - 1]} contains non-finite values (NaN, inf, or "
                         "too large for float32)")
    batch_shape = shape[:-2]
    b = math.prod(batch_shape)
    vis = None
    if visible is not None:
        v = np.asarray(visible)
        if v.dtype != np.bool_:
            raise ValueError(f"visible must be a boolean array, got dtype {v.dtype}")
        if v.shape == batch_shape + (n, n):
            vis = np.ascontiguousarray(v).reshape(b, n, n)
        else:
            vis = np.empty(batch_shape + (n, n), dtype=np.bool_)
            try:
                vis[...] = v  # broadcast over the batch dims
            except ValueError:
                raise ValueError(f"positions has shape {shape} but visible has shape "
                                 f"{v.shape}; expected (..., N, 2) and (..., N, N)") from None
            vis = vis.reshape(b, n, n)
    return (batch_shape, pos.reshape(b, n, 2), vel.reshape(b, n, 2), rad.reshape(b, n),
            vmax.reshape(b, n), pref.reshape(b, n, 2), vis)


# --------------------------------------------------------------------------------------------
# public API
# --------------------------------------------------------------------------------------------

def compute_velocities(positions, velocities, radii, max_speeds, pref_velocities,
                       visible=None, params=OrcaParams(), backend="numba") -> np.ndarray:
    """One ORCA step (RVO2 doStep semantics) for every agent of every scene.

    positions, velocities, pref_velocities: (..., N, 2); radii, max_speeds: (..., N);
    visible: optional (..., N, N) bool (broadcast over the batch dims), visible[..., i, j]
    meaning agent i takes agent j into account (diagonal ignored); None = all see all.
    Radii and max speeds are used as given (add any margins before calling). Inputs are rounded
    to float32. Returns the new velocities, (..., N, 2) float64 holding float32 values.
    backend: "numba" (our implementation) or "rvo2" (the real library via pyrvo).
    """
    if backend not in _BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; expected one of {_BACKENDS}")
    ts, nd, mn, th = _check_params(params)
    batch_shape, pos, vel, rad, vmax, pref, vis = _prepare(
        positions, velocities, radii, max_speeds, pref_velocities, visible)
    n = pos.shape[1]
    if backend == "numba":
        out = np.empty(pos.shape, dtype=np.float32)
        use_vis = vis is not None
        vis_arr = vis if use_vis else _NO_VIS
        _orca_batch(pos, vel, rad, vmax, pref, vis_arr, use_vis, _F32(ts), _F32(nd), mn,
                    _F32(th), out)
    else:
        out = _rvo2_batch(pos, vel, rad, vmax, pref, vis, ts, nd, mn, th)
    return out.astype(np.float64).reshape(batch_shape + (n, 2))


def _import_pyrvo():
    """Import pyrvo lazily, with an actionable message when it is missing."""
    try:
        import pyrvo
    except ImportError as exc:
        raise ImportError("backend='rvo2' needs the RVO2 bindings: "
                          "pip install --no-deps pyrvo==0.4.3") from exc
    return pyrvo


def _rvo2_batch(pos, vel, rad, vmax, pref, vis, ts, nd, mn, th):
    """Reference path through RVO2 (pyrvo); shapes as in _orca_batch, returns (B, N, 2).

    visible=None: one simulator per scene with all agents in index order. With a mask: one
    simulator per agent i holding i first, then the agents i sees in index order (CrowdNav's
    per-agent ORCA); agent 0's new velocity is i's answer.
    """
    pyrvo = _import_pyrvo()
    b, n = pos.shape[:2]
    out = np.empty((b, n, 2), dtype=np.float32)
    p, v, r, s, q = (a.tolist() for a in (pos, vel, rad, vmax, pref))

    def add(sim, e, k):
        return sim.add_agent(tuple(p[e][k]), nd, mn, th, th, r[e][k], s[e][k], tuple(v[e][k]))

    for e in range(b):
        if vis is None:
            sim = pyrvo.RVOSimulator(ts, nd, mn, th, th, 0.3, 1.0)
            for k in range(n):
                add(sim, e, k)
                sim.set_agent_pref_velocity(k, tuple(q[e][k]))
            sim.do_step()
            for k in range(n):
                out[e, k] = sim.get_agent_velocity(k).to_tuple()
        else:
            for i in range(n):
                sim = pyrvo.RVOSimulator(ts, nd, mn, th, th, 0.3, 1.0)
                add(sim, e, i)
                sim.set_agent_pref_velocity(0, tuple(q[e][i]))
                for j in range(n):
                    if j != i and vis[e, i, j]:
                        sim.set_agent_pref_velocity(add(sim, e, j), (0.0, 0.0))
                sim.do_step()
                out[e, i] = sim.get_agent_velocity(0).to_tuple()
    return out


def _neighbors_and_lines(positions, velocities, radii, visible=None, params=OrcaParams()):
    """Debug helper for one scene: each agent's neighbours and ORCA lines.

    positions/velocities (N, 2), radii (N,), visible (N, N) bool or None. Returns a list with,
    per agent, (neighbour indices (k,) int, lines (k, 4) float64 as point_x, point_y, dir_x,
    dir_y), nearest neighbour first.
    """
    ts, nd, mn, th = _check_params(params)
    n = np.shape(positions)[0]
    _, pos, vel, rad, _, _, vis = _prepare(positions, velocities, radii, np.zeros(n),
                                           np.zeros((n, 2)), visible)
    nb = np.zeros((n, max(n, 1)), dtype=np.int64)
    cnt = np.zeros(n, dtype=np.int64)
    lines = np.zeros((n, max(n, 1), 4), dtype=np.float32)
    use_vis = vis is not None
    _scene_lines(pos[0], vel[0], rad[0], vis[0] if use_vis else np.ones((1, 1), np.bool_),
                 use_vis, _F32(ts), _F32(nd), mn, _F32(th), nb, cnt, lines)
    return [(nb[i, :cnt[i]].copy(), lines[i, :cnt[i]].astype(np.float64)) for i in range(n)]
