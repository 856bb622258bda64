"""Does a learner keep what it learns? K seeds of one training config, side by side, then
their final and best policies on one set of evaluation episodes (docs/training.md,
"Learning that holds").

    python -m mamtp.studies.learner configs/train/3v3_matd3.toml --out runs/learner/base \
        --seeds 10,11,12 [--set train.FIELD=VALUE]... [--set task.FIELD=VALUE]... \
        [--episodes N] [--eval-episodes 500] [--eval-seed 7] [--leaders] [--snapshot-band] \
        [--delivered-band]

Writes ``OUT/seed<k>/`` (the run folders), ``OUT/band.png`` (the seeds' learning curves) and
``OUT/summary.json``: per seed the best and the
final evaluation during training (the trainer's own, ``train.eval_seed``), the final and the
best policy on ``--eval-episodes`` episodes of ``--eval-seed`` (another seed), and over the
seeds: the gap best - final, and the spread of the learning curves over the last half of
training (the std over seeds at each evaluation, averaged; and the largest). With
``--leaders`` also each actor of the final policy as leader (MATD3: and every pursuer its own
actor): on the study's episodes and on 100 and 500 episodes of ``train.eval_seed`` (what
``final_leader = "evaluated"`` picks by); with ``--snapshot-band`` the band again from the last
half's snapshots, each evaluated on the study's episodes (``snapshot_band``); with
``--delivered-band`` the band of what the runs deliver (``delivered_band``): at each evaluation
of the last half, the policy a run stopped there would deliver (weight average, final pick;
by the delivery fields of CONFIG and ``--set``, which may differ from the runs' own), kept in
``OUT/delivered/`` and drawn in ``OUT/delivered.png``.
A rerun with the same ``--out`` resumes unfinished runs and re-evaluates.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path
from typing import Any

import numpy as np

from mamtp.training.checkpoint import has_checkpoint, snapshots
from mamtp.training.config import DELIVERY_FIELDS, load_config, read_run_config, train_from_dict
from mamtp.training.evaluate import load_policy
from mamtp_mj.evaluation.episodes import evaluate_2d
from mamtp_mj.files import atomic_output, check_output_dir, write_text_atomic
from mamtp_mj.task import parse_overrides, parse_value, task_from_dict

EVAL_SEED = 7  # the study's evaluation episodes: neither a training nor train.eval_seed


def configured(path: str, sets: list[str], episodes: int | None) -> tuple[Any, Any]:
    """(task, train config) of ``path`` with ``task.X=V`` / ``train.X=V`` overrides."""
    task, cfg = load_config(path)
    tsets = [s.split(".", 1)[1] for s in sets if s.startswith("task.")]
    rsets = [s.split(".", 1)[1] for s in sets if s.startswith("train.")]
    bad = [s for s in sets if not s.startswith(("task.", "train."))]
    if bad:
        raise SystemExit(f"--set {bad[0]!r}: write task.FIELD=VALUE or train.FIELD=VALUE")
    task = task_from_dict({**task.to_dict(), **parse_overrides(tsets)})
    changes = {k: parse_value(v) for k, v in (s.split("=", 1) for s in rsets)}
    if episodes is not None:
        changes["episodes"] = episodes
    cfg = train_from_dict({**cfg.to_dict(), **changes}).resolved(task)
    return task, cfg


def curves(run_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """(episodes, evaluation success rates) of a run's ``metrics.csv``."""
    with open(run_dir / "metrics.csv") as fh:
        rows = list(csv.DictReader(fh))
    return (np.array([int(r["episode"]) for r in rows]),
            np.array([float(r["success_rate"]) for r in rows]))


def band(dirs: list[Path]) -> dict[str, float]:
    """Spread of the seeds' evaluation success over the last half of training."""
    eps, succ = zip(*(curves(d) for d in dirs), strict=True)
    n = min(len(e) for e in eps)
    s = np.stack([x[:n] for x in succ])
    late = eps[0][:n] >= eps[0][n - 1] / 2
    std = s[:, late].std(axis=0)
    within = s[:, late].std(axis=1)
    return {"band_std_mean": float(std.mean()), "band_std_max": float(std.max()),
            "within_run_std_mean": float(within.mean()), "late_evals": int(late.sum())}


