"""Tail chases at relative speed 1.0 (docs/pursuit3d.md, last section): where a MuJoCo episode
parts from the same episode in 2D, for learned policies on the paper's observation.

    python -m mamtp.studies.tail_chase [--episodes 20] [--seed 0] [--sensors rtk]
        [--out results/tail_chase] [--checkpoint NAME=PATH ...] [--set FIELD=VALUE ...]

Every policy (default: three committed fig9 / fig10_11 policies at 1.0 and the shipped
PN-residual one as the contrast) flies episodes 0 .. EPISODES-1 of evaluation seed ``--seed``
in 2D and in MuJoCo, each on its own task, and both runs are recorded step by step
(:func:`record`): per pursuer the heading, the action, the 2D velocity command, the true
position and velocity, the perceived (estimated) position, the distance to its target, the
allocation. Per episode the study finds the first policy step at which each quantity parts
by more than its threshold (:data:`THRESHOLDS`), and two replays separate the policy from the
dynamics (:func:`replay`): the 3D run's states observed without the estimate error (which
actions change), and each 3D step predicted by the 2D model from the 3D state and action
(the one-step lag of the quads). Writes ``tail_chase.json``, ``tail_chase.md`` and
``tail_chase.png`` under ``--out``, atomically.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mamtp_mj.evaluation.episodes import episode_seed, nan_to_none
from mamtp_mj.files import check_output_dir, save_figure, write_text_atomic
from mamtp_mj.rules.evaders import evader_step
from mamtp_mj.rules.events import gather_targets, observe
from mamtp_mj.rules.motion import norm2, pursuer_step, wrap_angle
from mamtp_mj.task import TaskConfig

FIG9 = "results/experiments/sweeps/fig9/runs"
DEFAULT_CHECKPOINTS = (
    f"policy2={FIG9}/policy2,relative_speed=1.0/seed2/policy.pt",
    f"policy3={FIG9}/policy3,relative_speed=1.0/seed1/policy.pt",
    "matd3=results/experiments/sweeps/fig10_11/runs/matd3/seed0/policy.pt",
    "shipped=",  # the shipped PN-residual policy (observe_rates): the contrast
)
# a quantity "parts" at the first policy step from which the 2D and 3D values differ by more
# than this (max over pursuers / evaders): m, m, rad, action units, m, observation units, -
THRESHOLDS = {"p_pos": 0.5, "e_pos": 0.5, "p_head": 1.0, "action": 0.5, "dist": 0.5,
              "obs": 0.1, "assignment": 0.5}
# ... for HOLD policy steps in a row: the quads' bounded lag behind the 2D path (up to about
# 0.35 m in a full-rate turn, whose 2D radius is 0.37 m) and single chattering steps are no parting
HOLD = 5
PART_ON = ("p_pos", "e_pos", "assignment")  # the runs part when one of these parts
TRACE_KEYS = ("obs", "eta", "action", "p_head", "v_cmd", "p_pos", "p_vel", "p_est", "e_pos", "e_est",
              "e_alive", "assignment", "dist")
TAIL_KEYS = ("tail_steps", "tail_distance", "closing_speed", "speed", "turn_lag", "chatter",
             "action_rms")
Policy = Callable[[np.ndarray], np.ndarray]


# ---- recording ----
def _snapshot(env: Any, b: int, obs: np.ndarray) -> dict[str, np.ndarray]:
    """Environment ``b``'s state after a reset or a step (true and perceived positions, m)."""
    p_est, e_est = (np.array(a[b]) for a in env.dynamics.perceived(env.frame()))
    p_pos, e_pos = env.p_pos[b].copy(), env.e_pos[b].copy()
    target = gather_targets(e_pos[None], env.assignment[b][None])[0]
    return {"obs": obs[b].copy(), "eta": env.eta[b].copy(), "p_head": env.p_head[b].copy(), "p_pos": p_pos,
            "p_est": p_est, "e_pos": e_pos, "e_est": e_est, "e_alive": env.e_alive[b].copy(),
            "assignment": env.assignment[b].copy(), "dist": norm2(target - p_pos)}


