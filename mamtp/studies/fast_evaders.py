"""Evaders faster than the pursuers (docs/fast_evaders.md): success rate and mean steps of the
successes against the relative speed, 1.0 to 1.5 in steps of 0.05, one series per policy.

    python -m mamtp.studies.fast_evaders [--episodes 500] [--seed 0] [--out results/fast_evaders]
        [--policies fast,shipped,pn,pursuit,encircle,encircle-focus] [--checkpoint NAME=PATH ...]
        [--set FIELD=VALUE ...]

Every series flies the same episodes (evaluation seed ``--seed``; the encircle gains were tuned
on seeds 100 to 102, never on an evaluation seed) on the 2D model. The scripted policies fly
the default 3v3 repulsive POLICY3 task (``encircle-focus``: with the ``focus`` allocation, beyond
the paper), the shipped policies (``fast``: the fast-evader policy, beyond the paper) and
every ``--checkpoint`` their own task; ``--set`` changes
every task, and the study sets ``relative_speed``. Writes ``curve.png`` (success panel, steps
panel), ``curve.md`` (the table) and ``curve.json`` (every number) under ``--out``, atomically.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mamtp_mj.evaluation.episodes import nan_to_none, run_episodes_2d, summarize
from mamtp_mj.files import check_output_dir, save_figure, write_text_atomic
from mamtp_mj.task import TaskConfig

SPEEDS = tuple(round(1.0 + 0.05 * k, 2) for k in range(11))  # evader speed / pursuer speed
DEFAULT_POLICIES = ("fast", "shipped", "pn", "pursuit", "encircle", "encircle-focus")
BEYOND_PAPER = ("fast", "encircle", "encircle-focus")  # drawn dashed: not the paper's series
KEPT = ("success_rate", "mean_steps_success", "collision_rate", "timeout_rate")


@dataclass(frozen=True)
class Series:
    """One curve: a name, the resolve_policy arguments, and the task overrides it adds."""

    name: str
    policy: str | None  # a scripted policy name, or None for a checkpoint
    checkpoint: str | None  # None with policy None: the shipped policy
    extra: tuple[str, ...] = ()

    def resolve(self, overrides: Sequence[str], speed: float) -> tuple[Callable, TaskConfig, str]:
        """The policy, its task at relative speed ``speed`` and its description."""
        from mamtp.cli import resolve_policy

        sets = [*overrides, *self.extra, f"relative_speed={speed}"]
        return resolve_policy(self.policy, self.checkpoint, None, sets)


def named_series(name: str) -> Series:
    """The series of a ``--policies`` name (ValueError for an unknown one)."""
    if name == "shipped":
        return Series("shipped", None, None)
    if name == "fast":  # the shipped fast-evader policy, on its own task (focus)
        return Series("fast", None, "fast")
    if name in ("pn", "pursuit", "encircle"):
        return Series(name, name, None)
    if name == "encircle-focus":
        return Series(name, "encircle", None, ("allocation=focus",))
    raise ValueError(f"unknown policy {name!r}; expected some of {', '.join(DEFAULT_POLICIES)}")


def checkpoint_series(spec: str) -> Series:
    """The series of ``--checkpoint NAME=PATH`` (ValueError when malformed or missing)."""
    name, sep, path = spec.partition("=")
    if not sep or not name or not path:
        raise ValueError(f"--checkpoint {spec!r} is not NAME=PATH (e.g. fast=runs/fast/policy.pt)")
    if not Path(path).exists():
        raise ValueError(f"--checkpoint {name}={path}: {path!r} does not exist")
    return Series(name, None, path)


def measure(series: Sequence[Series], episodes: int, seed: int, overrides: Sequence[str],
            speeds: Sequence[float] = SPEEDS) -> list[dict[str, Any]]:
    """Every series at every speed on the same episodes, with a progress bar over episodes."""
    from tqdm import tqdm

    out = []
    total = len(series) * len(speeds) * episodes
    with tqdm(total=total, desc="fast evaders", unit="ep", mininterval=0.5) as bar:
        for s in series:
            points, what, task = [], "", None
            for speed in speeds:
                bar.set_postfix_str(f"{s.name} {speed:.2f}")
                policy, task, what = s.resolve(overrides, speed)
                records = run_episodes_2d(task, policy, episodes, seed, num_envs=min(episodes, 500),
                                          progress=bar.update)
                result = summarize(records)
                points.append({"relative_speed": speed, **{k: result[k] for k in KEPT}})
            fields = task.to_dict() if task is not None else {}
            fields.pop("relative_speed", None)
            out.append({"name": s.name, "policy": what, "task": fields, "points": points})
    return out


def table(result: dict[str, Any]) -> str:
    """The Markdown table: one row per speed, ``success / mean steps`` per series."""
    names = [s["name"] for s in result["series"]]
    lines = [f"# Faster evaders: success rate / mean steps of successes, {result['episodes']} "
             f"episodes per cell, 2D, evaluation seed {result['seed']}", "",
             f"Command: `{result['command']}` (tasks in `curve.json`).", "",
             "| relative speed | " + " | ".join(names) + " |",
             "|---|" + "---|" * len(names)]
    for k, speed in enumerate(result["speeds"]):
        cells = [_cell(s["points"][k]) for s in result["series"]]
        lines.append(f"| {speed:.2f} | " + " | ".join(cells) + " |")
    lines += ["", "Series: " + "; ".join(f"`{s['name']}` = {s['policy']}, "
                                         f"{s['task'].get('n_pursuers')}v{s['task'].get('n_evaders')} "
                                         f"{s['task'].get('allocation')}" for s in result["series"])]
    return "\n".join(lines) + "\n"


def _cell(point: dict[str, Any]) -> str:
    steps = point["mean_steps_success"]
    return f"{point['success_rate']:.3f} / {'-' if steps is None else f'{steps:.1f}'}"


def plot(result: dict[str, Any], path: str | Path) -> Path:
    """PNG: success rate (left) and mean steps of successes (right) against relative speed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    for s in result["series"]:
        speeds = [p["relative_speed"] for p in s["points"]]
        steps = [np.nan if p["mean_steps_success"] is None else p["mean_steps_success"]
                 for p in s["points"]]
        style = "--" if s["name"] in BEYOND_PAPER else "-"
        label = s["name"] + (" (beyond the paper)" if s["name"] in BEYOND_PAPER else "")
        ax1.plot(speeds, [p["success_rate"] for p in s["points"]], style, marker="o", ms=3,
                 label=label)
        ax2.plot(speeds, steps, style, marker="o", ms=3, label=label)
    ax1.set_ylim(-0.02, 1.02)
    ax1.set_ylabel("success rate (-)")
    dt = result["series"][0]["task"].get("dt", 0.1) if result["series"] else 0.1
    ax2.set_ylabel(f"mean steps of successes (policy steps of {dt:g} s)")
    for ax in (ax1, ax2):
        ax.set_xlabel("relative speed: evader speed / pursuer speed (-)")
        ax.grid(alpha=0.3)
    ax1.legend(fontsize=8)
    fig.suptitle(f"Faster evaders, 2D, {result['episodes']} episodes per point, "
                 f"evaluation seed {result['seed']}")
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)


