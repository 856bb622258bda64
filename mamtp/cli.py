"""The mamtp command line: eval, train, sim2sim, render, sweep, experiment, bench, demo.

Every command that takes a task takes ``--task FILE.toml`` (or a preset name from ``configs/``)
and any number of ``--set FIELD=VALUE``. Bad input prints one line and exits with code 2
(``MAMTP_DEBUG=1`` shows the traceback instead); outputs are checked for writability before
any long work starts.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from mamtp.cli_args import CliError, Parser, add_ray_arguments, positive_int, seed_int
from mamtp.cli_train import config_with_train, split_overrides
from mamtp.refusal import no_new_folders_on_refusal
from mamtp_mj.evaluation.scripted import SCRIPTED as SCRIPTED_POLICIES
from mamtp_mj.evaluation.scripted import scripted_policy
from mamtp_mj.files import check_output_dir, check_output_file
from mamtp_mj.sim3d.safety import DEFAULT as DEFAULT_SAFETY
from mamtp_mj.sim3d.safety import FILTERS as SAFETY_FILTERS
from mamtp_mj.sim3d.sensors import PRESETS as SENSOR_PRESETS
from mamtp_mj.task import TaskConfig, TaskError, load_task, parse_overrides, task_from_dict

EXIT_BAD_INPUT = 2
SCRIPTED = {name.value: entry.description for name, entry in SCRIPTED_POLICIES.items()}
# mamtp bench NAME: (module, function, its keywords given --quick); imported when run
BENCHMARKS: dict[str, tuple[str, str, Callable[[bool], dict[str, Any]]]] = {
    "env2d": ("mamtp.bench.env2d", "bench_env2d", lambda quick: {"quick": quick}),
    "train": ("mamtp.bench.train", "bench_train", lambda quick: {"quick": quick}),
    "mujoco": ("mamtp.bench.mujoco", "bench_mujoco", lambda quick: {"seconds": 1.0 if quick else 5.0}),
    "controller": ("mamtp.bench.controller", "bench_controller", lambda quick: {"quick": quick}),
    "sweep": ("mamtp.bench.sweep", "bench_sweep", lambda quick: {"quick": quick}),
    "safety": ("mamtp.bench.safety", "bench_safety", lambda quick: {"quick": quick}),
}
DEFAULT_SENSORS = "rtk"
REFUSALS = (TaskError, CliError, ValueError, OSError)  # bad input: one line, exit code 2


# ---- argument groups ----
TASK_SET_HELP = "override one task field (repeatable), e.g. --set relative_speed=0.9"


def _add_task_args(p: argparse.ArgumentParser,
                   none: str = "the checkpoint's own task, or the default 3v3 repulsive task at "
                               "relative speed 1.0, POLICY3", set_help: str = TASK_SET_HELP) -> None:
    p.add_argument("--task", metavar="CONFIG", default=None,
                   help=f"task TOML file or preset name from configs/ (none: {none})")
    p.add_argument("--set", dest="overrides", metavar="FIELD=VALUE", action="append", default=[],
                   help=set_help)


def _add_policy_args(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--policy", choices=sorted(SCRIPTED), default=None,
                   help="a scripted policy instead of a checkpoint: 'pursuit' = pure pursuit, "
                        "'pn' = proportional navigation, 'encircle' = the cooperative "
                        "encirclement for faster evaders (both turn observe_rates on)")
    g.add_argument("--checkpoint", metavar="PATH", default=None,
                   help="a trained policy: a shipped one by name ('default': the shipped 3v3 "
                        "DAO-MATD3 policy, 'fast': the fast-evader policy), policy.pt, a run's "
                        "checkpoint.pt, or a run folder; a PPO run folder or its "
                        "ppo_shared.zip (none: 'default')")


def _add_sensor_arg(p: argparse.ArgumentParser, with_sim: bool = False) -> None:
    """``--sensors``; ``with_sim``: the command also takes ``--sim``, and the flag is for 3d only
    (:func:`_sensors` refuses it with ``--sim 2d``)."""
    if with_sim:
        p.add_argument("--sensors", choices=SENSOR_PRESETS, default=None,
                       help=f"MuJoCo sensor preset, with --sim 3d only (none: {DEFAULT_SENSORS}; "
                            "docs/sensors.md)")
    else:
        p.add_argument("--sensors", choices=SENSOR_PRESETS, default=DEFAULT_SENSORS,
                       help="MuJoCo sensor preset (docs/sensors.md)")


def _add_safety_arg(p: argparse.ArgumentParser, with_sim: bool = False) -> None:
    """``--safety off|NAME``: the pursuer-pursuer safety filter in MuJoCo (docs/safety.md)."""
    p.add_argument("--safety", default=None, metavar="|".join(SAFETY_FILTERS),
                   help=("MuJoCo safety filter between pursuers, docs/safety.md"
                         + (", with --sim 3d only" if with_sim else "")
                         + f" (none: {DEFAULT_SAFETY})"))


def _safety(args: argparse.Namespace) -> str:
    """The safety filter's name: refused with ``--sim 2d`` and when unknown (one line)."""
    if getattr(args, "sim", "3d") == "2d" and args.safety is not None:
        raise CliError(f"--safety {args.safety} is for --sim 3d: the 2D model has no quads")
    name = DEFAULT_SAFETY if args.safety is None else args.safety
    if name not in SAFETY_FILTERS:
        raise CliError(f"--safety {name!r} is not allowed: one of {', '.join(SAFETY_FILTERS)}")
    return name