def _step_extras(env: Any, before: np.ndarray, b: int, n: int) -> dict[str, np.ndarray]:
    """The step's 2D velocity command and the pursuers' true velocity after it (m/s)."""
    dt = env.task.dt
    step = getattr(getattr(env, "commands", None), "_step", None)
    if step is None:  # 2D: the command is the displacement itself
        v = (env.p_pos[b] - before[b]) / dt
        return {"v_cmd": v, "p_vel": v}
    v_cmd = step[3].reshape(env.num_envs, n, 2)[b].copy()  # the chain's v_p (read only)
    return {"v_cmd": v_cmd, "p_vel": env.true_states()[b, :n, 7:9].copy()}


def record(env: Any, policy: Policy, seeds: Sequence[int]) -> list[dict[str, Any]]:
    """Fly one episode per seed in the batched ``env`` (``Pursuit2D(auto_reset=False)`` or
    ``Pursuit3D``, ``num_envs`` = len(seeds)); the policy is called once per environment.
    Returns per episode ``{key: [T+1, ...] array}`` (``action``, ``v_cmd``: [T, ...]; the
    3D ``p_vel`` at index 0 is the flying start's), ``outcome`` and ``steps``."""
    from mamtp_mj.rules.events import OUTCOME_NAMES, Outcome

    n, nb = env.n, env.num_envs
    obs = env.reset(seed=list(seeds))
    traces: list[dict[str, Any]] = [{k: [] for k in TRACE_KEYS} for _ in range(nb)]
    for b in range(nb):
        first = _snapshot(env, b, obs)
        first["p_vel"] = _start_velocity(env, b, n)
        _append(traces[b], first)
    act = np.zeros((nb, n))
    while env.active.any():
        run = np.flatnonzero(env.active)
        for b in run:
            act[b] = np.asarray(policy(obs[b:b + 1]), dtype=np.float64).reshape(n)
        before = env.p_pos.copy()
        obs, _, _, _, info = env.step(act)
        for b in run:
            _append(traces[b], {**_snapshot(env, b, obs), **_step_extras(env, before, b, n),
                                "action": np.clip(act[b], -1.0, 1.0)})
            if not env.active[b]:
                traces[b]["outcome"] = OUTCOME_NAMES[Outcome(int(info["outcome"][b]))]
    out = []
    for tr in traces:
        done = {k: np.asarray(v) for k, v in tr.items() if k not in ("outcome", "eta")}
        out.append({**done, "eta": tr["eta"][0], "outcome": tr["outcome"],
                    "steps": len(done["action"])})
    return out


def _start_velocity(env: Any, b: int, n: int) -> np.ndarray:
    """The pursuers' velocity at the start (3D: the flying start; 2D: zero, none yet)."""
    if hasattr(env, "true_states"):
        return env.true_states()[b, :n, 7:9].copy()
    return np.zeros((n, 2))


def _append(trace: dict[str, list], row: dict[str, np.ndarray]) -> None:
    for k, v in row.items():
        trace[k].append(v)


