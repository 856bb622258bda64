"""The multi-machine recipe of docs/sweeps.md under the pinned Ray's token authentication: a
head started with ``ray start --head`` under one home (its token generated there), a worker
node under another home standing in for a second machine: without the token it cannot join
and ``mamtp sweep`` says so in one line (exit 2, nothing written); with the token
(``RAY_AUTH_TOKEN_PATH``) both join and the sweep runs.

Everything runs in a loopback-only network namespace with its own Ray temp folder; the test
kills every process of that namespace at the end (never a machine-wide ``ray stop``). The
token is never printed."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tempfile
import time

import pytest
from loopback import in_loopback_netns, needs_netns
from test_sweep import ONE_CELL_2D_SWEEP, _netns_of, _rows, kill_namespace, write_sweep

RECIPE = r"""
import json, os, socket, subprocess, sys
from pathlib import Path

root, sweep_file, ray_tmp = Path(sys.argv[1]), sys.argv[2], sys.argv[3]
home_a, home_b = root / "homeA", root / "homeB"
home_a.mkdir(); home_b.mkdir()
token = home_a / ".ray" / "auth_token"
RAY = [sys.executable, "-m", "ray.scripts.scripts"]
MAMTP = [sys.executable, "-m", "mamtp.cli", "sweep", sweep_file, "--seeds", "0"]
base = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
base.update(RAY_TMPDIR=ray_tmp, TMPDIR=ray_tmp)

def env(home, with_token=False):
    e = dict(base, HOME=str(home))
    if with_token:
        e["RAY_AUTH_TOKEN_PATH"] = str(token)
    return e

def run(name, cmd, e, timeout=180, keep_out=True):
    try:
        p = subprocess.run(cmd, env=e, capture_output=True, text=True, timeout=timeout)
        res[name] = {"rc": p.returncode, "err": p.stderr[-3000:],
                     "out": p.stdout[-3000:] if keep_out else ""}
    except subprocess.TimeoutExpired:
        res[name] = {"rc": "timeout", "err": "", "out": ""}

with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
address = f"127.0.0.1:{port}"
res = {"address": address}
run("token", RAY + ["get-auth-token", "--generate"], env(home_a), keep_out=False)  # a secret
run("head", RAY + ["start", "--head", f"--port={port}", "--node-ip-address=127.0.0.1",
                   "--include-dashboard=false", "--disable-usage-stats", "--num-cpus=1",
                   f"--temp-dir={ray_tmp}/head"], env(home_a))
worker = RAY + ["start", f"--address={address}", "--node-ip-address=127.0.0.1", "--num-cpus=1",
                "--disable-usage-stats"]
run("worker_without_token", worker, env(home_b))
run("sweep_without_token", MAMTP + ["--out", str(root / "refused" / "out"), "--address", address],
    env(home_b), timeout=120)
run("worker_with_token", worker, env(home_b, with_token=True))
NODES = ("import sys, ray; ray.init(address=sys.argv[1], log_to_driver=False); "
         "print(sum(n['Alive'] for n in ray.nodes()))")
run("nodes", [sys.executable, "-c", NODES, address], env(home_b, with_token=True))
run("sweep_with_token", MAMTP + ["--out", str(root / "out"), "--address", address],
    env(home_b, with_token=True), timeout=400)
print(json.dumps(res))
"""


@needs_netns
@pytest.mark.slow
def test_a_second_machine_needs_the_token_and_works_with_it(tmp_path):
    text = ONE_CELL_2D_SWEEP
    script = tmp_path / "recipe.py"
    script.write_text(RECIPE)
    ray_tmp = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # short: Ray's socket paths
    cmd = [sys.executable, str(script), str(tmp_path), str(write_sweep(tmp_path, text)), ray_tmp]
    proc = subprocess.Popen(in_loopback_netns(cmd), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    ns = None
    try:
        deadline = time.monotonic() + 30
        while ns is None and proc.poll() is None and time.monotonic() < deadline:
            ns = _netns_of(proc.pid)
            time.sleep(0.05)
        out, err = proc.communicate(timeout=900)
    finally:
        ns = ns or _netns_of(proc.pid)
        if proc.poll() is None:
            proc.kill()
        if ns is not None:
            kill_namespace(ns)  # the head, the worker node, their daemons
        shutil.rmtree(ray_tmp, ignore_errors=True)
    assert proc.returncode == 0, err[-1500:]
    res = json.loads(out.splitlines()[-1])
    token = (tmp_path / "homeA" / ".ray" / "auth_token")
    assert res["token"]["rc"] == 0 and token.is_file()
    assert res["head"]["rc"] == 0, res["head"]["err"][-800:]
    assert res["worker_without_token"]["rc"] not in (0, "timeout"), res["worker_without_token"]
    refused = res["sweep_without_token"]
    lines = refused["err"].strip().splitlines()
    assert refused["rc"] == 2 and len(lines) == 1, refused
    assert lines[0].startswith(f"mamtp sweep: error: cannot join Ray at {res['address']}: the "
                               "cluster needs its token (~/.ray/auth_token or RAY_AUTH_TOKEN_PATH)")
    assert not (tmp_path / "refused").exists()
    assert res["worker_with_token"]["rc"] == 0, res["worker_with_token"]["err"][-800:]
    assert res["nodes"]["out"].split()[-1] == "2", res["nodes"]
    ran = res["sweep_with_token"]
    assert ran["rc"] == 0, ran["err"][-1500:]
    banner = [line for line in ran["err"].splitlines() if line.startswith("sweep tiny:")]
    assert banner and "1 to run, estimated " in banner[0] and "on the cluster" in banner[0]
    rows = _rows(tmp_path / "out")
    assert len(rows) == 1 and all(r["status"] == "done" for r in rows.values())
    secret = token.read_text().strip()
    assert secret and all(secret not in v["out"] + v["err"] for v in res.values()
                          if isinstance(v, dict))
