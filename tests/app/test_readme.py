"""The README is the product's front page: its Python examples run as written, install, quick
start and the command table come first, the test command is the one CI runs, every command of
the CLI is in the table, and no example writes into the repository root."""

from __future__ import annotations

import argparse
import re
import shlex
import tomllib
from pathlib import Path

import pytest

from mamtp.cli import build_parser

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
MAX_LINES = 260  # "at most about 250 lines"
FIRST_SCREEN = 60  # install, quick start and the command table start within these lines
TEST_COMMAND = "python -m pytest"


def text() -> str:
    return README.read_text(encoding="utf-8")


def python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", text(), flags=re.S)


def bash_blocks(source: str) -> list[str]:
    return re.findall(r"```bash\n(.*?)```", source, flags=re.S)


def section(heading: str) -> str:
    """The text of the README section ``## heading``, up to the next ``## `` heading."""
    match = re.search(rf"^## {re.escape(heading)}\n(.*?)(?=^## |\Z)", text(), flags=re.S | re.M)
    assert match, f"the README has no section '## {heading}'"
    return match.group(1)


def commands(block: str) -> list[str]:
    """The command lines of a bash block, comments stripped."""
    return [line.split("#")[0].strip() for line in block.splitlines() if line.split("#")[0].strip()]


def test_the_readme_has_python_examples():
    assert len(python_blocks()) >= 2


@pytest.mark.parametrize("index", range(len(python_blocks())))
def test_each_python_example_runs(index):
    exec(compile(python_blocks()[index], f"README.md python block {index}", "exec"), {})


def test_it_is_a_front_page():
    lines = text().splitlines()
    assert len(lines) <= MAX_LINES, f"README.md has {len(lines)} lines, more than {MAX_LINES}"
    headings = {line[3:]: number for number, line in enumerate(lines, 1) if line.startswith("## ")}
    for heading in ("Install", "Quick start", "Commands"):
        assert headings.get(heading, FIRST_SCREEN + 1) <= FIRST_SCREEN, (heading, headings)
    assert headings["Install"] < headings["Quick start"] < headings["Commands"]


def test_the_install_names_the_python_version_and_both_torch_builds():
    install = section("Install")
    required = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["requires-python"]
    assert required.startswith(">="), required
    assert f"Python {required[2:]} or newer" in install
    assert "venv" in install
    assert 'pip install "torch==2.13.0" -e ".[dev]"' in commands(bash_blocks(install)[0])
    assert "GPU" in install and "CUDA" in install
    assert ".[dev,sb3]" in install


def test_the_quick_start_is_the_demo_and_the_command_ci_runs():
    quick = commands(bash_blocks(section("Quick start"))[0])
    assert quick == ["mamtp demo", TEST_COMMAND]
    ci = commands((ROOT / ".ci" / "run").read_text())
    assert ci[-1] == TEST_COMMAND, "CI runs the README's test command"
    assert f'{TEST_COMMAND} -m "not slow"' in section("Quick start")


def cli_commands() -> dict[str, list[str]]:
    """Every subcommand of ``mamtp``, each with the choices of its positional arguments."""
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    out = {}
    for name, p in sub.choices.items():
        out[name] = [c for a in p._actions if not a.option_strings and a.choices for c in a.choices]
    return out


def test_the_command_table_lists_every_command_and_choice():
    rows = [line for line in section("Commands").splitlines() if line.startswith("| `mamtp ")]
    first_cells = [re.split(r"(?<!\\)\|", row)[1] for row in rows]  # "\|" inside a cell
    for name, choices in cli_commands().items():
        cell = next((c for c in first_cells if c.strip().startswith(f"`mamtp {name}")), None)
        assert cell is not None, f"the command table has no row for mamtp {name}"
        if name == "bench":  # each benchmark by name
            assert [c for c in choices if c not in cell] == [], cell


def out_values(source: str) -> list[str]:
    """The value of every ``--out`` in the bash blocks and inline code of a text."""
    spans = bash_blocks(source) + re.findall(r"`([^`\n]*--out[^`\n]*)`", source)
    values = []
    for span in spans:
        for line in commands(span):
            words = shlex.split(line.replace("\\|", "|"))
            values += [words[i + 1] for i, w in enumerate(words[:-1]) if w == "--out"]
    return values


def is_placeholder(value: str) -> bool:
    return value.split(".")[0].isupper()


def test_no_example_writes_into_the_repository_root():
    readme = [v for v in out_values(text()) if not is_placeholder(v)]
    assert readme, "the README shows where outputs go"
    assert [v for v in readme if not v.startswith(("runs/", "results/"))] == []
    for page in sorted((ROOT / "docs").rglob("*.md")):
        root_level = [v for v in out_values(page.read_text(encoding="utf-8"))
                      if not is_placeholder(v) and "/" not in v.rstrip("/")]
        assert root_level == [], f"{page.relative_to(ROOT)}: --out {root_level}"


def test_the_rules_catch_what_they_are_for():
    assert out_values("`mamtp render --out fast.mp4`") == ["fast.mp4"]
    assert out_values("```bash\nmamtp train C --out runs/x   # --out y\n```") == ["runs/x"]
    assert is_placeholder("DIR") and is_placeholder("FILE.mp4") and not is_placeholder("runs/DIR")
    assert commands("a  # b\n\n  c d\n") == ["a", "c d"]


def table_rows_of_wrong_width(source: str) -> list[str]:
    """Rows of the markdown tables whose cell count differs from their header's (an unescaped
    ``|`` inside a cell splits it)."""
    bad, width = [], None
    for line in source.splitlines():
        if not line.startswith("|"):
            width = None
            continue
        cells = len(re.split(r"(?<!\\)\|", line.strip())) - 2
        if width is None:
            width = cells
        elif cells != width:
            bad.append(line[:80])
    return bad


def test_every_table_row_has_its_header_width():
    pages = [README, *sorted((ROOT / "docs").rglob("*.md"))]
    bad = {p.name: rows for p in pages if (rows := table_rows_of_wrong_width(p.read_text(encoding="utf-8")))}
    assert bad == {}
    assert table_rows_of_wrong_width("| a | b |\n|---|---|\n| `x \\| y` | z |\n") == []
    assert table_rows_of_wrong_width("| a | b |\n|---|---|\n| `x | y` | z |\n") == ["| `x | y` | z |"]
