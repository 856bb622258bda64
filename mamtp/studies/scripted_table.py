"""The scripted pure-pursuit pursuer's table (README): 3v3 and 6v6, repulsive evaders, relative
speed 0.8 and 1.0, under each allocation strategy; 500 episodes each, seed 0.

Each cell is what ``mamtp eval --policy pursuit --set n_pursuers=N --set n_evaders=N
--set relative_speed=S --set allocation=A --episodes 500 --seed 0 --json`` prints.
Run: ``python -m mamtp.studies.scripted_table > results/scripted_pursuit.md``.
"""

from __future__ import annotations

from mamtp_mj.evaluation.episodes import evaluate_2d
from mamtp_mj.evaluation.scripted import pure_pursuit_policy
from mamtp_mj.task import Allocation, TaskConfig

EPISODES = 500


def main() -> None:
    print("| team | relative speed | allocation | success | mean steps (successes) | collision "
          "| timeout | per-pursuer return |")
    print("|---|---|---|---|---|---|---|---|")
    for n in (3, 6):
        for speed in (0.8, 1.0):
            # the paper's strategies (policy3-no allocates as policy3-sample; focus is beyond it)
            for strategy in (a for a in Allocation if a not in (Allocation.POLICY3_NO, Allocation.FOCUS)):
                task = TaskConfig(n_pursuers=n, n_evaders=n, relative_speed=speed,
                                  allocation=strategy.value)
                r = evaluate_2d(task, pure_pursuit_policy(task), EPISODES, seed=0)
                steps = "-" if r["mean_steps_success"] is None else f"{r['mean_steps_success']:.1f}"
                ret = ", ".join(f"{x:.0f}" for x in r["per_pursuer_return"])
                print(f"| {n}v{n} | {speed} | {strategy.value} | {r['success_rate']:.3f} | {steps} | "
                      f"{r['collision_rate']:.3f} | {r['timeout_rate']:.3f} | {ret} |", flush=True)


if __name__ == "__main__":
    main()
