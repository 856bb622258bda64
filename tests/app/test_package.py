"""The installed distribution: one import package ``mamtp`` (with ``mamtp_mj``, the task and its
simulators), and no generic top-level name such as ``training`` or ``controllers``."""

from __future__ import annotations

import subprocess
import sys

import pytest

PROBE = """
import importlib, importlib.resources as r
for name in ("mamtp.training.run", "mamtp.controllers.tracking", "mamtp_mj.task", "mamtp.cli"):
    importlib.import_module(name)
assert (r.files("mamtp.models") / "quadrotor.xml").is_file()
assert (r.files("mamtp.configs") / "default.toml").is_file()
assert (r.files("mamtp.training") / "shipped" / "policy.pt").is_file()
for generic in ("training", "controllers", "models", "configs", "mamtp_models", "mamtp_configs"):
    try:
        importlib.import_module(generic)
    except ModuleNotFoundError:
        continue
    raise SystemExit(f"{generic} is importable")
print("ok")
"""


@pytest.mark.slow
def test_the_install_has_one_package_namespace(tmp_path):
    """Run outside the repository (so that its folders are not on sys.path by the working
    directory): the mapped packages and their data import, the generic names do not."""
    out = subprocess.run([sys.executable, "-c", PROBE], cwd=tmp_path, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-2000:]