def _sensors(args: argparse.Namespace) -> str:
    """The sensor preset of a command with ``--sim``: refused with ``--sim 2d`` (the 2D model
    has no sensors), the default in 3d when not given."""
    if args.sim == "2d" and args.sensors is not None:
        raise CliError(f"--sensors {args.sensors} is for --sim 3d: the 2D model has no sensors")
    return args.sensors or DEFAULT_SENSORS


# ---- policies and tasks ----
def resolve_policy(policy: str | None, checkpoint: str | None, task_source: str | None,
                   overrides: Sequence[str]) -> tuple[Callable, TaskConfig, str]:
    """The policy callable, the task it runs on, and a description of the policy.

    A scripted ``policy`` runs on the given task (default task; ``pn`` and ``encircle`` with
    ``observe_rates`` on). Otherwise the ``checkpoint`` (default: the shipped policy; a MATD3
    policy file or run folder, or a PPO run folder or its ``ppo_shared.zip``: the learner is
    told from the file, ``mamtp.training.learners``) runs on its own task, or on ``task_source``;
    ``overrides`` apply to either.
    """
    if policy is not None:  # pn and encircle read the rate entries: observe_rates on
        scripted, task = scripted_policy(policy, load_task(task_source, overrides))
        return scripted, task, SCRIPTED[policy]
    import torch

    from mamtp.training.evaluate import SHIPPED_POLICIES, checkpoint_path
    from mamtp.training.learners import learner_of

    torch.set_num_threads(1)  # small actors: one thread is fastest, and workers fork safely
    path = checkpoint_path(checkpoint)
    entry = learner_of(path)
    if task_source is None:
        trained = entry.trained_task(path)
        task = task_from_dict({**trained, **parse_overrides(overrides)}, source=str(path))
    else:
        task = load_task(task_source, overrides)
    if checkpoint is None or checkpoint in SHIPPED_POLICIES:
        name = "shipped policy" + ("" if checkpoint in (None, "default") else f" {checkpoint!r}")
    else:
        name = f"checkpoint {checkpoint}"
    return entry.load_policy(path, task), task, name


def _resolve(args: argparse.Namespace) -> tuple[Callable, TaskConfig, str]:
    return resolve_policy(args.policy, args.checkpoint, args.task, args.overrides)