# ---- where two traces part ----
def difference(key: str, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per step [T] the largest difference of quantity ``key`` between two aligned traces
    (positions: distance, m; headings: wrapped angle, rad; assignment: 1 where any differs)."""
    if key in ("p_pos", "e_pos", "p_est", "e_est", "v_cmd", "p_vel"):
        d = norm2(a - b)
    elif key == "p_head":
        d = np.abs(wrap_angle(a - b))
    elif key == "assignment":
        d = (a != b).astype(float)
    else:
        d = np.abs(a - b)
    return d.reshape(d.shape[0], -1).max(axis=1)


def parting_step(a: np.ndarray, b: np.ndarray, threshold: float, key: str = "",
                 hold: int = 1) -> int | None:
    """The first index (policy step) from which ``a`` and ``b`` differ by more than
    ``threshold`` (:func:`difference`) for ``hold`` steps in a row (or up to the end of their
    common length), or None if they never do."""
    t = min(len(a), len(b))
    if t == 0:
        return None
    over = difference(key, a[:t], b[:t]) > threshold
    starts = [k for k in range(t) if over[k] and (k == 0 or not over[k - 1])]
    for k in starts:
        length = int(np.argmin(np.append(over[k:], False)))
        if length >= hold or k + length == t:
            return k
    return None


def partings(two: dict[str, Any], three: dict[str, Any],
             thresholds: dict[str, float] = THRESHOLDS, hold: int = HOLD) -> dict[str, Any]:
    """Per quantity the first step it parts (None: never), the runs' parting step (the first
    of :data:`PART_ON`) and the quantities that part first (ties together)."""
    steps = {k: parting_step(two[k], three[k], thr, k, hold) for k, thr in thresholds.items()}
    part = [steps[k] for k in PART_ON if steps[k] is not None]
    seen = [s for s in steps.values() if s is not None]
    first = [k for k, s in steps.items() if seen and s == min(seen)]
    return {"steps": steps, "parting": min(part) if part else None, "first": first,
            "obs_first": first_entries(two["obs"], three["obs"], thresholds["obs"], hold)}


def first_entries(a: np.ndarray, b: np.ndarray, threshold: float, hold: int) -> list[int]:
    """The observation entries (indices of the last axis) that part first (ties together)."""
    steps = [parting_step(a[..., j], b[..., j], threshold, "obs", hold) for j in range(a.shape[-1])]
    seen = [s for s in steps if s is not None]
    return [j for j, s in enumerate(steps) if seen and s == min(seen)]


# ---- replays: the policy's part and the dynamics' part ----
def replay(trace: dict[str, Any], task: TaskConfig, policy: Policy) -> dict[str, np.ndarray]:
    """Per step of a 3D trace: ``action_true`` the action the policy gives to the observation
    of the true positions (no estimate error; [T, n]), ``est_error`` the largest estimate
    error (m, [T]), and ``lag_p`` / ``lag_e`` the distance between the 3D positions at k+1 and
    the 2D model's step from the 3D state at k with the 3D action (m, [T])."""
    t, out = trace["steps"], {k: [] for k in ("action_true", "est_error", "lag_p", "lag_e")}
    turn = np.zeros(task.n_pursuers)
    for k in range(t):
        p, e, head = trace["p_pos"][k][None], trace["e_pos"][k][None], trace["p_head"][k][None]
        assign, alive = trace["assignment"][k][None], trace["e_alive"][k][None]
        prev_p = trace["p_pos"][k - 1][None] if k else p
        prev_e = trace["e_pos"][k - 1][None] if k else e
        obs = observe(task, p, head, turn[None], e, assign, prev_p, prev_e, np.array([k == 0]))
        out["action_true"].append(np.asarray(policy(obs), dtype=np.float64).reshape(-1))
        est = np.concatenate([norm2(trace["p_est"][k] - trace["p_pos"][k]),
                              norm2(trace["e_est"][k] - trace["e_pos"][k])])
        out["est_error"].append(float(est.max()))
        act = trace["action"][k][None]
        has = alive[0][np.maximum(assign[0], 0)][None]
        _, _, p1 = pursuer_step(p, head, act, gather_targets(e, assign), task, has)
        e1 = evader_step(e, alive, p, trace["eta"][None], task)
        out["lag_p"].append(float(norm2(p1[0] - trace["p_pos"][k + 1]).max()))
        live = trace["e_alive"][k + 1]
        out["lag_e"].append(float(norm2(e1[0] - trace["e_pos"][k + 1])[live].max()) if live.any()
                            else 0.0)
        turn = trace["action"][k]
    return {k: np.asarray(v) for k, v in out.items()}


def open_loop_2d(task: TaskConfig, seed: int, actions: np.ndarray) -> dict[str, np.ndarray]:
    """Pursuer and evader positions (``p_pos`` [T'+1, n, 2], ``e_pos`` [T'+1, m, 2], m) and
    assignments of the 2D model driven by a recorded action sequence (the 3D run's) from the
    same episode seed; T' <= T (the 2D episode may end first)."""
    from mamtp_mj.sim2d.pursuit2d import Pursuit2D

    env = Pursuit2D(task, num_envs=1, auto_reset=False)
    env.reset(seed=[seed])
    rows = [(env.p_pos[0].copy(), env.e_pos[0].copy(), env.assignment[0].copy())]
    for a in actions:
        if not env.active[0]:
            break
        env.step(a[None])
        rows.append((env.p_pos[0].copy(), env.e_pos[0].copy(), env.assignment[0].copy()))
    return {k: np.asarray([r[i] for r in rows]) for i, k in enumerate(("p_pos", "e_pos",
                                                                        "assignment"))}


