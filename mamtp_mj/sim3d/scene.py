"""MuJoCo scene for n pursuers and m evaders, composed with ``dm_control.mjcf`` (docs/design.md §8).

The arena (``models/arena.xml``) and one copy of the quadrotor (``models/quadrotor.xml``) per
agent are composed with ``attach()``. Every name is namespaced: ``pursuer_0/thrust2``,
``evader_1/imu_gyro``, ... Each quad hangs from its attachment frame ``pursuer_0/`` (body), which
carries the free joint (compiled name ``pursuer_0/root/``; MuJoCo allows free joints on top-level
bodies only, so the model's own ``root`` joint is removed before attaching). The quad body
``pursuer_0/quad`` sits at the frame's origin, so the joint's pose is the quad's pose.

Quads are ordered pursuers first, then evaders; ``Scene.quads[k]`` holds the index maps of quad
k into the compiled model (body, qpos, qvel, actuators, act, sensors, geoms). Units: SI (m, s,
rad, N); qpos quaternions are MuJoCo's (w, x, y, z).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import mujoco
import numpy as np
from dm_control import mjcf

from mamtp_mj.sim3d.colours import CAPTURED_RGB, EVADER_RGB, PURSUER_RGB
from mamtp_mj.task import TaskConfig

COLOUR_GEOMS = {"hull": 1.0, "prop0": 0.6, "prop1": 0.6, "prop2": 0.6, "prop3": 0.6}  # alpha
ARENA_MODEL_RADIUS = 5.0  # m, the border ring radius written in arena.xml
DEFAULT_PHYSICS_TIMESTEP = 0.002  # s (500 Hz), see docs/mujoco.md
MAX_PHYSICS_TIMESTEP = 0.01  # s; contacts (solref 0.02 s) and the Euler motor filter (dt < tau)
_TOP_CAMERA_HEIGHT_PER_RADIUS = 14.0 / 5.0  # top camera height over arena radius (fovy 45 deg)


def model_path(name: str) -> Path:
    """Path of an MJCF file shipped in ``mamtp.models`` (``"quadrotor.xml"``, ``"arena.xml"``)."""
    path = resources.files("mamtp.models") / name
    if not path.is_file():
        raise ValueError(f"model {name!r} not found in mamtp.models; expected an .xml file there")
    return Path(str(path))


@dataclass(frozen=True)
class QuadIndex:
    """Where quad ``name`` lives in the compiled model (ids and addresses, all ints)."""

    name: str  # "pursuer_0", "evader_2", ...
    role: str  # "pursuer" or "evader"
    role_index: int  # index within its team
    body_id: int  # the quad body ("<name>/quad"): mass, inertia, sites
    frame_body_id: int  # the attachment frame ("<name>/") that carries the free joint
    joint_id: int  # the free joint
    qpos_adr: int  # first of 7 qpos entries: x, y, z, qw, qx, qy, qz
    qvel_adr: int  # first of 6 qvel entries: vx, vy, vz (world), wx, wy, wz (body frame)
    actuator_ids: tuple[int, int, int, int]  # thrust0..thrust3
    act_adr: tuple[int, int, int, int]  # act entry of each actuator (the filtered thrust, N)
    site_ids: tuple[int, int, int, int]  # rotor0..rotor3
    imu_site_id: int
    gyro_adr: int  # first of 3 sensordata entries (rad/s, body frame)
    accel_adr: int  # first of 3 sensordata entries (m/s^2, body frame, specific force)
    collision_geom_id: int  # the one colliding geom (a sphere 0.2 m across)
    colour_geom_ids: tuple[int, ...]  # visible geoms in the role colour: hull, prop0..prop3
    #   (none in a scene built without its visual geoms)


@dataclass
class Scene:
    """A compiled scene: the MuJoCo model, its MJCF root and the per-quad index maps.
    ``visual`` False: compiled without the geoms that only show (``build_scene``)."""

    model: mujoco.MjModel
    mjcf_root: mjcf.RootElement
    n_pursuers: int
    n_evaders: int
    quads: tuple[QuadIndex, ...]
    arena_radius: float
    visual: bool = True

    # ---- names and vectorised index arrays ----
    @property
    def n_quads(self) -> int:
        """Number of quads, pursuers plus evaders."""
        return self.n_pursuers + self.n_evaders

    @property
    def quad_names(self) -> tuple[str, ...]:
        """Quad names in index order: pursuer_0..pursuer_{n-1}, evader_0..evader_{m-1}."""
        return tuple(q.name for q in self.quads)

    @property
    def body_ids(self) -> np.ndarray:
        """[N] quad body ids."""
        return np.array([q.body_id for q in self.quads], dtype=np.intp)

    @property
    def qpos_idx(self) -> np.ndarray:
        """[N, 7] qpos indices of each quad's free joint."""
        return np.array([np.arange(q.qpos_adr, q.qpos_adr + 7) for q in self.quads], dtype=np.intp)

    @property
    def qvel_idx(self) -> np.ndarray:
        """[N, 6] qvel indices of each quad's free joint."""
        return np.array([np.arange(q.qvel_adr, q.qvel_adr + 6) for q in self.quads], dtype=np.intp)

    @property
    def actuator_idx(self) -> np.ndarray:
        """[N, 4] ctrl indices (actuator ids) of each quad's rotors."""
        return np.array([q.actuator_ids for q in self.quads], dtype=np.intp)

    @property
    def act_idx(self) -> np.ndarray:
        """[N, 4] act indices of each quad's rotors (the filtered thrusts, N)."""
        return np.array([q.act_adr for q in self.quads], dtype=np.intp)

    # ---- physical numbers read from the compiled model ----
    @property
    def quad_mass(self) -> float:
        """Mass of one quad, kg (the subtree mass of its attachment frame)."""
        masses = self.model.body_subtreemass[[q.frame_body_id for q in self.quads]]
        return float(masses[0])

    @property
    def gravity(self) -> float:
        """Magnitude of gravity, m/s^2."""
        return float(np.linalg.norm(self.model.opt.gravity))

    @property
    def hover_thrust_per_rotor(self) -> float:
        """m g / 4, N: the thrust of each rotor that holds a level quad in hover."""
        return self.quad_mass * self.gravity / 4.0

    @property
    def max_thrust_per_rotor(self) -> float:
        """Upper end of the rotor ctrlrange, N."""
        return float(self.model.actuator_ctrlrange[self.quads[0].actuator_ids[0], 1])

    @property
    def physics_timestep(self) -> float:
        """MuJoCo timestep, s."""
        return float(self.model.opt.timestep)

    # ---- data ----
    def make_data(self) -> mujoco.MjData:
        """A fresh MjData with every quad at rest at the origin of its frame, after mj_forward."""
        data = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, data)
        return data

    def place(
        self,
        data: mujoco.MjData,
        pursuer_xy: np.ndarray,
        pursuer_heading: np.ndarray,
        evader_xy: np.ndarray,
        altitude: float,
        evader_heading: np.ndarray | None = None,
        hover: bool = True,
    ) -> None:
        """Put every quad level at ``altitude`` (m), at rest, at its xy (m), yaw = heading (rad).

        ``pursuer_xy`` [n, 2], ``pursuer_heading`` [n], ``evader_xy`` [m, 2], ``evader_heading``
        [m] (default 0). With ``hover`` every rotor's ctrl and act are set to the hover thrust,
        so that the scene starts in equilibrium. Calls ``mj_forward``.
        """
        n, m = self.n_pursuers, self.n_evaders
        p_xy = _as_array("pursuer_xy", pursuer_xy, (n, 2))
        p_h = _as_array("pursuer_heading", pursuer_heading, (n,))
        e_xy = _as_array("evader_xy", evader_xy, (m, 2))
        e_h = np.zeros(m) if evader_heading is None else evader_heading
        e_h = _as_array("evader_heading", e_h, (m,))
        if not math.isfinite(altitude):
            raise ValueError(f"altitude={altitude} must be a finite height in m")
        xy = np.concatenate([p_xy, e_xy])
        heading = np.concatenate([p_h, e_h])
        qpos = np.zeros((self.n_quads, 7))
        qpos[:, :2] = xy
        qpos[:, 2] = altitude
        qpos[:, 3] = np.cos(heading / 2.0)
        qpos[:, 6] = np.sin(heading / 2.0)
        data.qpos[self.qpos_idx] = qpos
        data.qvel[self.qvel_idx] = 0.0
        if hover:
            data.ctrl[self.actuator_idx] = self.hover_thrust_per_rotor
            data.act[self.act_idx] = self.hover_thrust_per_rotor
        mujoco.mj_forward(self.model, data)

    # ---- colours ----
    def set_captured(self, evader: int, captured: bool = True) -> None:
        """Grey evader ``evader`` (index within the evader team) in the compiled model, or give it
        back its red when ``captured`` is False. Changes only that evader's rgba (hull, props)."""
        is_int = isinstance(evader, int | np.integer) and not isinstance(evader, bool)
        if not (is_int and 0 <= evader < self.n_evaders):
            last = self.n_evaders - 1
            raise ValueError(f"evader={evader!r} is not an evader index; expected 0..{last}")
        quad = self.quads[self.n_pursuers + int(evader)]
        self._paint(quad, CAPTURED_RGB if captured else EVADER_RGB)

    def reset_colours(self) -> None:
        """Every quad back to its role colour (call at episode reset)."""
        for q in self.quads:
            self._paint(q, PURSUER_RGB if q.role == "pursuer" else EVADER_RGB)

    def _paint(self, quad: QuadIndex, rgb: tuple[float, float, float]) -> None:
        self.model.geom_rgba[list(quad.colour_geom_ids), :3] = rgb