def describe_task(task: TaskConfig) -> str:
    return (f"{task.n_pursuers}v{task.n_evaders} {task.evader_path}, relative speed "
            f"{task.relative_speed}, {task.allocation}")


# ---- output ----
def _print_json(obj: Any) -> None:
    from mamtp_mj.evaluation.episodes import nan_to_none

    print(json.dumps(nan_to_none(obj), indent=2, default=str))


def format_table(rows: Sequence[tuple[str, Any]]) -> str:
    """A two-column text table."""
    width = max(len(k) for k, _ in rows)
    lines = []
    for key, value in rows:
        if isinstance(value, float):
            text = f"{value:.3f}"
        elif isinstance(value, list):
            text = ", ".join(f"{v:.1f}" if isinstance(v, float) else str(v) for v in value)
        else:
            text = "-" if value is None else str(value)
        lines.append(f"{key:<{width}}  {text}")
    return "\n".join(lines)


# ---- commands ----
def cmd_eval(args: argparse.Namespace) -> int:
    from mamtp_mj.evaluation.report import REPORT_KEYS, evaluation_report

    sensors, safety = _sensors(args), _safety(args)
    policy, task, what = _resolve(args)
    result = evaluation_report(task, policy, sim=args.sim, episodes=args.episodes, seed=args.seed,
                               sensors=sensors, policy_name=what, checkpoint=args.checkpoint,
                               progress=not args.json, safety=safety)
    if args.json:
        _print_json(result)
    else:
        sensors = result["sensors"]
        print(f"{describe_task(task)}, {what}, {args.sim}"
              + (f" ({sensors} sensors)" if sensors else "") + f", seed {args.seed}")
        print(format_table([(k, v) for k, v in result.items() if k not in REPORT_KEYS]))
    return 0


def run_benchmark(name: str, quick: bool = False) -> dict[str, Any]:
    """Run one named benchmark of :data:`BENCHMARKS`; each returns a dict of JSON-able figures."""
    if name not in BENCHMARKS:
        raise CliError(f"unknown benchmark {name!r}; expected one of {', '.join(BENCHMARKS)}")
    module, function, arguments = BENCHMARKS[name]
    return getattr(importlib.import_module(module), function)(**arguments(quick))


def cmd_bench(args: argparse.Namespace) -> int:
    result = run_benchmark(args.name, quick=args.quick)
    if args.json:
        _print_json(result)
    else:
        print(format_table(list(result.items())))
    return 0


def train_task_overrides(task_source: str | None, overrides: Sequence[str]) -> dict[str, Any]:
    """The task fields ``mamtp train`` puts over the config's ``[task]`` table: every field of
    ``--task`` (when given), then the ``--set`` task fields (``train.FIELD`` items left out)."""
    fields = {} if task_source is None else load_task(task_source).to_dict()
    return {**fields, **parse_overrides(split_overrides(overrides)[0])}


def cmd_train(args: argparse.Namespace) -> int:
    from mamtp.training.run import train

    if args.config is None and args.resume is None:
        raise CliError("give a training CONFIG (e.g. configs/train/3v3_dao_matd3.toml) or --resume DIR")
    config = args.config if args.config is not None else Path(args.resume) / "config.toml"
    _, train_fields = split_overrides(args.overrides)
    task_overrides = train_task_overrides(args.task, args.overrides) or None
    config = config_with_train(config, train_fields)
    if args.out is not None and args.resume is None:
        check_output_dir(args.out, "--out")
    seed = 0 if args.seed is None else args.seed
    summary = train(config, out_dir=args.out, seed=seed, episodes=args.episodes,
                    resume=args.resume, device=args.device, task_overrides=task_overrides,
                    tensorboard=args.tensorboard)
    print(json.dumps(summary, indent=2, default=str))
    return 0