def restart_2d(task: TaskConfig, policy: Policy, trace: dict[str, Any], k: int,
               seed: int) -> dict[str, Any]:
    """Put the 2D model in the recorded (3D) state after step ``k`` (true positions, headings,
    last actions, alive evaders, allocation, step count) and let the policy fly it to the end
    of the episode: ``{"outcome", "steps"}`` (steps flown from ``k``)."""
    from mamtp_mj.rules.events import OUTCOME_NAMES, Outcome
    from mamtp_mj.sim2d.pursuit2d import Pursuit2D

    env = Pursuit2D(task, num_envs=1, auto_reset=False)
    env.reset(seed=[seed])
    env.p_pos[0], env.p_head[0] = trace["p_pos"][k], trace["p_head"][k]
    env.e_pos[0], env.e_alive[0] = trace["e_pos"][k], trace["e_alive"][k]
    env.assignment[0], env.steps[0] = trace["assignment"][k], k
    env.captures[0] = int((~trace["e_alive"][k]).sum())
    if k > 0:
        env.p_turn[0] = trace["action"][k - 1]
        env._prev_p[0], env._prev_e[0] = trace["p_pos"][k - 1], trace["e_pos"][k - 1]
        env._fresh[0] = False
    outcome = Outcome.RUNNING
    while env.active[0]:
        _, _, _, _, info = env.step(np.asarray(policy(env.observe()), dtype=np.float64))
        outcome = Outcome(int(info["outcome"][0]))
    return {"outcome": OUTCOME_NAMES[outcome], "steps": int(env.steps[0]) - k}


def tail_start(trace: dict[str, Any]) -> int | None:
    """The first state index with one evader left, None if there is none (before the end)."""
    one = np.flatnonzero(trace["e_alive"][:-1].sum(axis=1) == 1)
    return int(one[0]) if one.size else None


def identify_lag(traces: Sequence[dict[str, Any]], dt: float) -> dict[str, float]:
    """The first-order lag that best maps the pursuers' 2D velocity commands onto their true
    velocities over 3D traces, ``v_{k+1} = v_k + a (v_cmd_k - v_k)`` by least squares:
    ``{"alpha": a, "tau": -dt / ln(1 - a) (s), "rms": the fit's residual (m/s),
    "rms_instant": the residual of the 2D model's instant answer, a = 1 (m/s)}``."""
    v0, v1, c = (np.concatenate([tr[key][i:j] for tr in traces]) for key, i, j in (
        ("p_vel", 0, -1), ("p_vel", 1, None), ("v_cmd", 0, None)))
    gap, move = c - v0, v1 - v0
    alpha = float((gap * move).sum() / max(float((gap * gap).sum()), 1e-12))
    tau = -dt / np.log(1.0 - alpha) if 0.0 < alpha < 1.0 else (0.0 if alpha >= 1.0 else np.inf)
    rms = float(np.sqrt(np.mean(np.sum((move - alpha * gap) ** 2, axis=-1))))
    rms1 = float(np.sqrt(np.mean(np.sum((v1 - c) ** 2, axis=-1))))
    return {"alpha": alpha, "tau": float(tau), "rms": rms, "rms_instant": rms1}


