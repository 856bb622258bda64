"""The notebook (docs/notebook/): every entry names its date, the commit that committed its
results, its command, its result folder and its decision; the date is the commit's; the index
lists every entry once; the trainer's reference links only entries that exist."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
NOTEBOOK = ROOT / "docs" / "notebook"
INDEX = NOTEBOOK / "README.md"
FIELDS = ("date", "commit", "command", "results", "decision")
ENTRY_NAME = re.compile(r"^(\d{4}-\d{2}-\d{2})-[a-z0-9-]+\.md$")
ENTRY_LINK = re.compile(r"docs/notebook/([\w-]+\.md)")


def entries() -> list[Path]:
    return sorted(p for p in NOTEBOOK.glob("*.md") if p != INDEX)


def header(path: Path) -> dict[str, str]:
    """The ``| field | value |`` rows of an entry's header table."""
    rows = re.findall(r"^\| (\w+) \| (.+) \|$", path.read_text(encoding="utf-8"), flags=re.M)
    return {k: v for k, v in rows if k in FIELDS}


def git(*args: str) -> str:
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    if subprocess.run(["git", "rev-parse", "--is-shallow-repository"], cwd=ROOT,
                      capture_output=True, text=True).stdout.strip() == "true":
        pytest.skip("a shallow clone lacks the history the entries cite")
    return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True,
                          check=True).stdout.strip()


def test_there_are_entries():
    assert len(entries()) >= 15


@pytest.mark.parametrize("path", entries(), ids=lambda p: p.name)
def test_each_entry_has_its_header(path: Path):
    assert ENTRY_NAME.match(path.name), path.name
    fields = header(path)
    assert sorted(fields) == sorted(FIELDS), fields
    assert fields["date"] == ENTRY_NAME.match(path.name).group(1)
    assert path.read_text(encoding="utf-8").startswith("# ")
    assert fields["command"].startswith("`") and len(fields["command"]) > 10


@pytest.mark.parametrize("path", entries(), ids=lambda p: p.name)
def test_each_entry_cites_a_commit_of_its_date(path: Path):
    commit = re.fullmatch(r"`([0-9a-f]{7,40})`.*", header(path)["commit"]).group(1)
    assert git("log", "-1", "--format=%ad", "--date=short", commit) == header(path)["date"]


@pytest.mark.parametrize("path", entries(), ids=lambda p: p.name)
def test_each_entry_names_result_folders_that_exist(path: Path):
    results = header(path)["results"]
    if results.startswith("none committed"):
        return
    first = re.match(r"([\w./*-]+)", results).group(1)
    assert list(ROOT.glob(first.rstrip("/"))), f"{path.name}: {first} matches nothing"


def test_the_index_lists_every_entry_once():
    links = re.findall(r"\]\(([\w-]+\.md)\)", INDEX.read_text(encoding="utf-8"))
    assert sorted(links) == [p.name for p in entries()]


def test_links_into_the_notebook_name_entries_that_exist():
    names = {p.name for p in entries()} | {INDEX.name}
    missing = []
    for page in [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]:
        for name in ENTRY_LINK.findall(page.read_text(encoding="utf-8")):
            if name not in names:
                missing.append(f"{page.relative_to(ROOT)}: {name}")
    assert missing == []