def cmd_sim2sim(args: argparse.Namespace) -> int:
    from mamtp_mj.evaluation import sim2sim

    safety = _safety(args)
    out = check_output_dir(args.out, "--out")
    policy, task, what = _resolve(args)
    result = sim2sim.compare(task, policy, args.episodes, seed=args.seed, sensors=args.sensors,
                             progress=not args.json, safety=safety)
    result = {"policy": what, "task": task.to_dict(), **result}
    sim2sim.write_json(result, out / "sim2sim.json")
    sim2sim.bar_chart(result, out / "sim2sim.png")
    if args.json:
        _print_json(result)
    else:
        print(f"{what}: {describe_task(task)}, {args.episodes} episodes, seed {args.seed}, "
              f"{args.sensors} sensors, safety {safety}")
        print(sim2sim.table(result))
        print(f"wrote {out / 'sim2sim.json'} and {out / 'sim2sim.png'}")
    return 0


def cmd_render(args: argparse.Namespace) -> int:
    from mamtp_mj.evaluation import render

    if not args.out.endswith(".mp4"):
        raise CliError(f"--out {args.out!r} must name an .mp4 file")
    sensors, safety = _sensors(args), _safety(args)
    check_output_file(args.out, "--out")
    policy, task, what = _resolve(args)
    if args.sim == "2d":
        from mamtp_mj.evaluation.trajectory import record_2d

        traj = record_2d(task, policy, seed=args.seed, episode=args.episode)
        path, outcome = render.render_2d(traj, args.out), traj.outcome
    else:
        try:
            path, outcome = render.record_and_render_3d(
                task, policy, args.out, seed=args.seed, episode=args.episode, camera=args.camera,
                sensors=sensors, progress=True, safety=safety)
        except RuntimeError as exc:
            raise CliError(str(exc)) from None
    print(f"wrote {path} ({what}, {args.sim}, seed {args.seed}, episode {args.episode}: {outcome})")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    """The main job: the shipped policy, 3v3 in MuJoCo with rtk sensors, sim-to-sim, video."""
    from mamtp_mj.evaluation import render, sim2sim

    out = check_output_dir(args.out, "--out")
    policy, task, what = resolve_policy(None, None, None, [])
    print(f"mamtp demo: {what}, {describe_task(task)}; {args.episodes} episodes in 2D and "
          f"in MuJoCo (rtk sensors), seed {args.seed}")
    result = {"policy": what, **sim2sim.compare(task, policy, args.episodes, seed=args.seed,
                                                 sensors="rtk", progress=True)}
    print(sim2sim.table(result))
    sim2sim.write_json(result, out / "sim2sim.json")
    sim2sim.bar_chart(result, out / "sim2sim.png")
    try:
        video, outcome = render.record_and_render_3d(task, policy, out / "episode.mp4",
                                                     seed=args.seed, camera="top", progress=True)
        print(f"video of episode 0 ({outcome}): {video}")
    except RuntimeError as exc:
        print(f"mamtp demo: no video: {exc}", file=sys.stderr)
    print(f"wrote {out / 'sim2sim.json'}, {out / 'sim2sim.png'}")
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    import ray

    from mamtp.sweep.driver import announce, plan, run_sweep, start_ray
    from mamtp.sweep.spec import load_sweep, parse_seeds

    seeds = None if args.seeds is None else parse_seeds(args.seeds)
    sweep = load_sweep(args.file, seeds=seeds, overrides=args.overrides)
    out = args.out or str(Path("runs") / "sweeps" / sweep.settings.name)
    _, _, _, todo = plan(sweep, out)  # every refusal before the banner, nothing written
    workers = args.workers or os.cpu_count() or 1
    started = start_ray(workers, args.address) if todo else False  # refused: before the banner
    try:
        print(announce(sweep, todo, workers, args.address) + f"; results in {out}", file=sys.stderr)
        rows = run_sweep(sweep, out, workers=workers, address=args.address)
    finally:
        if started:
            ray.shutdown()
    failed = [r for r in rows if r["status"] != "done"]
    print(f"sweep {sweep.settings.name}: {len(rows) - len(failed)} units done, {len(failed)} "
          f"failed; {Path(out) / 'summary.md'}")
    return 1 if failed else 0


