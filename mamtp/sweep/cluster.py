"""Reaching Ray: a local Ray for this sweep alone, or a running cluster at an address, refused
in one line (before anything is written) when it does not answer or does not let us in.

A local Ray is started with ``address="local"``: Ray then reads neither ``RAY_ADDRESS`` nor the
``ray_current_cluster`` file an earlier ``ray start`` left in its temp folder, so a local sweep
never joins a stray cluster. A cluster's GCS port is probed with a plain TCP connect first
(``PROBE_S``): Ray itself retries an unreachable address for minutes.
"""

from __future__ import annotations

import contextlib
import logging
import os
import socket
import sys
import tempfile
from collections.abc import Iterator

from mamtp.sweep.spec import SweepError

PROBE_S = 3.0  # s: how long a cluster's address may take to accept a TCP connection
WORKER_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "MUJOCO_GL": "egl",
              "PYOPENGL_PLATFORM": "egl"}
TOKEN_HELP = "the cluster needs its token (~/.ray/auth_token or RAY_AUTH_TOKEN_PATH)"


def host_port(address: str) -> tuple[str, int]:
    """``HOST:PORT`` (or ``ray://HOST:PORT``) -> (host, port); SweepError for anything else."""
    rest = address.split("://", 1)[1] if "://" in address else address
    host, sep, port = rest.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise SweepError(f"cannot reach Ray at {address}: not HOST:PORT")
    return host.strip("[]"), int(port)


def probe(address: str, timeout_s: float = PROBE_S) -> None:
    """Raise SweepError ("cannot reach Ray at ADDR: ...") unless ``address`` accepts a TCP
    connection within ``timeout_s`` seconds."""
    host, port = host_port(address)
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            pass
    except OSError as exc:
        reason = f"no answer within {timeout_s:g} s" if isinstance(exc, TimeoutError) \
            else (exc.strerror or str(exc) or type(exc).__name__)
        raise SweepError(f"cannot reach Ray at {address}: {reason}") from None


def join(address: str) -> None:
    """``ray.init`` on the cluster at ``address``; its refusals as one-line SweepErrors."""
    import ray
    from ray.exceptions import AuthenticationError

    if address != "auto":
        probe(address)
    try:
        with _held_stderr():  # Ray's own log lines of a refused join: not shown
            ray.init(address=address, runtime_env={"env_vars": WORKER_ENV},
                     logging_level=logging.WARNING, log_to_driver=False)
    except AuthenticationError as exc:
        raise SweepError(f"cannot join Ray at {address}: {TOKEN_HELP}: {_line(exc)}") from None
    except (ConnectionError, RuntimeError, ValueError, TimeoutError) as exc:
        raise SweepError(f"cannot join Ray at {address}: {_line(exc)}") from None


@contextlib.contextmanager
def _held_stderr() -> Iterator[None]:
    """Hold back what is written to file descriptor 2 (Ray's C++ core logs there) while the
    body runs; write it out after a body that succeeded, drop it after one that raised."""
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as held:
        os.dup2(held.fileno(), 2)
        try:
            yield
        except BaseException:
            os.dup2(saved, 2)
            raise
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
        held.seek(0)
        text = held.read().decode(errors="replace")
    if text:
        sys.stderr.write(text)


def _line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return (text or type(exc).__name__)[:300]


def start_ray(workers: int, address: str | None) -> bool:
    """Connect to the cluster at ``address`` (or ``RAY_ADDRESS``), or start a local Ray with
    ``workers`` CPUs bound to 127.0.0.1 without its dashboard. True when this call started it."""
    import ray

    if ray.is_initialized():  # the caller started (or joined) Ray already
        return False
    address = address or os.environ.get("RAY_ADDRESS") or None
    if address and address != "local":
        join(address)
        return False
    ray.init(address="local", num_cpus=workers, include_dashboard=False,
             _node_ip_address="127.0.0.1", runtime_env={"env_vars": WORKER_ENV},
             logging_level=logging.WARNING, log_to_driver=False)
    return True
