"""Benchmark: MuJoCo physics steps per second and real-time factor, with and without sensors.

``bench_mujoco()`` composes the 3v3 and 9v9 scenes (``mamtp_mj.sim3d.scene.build_scene``), holds every
quad in hover (each rotor at m g / 4, no controller), and steps ``seconds`` of simulated time
single-threaded with the sensors and estimator of a preset on (MuJoCo's IMU sensors, the
seeded RTK/IMU models and the EKF, :class:`mamtp_mj.sim3d.estimator.Navigator`, with the filter at
100 Hz and at 500 Hz and the estimate read at every physics step) and with them off (MuJoCo
sensors disabled, nothing but ``mj_step``), in the same run. Each case is timed ``repeats``
times, interleaved, and the fastest run is kept (the least disturbed by other load). The
real-time factor is simulated seconds per wall-clock second.
"""

from __future__ import annotations

import time

import mujoco
import numpy as np

from mamtp.bench.threads import torch_threads
from mamtp_mj.sim3d.estimator import Navigator
from mamtp_mj.sim3d.scene import Scene, build_scene
from mamtp_mj.sim3d.sensors import TruthReader, sensor_preset

ALTITUDE = 1.5  # m, the task's flight altitude


def _hover_data(scene: Scene, sensors: bool) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """Model (MuJoCo sensors on or off) and data with every quad hovering on a 1.5 m grid."""
    model = scene.model
    if sensors:
        model.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
    else:
        model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
    data = mujoco.MjData(model)
    n, m = scene.n_pursuers, scene.n_evaders
    grid = 1.5 * np.array([[k % 3, k // 3] for k in range(n + m)], float)
    grid -= grid.mean(axis=0)
    scene.place(data, grid[:n], np.zeros(n), grid[n:], ALTITUDE, np.zeros(m))
    return model, data


def _time_run(scene: Scene, steps: int, rate: float | None, preset: str, seed: int) -> float:
    """Wall-clock seconds of ``steps`` physics steps, and of the sensors with the estimator at
    ``rate`` Hz unless ``rate`` is None."""
    sensors = rate is not None
    model, data = _hover_data(scene, sensors)
    step = mujoco.mj_step
    if sensors:
        reader = TruthReader.from_scene(scene)
        nav = Navigator(sensor_preset(preset), reader, model.opt.timestep, seed, rate)
        nav.reset(data)
        nav_step = nav.step
        start = time.perf_counter()
        for _ in range(steps):
            step(model, data)
            nav_step(data)
            nav.state  # noqa: B018 - read at every physics step, as the 500 Hz controller does
        wall = time.perf_counter() - start
    else:
        start = time.perf_counter()
        for _ in range(steps):
            step(model, data)
        wall = time.perf_counter() - start
    model.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
    if not np.all(np.isfinite(data.qpos)):
        raise RuntimeError("bench_mujoco: the hovering scene produced a non-finite state")
    return wall


def bench_mujoco(
    seconds: float = 5.0,
    preset: str = "rtk",
    repeats: int = 3,
    seed: int = 0,
    estimator_rate: float = 100.0,
) -> dict[str, float]:
    """Physics steps per second and real-time factor of 3v3 and 9v9 hovering scenes with the
    ``preset`` sensors (default ``rtk``), the filter at ``estimator_rate`` Hz (default 100 Hz)
    and the estimate read at every physics step (500 Hz, as the controller reads it); with the
    filter at 500 Hz; and with sensors off; ``seconds`` of simulated time per run, best of
    ``repeats``.

    Keys: ``mujoco_rtf_3v3`` (sensors on), ``mujoco_rtf_3v3_filter_500hz``,
    ``mujoco_rtf_3v3_no_sensors``, ``physics_steps_per_s_3v3[...]`` likewise, the same for 9v9,
    ``sensor_cost_ratio_*`` (wall time with sensors over without), ``physics_timestep`` (s),
    the sensor and filter rates (Hz) and ``sim_seconds``."""
    if not (isinstance(seconds, (int, float)) and seconds > 0):
        raise ValueError(f"seconds={seconds!r}: must be a number of simulated seconds > 0")
    if not (isinstance(repeats, int) and repeats >= 1):
        raise ValueError(f"repeats={repeats!r}: must be an int >= 1")
    config = sensor_preset(preset)  # validates the name
    cases = {"": float(estimator_rate), "_filter_500hz": 500.0, "_no_sensors": None}
    out: dict[str, float] = {}
    for n in (3, 9):
        scene = build_scene(n, n)
        dt = scene.physics_timestep
        steps = max(1, round(seconds / dt))
        best = dict.fromkeys(cases, float("inf"))
        for _ in range(repeats):
            for suffix, rate in cases.items():
                wall = _time_run(scene, steps, rate, preset, seed)
                best[suffix] = min(best[suffix], wall)
        tag = f"{n}v{n}"
        for suffix in cases:
            out[f"mujoco_rtf_{tag}{suffix}"] = steps * dt / best[suffix]
            out[f"physics_steps_per_s_{tag}{suffix}"] = steps / best[suffix]
        out[f"sensor_cost_ratio_{tag}"] = best[""] / best["_no_sensors"]
        out["physics_timestep"] = dt
    nav = Navigator(config, TruthReader([0], [0], [0]), out["physics_timestep"], 0, estimator_rate)
    out["imu_rate_hz"] = 1.0 / nav.timing.imu_dt
    out["rtk_rate_hz"] = 1.0 / (nav.timing.imu_dt * nav.timing.rtk_every)
    out["estimator_rate_hz"] = 1.0 / nav.estimator_dt
    out["sim_seconds"] = float(seconds)
    quick = seconds < 2
    out.update(bench_eval3d(policy_steps=30 if quick else 150,
                            batches=(1, 16) if quick else (1, 4, 16, 32, 64, 128),
                            episodes={"3v3": 2, "9v9": 2} if quick else None))
    out.update(bench_stepping(steps=100 if seconds < 2 else 1000))
    return out


def _shipped():
    """The shipped task and policy (mamtp/bench is the top layer: it may import training)."""
    from mamtp.training.evaluate import checkpoint_info, load_policy
    from mamtp_mj.task import task_from_dict

    task = task_from_dict(checkpoint_info(None)["task"])
    return task, load_policy(None, task)


def _hover_datas(n: int, batch: int) -> tuple[mujoco.MjModel, list[mujoco.MjData]]:
    """``batch`` hovering arenas of the n v n scene (sensors on), each rotor at hover thrust;
    built as the evaluation builds it (without the geoms that only show)."""
    scene = build_scene(n, n, visual=False)
    model, data = _hover_data(scene, True)
    datas = [mujoco.MjData(model) for _ in range(batch)]
    for d in datas:
        d.qpos[:], d.qvel[:] = data.qpos, data.qvel
        d.ctrl[:] = scene.hover_thrust_per_rotor
        mujoco.mj_forward(model, d)
    return model, datas


def _bare_steps_per_s(model: mujoco.MjModel, datas: list[mujoco.MjData], rounds: int) -> float:
    """Arena-physics-steps per second of a bare loop of ``mj_step`` over ``datas``."""
    step = mujoco.mj_step
    start = time.perf_counter()
    for _ in range(rounds):
        for d in datas:
            step(model, d)
    return rounds * len(datas) / (time.perf_counter() - start)


def _batched_eval(task, policy, batch: int, threads: int = 1):
    """A batched, auto-resetting Pursuit3D (rtk sensors) and a function that flies
    ``policy_steps`` policy steps of every arena, the policy called per environment as
    ``evaluate_3d`` calls it; the function returns arena-physics-steps per second."""
    from mamtp_mj.sim3d.pursuit3d import Pursuit3D

    env = Pursuit3D(task, seed=list(range(batch)), sensors="rtk", num_envs=batch,
                    auto_reset=True, threads=threads)
    state = {"obs": env.reset()}
    act = np.zeros((batch, task.n_pursuers))

    def fly(policy_steps: int) -> float:
        obs = state["obs"]
        start = time.perf_counter()
        for _ in range(policy_steps):
            for k in range(batch):
                act[k] = policy(obs[k:k + 1])[0]
            obs, *_ = env.step(act)
        wall = time.perf_counter() - start
        state["obs"] = obs
        return policy_steps * batch * env.physics_per_step / wall

    return env, fly


def physics_fraction(task, policy, batch: int, policy_steps: int, repeats: int = 2,
                     threads: int = 1) -> tuple[float, float, float]:
    """(fraction, evaluation rate, bare rate): arena-physics-steps per second of a batched
    evaluation (``threads`` physics threads) over those of a bare ``mj_step`` loop over
    ``batch`` hovering arenas of the same scene, interleaved, best of ``repeats`` each."""
    env, fly = _batched_eval(task, policy, batch, threads)
    model, datas = _hover_datas(task.n_pursuers, batch)
    fly(2)  # warm: first steps, estimator start
    best_eval = best_bare = 0.0
    for _ in range(repeats):
        best_eval = max(best_eval, fly(policy_steps))
        best_bare = max(best_bare, _bare_steps_per_s(model, datas, policy_steps * env.physics_per_step))
    env.close()
    return best_eval / best_bare, best_eval, best_bare


EPISODES = {"3v3": 64, "9v9": 32}  # bench_eval3d's episodes per team (eval3d_episodes_per_s_*)


def _physics_per_step(task) -> int:
    from mamtp_mj.sim3d.quadrotors import SimConfig

    return round(task.dt / SimConfig().physics_timestep)


def _teams(task, policy):
    """The benchmarked teams: the shipped 3v3 policy, and 9v9 with scripted pure pursuit (the
    shipped policy is not for 9 pursuers: the cost per step is the simulator's)."""
    from dataclasses import replace

    from mamtp_mj.evaluation.scripted import pure_pursuit_policy

    t9 = replace(task, n_pursuers=9, n_evaders=9, observe_rates=False)
    return {"3v3": (task, policy), "9v9": (t9, pure_pursuit_policy(t9))}


def bench_eval3d(policy_steps: int = 150, batches: tuple[int, ...] = (1, 4, 16, 32, 64),
                 episodes: dict[str, int] | None = None) -> dict[str, float]:
    """Batched MuJoCo evaluation in one process (rtk sensors, estimator, controller, command
    chain, policy, rules, auto-reset), against the bare physics of the same arenas.

    ``eval3d_physics_fraction_{3v3,9v9}``: the best over B of ``physics_fraction`` (one thread);
    ``..._b{B}`` each B, ``eval3d_best_batch_{team}`` the best B, ``..._threads2`` the best B's
    fraction with the physics on two threads; ``eval3d_policy_steps_per_s_3v3_b{B}`` and
    ``eval3d_batch_speedup_b16`` as before; ``eval3d_episodes_per_s_{3v3,9v9}``: episodes of
    ``run_episodes_3d_ids`` per second at the best B, one process, one thread (``episodes``
    per team; default ``EPISODES``), and ``..._threads2`` the same episodes in one process with
    the physics on two threads (``Pursuit3D(threads=2)``: the same records). The policy runs
    on one torch thread, as every 3D evaluation of the product runs it (on two, each small
    call cost 2 to 4 times as much)."""
    with torch_threads(1):  # as every 3D evaluation runs its policy (mamtp.cli, sweep units)
        return _bench_eval3d(policy_steps, batches, episodes)


def _bench_eval3d(policy_steps: int, batches: tuple[int, ...], episodes: dict[str, int] | None
                  ) -> dict[str, float]:
    from mamtp_mj.evaluation.eval3d import run_episodes_3d_ids

    out: dict[str, float] = {}
    for tag, (task, policy) in _teams(*_shipped()).items():
        steps = policy_steps if tag == "3v3" else max(20, policy_steps // 3)
        fractions = {}
        for b in batches:
            per_arena = max(4, steps // b)
            fractions[b], rate, _ = physics_fraction(task, policy, b, per_arena)
            out[f"eval3d_physics_fraction_{tag}_b{b}"] = fractions[b]
            if tag == "3v3":
                out[f"eval3d_policy_steps_per_s_3v3_b{b}"] = rate / _physics_per_step(task)
        best = max(fractions, key=fractions.get)
        out[f"eval3d_physics_fraction_{tag}"] = fractions[best]
        out[f"eval3d_best_batch_{tag}"] = best
        out[f"eval3d_physics_fraction_{tag}_threads2"] = physics_fraction(
            task, policy, best, max(4, steps // best), threads=2)[0]
        count = (episodes or {}).get(tag, EPISODES[tag])
        for threads, key in ((1, f"eval3d_episodes_per_s_{tag}"),
                             (2, f"eval3d_episodes_per_s_{tag}_threads2")):
            start = time.perf_counter()
            run_episodes_3d_ids(task, policy, range(count), seed=0, batch=best, threads=threads)
            out[key] = count / (time.perf_counter() - start)
    out["eval3d_batch_speedup_b16"] = (out["eval3d_policy_steps_per_s_3v3_b16"]
                                       / out["eval3d_policy_steps_per_s_3v3_b1"])
    return out


def bench_stepping(steps: int = 1000, batch: int = 16) -> dict[str, float]:
    """Physics only, ``batch`` hovering 3v3 arenas of one model, one physics step each per
    round: a Python loop of ``mj_step`` over the B datas against ``mujoco.rollout`` (B initial
    states, one step, state and sensor data out), rounds per second of each."""
    from mujoco import rollout

    model, datas = _hover_datas(3, batch)
    ctrl = np.stack([d.ctrl.copy() for d in datas])[:, None]  # hover thrust, as the loop flies
    loop = _bare_steps_per_s(model, datas, steps) / batch
    spec = int(mujoco.mjtState.mjSTATE_FULLPHYSICS)
    state = np.empty((batch, mujoco.mj_stateSize(model, spec)))
    for k, d in enumerate(datas):
        mujoco.mj_getState(model, d, state[k], spec)
    out_state = np.empty((batch, 1, state.shape[1]))
    out_sens = np.empty((batch, 1, model.nsensordata))
    start = time.perf_counter()
    for _ in range(steps):
        rollout.rollout([model] * batch, [datas[0]], state, ctrl, nstep=1, state=out_state,
                        sensordata=out_sens, skip_checks=True)
        state[:] = out_state[:, 0]
    roll = steps / (time.perf_counter() - start)
    return {"step_loop_rounds_per_s_b16": loop, "step_rollout_rounds_per_s_b16": roll,
            "step_loop_over_rollout": loop / roll}


if __name__ == "__main__":
    import json

    print(json.dumps(bench_mujoco(), indent=2))
