"""What Algorithm 1's leader picks choose from: every actor of every kept snapshot of a
finished DAO-MATD3 study, each as every pursuer's leader (docs/training.md, "Why Algorithm
1's online curve swings").

    python -m mamtp.studies.leader_history runs/learner/dao --episodes 500 --seed 7

STUDY is a folder of ``python -m mamtp.studies.learner`` (its ``seed<k>/`` run folders). It
trains nothing. For each run and each of its snapshots, each actor flies every pursuer on
``--episodes`` episodes of ``--seed`` (by default the study's own 500 of seed 7); the summary
counts from the first leader pick on. Writes ``STUDY/leader_history.json`` and ``STUDY/leader_history.png``:
- per run: the snapshots' episodes, the leader in effect at each (the one the trainer
  evaluated), each actor's success as leader, and how many episodes each actor had gone
  without flying the training data (``passive``: 0 for the actor that flew the last epsilon
  episodes, and for every actor before DAO's first pick, when each flies its own pursuer);
- over the runs: the band (as the learner study's, std over the runs at each late snapshot)
  of three curves: the actor the run picked (``picked``: Algorithm 1's pick, or the
  evaluated one with ``dao_leader_pick = "evaluated"``), the best actor then
  (``oracle``), and the mean over the actors (``chance``: what a pick at random gets on
  average); how often the pick was the best actor; and the actors' success by passivity.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mamtp_mj.evaluation.episodes import evaluate_2d
from mamtp_mj.files import check_output_dir, write_text_atomic

# episodes without flying the training data: (label, lowest, highest)
PASSIVE_BINS = (("0", 0, 0), ("1-100", 1, 100), ("101-300", 101, 300), ("over 300", 301, 10**9))


def passive_episodes(episodes: Sequence[int], leaders: Sequence[int], n: int) -> np.ndarray:
    """[T, n]: at snapshot t, the episodes since actor k last flew the training data. The
    leader of snapshot t (-1: each pursuer its own actor) flies the episodes after it, up to
    snapshot t + 1; before the first snapshot every actor counts as having flown."""
    out = np.zeros((len(episodes), n), dtype=np.int64)
    for t in range(1, len(episodes)):
        flew = leaders[t - 1]
        out[t] = out[t - 1] + (episodes[t] - episodes[t - 1])
        if flew < 0:
            out[t] = 0
        else:
            out[t, flew] = 0
    return out


def late_ranks(runs: list[dict[str, Any]]) -> int:
    """How many snapshots from the last every run has in its last half (the band's ranks)."""
    return min(sum(e >= r["episodes"][-1] / 2 for e in r["episodes"]) for r in runs)


def curve_band(curves: list[np.ndarray], ranks: int) -> dict[str, float]:
    """Std over the runs at each of the last ``ranks`` points (mean, largest)."""
    std = np.stack([c[-ranks:] for c in curves]).std(axis=0)
    return {"band_std_mean": float(std.mean()), "band_std_max": float(std.max())}


def from_first_pick(run: dict[str, Any]) -> dict[str, Any]:
    """A run's ``episodes``, ``leader`` and ``success`` from its first leader pick on. Every
    actor flew its own pursuer up to there, so the passivity there is 0 either way."""
    k = next(i for i, lead in enumerate(run["leader"]) if lead >= 0)
    return {key: run[key][k:] for key in ("episodes", "leader", "success")}


def summarize(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Over the runs (each with ``episodes``, ``leader``, ``success`` [T, n]), counted from
    each run's first pick on: the bands of the picked, the best and the mean actor, the
    picks' hits and regret, and the actors' mean success by passivity (:data:`PASSIVE_BINS`)."""
    runs = [from_first_pick(r) for r in runs]
    ranks = late_ranks(runs)
    picked, oracle, chance, hits, regret = [], [], [], [], []
    by_bin: dict[str, list[float]] = {label: [] for label, _, _ in PASSIVE_BINS}
    for r in runs:
        s, lead = np.asarray(r["success"], dtype=float), np.asarray(r["leader"])
        mine = s[np.arange(len(lead)), lead]
        picked.append(mine)
        oracle.append(s.max(axis=1))
        chance.append(s.mean(axis=1))
        hits.extend((mine >= s.max(axis=1)).tolist())
        regret.extend((s.max(axis=1) - mine).tolist())
        passive = passive_episodes(r["episodes"], r["leader"], s.shape[1])
        for label, lo, hi in PASSIVE_BINS:
            by_bin[label].extend(s[(passive >= lo) & (passive <= hi)].tolist())
    return {"late_snapshots": ranks,
            "picked": curve_band(picked, ranks), "oracle": curve_band(oracle, ranks),
            "chance": curve_band(chance, ranks),
            "pick_is_best": float(np.mean(hits)), "pick_regret_mean": float(np.mean(regret)),
            "success_by_passive_episodes": {
                k: {"mean": float(np.mean(v)) if v else None, "count": len(v)}
                for k, v in by_bin.items()}}


def run_history(run_dir: Path, task: Any, episodes: int, seed: int, progress: bool = False
                ) -> dict[str, Any]:
    """One run's snapshots, each actor as every pursuer's leader on ``episodes`` episodes of
    ``seed``, with the leader each snapshot had and the index of the first pick."""
    from tqdm import tqdm

    from mamtp.training.checkpoint import read_policy, snapshots
    from mamtp.training.evaluate import actor_policy

    policies = [(e, read_policy(path)) for e, path in snapshots(run_dir)]
    leaders = [-1 if pf.leader is None else pf.leader for _, pf in policies]
    if not any(lead >= 0 for lead in leaders):
        raise SystemExit(f"{run_dir}: no snapshot has a leader; is it a DAO-MATD3 run?")
    scores = [[evaluate_2d(task, actor_policy(pf.actor, k), episodes, seed=seed)
               for k in range(pf.n_actors)]
              for _, pf in tqdm(policies, desc=run_dir.name, unit="snapshot",
                                disable=not progress, leave=False)]
    return {"episodes": [e for e, _ in policies], "leader": leaders,
            "first_pick": next(i for i, lead in enumerate(leaders) if lead >= 0),
            "success": [[float(s["success_rate"]) for s in sc] for sc in scores],
            "steps": [[s["mean_steps_success"] for s in sc] for sc in scores]}


def plot(runs: dict[str, dict[str, Any]], path: Path) -> Path:
    """``path`` (PNG): per run, each actor's success as leader over training (thin), the one
    the run picked at each snapshot (black dots), the first pick marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mamtp_mj.files import save_figure

    fig, axes = plt.subplots(1, len(runs), figsize=(4.2 * len(runs), 3.6), squeeze=False)
    for ax, (name, r) in zip(axes[0], runs.items(), strict=True):
        eps, s = np.asarray(r["episodes"]), np.asarray(r["success"])
        for k in range(s.shape[1]):
            ax.plot(eps, s[:, k], lw=1.0, color=f"C{k}", label=f"actor {k} as leader")
        k0 = r["first_pick"]
        lead = np.asarray(r["leader"][k0:])
        ax.plot(eps[k0:], s[k0:][np.arange(len(lead)), lead], "o", color="k", ms=4,
                label="the leader the run picked")
        ax.axvline(eps[k0], color="0.6", ls=":", lw=1.0)
        ax.set(title=name, xlabel="training episode", ylim=(-0.02, 1.02))
    axes[0][0].set_ylabel("success, each actor flying every pursuer")
    axes[0][0].legend(loc="lower left", fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("study", help="a folder of python -m mamtp.studies.learner (seed<k>/ runs)")
    p.add_argument("--episodes", type=int, default=500)
    p.add_argument("--seed", type=int, default=7)
    args = p.parse_args(argv)
    import torch

    from mamtp.training.config import read_run_config

    torch.set_num_threads(1)
    study = Path(check_output_dir(args.study))
    dirs = sorted(d for d in study.glob("seed*") if (d / "run.json").is_file())
    if not dirs:
        raise SystemExit(f"{study}: no finished run (seed<k>/run.json); train the study first")
    task, _ = read_run_config(dirs[0] / "config.toml")
    runs = {d.name: run_history(d, task, args.episodes, args.seed, progress=True) for d in dirs}
    out = {"episodes": args.episodes, "seed": args.seed, "runs": runs,
           **summarize(list(runs.values()))}
    write_text_atomic(study / "leader_history.json", json.dumps(out, indent=1, default=float))
    plot(runs, study / "leader_history.png")
    print(json.dumps({k: v for k, v in out.items() if k != "runs"}, default=float))


if __name__ == "__main__":
    main()
