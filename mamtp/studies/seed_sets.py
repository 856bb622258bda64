"""Are two learners apart, or only their seeds? A permutation test on the final policies.

    python -m mamtp.studies.seed_sets --a A/summary.json... --b B/summary.json... [--out FILE.json]

Each file is the ``summary.json`` of a learner study (``python -m mamtp.studies.learner``; each
of its seeds is one run), a list of runs delivered again (``per_run``, each with its ``final``)
or one PPO run (``examples/sb3_ppo.py``). For the final success and the final mean steps of
successes it prints each group's mean over its runs (at least 2 per group), the difference
B - A and the two-sided p-value of a permutation test of that difference
(``scipy.stats.permutation_test``): the share of the splits of the pooled runs into two groups
of the same sizes whose |B - A| is at least the observed one, over every split up to
``EXACT_SPLITS`` of them, else over that many random splits drawn with ``--seed``.
A small p says the groups differ by more than a random split of the same runs would; a large
one says three or nine seeds cannot tell them apart.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import permutation_test

from mamtp_mj.files import check_output_file, write_text_atomic

EXACT_SPLITS = 100_000  # up to this many splits the test enumerates them all
METRICS = ("success_rate", "mean_steps_success")


def final_runs(path: str | Path) -> list[dict[str, float]]:
    """The final policies' metrics of one summary file, one dict per run."""
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise SystemExit(f"{p}: cannot read a summary.json ({exc.__class__.__name__})") from None
    runs = data.get("per_seed", data.get("per_run"))  # a learner study, or runs delivered again
    if isinstance(runs, list):
        rows = [run["final"] for run in runs]
    elif "success_rate" in data:  # one PPO run
        rows = [data]
    else:
        raise SystemExit(f"{p}: neither a learner study's summary (per_seed, per_run) nor a "
                         "run's (success_rate)")
    return [{m: float(r[m]) if r[m] is not None else math.nan for m in METRICS} for r in rows]


def compare(a: Sequence[float], b: Sequence[float], seed: int = 0) -> dict[str, Any]:
    """Means, B - A and the two-sided permutation p-value of the difference of means."""
    x, y = np.asarray(a, float), np.asarray(b, float)
    if min(len(x), len(y)) < 2:
        raise ValueError(f"groups of {len(x)} and {len(y)} runs: the test needs at least 2 in each")
    exact = math.comb(len(x) + len(y), len(x)) <= EXACT_SPLITS
    # two-sided as P(|B* - A*| >= |B - A|) over the splits (scipy's "two-sided" doubles a tail)
    res = permutation_test((x, y), lambda u, v, axis: np.abs(v.mean(axis) - u.mean(axis)),
                           vectorized=True, permutation_type="independent", alternative="greater",
                           n_resamples=np.inf if exact else EXACT_SPLITS,
                           rng=np.random.default_rng(seed))
    return {"mean_a": float(x.mean()), "mean_b": float(y.mean()),
            "b_minus_a": float(y.mean() - x.mean()), "p_value": float(res.pvalue),
            "runs_a": len(x), "runs_b": len(y), "exact": exact}


def compare_groups(a_files: Sequence[str | Path], b_files: Sequence[str | Path], seed: int = 0
                   ) -> dict[str, Any]:
    """:func:`compare` of every metric between the runs of two groups of summary files."""
    a = [r for f in a_files for r in final_runs(f)]
    b = [r for f in b_files for r in final_runs(f)]
    out: dict[str, Any] = {"a": [str(f) for f in a_files], "b": [str(f) for f in b_files]}
    for m in METRICS:
        xa = [r[m] for r in a if not math.isnan(r[m])]
        xb = [r[m] for r in b if not math.isnan(r[m])]
        if min(len(xa), len(xb)) < 2:
            raise SystemExit(f"{m}: groups of {len(xa)} and {len(xb)} runs with a value (a run "
                             "without successes has no steps): the test needs at least 2 in each")
        out[m] = compare(xa, xb, seed)
    return out


def to_markdown(result: dict[str, Any]) -> str:
    """The comparison as a small table."""
    lines = ["| metric | runs A / B | mean A | mean B | B - A | p (two-sided) |",
             "|---|---|---|---|---|---|"]
    for m in METRICS:
        r = result[m]
        digits = 3 if m == "success_rate" else 1
        lines.append(f"| {m} | {r['runs_a']} / {r['runs_b']} | {r['mean_a']:.{digits}f} | "
                     f"{r['mean_b']:.{digits}f} | {r['b_minus_a']:+.{digits}f} | "
                     f"{r['p_value']:.3f}{'' if r['exact'] else ' (sampled)'} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--a", nargs="+", required=True, help="summary.json files of group A")
    p.add_argument("--b", nargs="+", required=True, help="summary.json files of group B")
    p.add_argument("--seed", type=int, default=0, help="seed of the sampled splits")
    p.add_argument("--out", default=None, help="also write the result as JSON here")
    args = p.parse_args(argv)
    if args.out:
        check_output_file(args.out)
    result = compare_groups(args.a, args.b, args.seed)
    print(to_markdown(result))
    if args.out:
        write_text_atomic(args.out, json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
