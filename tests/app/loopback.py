"""Every Ray a test starts lives in a network namespace of its own whose only interface is the
loopback, so nothing it serves can be reached from outside this machine (Ray resolves
127.0.0.1 to the machine's address and its servers listen on every interface)."""

from __future__ import annotations

import shutil
import subprocess

import pytest


def _netns_available() -> bool:
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return False
    return subprocess.run(["unshare", "-n", "true"], capture_output=True).returncode == 0


needs_netns = pytest.mark.skipif(not _netns_available(),
                                 reason="needs unshare -n (a private network namespace)")


def in_loopback_netns(cmd: list[str]) -> list[str]:
    """``cmd`` run in a new network namespace whose only interface is the loopback."""
    return ["unshare", "-n", "sh", "-c", 'ip link set lo up && exec "$@"', "sh", *cmd]