def _as_array(name: str, value: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"{name} has shape {arr.shape}; expected {shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or infinity; expected finite values")
    return arr


def _check_count(name: str, value: int, minimum: int) -> None:
    if not (isinstance(value, int | np.integer) and not isinstance(value, bool)) or value < minimum:
        raise ValueError(f"{name}={value!r} must be an integer >= {minimum}")


def _as_float(value: object) -> float:
    """``float(value)`` for real numbers, NaN (refused by the caller) for anything else."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        return math.nan
    return float(value)


def _scale_arena(arena: mjcf.RootElement, radius: float) -> None:
    """Rescale the border ring, floor and top camera of arena.xml from 5 m to ``radius``."""
    s = radius / ARENA_MODEL_RADIUS
    for geom in arena.find_all("geom"):
        if geom.name.startswith("border"):
            fromto = np.array(geom.fromto, dtype=np.float64)
            fromto[[0, 1, 3, 4]] *= s
            geom.fromto = fromto
    floor = arena.find("geom", "floor")
    floor.size = [floor.size[0] * s, floor.size[1] * s, floor.size[2]]
    top = arena.find("camera", "top")
    top.pos = [0.0, 0.0, _TOP_CAMERA_HEIGHT_PER_RADIUS * radius]
    arena.visual.map.zfar = max(100.0, 20.0 * radius)


def build_scene(
    n_pursuers: int,
    n_evaders: int,
    physics_timestep: float = DEFAULT_PHYSICS_TIMESTEP,
    arena_radius: float = ARENA_MODEL_RADIUS,
    visual: bool = True,
) -> Scene:
    """Compose the arena and ``n_pursuers`` + ``n_evaders`` quadrotors and compile the model.

    ``physics_timestep`` in s (0 < dt <= 0.01; default 0.002, 500 Hz); ``arena_radius`` in m
    rescales the border ring, floor and top camera. Pursuers are blue, evaders red; all quads
    start at the world origin (use ``Scene.place``). ``visual`` False compiles the model
    without the geoms that never collide (``contype`` and ``conaffinity`` 0: the quads' hulls,
    arms and props, massless, and the arena's markings): the same physics bit for bit (the
    bodies carry their own inertia; tested), in about three quarters of the time per step, for
    evaluations that render nothing.
    """
    _check_count("n_pursuers", n_pursuers, 1)
    _check_count("n_evaders", n_evaders, 1)
    dt = _as_float(physics_timestep)
    if not (math.isfinite(dt) and 0.0 < dt <= MAX_PHYSICS_TIMESTEP):
        raise ValueError(
            f"physics_timestep={physics_timestep!r} s must be a number in (0, {MAX_PHYSICS_TIMESTEP}]"
        )
    radius = _as_float(arena_radius)
    if not (math.isfinite(radius) and radius > 0.0):
        raise ValueError(f"arena_radius={arena_radius!r} m must be a positive finite number")

    root = mjcf.from_path(str(model_path("arena.xml")))
    root.model = f"mamtp_{n_pursuers}v{n_evaders}"
    if radius != ARENA_MODEL_RADIUS:
        _scale_arena(root, radius)
    roles = [("pursuer", i) for i in range(n_pursuers)] + [("evader", j) for j in range(n_evaders)]
    for role, i in roles:
        quad = mjcf.from_path(str(model_path("quadrotor.xml")))
        quad.model = f"{role}_{i}"
        quad.find("joint", "root").remove()
        rgb = PURSUER_RGB if role == "pursuer" else EVADER_RGB
        for geom_name, alpha in COLOUR_GEOMS.items():
            geom = quad.find("geom", geom_name)
            geom.material = None
            geom.rgba = (*rgb, alpha)
        frame = root.attach(quad)
        frame.add("freejoint", name="root")
    root.option.timestep = dt  # after attaching: attach() merges options, keeping the smallest
    if visual:
        model = mujoco.MjModel.from_xml_string(root.to_xml_string(), assets=root.get_assets())
    else:
        model = _without_visual_geoms(root)
    quads = tuple(_index_quad(model, role, i) for role, i in roles)
    return Scene(model, root, n_pursuers, n_evaders, quads, radius, bool(visual))


def _without_visual_geoms(root: mjcf.RootElement) -> mujoco.MjModel:
    """The model of ``root`` compiled without its geoms that never collide."""
    spec = mujoco.MjSpec.from_string(root.to_xml_string(), assets=root.get_assets())
    for geom in list(spec.geoms):
        if geom.contype == 0 and geom.conaffinity == 0:
            spec.delete(geom)
    return spec.compile()


def _id(model: mujoco.MjModel, obj: mujoco.mjtObj, name: str) -> int:
    idx = mujoco.mj_name2id(model, obj, name)
    if idx < 0:
        raise ValueError(f"{name!r} not found in the compiled scene; the quadrotor model changed?")
    return int(idx)


def scene_for_task(task: TaskConfig, physics_timestep: float = DEFAULT_PHYSICS_TIMESTEP) -> Scene:
    """``build_scene`` with the team sizes and arena radius of ``task``."""
    return build_scene(task.n_pursuers, task.n_evaders, physics_timestep, task.arena_radius)


def _index_quad(model: mujoco.MjModel, role: str, i: int) -> QuadIndex:
    name = f"{role}_{i}"
    body, joint = mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_JOINT
    act, site = mujoco.mjtObj.mjOBJ_ACTUATOR, mujoco.mjtObj.mjOBJ_SITE
    sensor, geom = mujoco.mjtObj.mjOBJ_SENSOR, mujoco.mjtObj.mjOBJ_GEOM
    joint_id = _id(model, joint, f"{name}/root/")
    actuators = tuple(_id(model, act, f"{name}/thrust{k}") for k in range(4))
    gyro = _id(model, sensor, f"{name}/imu_gyro")
    accel = _id(model, sensor, f"{name}/imu_accel")
    return QuadIndex(
        name=name,
        role=role,
        role_index=i,
        body_id=_id(model, body, f"{name}/quad"),
        frame_body_id=_id(model, body, f"{name}/"),
        joint_id=joint_id,
        qpos_adr=int(model.jnt_qposadr[joint_id]),
        qvel_adr=int(model.jnt_dofadr[joint_id]),
        actuator_ids=actuators,  # type: ignore[arg-type]
        act_adr=tuple(int(model.actuator_actadr[a]) for a in actuators),  # type: ignore[arg-type]
        site_ids=tuple(_id(model, site, f"{name}/rotor{k}") for k in range(4)),  # type: ignore[arg-type]
        imu_site_id=_id(model, site, f"{name}/imu"),
        gyro_adr=int(model.sensor_adr[gyro]),
        accel_adr=int(model.sensor_adr[accel]),
        collision_geom_id=_id(model, geom, f"{name}/collision"),
        colour_geom_ids=tuple(_id(model, geom, f"{name}/{g}") for g in COLOUR_GEOMS
                              if mujoco.mj_name2id(model, geom, f"{name}/{g}") >= 0),
    )