def late(run_dir: Path) -> list[tuple[int, Path]]:
    """(episode, path) of a run's snapshots of the last half, as :func:`band` takes them."""
    snaps = snapshots(run_dir)
    return [(e, p) for e, p in snaps if e >= snaps[-1][0] / 2]


def snapshot_band(dirs: list[Path], task: Any, episodes: int, seed: int) -> dict[str, Any]:
    """The band of :func:`band` measured again on the evaluated policies themselves: each
    run's snapshots of the last half (``snapshots/policy_ep*.pt``, the policies the trainer
    evaluated) on ``episodes`` episodes of ``seed``, so that the trainer's own evaluation
    noise (``eval_episodes``, 100 by default) drops out. Snapshots are matched by rank."""
    runs = [[p for _, p in late(d)] for d in dirs]
    n = min(len(r) for r in runs)  # only the ranks every run has are evaluated
    return rank_band([[evaluate_policy(p, task, episodes, seed) for p in r[-n:]] for r in runs])


def rank_band(runs: list[list[dict[str, Any]]]) -> dict[str, Any]:
    """The spread over the runs of their late evaluations (each run's list, oldest first),
    matched by rank from the last: the std of success at each rank (mean, largest), the
    successes and the mean steps of successes."""
    n = min(len(r) for r in runs)
    succ = np.array([[m["success_rate"] for m in r[-n:]] for r in runs])
    std = succ.std(axis=0)
    return {"band_std_mean": float(std.mean()), "band_std_max": float(std.max()),
            "late_snapshots": n, "success": succ.tolist(),
            "mean_steps_success": [[m["mean_steps_success"] for m in r[-n:]] for r in runs]}


def delivered_band(dirs: list[Path], out: Path, task: Any, rule: Any, episodes: int, seed: int
                   ) -> dict[str, Any]:
    """The band of the policies the runs deliver: for each evaluation of the last half, the
    policy a run stopped there would deliver (``mamtp.training.run.deliver``: the weight average of
    its snapshots, the final leader picked), written to ``out/seed<k>/policy_epNNNNNN.pt``
    and evaluated on ``episodes`` episodes of ``seed`` of ``task``. Each run delivers by its
    own ``config.toml`` with the ``mamtp.training.config.DELIVERY_FIELDS`` of train config ``rule``
    (the study's), which do not change training. ``out/rule.json`` records them: a rerun reuses
    the policies made by the same rule and makes them again for another. Matched by rank, as
    :func:`snapshot_band`."""
    import shutil

    from mamtp.training.run import deliver

    fields = {f: getattr(rule, f) for f in DELIVERY_FIELDS}
    stamp = json.dumps(fields, default=str, sort_keys=True)
    if (out / "rule.json").is_file() and (out / "rule.json").read_text() != stamp:
        shutil.rmtree(out)  # policies of another delivery rule
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "rule.json", stamp)
    runs = []
    for d in dirs:
        own_task, own = read_run_config(d / "config.toml")
        cfg = own.replace(**fields)
        made = []
        for e, snap in late(d):
            path = out / d.name / f"policy_ep{e:06d}.pt"
            if not path.is_file():
                with atomic_output(path) as tmp:
                    shutil.copyfile(snap, tmp)  # the policy as it is, where nothing is averaged
                    deliver(tmp, d, e, own_task, cfg, evaluate_2d)
            made.append(evaluate_policy(path, task, episodes, seed))
        runs.append(made)
    out_band = rank_band(runs)
    episodes_late = [e for e, _ in late(dirs[0])][-out_band["late_snapshots"]:]
    return {**out_band, "episodes": episodes_late, "rule": fields}


