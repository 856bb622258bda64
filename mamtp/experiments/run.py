"""``mamtp experiment fig7|...|fig12|all``: run the figures' sweeps (resumable) and draw them.

Output folder ``DIR`` (default ``runs/experiments/<profile>``): ``DIR/sweeps/<sweep name>/``
is each figure's sweep folder (``fig10`` and ``fig11`` share ``fig10_11``), with
``experiment.json`` (profile, seeds, commit) beside the sweep's own files; ``DIR/figN.json``,
``figN.md`` and ``figN.png`` are the figures. Everything is validated (every sweep built, every
folder checked against the sweep it holds) before anything trains; one Ray serves every sweep.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mamtp.cli_args import add_ray_arguments, positive_int
from mamtp.experiments.spec import FIGURES, PROFILES, Figure, Geometry, Profile, geometry
from mamtp.sweep.cost import baseline_cost_s, duration, estimate_text, unit_cost_s  # noqa: F401
from mamtp.sweep.spec import Sweep, parse_seeds
from mamtp.training.learners import missing_for
from mamtp_mj.files import check_output_dir, write_text_atomic
from mamtp_mj.sim3d.safety import DEFAULT as DEFAULT_SAFETY
from mamtp_mj.sim3d.safety import FILTERS as SAFETY_FILTERS

ALL = "all"
META_FILE = "experiment.json"
ROOT = Path(__file__).resolve().parents[2]


class ExperimentError(ValueError):
    """Bad input or missing results (one line, exit code 2)."""


def add_parser(sub: Any) -> None:
    """Register ``mamtp experiment`` on the command line's subparsers."""
    p = sub.add_parser("experiment", help="the paper's Figures 7 to 12 in 2D and MuJoCo (sweeps)",
                       description="Run the sweep of each figure (configs/experiments/fig<N>.toml, "
                                   "resumable) under a profile, then draw figN.png, figN.md and "
                                   "figN.json.")
    p.add_argument("figure", choices=[*FIGURES, ALL], help="which figure, or all of the profile's")
    p.add_argument("--profile", choices=list(PROFILES), default="quick",
                   help="smoke: every pipeline, tiny; quick: all six figures in <= 6 h on 2 "
                        "cores; paper: the paper's training budget (for a Ray cluster)")
    p.add_argument("--seeds", metavar="0,1,2", default=None,
                   help="training seeds (none: the profile's; smoke 0, else 0,1,2)")
    add_ray_arguments(p, "a local Ray, without its dashboard")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="output folder (none: runs/experiments/<profile>); a rerun resumes it")
    p.add_argument("--plot-only", action="store_true",
                   help="draw the figures from the results in DIR, training nothing")
    p.add_argument("--geometry", metavar="NAME", default=None,
                   help="a task preset (configs/NAME.toml) over every cell, e.g. paper_literal "
                        "(none: the project's reading); default --out "
                        "runs/experiments/<profile>-<NAME>")
    p.add_argument("--reevaluate", action="store_true",
                   help="evaluate the trained policies in DIR again (no training; resumable): "
                        "rows in DIR/sweeps/<sweep>/reevaluations/<settings>/, figures in "
                        "DIR/reevaluations/<settings>/")
    p.add_argument("--episodes-3d", type=positive_int, default=None, metavar="N",
                   help="with --reevaluate: MuJoCo episodes per policy (none: the sweep's)")
    p.add_argument("--episodes-2d", type=positive_int, default=None, metavar="N",
                   help="with --reevaluate: re-evaluate in 2D too, N episodes per policy")
    p.add_argument("--safety", choices=list(SAFETY_FILTERS), default=None,
                   help=f"with --reevaluate: the MuJoCo safety filter (default {DEFAULT_SAFETY}; "
                        "docs/safety.md)")
    p.set_defaults(func=command)


def command(args: argparse.Namespace) -> int:
    """The ``mamtp experiment`` command; its exit code (1 when a unit failed)."""
    profile = PROFILES[args.profile]
    names = list(profile.covers or FIGURES) if args.figure == ALL else [args.figure]
    seeds = None if args.seeds is None else parse_seeds(args.seeds)
    geo = None if args.geometry is None else geometry(args.geometry)
    out = args.out or default_out(profile, geo)
    if not args.reevaluate and (args.episodes_3d or args.episodes_2d or args.safety):
        raise ExperimentError("--episodes-3d, --episodes-2d and --safety go with --reevaluate")
    if args.reevaluate:
        if args.plot_only:
            raise ExperimentError("--reevaluate and --plot-only exclude each other")
        return run_reevaluation([FIGURES[n] for n in names], profile, out, seeds,
                                args.episodes_3d, args.episodes_2d, args.workers, geometry=geo,
                                safety=args.safety)
    return run_experiment([FIGURES[n] for n in names], profile, out, seeds=seeds,
                          workers=args.workers, address=args.address, plot_only=args.plot_only,
                          geometry=geo)


