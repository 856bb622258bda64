"""Videos of one episode: the 2D model as a matplotlib animation, the 3D model offscreen in MuJoCo.

Both write H.264 mp4 files (imageio + ffmpeg), 640x480 at 30 frames per second of simulated time
by default, with trails behind the quads, the current assignments as lines, captured evaders
greyed and a caption with time, captures and outcome.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from mamtp_mj.evaluation.trajectory import Trajectory
from mamtp_mj.files import atomic_output
from mamtp_mj.sim3d.colours import CAPTURED_RGB, EVADER_RGB, PURSUER_RGB
from mamtp_mj.task import TaskConfig

TRAIL_SECONDS = 3.0


def frame_times(traj: Trajectory, fps: float) -> np.ndarray:
    """Simulated times (s) of the video frames: ``fps`` per second of simulated time."""
    duration = traj.steps * traj.task.dt
    return np.arange(0.0, duration + 1e-9, 1.0 / fps)


def interpolate(traj: Trajectory, t: float) -> dict[str, np.ndarray]:
    """Positions at time ``t`` (linear between policy steps) and the discrete state of the step."""
    s = min(t / traj.task.dt, traj.steps)
    k = int(np.floor(s))
    k1 = min(k + 1, traj.steps)
    w = s - k
    state = {
        "p_pos": (1 - w) * traj.p_pos[k] + w * traj.p_pos[k1],
        "e_pos": (1 - w) * traj.e_pos[k] + w * traj.e_pos[k1],
        "p_head": traj.p_head[k1] if w > 0 else traj.p_head[k],
        "e_alive": traj.e_alive[k],
        "assignment": traj.assignment[k],
        "step": k,
    }
    return state


def caption(traj: Trajectory, t: float, step: int) -> str:
    done = step >= traj.steps
    status = traj.outcome if done else "running"
    return (f"t = {t:5.1f} s   captures {traj.captures_at(step)}/{traj.task.n_evaders}   "
            f"outcome: {status}")


@contextmanager
def video_writer(out: str | Path, fps: float) -> Iterator[Callable[[np.ndarray], None]]:
    """Context giving ``append(frame)`` for RGB frames ``[H, W, 3]`` uint8 of an H.264 mp4,
    written atomically: a temp file, renamed to ``out`` only when every frame is in."""
    import imageio.v2 as imageio

    with atomic_output(out) as tmp:
        writer = imageio.get_writer(tmp, fps=fps, codec="libx264", quality=7,
                                    pixelformat="yuv420p", macro_block_size=16)
        try:
            yield writer.append_data
        finally:
            writer.close()


def write_video(frames: Iterable[np.ndarray], out: str | Path, fps: float) -> Path:
    """Write RGB frames as an H.264 mp4 (atomically)."""
    with video_writer(out, fps) as append:
        for frame in frames:
            append(frame)
    return Path(out)


class TopView:
    """The arena from above, drawn with matplotlib: one figure, redrawn for every frame.

    ``draw`` takes one state (positions [n, 2] / [m, 2] in m, headings [n] in rad, which
    evaders are alive, each pursuer's target index), the trails behind it ([T, n, 2], [T, m, 2])
    and a caption, and returns the frame ``[H, W, 3]`` uint8.
    """

    def __init__(self, task: TaskConfig, size: tuple[int, int] = (640, 480)) -> None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        self._plt = plt
        r, dpi = task.arena_radius, 100
        n, m = task.n_pursuers, task.n_evaders
        self.fig = fig = plt.figure(figsize=(size[0] / dpi, size[1] / dpi), dpi=dpi)
        ax = fig.add_axes((0.0, 0.0, 1.0, 0.93))
        ax.set_xlim(-r * 1.45, r * 1.45)
        ax.set_ylim(-r * 1.05, r * 1.05)
        ax.set_aspect("equal")
        ax.axis("off")
        ax.add_patch(plt.Circle((0, 0), r, fill=False, color="0.2", lw=1.5))
        self.title = fig.text(0.5, 0.965, "", ha="center", va="center", family="monospace",
                              fontsize=10)
        self.p_trails = [ax.plot([], [], color=PURSUER_RGB, lw=1, alpha=0.5)[0] for _ in range(n)]
        self.e_trails = [ax.plot([], [], color=EVADER_RGB, lw=1, alpha=0.5)[0] for _ in range(m)]
        self.links = [ax.plot([], [], color=PURSUER_RGB, lw=0.8, ls="--", alpha=0.7)[0]
                      for _ in range(n)]
        self.p_dots = ax.scatter(np.zeros(n), np.zeros(n), s=60, color=PURSUER_RGB, marker="o",
                                 zorder=3)
        self.e_dots = ax.scatter(np.zeros(m), np.zeros(m), s=60, color=EVADER_RGB, marker="s",
                                 zorder=3)
        self.heads = [ax.plot([], [], color="k", lw=1.5, zorder=4)[0] for _ in range(n)]
        ax.add_patch(plt.Circle((0, 0), 0, alpha=0))  # keeps the patch list non-empty

    def draw(self, p_pos: np.ndarray, p_head: np.ndarray, e_pos: np.ndarray, e_alive: np.ndarray,
             assignment: np.ndarray, p_trail: np.ndarray, e_trail: np.ndarray,
             caption: str) -> np.ndarray:
        for i in range(p_pos.shape[0]):
            self.p_trails[i].set_data(p_trail[:, i, 0], p_trail[:, i, 1])
            tip = p_pos[i] + 0.4 * np.array([np.cos(p_head[i]), np.sin(p_head[i])])
            self.heads[i].set_data([p_pos[i, 0], tip[0]], [p_pos[i, 1], tip[1]])
            j = assignment[i]
            if j >= 0 and e_alive[j]:
                self.links[i].set_data([p_pos[i, 0], e_pos[j, 0]], [p_pos[i, 1], e_pos[j, 1]])
            else:
                self.links[i].set_data([], [])
        for j in range(e_pos.shape[0]):
            self.e_trails[j].set_data(e_trail[:, j, 0], e_trail[:, j, 1])
        self.p_dots.set_offsets(p_pos)
        self.e_dots.set_offsets(e_pos)
        self.e_dots.set_color([EVADER_RGB if a else CAPTURED_RGB for a in e_alive])
        self.title.set_text(caption)
        self.fig.canvas.draw()
        return np.ascontiguousarray(np.asarray(self.fig.canvas.buffer_rgba())[..., :3])

    def close(self) -> None:
        self._plt.close(self.fig)


def frames_2d(traj: Trajectory, fps: float = 30.0, size: tuple[int, int] = (640, 480)
              ) -> Iterator[np.ndarray]:
    """Frames of the 2D model drawn with matplotlib (top view of the arena)."""
    view = TopView(traj.task, size)
    trail_steps = int(TRAIL_SECONDS / traj.task.dt)
    try:
        for t in frame_times(traj, fps):
            s = interpolate(traj, t)
            k = s["step"]
            lo = max(0, k - trail_steps)
            yield view.draw(s["p_pos"], s["p_head"], s["e_pos"], s["e_alive"], s["assignment"],
                            traj.p_pos[lo:k + 1], traj.e_pos[lo:k + 1], caption(traj, t, k))
    finally:
        view.close()


def render_2d(traj: Trajectory, out: str | Path, fps: float = 30.0,
              size: tuple[int, int] = (640, 480)) -> Path:
    """Write the 2D video of ``traj`` to ``out`` (mp4)."""
    return write_video(frames_2d(traj, fps, size), out, fps)


# ---------------------------------------------------------------------------------------------
# MuJoCo (3D), offscreen through EGL
# ---------------------------------------------------------------------------------------------
GL_BACKENDS = ("egl", "osmesa", "glfw")


def check_gl() -> str:
    """The OpenGL backend MuJoCo renders with (``MUJOCO_GL``, default ``egl``); one clear line
    naming what was tried, why it failed (the error and the first warning, whole) and how to
    install a backend if it does not work."""
    if not os.environ.get("MUJOCO_GL"):  # unset or empty
        os.environ["MUJOCO_GL"] = "egl"
    backend = os.environ["MUJOCO_GL"]
    with warnings.catch_warnings(record=True) as caught:  # glfw reports its cause as a warning
        warnings.simplefilter("always")
        try:
            import mujoco

            model = mujoco.MjModel.from_xml_string("<mujoco><worldbody/></mujoco>")
            with mujoco.Renderer(model, 8, 8) as r:
                r.render()
            return backend
        except Exception as exc:  # noqa: BLE001 - any GL failure means "not usable"
            why = gl_failure_cause(exc, [str(w.message) for w in caught])
    others = ", ".join(b for b in GL_BACKENDS if b != backend)
    raise RuntimeError(
        f"offscreen rendering failed with MUJOCO_GL={backend} ({why}); the other backends "
        f"are {others} (set MUJOCO_GL before starting Python); for EGL install Mesa's: "
        "apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri")


def gl_failure_cause(exc: BaseException, warned: list[str]) -> str:
    """The cause of a failed GL start on one line: the error's whole text (its lines joined),
    and the first warning raised on the way, if any."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    notes = [" ".join(w.split()) for w in warned if w.strip()]
    return text + (f"; first warning: {notes[0]}" if notes else "")


def finish_bar(bar: Any) -> None:
    """End a tqdm bar at what ran: an episode that ended early shows n/n, not n/max_steps."""
    bar.total = bar.n
    bar.refresh()


class MujocoVideo:
    """Renders frames of a running :class:`~mamtp_mj.sim3d.pursuit3d.Pursuit3D` at ``fps`` of simulated
    time (a ``frame_hook``): trails, assignment lines and a caption are drawn on every frame."""

    def __init__(self, camera: str = "top", fps: float = 30.0, size: tuple[int, int] = (640, 480),
                 sink: Callable[[np.ndarray], None] | None = None) -> None:
        if camera not in ("top", "chase"):
            raise ValueError(f"camera={camera!r} is not allowed: 'top' or 'chase'")
        self.camera, self.fps, self.size = camera, fps, size
        self.frames: list[np.ndarray] = []  # kept only without a sink
        self.sink = sink or self.frames.append
        self.count = 0
        self._renderer = None
        self._next = 0.0
        self._trail: list[np.ndarray] = []

    def __call__(self, env) -> None:
        import mujoco

        if env.data.time + 1e-9 < self._next:
            return
        self._next += 1.0 / self.fps
        if self._renderer is None:
            w, h = self.size
            env.model.vis.global_.offwidth = max(env.model.vis.global_.offwidth, w)
            env.model.vis.global_.offheight = max(env.model.vis.global_.offheight, h)
            self._renderer = mujoco.Renderer(env.model, height=h, width=w)
        pos = env.true_state()[:, :3].copy()
        self._trail.append(pos)
        keep = int(TRAIL_SECONDS * self.fps)
        self._trail = self._trail[-keep:]
        r = self._renderer
        r.update_scene(env.data, camera=self.camera)
        scn = r.scene
        n = env.n
        for i in range(pos.shape[0]):  # trails
            rgb = PURSUER_RGB if i < n else (EVADER_RGB if env.e_alive[0, i - n] else CAPTURED_RGB)
            for a, b in zip(self._trail[:-1:2], self._trail[2::2], strict=False):
                _add_line(scn, a[i], b[i], (*rgb, 0.6), 0.015)
        for i in range(n):  # assignments
            j = env.assignment[0, i]
            if j >= 0 and env.e_alive[0, j]:
                _add_line(scn, pos[i], pos[n + j], (*PURSUER_RGB, 0.9), 0.01)
        frame = r.render().copy()
        self.sink(_caption_on(frame, self._caption(env)))
        self.count += 1

    @staticmethod
    def _caption(env) -> str:
        outcome = "running"
        if not env.active[0]:
            outcome = getattr(env, "last_outcome", "ended")
        return (f"t = {env.data.time:5.1f} s   captures {int(env.captures[0])}/{env.m}   "
                f"outcome: {outcome}")

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def _add_line(scn, a: np.ndarray, b: np.ndarray, rgba: tuple, width: float) -> None:
    import mujoco

    if scn.ngeom >= scn.maxgeom:
        return
    g = scn.geoms[scn.ngeom]
    mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3), np.zeros(9),
                        np.asarray(rgba, dtype=np.float32))
    mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_CAPSULE, width, np.asarray(a, float),
                         np.asarray(b, float))
    g.emission = 0.3
    scn.ngeom += 1


