"""The arenas' physics loop in one C call: MuJoCo's steps of the Python loop, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from mamtp_mj.evaluation.eval3d import run_episodes_3d_ids
from mamtp_mj.evaluation.scripted import pure_pursuit_policy
from mamtp_mj.rules.events import Outcome
from mamtp_mj.sim3d import quadrotors as quadrotors_module
from mamtp_mj.sim3d.pursuit3d import Pursuit3D
from mamtp_mj.sim3d.quadrotors import Quadrotors, SimConfig
from mamtp_mj.sim3d.stepping import ArenaStepper, arena_stepper
from mamtp_mj.task import TaskConfig

TASK = TaskConfig(relative_speed=0.8, max_steps=12)


def _arenas(stepper: bool, monkeypatch: pytest.MonkeyPatch) -> Quadrotors:
    """Four arenas: hovering, two pursuers overlapping (a contact), a diverging state (a huge
    velocity), and one at rest on its start; the same thrusts in each."""
    if not stepper:
        monkeypatch.setattr(quadrotors_module, "arena_stepper", lambda *a: None)
    q = Quadrotors(TASK, num_envs=4)
    monkeypatch.undo()
    assert (q._stepper is not None) == stepper
    rng = np.random.default_rng(3)
    idx = q.scene.qpos_idx  # [N, 7] each quad's free joint
    xy = rng.uniform(-1.5, 1.5, (len(idx), 2))
    for b, d in enumerate(q.datas):
        d.qpos[idx[:, 0:2]] = xy
        d.qpos[idx[:, 2]] = 1.0  # 1 m up, upright
        d.qpos[idx[:, 3:7]] = [1.0, 0.0, 0.0, 0.0]
        if b == 1:  # pursuers 0 and 1 at one place: their bodies touch
            d.qpos[idx[1, 0:3]] = d.qpos[idx[0, 0:3]] + [0.05, 0.0, 0.0]
        if b == 2:
            d.qvel[:] = 1e30
        d.time = 0.0 if b == 3 else 1.0
    q._ctrl_all[:] = rng.uniform(0.0, 1.0, q._ctrl_all.shape)
    return q


def test_the_c_loop_steps_like_the_python_loop(monkeypatch: pytest.MonkeyPatch):
    """Contacts, a divergence (MuJoCo resets that data) and the first step of an episode: the
    same states, times, contact marks and diverged arenas, step after step; the C loop's copy
    of the sensors is every arena's own."""
    runs = []
    for stepper in (True, False):
        q = _arenas(stepper, monkeypatch)
        trace = []
        for _ in range(20):
            contact = np.zeros(4, dtype=bool)
            diverged = q._step_arenas([0, 1, 2, 3], contact)
            if stepper:  # the one array the navigator reads: every arena's sensordata
                assert np.array_equal(q._sensors_all, np.stack([d.sensordata for d in q.datas]),
                                      equal_nan=True)
            trace.append((diverged, contact.tolist(), [d.time for d in q.datas],
                          np.concatenate([d.qpos for d in q.datas]).copy(),
                          np.concatenate([d.qvel for d in q.datas]).copy()))
        runs.append(trace)
        q.close()
    c_run, py_run = runs
    assert c_run[0][0] == [2] and c_run[0][1][1]  # the cases happened
    for c_step, py_step in zip(c_run, py_run, strict=True):
        assert c_step[:3] == py_step[:3]
        assert np.array_equal(c_step[3], py_step[3], equal_nan=True)
        assert np.array_equal(c_step[4], py_step[4], equal_nan=True)


def test_episodes_are_the_same_with_either_loop(monkeypatch: pytest.MonkeyPatch):
    policy = pure_pursuit_policy(TASK)
    with_c = run_episodes_3d_ids(TASK, policy, range(3), seed=5, batch=2, threads=2)
    monkeypatch.setattr(quadrotors_module, "arena_stepper", lambda *a: None)
    assert run_episodes_3d_ids(TASK, policy, range(3), seed=5, batch=2) == with_c


def test_no_compiler_leaves_the_python_loop(monkeypatch: pytest.MonkeyPatch, tmp_path):
    q = Quadrotors(TASK, num_envs=1)
    monkeypatch.setenv("MAMTP_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", "false")  # a compiler that always fails
    with pytest.warns(UserWarning, match="stepping loop not compiled.*stepping them from Python"):
        assert arena_stepper(q.model, q.datas, q._ctrl_all) is None
    with pytest.raises(ValueError, match="C-contiguous float64"):
        ArenaStepper(tmp_path, q.model, q.datas, np.zeros((2, q.model.nu)), 0)
    q.close()


def test_the_geoms_that_only_show_change_nothing_simulated():
    """Nine pursuers crowded without APF or safety layer under random turn commands (contacts,
    collisions): the model without its visual geoms flies the same states, observations and
    outcomes, bit for bit, as the model a renderer draws."""
    task = TaskConfig(n_pursuers=9, n_evaders=9, relative_speed=0.8, max_steps=40, apf=False,
                      observe_rates=False)
    actions = np.random.default_rng(0).uniform(-1, 1, (40, 2, task.n_pursuers))
    runs = []
    for visual in (True, False):
        env = Pursuit3D(task, seed=[0, 1], num_envs=2, sim=SimConfig(safety="off"), visual=visual)
        assert env.scene.visual is visual and (env.model.ngeom > 200) is visual
        trace = [env.reset()]
        for a in actions:
            if not env.active.any():
                break
            obs, _, _, _, info = env.step(a)
            trace += [obs, env.true_states(), info["outcome"].copy()]
        runs.append(trace)
    assert Outcome.COLLISION in np.concatenate(runs[1][3::3])  # the case happened
    for a, b in zip(*runs, strict=True):
        assert np.array_equal(a, b)
