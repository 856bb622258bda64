"""``mamtp train``'s ``--set``: a plain ``FIELD`` or ``task.FIELD`` is a task field, ``train.FIELD``
a field of the config's ``[train]`` table (the sweep's spelling)."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

from mamtp.cli_args import CliError
from mamtp_mj.task import parse_value

PREFIXES = ("task", "train")


def split_overrides(items: Iterable[str]) -> tuple[list[str], dict[str, Any]]:
    """(the task's ``FIELD=VALUE`` items, the train fields -> values) of ``--set`` items; an
    unknown train field or prefix is a one-line error naming it."""
    from mamtp.training.config import TRAIN_FIELDS, TRAIN_TABLE

    task: list[str] = []
    train: dict[str, Any] = {}
    for item in items:
        key, eq, text = item.partition("=")
        prefix, dot, name = key.strip().partition(".")
        if not dot:
            task.append(item)  # a plain task field (parse_overrides checks it)
        elif prefix not in PREFIXES or not name or not eq:
            raise CliError(f"--set {item!r} is not allowed: must be FIELD=VALUE or task.FIELD=VALUE "
                           "(a task field) or train.FIELD=VALUE")
        elif prefix == "task":
            task.append(f"{name}={text}")
        elif name not in TRAIN_FIELDS:
            raise TRAIN_TABLE.unknown_key_error(name, f"--set {item!r}")
        else:
            train[name] = parse_value(text)
    return task, train


def config_with_train(config: str | Path, train: dict[str, Any]) -> str | Path | dict[str, Any]:
    """The training config ``config`` (a TOML path) with ``train`` over its ``[train]`` table:
    the path itself when ``train`` is empty, else the parsed tables, checked (the file first)."""
    if not train:
        return config
    from mamtp.training.config import load_config, read_tables

    load_config(config)  # the file's own errors first, naming it
    raw = read_tables(config)  # over its base, if it names one
    merged = {**raw, "train": {**raw.get("train", {}), **train}}
    load_config(merged)  # then the overrides' values, before anything is created
    return merged