# ---- the tail of a chase ----
def tail_stats(trace: dict[str, Any], task: TaskConfig) -> dict[str, float | None]:
    """Over the steps with one evader left (the tail): the nearest pursuer's mean distance to
    it (m) and closing speed (m/s), the pursuers' mean true speed (m/s), the mean angle between
    the true and the commanded velocity (rad: the quads' lag in turning), the share of steps
    whose action flips sign at |a| > 0.5 (chatter) and the actions' RMS (weaving: a turn
    oscillation slower than one step shows here, not in the chatter). None without a tail."""
    alive = trace["e_alive"][1:]  # after each step
    tail = np.flatnonzero(alive.sum(axis=1) == 1)
    if tail.size < 2:
        return {k: None for k in TAIL_KEYS}
    last = alive[tail].argmax(axis=1)
    d = norm2(trace["e_pos"][tail + 1, last][:, None] - trace["p_pos"][tail + 1]).min(axis=1)
    v, c = trace["p_vel"][tail + 1], trace["v_cmd"][tail]
    cos = (v * c).sum(-1) / np.maximum(norm2(v) * norm2(c), 1e-12)
    a = trace["action"][tail]
    flips = (np.sign(a[1:]) != np.sign(a[:-1])) & (np.abs(a[1:]) > 0.5) & (np.abs(a[:-1]) > 0.5)
    return {"tail_steps": int(tail.size), "tail_distance": float(d.mean()),
            "closing_speed": float(-np.diff(d).mean() / task.dt),
            "speed": float(norm2(v).mean()), "turn_lag": float(np.arccos(np.clip(cos, -1, 1)).mean()),
            "chatter": float(flips.mean()), "action_rms": float(np.sqrt(np.mean(a * a)))}


def episode_analysis(two: dict[str, Any], three: dict[str, Any], task: TaskConfig,
                     policy: Policy, seed: int) -> dict[str, Any]:
    """One episode: the partings, the replays (over the steps before the runs part and over
    the whole 3D run), the open-loop 2D run on the 3D actions, and both tails."""
    part = partings(two, three)
    rep = replay(three, task, policy)
    flip = np.abs(rep["action_true"] - three["action"]).max(axis=1) > THRESHOLDS["action"]
    k = part["parting"] if part["parting"] is not None else three["steps"]
    open_loop = open_loop_2d(task, seed, three["action"])
    ol = {key: parting_step(open_loop[key], three[key], THRESHOLDS[key], key, HOLD)
          for key in PART_ON}
    ol_seen = [s for s in ol.values() if s is not None]
    return {
        "outcome_2d": two["outcome"], "outcome_3d": three["outcome"],
        "steps_2d": two["steps"], "steps_3d": three["steps"], **part,
        "open_loop_parting": min(ol_seen) if ol_seen else None, "open_loop_steps": ol,
        "action_changed_by_estimate": float(flip.mean()),
        "action_changed_by_estimate_before_parting": float(flip[:k].mean()) if k else None,
        "est_error": float(rep["est_error"].mean()), "lag_p": float(rep["lag_p"].mean()),
        "lag_e": float(rep["lag_e"].mean()),
        "lag_p_before_parting": float(rep["lag_p"][:k].mean()) if k else None,
        "tail_2d": tail_stats(two, task), "tail_3d": tail_stats(three, task),
        **_tail_replays(three, rep, flip, task, policy, seed),
    }


def _tail_replays(three: dict[str, Any], rep: dict[str, np.ndarray], flip: np.ndarray,
                  task: TaskConfig, policy: Policy, seed: int) -> dict[str, Any]:
    """Over the 3D tail: the one-step 2D-model error and the estimate's action changes, and
    the 2D model restarted from the 3D state where the tail begins."""
    k = tail_start(three)
    if k is None:
        return {"tail_start_3d": None, "lag_p_tail": None, "action_changed_tail": None,
                "restart_2d": None}
    return {"tail_start_3d": k, "lag_p_tail": float(rep["lag_p"][k:].mean()),
            "action_changed_tail": float(flip[k:].mean()),
            "restart_2d": restart_2d(task, policy, three, k, seed)}


def study_policy(name: str, checkpoint: str, episodes: int, seed: int, sensors: str,
                 overrides: Sequence[str]) -> dict[str, Any]:
    """Every episode of one policy in 2D and 3D, analysed; the traces of the first lost one."""
    from mamtp.cli import resolve_policy
    from mamtp_mj.sim2d.pursuit2d import Pursuit2D
    from mamtp_mj.sim3d.pursuit3d import Pursuit3D

    policy, task, what = resolve_policy(None, checkpoint or None, None, list(overrides))
    seeds = [episode_seed(seed, e) for e in range(episodes)]
    two = record(Pursuit2D(task, num_envs=episodes, auto_reset=False), policy, seeds)
    env3 = Pursuit3D(task, sensors=sensors, num_envs=episodes)
    try:
        three = record(env3, policy, seeds)
    finally:
        env3.close()
    rows = [{"episode": e, **episode_analysis(a, b, task, policy, s)}
            for e, (a, b, s) in enumerate(zip(two, three, seeds, strict=True))]
    lost = [r["episode"] for r in rows if r["outcome_2d"] == "success" and r["outcome_3d"] == "timeout"]
    fields = task.to_dict()
    return {"name": name, "policy": what, "task": {k: fields[k] for k in (
        "n_pursuers", "n_evaders", "relative_speed", "allocation", "observe_rates", "max_steps")},
        "episodes": rows, "lost": lost, "summary": summarize(rows),
        "lag_fit": identify_lag(three, task.dt),
        "example": _example(two, three, lost[0]) if lost else None}