# ---- the parser ----
def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="mamtp", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=Parser)

    ev = sub.add_parser("eval", help="evaluate a policy (scripted or a checkpoint) in 2D or 3D",
                        description="Evaluate a policy on N episodes; a table, or one JSON object.")
    _add_policy_args(ev)
    ev.add_argument("--sim", choices=["2d", "3d"], default="2d",
                    help="the 2D model or MuJoCo")
    _add_sensor_arg(ev, with_sim=True)
    _add_safety_arg(ev, with_sim=True)
    ev.add_argument("--episodes", type=positive_int, default=100, help="number of episodes")
    ev.add_argument("--seed", type=seed_int, default=0, help="evaluation seed (episode k of seed s "
                                                          "is the same start in 2D and 3D)")
    ev.add_argument("--json", action="store_true", help="print one JSON object")
    _add_task_args(ev)
    ev.set_defaults(func=cmd_eval)

    be = sub.add_parser("bench", help="benchmarks printing JSON figures",
                        description="Run a benchmark; its figures as a table or JSON.")
    be.add_argument("name", choices=list(BENCHMARKS), help="which benchmark")
    be.add_argument("--json", action="store_true", help="print one JSON object")
    be.add_argument("--quick", action="store_true", help="a shorter measurement (a smoke run)")
    be.set_defaults(func=cmd_bench)

    tr = sub.add_parser("train", help="train MATD3 / DAO-MATD3 on the 2D model",
                        description="Train on the 2D model: metrics.csv, plots, checkpoints, "
                                    "the final and the best policy.")
    tr.add_argument("config", metavar="CONFIG", nargs="?", default=None,
                    help="training TOML ([task] and [train] tables); optional with --resume "
                         "(when given, it must match the run's own config)")
    tr.add_argument("--out", metavar="DIR", default=None,
                    help="run folder, new or empty (required unless --resume)")
    tr.add_argument("--seed", type=seed_int, default=None,
                    help="training seed (none: 0, or the run's own with --resume)")
    tr.add_argument("--episodes", type=positive_int, default=None,
                    help="training episodes (none: the config's)")
    tr.add_argument("--resume", metavar="DIR", default=None,
                    help="continue the run in DIR from its last checkpoint")
    tr.add_argument("--device", default="cpu", help="torch device for the networks (cpu, cuda)")
    tr.add_argument("--tensorboard", action="store_true",
                    help="also log every evaluation to TensorBoard in DIR/tensorboard")
    _add_task_args(tr, none="the config's [task] table; given, every field of it replaces the table's",
                   set_help="override a task FIELD (or task.FIELD) or a train.FIELD of the config "
                            "(repeatable), e.g. --set relative_speed=0.9 --set train.gamma=0.99")
    tr.set_defaults(func=cmd_train)

    ss = sub.add_parser("sim2sim", help="the same episodes in 2D and in MuJoCo, side by side",
                        description="The same policy on the same episode seeds in 2D and in "
                                    "MuJoCo: a table, sim2sim.json and sim2sim.png.")
    _add_policy_args(ss)
    ss.add_argument("--episodes", type=positive_int, default=20, help="episodes in each sim")
    ss.add_argument("--seed", type=seed_int, default=0, help="evaluation seed")
    _add_sensor_arg(ss)
    _add_safety_arg(ss)
    ss.add_argument("--out", metavar="DIR", default="runs/sim2sim",
                    help="folder for sim2sim.json and sim2sim.png")
    ss.add_argument("--json", action="store_true", help="print one JSON object")
    _add_task_args(ss)
    ss.set_defaults(func=cmd_sim2sim)

    re_ = sub.add_parser("render", help="one episode as an H.264 mp4 (offscreen, EGL)",
                         description="Fly one episode and write it as an mp4 (640x480, 30 fps "
                                     "of simulated time).")
    _add_policy_args(re_)
    re_.add_argument("--out", metavar="FILE.mp4", required=True, help="the video file")
    re_.add_argument("--camera", choices=["top", "chase"], default="top",
                     help="top: the whole arena from above; chase: behind pursuer 0")
    re_.add_argument("--sim", choices=["3d", "2d"], default="3d",
                     help="MuJoCo (3d) or a matplotlib drawing of the 2D model (2d)")
    re_.add_argument("--seed", type=seed_int, default=0, help="evaluation seed")
    re_.add_argument("--episode", type=seed_int, default=0, help="episode index of that seed")
    _add_sensor_arg(re_, with_sim=True)
    _add_safety_arg(re_, with_sim=True)
    _add_task_args(re_)
    re_.set_defaults(func=cmd_render)

    sw = sub.add_parser("sweep", help="a grid of training runs and their evaluations, on Ray",
                        description="Train and evaluate every (cell, seed) of a sweep file on Ray "
                                    "(local, or a cluster with --address); resumable.")
    sw.add_argument("file", metavar="FILE.toml", help="the sweep file ([sweep], [task], [train], "
                                                      "[grid], [[cells]])")
    sw.add_argument("--out", metavar="DIR", default=None,
                    help="sweep folder (none: runs/sweeps/<sweep name>); a rerun resumes it")
    add_ray_arguments(sw, "a local Ray for this sweep, without its dashboard")
    sw.add_argument("--seeds", metavar="0,1,2", default=None, help="training seeds (none: the file's)")
    sw.add_argument("--set", dest="overrides", metavar="FIELD=VALUE", action="append", default=[],
                    help="override a sweep.KEY, task.FIELD or train.FIELD (repeatable)")
    sw.set_defaults(func=cmd_sweep)

    de = sub.add_parser("demo", help="the shipped policy in 2D and MuJoCo: table, JSON, PNG, video",
                        description="The main job: the shipped policy in 2D and in MuJoCo (rtk "
                                    "sensors), the sim-to-sim table, JSON, PNG and a video.")
    de.add_argument("--episodes", type=positive_int, default=10, help="episodes in each sim")
    de.add_argument("--seed", type=seed_int, default=0, help="evaluation seed")
    de.add_argument("--out", metavar="DIR", default="demo", help="output folder")
    de.set_defaults(func=cmd_demo)

    from mamtp.experiments.run import add_parser as add_experiment_parser

    add_experiment_parser(sub)  # mamtp experiment: the paper's figures (mamtp/experiments/)
    return parser


def _outputs(args: argparse.Namespace) -> list[str]:
    """Where the command writes (``--out``; a sweep or experiment without one: ``runs/``)."""
    out = getattr(args, "out", None)
    if out is not None:
        return [out]
    return ["runs"] if args.command in ("sweep", "experiment") else []


def _fail(command: str, message: str) -> int:
    """Print one error line (``mamtp COMMAND: error: ...``); the exit code for bad input."""
    prefix = f"mamtp {command}" if command else "mamtp"
    print(f"{prefix}: error: {message}", file=sys.stderr)
    return EXIT_BAD_INPUT


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = build_parser().parse_args(argv)
    except CliError as exc:
        return _fail(next((a for a in argv if not a.startswith("-")), ""), str(exc))
    try:
        with no_new_folders_on_refusal(_outputs(args), REFUSALS):
            return int(args.func(args) or 0)
    except REFUSALS as exc:
        if os.environ.get("MAMTP_DEBUG"):  # the full traceback, for developers
            raise
        return _fail(args.command, str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
    except KeyboardInterrupt:
        print(f"mamtp {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
