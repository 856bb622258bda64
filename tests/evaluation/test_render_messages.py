"""What ``mamtp render`` tells the user: a failed GL start quoted whole on one line, and a
progress bar that ends at what ran."""

from __future__ import annotations

import io
import warnings

import pytest
from tqdm import tqdm

from mamtp_mj.evaluation import render

LONG = ("an OpenGL platform library has not been loaded into this process, this most likely "
        "means that a valid OpenGL context has not been created before mjr_makeContext")


def test_the_cause_is_quoted_whole_on_one_line():
    cause = render.gl_failure_cause(RuntimeError(LONG + "\nsecond line"), [])
    assert cause == LONG + " second line"
    assert render.gl_failure_cause(RuntimeError(""), []) == "RuntimeError"


def test_the_first_warning_joins_the_cause():
    cause = render.gl_failure_cause(OSError("no context"), ["", "(65550) X11: no DISPLAY\n", "later"])
    assert cause == "no context; first warning: (65550) X11: no DISPLAY"


def test_check_gl_names_the_backend_and_the_whole_cause(monkeypatch):
    mujoco = pytest.importorskip("mujoco")

    class Failing:
        def __init__(self, *args, **kwargs):
            warnings.warn("X11: The DISPLAY environment variable is missing", UserWarning, stacklevel=2)
            raise mujoco.FatalError(LONG)

    monkeypatch.setenv("MUJOCO_GL", "glfw")
    monkeypatch.setattr(mujoco, "Renderer", Failing)
    with pytest.raises(RuntimeError) as info:
        render.check_gl()
    text = str(info.value)
    assert "\n" not in text and text.startswith("offscreen rendering failed with MUJOCO_GL=glfw")
    assert f"({LONG}; first warning: X11: The DISPLAY environment variable is missing)" in text
    assert "the other backends are egl, osmesa" in text


def test_a_bar_of_an_episode_that_ended_early_ends_at_what_ran():
    stream = io.StringIO()
    bar = tqdm(total=500, file=stream, ascii=True)
    bar.update(100)
    render.finish_bar(bar)
    assert (bar.n, bar.total) == (100, 100)
    bar.close()
    assert "100/100" in stream.getvalue().split("\r")[-1]