def write(result: dict[str, Any], out: Path) -> list[Path]:
    """``curve.json``, ``curve.md`` and ``curve.png`` under ``out``, each atomically."""
    paths = [write_text_atomic(out / "curve.json", json.dumps(nan_to_none(result), indent=2) + "\n"),
             write_text_atomic(out / "curve.md", table(result)), plot(result, out / "curve.png")]
    return paths


def parse_args(argv: Sequence[str] | None) -> tuple[argparse.Namespace, list[Series]]:
    """The arguments and the series they name (bad input: one line, exit code 2)."""
    p = argparse.ArgumentParser(prog="python -m mamtp.studies.fast_evaders",
                                description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=500, help="episodes per point")
    p.add_argument("--seed", type=int, default=0, help="evaluation seed")
    p.add_argument("--out", default="results/fast_evaders", help="output folder")
    p.add_argument("--policies", default=",".join(DEFAULT_POLICIES),
                   help="comma-separated series names (empty: none)")
    p.add_argument("--checkpoint", action="append", default=[], metavar="NAME=PATH",
                   help="a learned policy to add (repeatable)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE",
                   help="a task field for every series (repeatable)")
    args = p.parse_args(argv)
    if args.episodes < 1 or args.seed < 0:
        p.error(f"--episodes {args.episodes} / --seed {args.seed}: need episodes >= 1, seed >= 0")
    try:
        series = [named_series(n) for n in args.policies.split(",") if n.strip()]
        series += [checkpoint_series(spec) for spec in args.checkpoint]
    except ValueError as exc:
        p.error(str(exc))
    if not series:
        p.error("no series: give --policies or --checkpoint")
    if any(o.partition("=")[0].strip() == "relative_speed" for o in args.overrides):
        p.error("--set relative_speed is not allowed: the study sets it (1.0 to 1.5)")
    try:  # every task and checkpoint is checked before any episode runs
        for s in series:
            s.resolve(args.overrides, SPEEDS[0])
    except (ValueError, OSError) as exc:  # TaskError and CheckpointError are ValueErrors
        p.error(str(exc).splitlines()[0])
    return args, series


def main(argv: Sequence[str] | None = None) -> int:
    args, series = parse_args(argv)
    out = check_output_dir(args.out, "--out")
    argv_list = list(sys.argv[1:] if argv is None else argv)
    result = {
        "command": shlex.join(["python", "-m", "mamtp.studies.fast_evaders", *argv_list]),
        "episodes": args.episodes, "seed": args.seed, "sim": "2d", "speeds": list(SPEEDS),
        "series": measure(series, args.episodes, args.seed, args.overrides),
    }
    for path in write(result, out):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
