"""Random-command parity: one pursuer flown on the same random commands in 2D and in MuJoCo.

A physics check of the whole command chain (heading, border, controller, sensors, estimator):
how far the MuJoCo path drifts from the 2D path it is asked to follow.
"""

from __future__ import annotations

import numpy as np

from mamtp_mj.sim2d.pursuit2d import Pursuit2D
from mamtp_mj.sim3d.pursuit3d import Pursuit3D
from mamtp_mj.task import TaskConfig


def random_command_parity(seed: int = 0, seconds: float = 60.0, sensors: str = "rtk",
                          apf: bool = False, base: TaskConfig | None = None) -> dict[str, float]:
    """Fly one pursuer on random heading-rate commands (uniform in [-1, 1], a new one every
    policy step) in 2D and in MuJoCo from the same start; the 3D path's distance to the 2D path
    (RMS and max, m), the largest 3D distance from the arena centre (m), and the fraction of
    2D steps spent sliding along the border. The evader (one, on the circle path at a tenth of
    the speed, with a 1 cm capture radius) only gives the APF a target. ``base``: the task whose
    other fields (speed, turn rate, dt) are flown (default: the default task)."""
    base = TaskConfig() if base is None else base
    task = base.replace(n_pursuers=1, n_evaders=1, capture_radius=0.01, evader_path="circle",
                        relative_speed=0.1, max_steps=max(1, round(seconds / base.dt)), apf=apf)
    steps = task.max_steps
    actions = np.random.default_rng(seed).uniform(-1, 1, size=(steps, 1, 1))
    two = Pursuit2D(task, num_envs=1, seed=[seed], auto_reset=False)
    three = Pursuit3D(task, seed=[seed], sensors=sensors)
    two.reset()
    three.reset()
    err, radius, on_border = [], [], []
    limit = task.arena_radius - task.body_radius
    for a in actions:
        if not (two.active[0] and three.active[0]):
            break
        two.step(a)
        three.step(a)
        err.append(float(np.linalg.norm(two.p_pos - three.p_pos)))
        radius.append(float(np.linalg.norm(three.true_state()[0, :2])))
        on_border.append(bool(np.isclose(np.linalg.norm(two.p_pos), limit)))
    e = np.array(err)
    return {"steps": len(err), "parity_rms_m": float(np.sqrt(np.mean(e**2))),
            "parity_max_m": float(e.max()), "max_radius_m": max(radius),
            "border_fraction": float(np.mean(on_border))}