def plot_band(groups: dict[str, list[Path]], path: Path, title: str = "") -> Path:
    """``path`` (PNG): the evaluation success of each group's seeds over training (thin), their
    mean (thick) and min-max band, the last half (where the band is measured) shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mamtp_mj.files import save_figure

    fig, ax = plt.subplots(figsize=(7.0, 4.0))
    for k, (label, dirs) in enumerate(groups.items()):
        eps, succ = zip(*(curves(d) for d in dirs), strict=True)
        n = min(len(e) for e in eps)
        s = np.stack([x[:n] for x in succ])
        colour = f"C{k}"
        for row in s:
            ax.plot(eps[0][:n], row, color=colour, lw=0.7, alpha=0.5)
        ax.fill_between(eps[0][:n], s.min(0), s.max(0), color=colour, alpha=0.15)
        ax.plot(eps[0][:n], s.mean(0), color=colour, lw=2.0, label=f"{label} ({len(dirs)} seeds)")
        last = eps[0][n - 1]
    ax.axvspan(last / 2, last, color="0.9", zorder=0, label="last half (the band)")
    ax.set(xlabel="training episode", ylabel="evaluation success rate", ylim=(-0.02, 1.02),
           title=title)
    ax.legend(loc="lower right")
    return save_figure(fig, path, dpi=120)


def plot_delivered(dirs: list[Path], delivered: dict[str, Any], path: Path, title: str = ""
                   ) -> Path:
    """``path`` (PNG): per seed, the success (left) and mean steps of successes (right) of the
    policy a run stopped at each late evaluation delivers (``delivered``, from
    :func:`delivered_band`), beside the trainer's own evaluation success (thin, dashed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mamtp_mj.files import save_figure

    fig, (left, right) = plt.subplots(1, 2, figsize=(10.0, 4.0))
    eps = delivered["episodes"]
    for k, (d, succ, steps) in enumerate(zip(dirs, delivered["success"],
                                             delivered["mean_steps_success"], strict=True)):
        colour = f"C{k}"
        online_eps, online = curves(d)
        keep = online_eps >= eps[0]
        left.plot(online_eps[keep], online[keep], color=colour, lw=0.8, ls="--", alpha=0.6)
        left.plot(eps, succ, color=colour, lw=2.0, marker="o", label=f"{d.name}, delivered")
        right.plot(eps, [np.nan if v is None else v for v in steps], color=colour, lw=2.0,
                   marker="o", label=d.name)
    left.plot([], [], color="0.4", lw=0.8, ls="--", label="the trainer's evaluation (online)")
    left.set(xlabel="run stopped at episode", ylabel="success rate", ylim=(-0.02, 1.02),
             title="success")
    right.set(xlabel="run stopped at episode", ylabel="mean steps of successes",
              title="steps of the delivered policy")
    left.legend(loc="lower left", fontsize=8)
    right.legend(loc="upper left", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, path, dpi=120)


def evaluate_policy(path: Path, task: Any, episodes: int, seed: int) -> dict[str, Any]:
    res = evaluate_2d(task, load_policy(path, task), episodes, seed=seed)
    return {"success_rate": res["success_rate"], "mean_steps_success": res["mean_steps_success"],
            "collision_rate": res["collision_rate"]}