def default_out(profile: Profile, geo: Geometry | None) -> str:
    """``runs/experiments/<profile>`` (with a geometry: ``<profile>-<geometry name>``)."""
    return str(Path("runs") / "experiments" / (
        profile.name if geo is None else f"{profile.name}-{geo.name}"))


def folder_of(out: Path, sweep: Sweep) -> Path:
    return out / "sweeps" / sweep.settings.name


def plan(figures: Sequence[Figure], profile: Profile, seeds: Sequence[int] | None,
         geometry: Geometry | None = None) -> tuple[dict[str, Sweep], dict[str, str]]:
    """The distinct sweeps (by name) and each figure's sweep name; figures sharing a sweep
    name must resolve to the same sweep."""
    from mamtp.experiments.spec import figure_sweep

    sweeps: dict[str, Sweep] = {}
    of: dict[str, str] = {}
    for figure in figures:
        sweep = figure_sweep(figure, profile, seeds, geometry)
        name = sweep.settings.name
        if name in sweeps and sweeps[name].to_dict() != sweep.to_dict():
            raise ExperimentError(f"{profile.sweep_file(figure)} names the sweep {name!r} of another figure "
                                  "but differs from it")
        sweeps.setdefault(name, sweep)
        of[figure.name] = name
    return sweeps, of


def git_commit() -> str | None:
    """The checkout's HEAD commit (``-dirty`` when tracked files changed), or None."""
    def git(*cmd: str) -> str | None:
        try:
            proc = subprocess.run(["git", *cmd], cwd=ROOT, capture_output=True, text=True, timeout=20)
        except (OSError, subprocess.TimeoutExpired):
            return None
        return proc.stdout.strip() if proc.returncode == 0 else None

    head = git("rev-parse", "HEAD")
    if head is None:
        return None
    return head + ("-dirty" if git("status", "--porcelain", "--untracked-files=no") else "")


def pending(sweeps: dict[str, Sweep], out: Path) -> list[tuple[Sweep, Any]]:
    """(sweep, cell) of every unit not finished in its sweep folder, one entry per unit."""
    from mamtp.sweep.records import latest, read_rows

    todo = []
    for sweep in sweeps.values():
        rows = latest(read_rows(folder_of(out, sweep) / "results.jsonl"))
        todo += [(sweep, cell) for cell, seed in sweep.units()
                 if rows.get((cell.id, seed), {}).get("status") != "done"]
    return todo


def estimate(todo: Sequence[tuple[Sweep, Any]]) -> float:
    """Estimated CPU seconds of the pending units (and their cells' baselines)."""
    cells = {(sweep.settings.name, cell.id): (sweep, cell) for sweep, cell in todo}
    return (sum(unit_cost_s(sweep, cell) for sweep, cell in todo)
            + sum(baseline_cost_s(sweep, cell) for sweep, cell in cells.values()))


def _announce(figures: Sequence[Figure], profile: Profile, sweeps: dict[str, Sweep],
              todo: Sequence[tuple[Sweep, Any]], out: Path, workers: int, address: str | None) -> None:
    total = sum(len(s.units()) for s in sweeps.values())
    print(f"experiment {', '.join(f.name for f in figures)}, profile {profile.name} "
          f"({profile.summary}): {len(todo)} of {total} units to run; "
          f"{estimate_text(estimate(todo), workers, address)}; results in {out}", file=sys.stderr)


def run_experiment(figures: Sequence[Figure], profile: Profile, out: str | Path,
                   seeds: Sequence[int] | None = None, workers: int | None = None,
                   address: str | None = None, plot_only: bool = False,
                   progress: bool = True, geometry: Geometry | None = None) -> int:
    """Run (unless ``plot_only``) and draw ``figures`` (``geometry``: a task preset over every
    cell); the exit code (1: a unit failed)."""
    from mamtp.sweep.driver import prepare_folder

    sweeps, of = plan(figures, profile, seeds, geometry)
    if plot_only:
        return draw(figures, of, sweeps, check_output_dir(out, "--out"), profile, seeds, require=True)
    todo = pending(sweeps, Path(out))  # reads only: a refusal below leaves nothing written
    missing = missing_for([cell.learner for _, cell in todo])
    if missing:
        raise ExperimentError(missing)
    out = check_output_dir(out, "--out")
    workers = workers or os.cpu_count() or 1
    for sweep in sweeps.values():  # refuse a folder holding other cells before any work
        prepare_folder(sweep, folder_of(out, sweep))
    _announce(figures, profile, sweeps, todo, out, workers, address)
    meta = {"profile": profile.name, "seeds": list(next(iter(sweeps.values())).settings.seeds),
            "commit": git_commit(), **({} if geometry is None else {"geometry": geometry.to_dict()})}
    for name, sweep in sweeps.items():
        path = folder_of(out, sweep) / META_FILE
        before = json.loads(path.read_text()).get("figures", []) if path.is_file() else []
        figs = sorted({*before, *(f for f, s in of.items() if s == name)})
        write_text_atomic(path, json.dumps({**meta, "figures": figs}, indent=1) + "\n")
    failed = _run_sweeps(sweeps, out, workers, address, progress) if todo else 0
    draw(figures, of, sweeps, out, profile, seeds, require=False)
    if failed:
        print(f"experiment: {failed} unit(s) failed (listed in each sweep's summary.md); a "
              "rerun retries them", file=sys.stderr)
    return 1 if failed else 0


