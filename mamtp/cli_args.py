"""The command line's parser class and argument types, shared by :mod:`mamtp.cli` and the
subcommands registered from other modules (:mod:`mamtp.experiments.run`), which import this
module rather than each other."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import Any, NoReturn


class CliError(Exception):
    """A user error: printed as one line, exit code 2."""


class _HelpWithDefaults(argparse.ArgumentDefaultsHelpFormatter):
    """Help that shows each flag's default, except where there is none to show."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.default is None or action.default is False or action.default == []:
            return action.help
        return super()._get_help_string(action)


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (no usage block) and whose help shows
    every flag's default."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", _HelpWithDefaults)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        raise CliError(message)


def int_at_least(minimum: int) -> Callable[[str], int]:
    """An argparse type: an integer >= ``minimum``, else a one-line error naming the value."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{value} is not allowed: must be at least {minimum}")
        return value

    parse.__name__ = f"integer >= {minimum}"
    return parse


positive_int = int_at_least(1)
seed_int = int_at_least(0)


def add_ray_arguments(parser: argparse.ArgumentParser, local: str) -> None:
    """``--workers`` and ``--address``, the Ray flags of ``sweep`` and ``experiment``; ``local``
    says what runs without an address (the help's last words)."""
    parser.add_argument("--workers", type=positive_int, default=None,
                        help="local Ray worker CPUs (none: the machine's cores)")
    parser.add_argument("--address", metavar="ADDR", default=None,
                        help=f"a running Ray cluster (or RAY_ADDRESS); none: {local}")