def leader_scores(path: Path, task: Any, cfg: Any, episodes: int, seed: int,
                  pick_episodes: tuple[int, ...] = (100, 500)) -> dict[str, Any]:
    """A policy's actors, each as every pursuer's leader: success (and ``*_steps``, mean steps
    of successes) on ``episodes`` episodes of ``seed`` (``report``) and on each of
    ``pick_episodes`` episodes of the trainer's evaluation seed, as ``final_leader =
    "evaluated"`` scores them (``pick_<N>``); for MATD3 the same of every pursuer flying its
    own actor under ``own``."""
    from mamtp.training.checkpoint import read_policy
    from mamtp.training.evaluate import actor_policy
    from mamtp.training.run import final_candidates

    actor = read_policy(path).actor
    evals = [("report", episodes, seed, {})] + [
        (f"pick_{n}", n, cfg.eval_seed, {"num_envs": min(n, 100)}) for n in pick_episodes]

    def scores(leader: int | None) -> dict[str, float | None]:
        out: dict[str, float | None] = {}
        for key, n, s, kw in evals:
            res = evaluate_2d(task, actor_policy(actor, leader), n, seed=s, **kw)
            out[key], out[f"{key}_steps"] = float(res["success_rate"]), res["mean_steps_success"]
        return out

    per = {m: scores(m) for m in final_candidates(cfg, actor.groups)}
    leaders = [per[m] for m in range(actor.groups)]
    out: dict[str, Any] = {k: [a[k] for a in leaders] for k in leaders[0]}
    if None in per:
        out["own"] = per[None]
    return out


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("config")
    p.add_argument("--out", required=True)
    p.add_argument("--seeds", default="10,11,12")
    p.add_argument("--set", dest="sets", action="append", default=[])
    p.add_argument("--episodes", type=int, default=None)
    p.add_argument("--eval-episodes", type=int, default=500)
    p.add_argument("--eval-seed", type=int, default=EVAL_SEED)
    p.add_argument("--snapshot-band", action="store_true",
                   help="also the band of the last half's snapshots on the study's episodes")
    p.add_argument("--delivered-band", action="store_true",
                   help="also the band of the policies the runs would deliver at each late "
                        "evaluation (OUT/delivered/)")
    p.add_argument("--leaders", action="store_true",
                   help="also score each actor of the final policy as leader (MATD3: and its own actors)")
    args = p.parse_args(argv)
    import torch

    from mamtp.training.side_by_side import train_side_by_side

    torch.set_num_threads(1)
    out = check_output_dir(args.out)
    seeds = [int(s) for s in args.seeds.split(",")]
    task, cfg = configured(args.config, args.sets, args.episodes)
    dirs = [Path(out) / f"seed{s}" for s in seeds]
    if all((d / "run.json").is_file() for d in dirs):
        runs = [json.loads((d / "run.json").read_text()) for d in dirs]
    elif all(has_checkpoint(d) for d in dirs):  # the newest pair or, if damaged, the previous
        runs = train_side_by_side(None, dirs, resume=True, progress=True)
    else:
        runs = train_side_by_side((task, cfg), dirs, seeds, progress=True)
    per_seed = []
    for s, d, run in zip(seeds, dirs, runs, strict=True):
        final = evaluate_policy(d / "policy.pt", task, args.eval_episodes, args.eval_seed)
        best = evaluate_policy(d / "policy_best.pt", task, args.eval_episodes, args.eval_seed)
        per_seed.append({"seed": s, "wall_s": run["wall_s"], "train_best_eval": run["best_eval"],
                         "train_final_eval": run["final_eval"], "final": final, "best": best,
                         "gap_best_minus_final": best["success_rate"] - final["success_rate"]})
        if args.leaders:
            per_seed[-1]["leaders"] = leader_scores(d / "policy.pt", task, cfg,
                                                    args.eval_episodes, args.eval_seed)
        print(f"seed {s}: final {final['success_rate']:.3f} / {final['mean_steps_success']}, "
              f"best {best['success_rate']:.3f} / {best['mean_steps_success']}")
    fin = np.array([r["final"]["success_rate"] for r in per_seed])
    summary = {"config": args.config, "sets": args.sets, "seeds": seeds,
               "episodes": cfg.episodes, "eval_episodes": args.eval_episodes,
               "eval_seed": args.eval_seed, "per_seed": per_seed,
               "final_success_mean": float(fin.mean()), "final_success_std": float(fin.std()),
               "final_steps_mean": float(np.mean([r["final"]["mean_steps_success"] or np.nan
                                                  for r in per_seed])),
               "max_gap": float(max(r["gap_best_minus_final"] for r in per_seed)),
               **band(dirs)}
    if args.snapshot_band:
        summary["snapshot_band"] = snapshot_band(dirs, task, args.eval_episodes, args.eval_seed)
    if args.delivered_band:
        summary["delivered_band"] = delivered_band(dirs, Path(out) / "delivered", task, cfg,
                                                   args.eval_episodes, args.eval_seed)
    write_text_atomic(Path(out) / "summary.json", json.dumps(summary, indent=2, default=float))
    title = f"{Path(args.config).name} {' '.join(args.sets)}".strip()
    plot_band({Path(args.config).stem: dirs}, Path(out) / "band.png", title)
    if args.delivered_band:
        plot_delivered(dirs, summary["delivered_band"], Path(out) / "delivered.png",
                       f"{title}: what each run delivers")
    print(json.dumps({k: v for k, v in summary.items() if k != "per_seed"}, default=float))


if __name__ == "__main__":
    main()