def _run_sweeps(sweeps: dict[str, Sweep], out: Path, workers: int, address: str | None,
                progress: bool) -> int:
    """Every sweep on one Ray; the number of failed units."""
    import ray

    from mamtp.sweep.driver import run_sweep, start_ray

    started = start_ray(workers, address)
    try:
        rows = [r for sweep in sweeps.values()
                for r in run_sweep(sweep, folder_of(out, sweep), workers, address, progress)]
    finally:
        if started:
            ray.shutdown()
    return sum(r["status"] != "done" for r in rows)


def draw(figures: Sequence[Figure], of: dict[str, str], sweeps: dict[str, Sweep], out: Path,
         profile: Profile, seeds: Sequence[int] | None, require: bool) -> int:
    """Write every figure from its sweep folder; ``require``: a folder without results is an
    error (``--plot-only``), else the figure is left out."""
    from mamtp.experiments.figures import write_figure

    for figure in figures:
        folder = folder_of(out, sweeps[of[figure.name]])
        if not (folder / "results.jsonl").is_file() or not (folder / "sweep.toml").is_file():
            if require:
                raise ExperimentError(f"no results for {figure.name} in {str(folder)!r}: run "
                                      f"mamtp experiment {figure.name} --out {out} first")
            continue
        meta_path = folder / META_FILE
        meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
        meta.setdefault("profile", profile.name)
        paths = write_figure(figure, folder, out, meta, seeds)
        print(f"wrote {', '.join(str(p) for p in paths)}", file=sys.stderr)
    return 0


def run_reevaluation(figures: Sequence[Figure], profile: Profile, out: str | Path,
                     seeds: Sequence[int] | None, episodes_3d: int | None,
                     episodes_2d: int | None, workers: int | None, progress: bool = True,
                     geometry: Geometry | None = None, safety: str | None = None) -> int:
    """``--reevaluate``: evaluate each figure's sweep folder in ``out`` again
    (:mod:`mamtp.experiments.reevaluate`) and draw its figures in
    ``out/reevaluations/<settings tag>/``; the exit code (1: an evaluation failed)."""
    from mamtp.experiments.figures import write_figure
    from mamtp.experiments.reevaluate import (
        META,
        ReevaluateError,
        default_workers,
        overlay,
        read_sweep,
        reevaluate,
        settings_for,
        target,
    )

    out = Path(out)
    sweeps, of = plan(figures, profile, seeds, geometry)
    folders = {name: folder_of(out, sweep) for name, sweep in sweeps.items()}
    try:  # every folder and its settings checked before anything runs
        settings = {name: settings_for(read_sweep(f)[0], episodes_3d, episodes_2d, safety)
                    for name, f in folders.items()}
    except ReevaluateError as exc:
        raise ExperimentError(str(exc)) from None
    missing = missing_for([c.get("learner", "matd3") for f in folders.values()
                           for c in read_sweep(f)[1].values()])
    if missing:
        raise ExperimentError(missing)
    commit = git_commit()
    failed = 0
    for name, folder in folders.items():
        drawn = sorted(f for f, s in of.items() if s == name)
        failed += reevaluate(folder, settings[name], workers or default_workers(), progress,
                             {"figures": drawn, "commit": commit, "profile": profile.name})
    for figure in figures:
        name = of[figure.name]
        es, folder = settings[name], folders[name]
        meta_path = folder / META_FILE
        meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
        meta.setdefault("profile", profile.name)
        record = json.loads((target(folder, es) / META).read_text())
        meta["reevaluation"] = {"figure": figure.name, "settings": es.to_dict(),
                                "commit": record.get("commit") or commit,  # the rows' code
                                "rows": str(target(folder, es) / "results.jsonl")}
        paths = write_figure(figure, folder, out / "reevaluations" / es.tag(), meta, seeds,
                             rows_of=lambda rows, f=folder, e=es: overlay(f, e, rows))
        print(f"wrote {', '.join(str(p) for p in paths)}", file=sys.stderr)
    if failed:
        print(f"experiment --reevaluate: {failed} evaluation(s) failed; a rerun retries them",
              file=sys.stderr)
    return 1 if failed else 0