def _caption_on(frame: np.ndarray, text: str) -> np.ndarray:
    from PIL import Image, ImageDraw

    img = Image.fromarray(frame)
    draw = ImageDraw.Draw(img)
    draw.rectangle((0, 0, img.width, 22), fill=(0, 0, 0))
    draw.text((8, 5), text, fill=(255, 255, 255))
    return np.asarray(img)


def record_and_render_3d(task, policy, out: str | Path, seed: int = 0, episode: int = 0,
                         camera: str = "top", sensors: str = "rtk", fps: float = 30.0,
                         size: tuple[int, int] = (640, 480), progress: bool = False,
                         safety: str | None = None) -> tuple[Path, str]:
    """Fly episode ``episode`` of seed ``seed`` in MuJoCo (safety filter ``safety``, default
    :data:`mamtp_mj.sim3d.safety.DEFAULT`) and write its video; returns (path, outcome).
    ``progress``: a bar over the policy steps (software rendering takes about a second per
    simulated second on a CPU)."""
    check_gl()
    from tqdm import tqdm

    from mamtp_mj.evaluation.episodes import episode_seed
    from mamtp_mj.rules.events import OUTCOME_NAMES, Outcome
    from mamtp_mj.sim3d.pursuit3d import Pursuit3D, SimConfig

    sim = None if safety is None else SimConfig(safety=safety)
    with video_writer(out, fps) as append:
        video = MujocoVideo(camera=camera, fps=fps, size=size, sink=append)
        env = Pursuit3D(task, sensors=sensors, sim=sim, frame_hook=video)
        obs = env.reset(seed=[episode_seed(seed, episode)])
        video(env)
        outcome = "running"
        bar = tqdm(total=task.max_steps, desc="render 3d", unit="step", disable=not progress,
                   leave=False)
        try:
            while env.active[0]:
                obs, _, _, _, info = env.step(policy(obs))
                outcome = OUTCOME_NAMES[Outcome(int(info["outcome"][0]))]
                bar.update(1)
            finish_bar(bar)
            env.last_outcome = outcome
            video._next = 0.0
            for _ in range(int(fps)):  # one more second on the final state, with the outcome
                video(env)
        finally:
            bar.close()
            video.close()
    return Path(out), outcome
