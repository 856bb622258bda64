"""Shared test setup: offscreen rendering through EGL, the markers, the quadrotor fixtures.

Markers (``pyproject.toml``): ``slow`` for tests of half a second or more (the inner loop is
``python -m pytest -m "not slow"``), ``mujoco`` for tests that step MuJoCo; every test under
``tests/sim3d/``, ``tests/models/`` and ``tests/controllers/`` gets ``mujoco`` here.
"""

from __future__ import annotations

import os
import signal
from importlib import resources
from pathlib import Path

import pytest

if not os.environ.get("MUJOCO_GL"):  # unset or empty
    os.environ["MUJOCO_GL"] = "egl"
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
# Ray starts its workers at nice 15: beside the other test processes (nice 0, every core busy)
# they got a thirtieth of a core, and one sweep test took 208 s instead of 28 (two busy loops
# beside it). The tests' Ray heads and workers inherit this and run at the tests' priority.
os.environ.setdefault("RAY_worker_niceness", "0")

# A suite started in the background by a non-interactive shell inherits SIGINT ignored, and
# the trainer leaves an ignored signal ignored (as nohup wants): the tests of Ctrl-C would then
# see nothing. They test the interactive case, so SIGINT gets Python's default handler here.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

MUJOCO_FOLDERS = ("sim3d", "models", "controllers")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    here = Path(__file__).parent
    for item in items:
        folder = Path(item.path).relative_to(here).parts[0]
        if folder in MUJOCO_FOLDERS:
            item.add_marker(pytest.mark.mujoco)


@pytest.fixture(scope="session")
def quad_xml() -> str:
    """Path of the shipped quadrotor MJCF (``models/quadrotor.xml``, installed as mamtp.models)."""
    return str(resources.files("mamtp.models") / "quadrotor.xml")


@pytest.fixture(scope="session")
def quad_model(quad_xml: str):
    """The compiled quadrotor model on its own (one quad, no arena)."""
    import mujoco

    return mujoco.MjModel.from_xml_path(quad_xml)


@pytest.fixture(scope="session")
def quad_params(quad_model):
    """The controller's physical parameters read from :func:`quad_model`."""
    from mamtp.controllers.quad_model import QuadParams

    return QuadParams.from_mjmodel(quad_model)


@pytest.hookimpl(optionalhook=True)
@pytest.fixture
def fly_three_arenas():
    """``fly(acts, record, reset_at=None)``: three 3v3 arenas (seeds 3, 4, 5) stepped with the
    pursuers' commands ``acts`` [steps, 3, 3], arena 1 restarted (seed 9) before step
    ``reset_at``; the arrays ``record(env)`` gives after every step, one list."""
    import numpy as np

    from mamtp_mj.sim3d.pursuit3d import Pursuit3D
    from mamtp_mj.task import TaskConfig

    def fly(acts, record, reset_at=None):
        env = Pursuit3D(TaskConfig(max_steps=12), seed=[3, 4, 5], num_envs=3)
        env.reset()
        out = []
        for i, a in enumerate(acts):
            if i == reset_at:
                env.reset_envs(np.array([1]), [9])
            env.step(a)
            out += record(env)
        return out

    return fly


def pytest_xdist_auto_num_workers(config: pytest.Config) -> int:
    """``-n auto`` (``pyproject.toml``): one process more than the cores, at most 5. Most of
    the suite's time is Ray sweeps whose drivers wait on their workers, so a process more than
    the cores keeps them busy."""
    return min((os.cpu_count() or 1) + 1, 5)  # the cores as the product counts them