def _example(two: list[dict], three: list[dict], e: int) -> dict[str, Any]:
    """The per-step traces of episode ``e`` (both runs) for the plot and the JSON."""
    keys = ("p_pos", "e_pos", "dist", "action", "assignment", "e_alive")
    return {"episode": e, "2d": {k: two[e][k].tolist() for k in keys},
            "3d": {k: three[e][k].tolist() for k in keys}}


def _restarts(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """How often, and in how many steps, the 2D model restarted from the 3D tail succeeds."""
    done = [r["restart_2d"] for r in rows if r["restart_2d"] is not None]
    wins = [d["steps"] for d in done if d["outcome"] == "success"]
    return {"restarts": len(done), "restart_success": len(wins) / len(done) if done else None,
            "restart_steps_success": _mean(wins)}


def _mean(values: Sequence[Any]) -> float | None:
    vals = [v for v in values if v is not None]
    return float(np.mean(vals)) if vals else None


def summarize(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Means over the episodes lost in 3D (2D success, 3D timeout) and over those kept
    (success in both): parting steps, what parts first, replays, tails."""
    out = {}
    for group, keep in (("lost", ("success", "timeout")), ("kept", ("success", "success"))):
        sel = [r for r in rows if (r["outcome_2d"], r["outcome_3d"]) == keep]
        firsts: dict[str, int] = {}
        entries: dict[str, int] = {}
        for r in sel:
            for k in r["first"]:
                firsts[k] = firsts.get(k, 0) + 1
            for j in r["obs_first"]:
                entries[str(j)] = entries.get(str(j), 0) + 1
        out[group] = {
            "episodes": len(sel), "first_counts": firsts, "obs_first_counts": entries,
            "parting": _mean([r["parting"] for r in sel]),
            "open_loop_parting": _mean([r["open_loop_parting"] for r in sel]),
            **{f"{k}_step": _mean([r["steps"][k] for r in sel]) for k in THRESHOLDS},
            **{k: _mean([r[k] for r in sel]) for k in (
                "action_changed_by_estimate", "action_changed_by_estimate_before_parting",
                "est_error", "lag_p", "lag_e", "lag_p_before_parting", "lag_p_tail",
                "action_changed_tail", "tail_start_3d")},
            **_restarts(sel),
            **{f"{sim}_{k}": _mean([r[f"tail_{sim}"][k] for r in sel]) for sim in ("2d", "3d")
               for k in TAIL_KEYS},
        }
    return out


# ---- output ----
ROWS = (("episodes", "episodes", "{:.0f}"), ("runs part (step)", "parting", "{:.1f}"),
        ("open loop on 3D actions parts (step)", "open_loop_parting", "{:.1f}"),
        ("pursuer position parts", "p_pos_step", "{:.1f}"),
        ("evader position parts", "e_pos_step", "{:.1f}"),
        ("heading parts", "p_head_step", "{:.1f}"), ("action parts", "action_step", "{:.1f}"),
        ("observation parts", "obs_step", "{:.1f}"),
        ("allocation parts", "assignment_step", "{:.1f}"),
        ("steps whose action the estimate error changes", "action_changed_by_estimate", "{:.3f}"),
        ("  the same, before the runs part", "action_changed_by_estimate_before_parting", "{:.3f}"),
        ("largest estimate error (m)", "est_error", "{:.3f}"),
        ("one-step 2D-model error, pursuers (m)", "lag_p", "{:.3f}"),
        ("one-step 2D-model error, evaders (m)", "lag_e", "{:.3f}"),
        ("one-step 2D-model error in the 3D tail (m)", "lag_p_tail", "{:.3f}"),
        ("steps whose action the estimate changes, 3D tail", "action_changed_tail", "{:.3f}"),
        ("3D tail begins (step)", "tail_start_3d", "{:.1f}"),
        ("2D restarted from the 3D tail: success", "restart_success", "{:.2f}"),
        ("  its steps to the capture", "restart_steps_success", "{:.1f}"),
        ("tail steps 2D / 3D", ("2d_tail_steps", "3d_tail_steps"), "{:.0f}"),
        ("tail: nearest pursuer distance 2D / 3D (m)", ("2d_tail_distance", "3d_tail_distance"), "{:.2f}"),
        ("tail: closing speed 2D / 3D (m/s)", ("2d_closing_speed", "3d_closing_speed"), "{:.3f}"),
        ("tail: pursuer speed 2D / 3D (m/s)", ("2d_speed", "3d_speed"), "{:.2f}"),
        ("tail: true vs commanded velocity 2D / 3D (rad)", ("2d_turn_lag", "3d_turn_lag"), "{:.3f}"),
        ("tail: chatter 2D / 3D", ("2d_chatter", "3d_chatter"), "{:.2f}"),
        ("tail: action RMS 2D / 3D", ("2d_action_rms", "3d_action_rms"), "{:.2f}"))


def _fmt(fmt: str, v: Any) -> str:
    return "-" if v is None else fmt.format(v)


def table(result: dict[str, Any]) -> str:
    """The Markdown table: one column per policy and group (lost in 3D / kept), one row per figure."""
    cols = [(p["name"], g) for p in result["policies"] for g in ("lost", "kept")]
    lines = [f"# Tail chases: where MuJoCo parts from 2D, {result['episodes']} episodes per policy, "
             f"seed {result['seed']}, {result['sensors']} sensors", "",
             f"Command: `{result['command']}`", "",
             "Thresholds (held for " + f"{result['hold']} steps): "
             + ", ".join(f"{k} {v:g}" for k, v in result["thresholds"].items()), "",
             "| | " + " | ".join(f"{n} {g}" for n, g in cols) + " |", "|---|" + "---|" * len(cols)]
    by_name = {p["name"]: p["summary"] for p in result["policies"]}
    for label, key, fmt in ROWS:
        cells = []
        for n, g in cols:
            s = by_name[n][g]
            cells.append(" / ".join(_fmt(fmt, s[k]) for k in key) if isinstance(key, tuple)
                         else _fmt(fmt, s[key]))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines += ["", "Lag fit over each policy's 3D traces (2D velocity command -> true velocity): "
              + "; ".join(f"{p['name']} tau {p['lag_fit']['tau']:.3f} s, residual "
                          f"{p['lag_fit']['rms']:.3f} m/s (instant answer "
                          f"{p['lag_fit']['rms_instant']:.3f})" for p in result["policies"])]
    lines += ["", "What parts first (episodes; ties count for each):"]
    for p in result["policies"]:
        for g in ("lost", "kept"):
            lines.append(f"- {p['name']} {g}: {p['summary'][g]['first_counts']}; observation "
                         f"entries (index: episodes) {p['summary'][g]['obs_first_counts']}")
    lines += ["", "Policies: " + "; ".join(f"`{p['name']}` = {p['policy']} ({p['task']['allocation']}, "
                                         f"observe_rates {p['task']['observe_rates']})"
                                         for p in result["policies"])]
    return "\n".join(lines) + "\n"


def plot(result: dict[str, Any], path: str | Path) -> Path:
    """PNG: for the first lost episode of each policy, the distance of each pursuer to its
    target in 2D and 3D, and the action of pursuer 0 in both, against the policy step."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = [p for p in result["policies"] if p["example"] is not None] or result["policies"][:1]
    fig, axes = plt.subplots(2, len(shown), figsize=(4.2 * len(shown), 6), squeeze=False)
    for c, p in enumerate(shown):
        ex = p["example"]
        if ex is None:
            continue
        row = next(r for r in p["episodes"] if r["episode"] == ex["episode"])
        for sim, style in (("2d", "-"), ("3d", "--")):
            axes[0, c].plot(np.asarray(ex[sim]["dist"]), style, lw=0.8)
            axes[1, c].plot(np.asarray(ex[sim]["action"])[:, 0], style, lw=0.6, label=sim.upper())
        for ax in axes[:, c]:
            if row["parting"] is not None:
                ax.axvline(row["parting"], color="k", lw=0.8, ls=":")
            ax.set_xlabel("policy step (0.1 s)")
        axes[0, c].set_title(f"{p['name']}, episode {ex['episode']} (2D solid, 3D dashed)",
                             fontsize=9)
        axes[0, c].set_ylabel("distance to target (m)")
        axes[1, c].set_ylabel("action of pursuer 0 (-)")
        axes[1, c].legend(fontsize=8)
    fig.suptitle("Tail chases at relative speed 1.0: 2D against MuJoCo (dotted: the runs part)")
    fig.tight_layout()
    return save_figure(fig, path, dpi=100)


def write(result: dict[str, Any], out: Path) -> list[Path]:
    """``tail_chase.json``, ``.md`` and ``.png`` under ``out``, each atomically."""
    return [write_text_atomic(out / "tail_chase.json",
                              json.dumps(nan_to_none(result), indent=1) + "\n"),
            write_text_atomic(out / "tail_chase.md", table(result)),
            plot(result, out / "tail_chase.png")]


def parse_checkpoint(spec: str) -> tuple[str, str]:
    """``NAME=PATH`` (an empty PATH: the shipped policy); ValueError when malformed or missing."""
    name, sep, path = spec.partition("=")
    if not sep or not name:
        raise ValueError(f"--checkpoint {spec!r} is not NAME=PATH (e.g. p2=runs/p2/policy.pt)")
    if path and not Path(path).exists():
        raise ValueError(f"--checkpoint {name}={path}: {path!r} does not exist")
    return name, path


def parse_args(argv: Sequence[str] | None) -> tuple[argparse.Namespace, list[tuple[str, str]]]:
    """The arguments and the (name, checkpoint) pairs (bad input: one line, exit code 2)."""
    p = argparse.ArgumentParser(prog="python -m mamtp.studies.tail_chase",
                                description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=20, help="episodes per policy")
    p.add_argument("--seed", type=int, default=0, help="evaluation seed")
    p.add_argument("--sensors", default="rtk", help="3D sensors: ideal, rtk or degraded")
    p.add_argument("--out", default="results/tail_chase", help="output folder")
    p.add_argument("--checkpoint", action="append", default=None, metavar="NAME=PATH",
                   help="a policy to study (repeatable; default: three committed ones + shipped)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE",
                   help="a task field for every policy (repeatable)")
    args = p.parse_args(argv)
    if args.episodes < 1 or args.seed < 0:
        p.error(f"--episodes {args.episodes} / --seed {args.seed}: need episodes >= 1, seed >= 0")
    if args.sensors not in ("ideal", "rtk", "degraded"):
        p.error(f"--sensors {args.sensors!r}: expected ideal, rtk or degraded")
    try:
        specs = [parse_checkpoint(s) for s in (args.checkpoint or DEFAULT_CHECKPOINTS)]
        from mamtp.cli import resolve_policy

        for _, path in specs:  # every checkpoint and task checked before any episode
            resolve_policy(None, path or None, None, args.overrides)
    except (ValueError, OSError) as exc:
        p.error(str(exc).splitlines()[0])
    return args, specs


def main(argv: Sequence[str] | None = None) -> int:
    args, specs = parse_args(argv)
    out = check_output_dir(args.out, "--out")
    argv_list = list(sys.argv[1:] if argv is None else argv)
    result = {
        "command": shlex.join(["python", "-m", "mamtp.studies.tail_chase", *argv_list]),
        "episodes": args.episodes, "seed": args.seed, "sensors": args.sensors,
        "thresholds": THRESHOLDS, "hold": HOLD, "parts_on": list(PART_ON),
        "policies": [study_policy(n, c, args.episodes, args.seed, args.sensors, args.overrides)
                     for n, c in specs],
    }
    for path in write(result, out):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
