"""A training run that kills itself with SIGKILL at a chosen moment (tests/training/
test_exact_resume.py runs it in a subprocess).

    python resume_child.py SPEC.json

SPEC: ``task`` and ``train`` (config tables), ``dirs`` (run folders; more than one: seeds side
by side), ``seeds``, ``resume`` (continue ``dirs``), ``kill`` (where) and ``at`` (the episode
from which on it kills), where kill is one of

* ``after_step``: right after a step's evaluation and checkpoint (between checkpoints);
* ``before_step``: at a step's end, before its evaluation and checkpoint;
* ``sigterm``: a SIGTERM (not a kill) right after a step: the run checkpoints mid-schedule
  and stops with ``KeyboardInterrupt``;
* ``in_evaluation``: inside an evaluation, once its metrics row, snapshot and best policy are
  written, before the step's checkpoint;
* ``in_pair``: while writing a checkpoint pair, its replay written, its checkpoint not;
* ``in_rotation``: while rotating a pair, once the new checkpoint is ``checkpoint.pt`` and its
  replay still ``replay.new.pt``.
"""

from __future__ import annotations

import json
import os
import signal
import sys
from pathlib import Path
from typing import Any

from mamtp.training import checkpoint, run, side_by_side
from mamtp.training.config import load_config


def _die() -> None:
    os.kill(os.getpid(), signal.SIGKILL)


def _arm(kill: str, at: int) -> None:
    """Wrap the functions the loop calls so that the run dies at ``kill`` from episode ``at``."""
    def due(r: Any) -> bool:
        return r.state.episode >= at

    if kill in ("after_step", "before_step", "sigterm"):
        inner, sent = run.end_of_step, []

        def end_of_step(r: Any, evaluate_fn: Any) -> bool:
            if kill == "before_step" and due(r):
                _die()
            done = inner(r, evaluate_fn)
            if kill == "after_step" and due(r):
                _die()
            if kill == "sigterm" and due(r) and not sent:
                sent.append(r.state.episode)
                os.kill(os.getpid(), signal.SIGTERM)
            return done

        run.end_of_step = side_by_side.end_of_step = end_of_step
    elif kill == "in_evaluation":
        inner_eval = run.evaluate

        def evaluate(r: Any, evaluate_fn: Any) -> dict:
            row = inner_eval(r, evaluate_fn)
            if due(r):
                _die()
            return row

        run.evaluate = evaluate
    elif kill in ("in_pair", "in_rotation"):
        inner_save, inner_replace = checkpoint.save_atomic, os.replace
        armed = {"on": False}

        def save_training(path_dir: Any, state: Any, *args: Any, **kw: Any) -> None:
            armed["on"] = state.episode >= at
            inner_training(path_dir, state, *args, **kw)

        def save_atomic(obj: Any, path: Any) -> None:
            if armed["on"] and kill == "in_pair" and Path(path).name == "checkpoint.new.pt":
                _die()
            inner_save(obj, path)

        def replace(src: Any, dst: Any) -> None:
            inner_replace(src, dst)
            if (armed["on"] and kill == "in_rotation" and Path(dst).name == "checkpoint.pt"
                    and Path(src).name == "checkpoint.new.pt"):
                _die()

        inner_training = checkpoint.save_training
        checkpoint.save_atomic, checkpoint.os.replace = save_atomic, replace
        run.save_training = save_training
    else:
        raise SystemExit(f"unknown kill {kill!r}")


def main(spec_path: str) -> None:
    spec = json.loads(Path(spec_path).read_text())
    _arm(spec["kill"], int(spec["at"]))
    dirs = spec["dirs"]
    config = None if spec["resume"] else load_config({"task": spec["task"],
                                                      "train": spec["train"]})
    if len(dirs) > 1:
        side_by_side.train_side_by_side(config, dirs, spec["seeds"], resume=spec["resume"])
    elif spec["resume"]:
        run.train(None, resume=dirs[0], progress=False)
    else:
        run.train(config, dirs[0], seed=spec["seeds"][0], progress=False)


if __name__ == "__main__":
    try:
        main(sys.argv[1])
    except KeyboardInterrupt:
        sys.exit(130)
