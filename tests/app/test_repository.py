"""The repository stands alone: its text refers to nothing outside it, every repository path
it names exists, and every ``docs/design.md §N`` citation names a section of that page.

Files checked: those git lists (tracked, plus new files not ignored) whose names end in one of
``TEXT_SUFFIXES``. Each failure lists ``file:line: token``.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from functools import lru_cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SELF = Path(__file__).resolve().relative_to(ROOT).as_posix()
TEXT_SUFFIXES = (".py", ".md", ".toml", ".cff", ".xml", ".txt", ".cfg", ".yml", ".yaml")

# (a) references that leave the repository
# "../" followed by a path character: a path relative to a folder outside the checkout
PARENT_PATH = re.compile(r"(?<![\w.])\.\./[\w.~-]")
# an absolute path: "/" at the start of a token (not after a word character, ".", ":", "/",
# "~", "-" or a closing bracket, so URLs, units such as m/s, home-relative ~/.cache paths and
# names built as f"{name}/root/" do not count), then a name and a further "/"
ABSOLUTE_PATH = re.compile(r"(?<![\w.:/~<>\-)\]}])/[A-Za-z_][\w.-]*/")
# /tmp/ is allowed only in Python code that makes temporary files
TEMP_USE = re.compile(r"\btempfile\b|\btmp_path\b")
# documents that are not part of the repository (the strings are split so that this file
# does not match itself)
FORBIDDEN = tuple(re.compile(p) for p in (
    re.escape("shared" + "/spec"),
    re.escape("DESIGN" + ".md"),
    re.escape("paper" + ".txt"),
    "DESIGN" + r" \d",
))

# (b) repository paths: a top-level folder, then path characters, ending in a known extension
TOP_FOLDERS = ("docs", "mamtp_mj", "mamtp", "training", "controllers", "models", "configs",
               "results", "tests", "examples")
PATH_EXTENSIONS = ("py", "md", "toml", "xml", "json", "png", "csv", "pt", "mp4", "txt")
REPO_PATH = re.compile(
    r"(?<![\w./\-])(?:" + "|".join(TOP_FOLDERS) + r")/[\w./*<>{}\-]+")
PATH_END = re.compile(r"\.(?:" + "|".join(PATH_EXTENSIONS) + r")$")
# placeholders and globs, not real files
PLACEHOLDER_MARKS = ("*", "<", "{", "NAME", "...")

# (c) citations of docs/design.md sections
DESIGN_DOC = "docs/design.md"
CITATION = re.compile(r"docs/design\.md`?\s*((?:§\s?\d+(?:\.\d+)?(?:\s*(?:,|and|to|or)\s*)?)+)")
SECTION_NUMBER = re.compile(r"§\s?(\d+(?:\.\d+)?)")
HEADING = re.compile(r"^#{2,3}\s+(\d+(?:\.\d+)?)\.?\s", re.MULTILINE)


@lru_cache(maxsize=1)
def repository_files() -> tuple[str, ...]:
    """Repository-relative paths of the files git knows (tracked, or new and not ignored)."""
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    out = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"],
        cwd=ROOT, capture_output=True, check=True, text=True).stdout
    return tuple(sorted(p for p in set(out.split("\0")) if p and (ROOT / p).is_file()))


def text_files() -> list[tuple[str, list[str]]]:
    """(path, lines) of every checked text file."""
    out = []
    for path in repository_files():
        if path.endswith(TEXT_SUFFIXES):
            text = (ROOT / path).read_text(encoding="utf-8", errors="replace")
            out.append((path, text.splitlines()))
    return out


def report(what: str, hits: list[str]) -> str:
    return f"{len(hits)} {what}:\n" + "\n".join(hits)


def test_no_reference_outside_the_repository():
    hits = []
    for path, lines in text_files():
        if path == SELF:
            continue
        temp_ok = path.endswith(".py") and TEMP_USE.search("\n".join(lines)) is not None
        for number, line in enumerate(lines, 1):
            for pattern in (PARENT_PATH, ABSOLUTE_PATH, *FORBIDDEN):
                for match in pattern.finditer(line):
                    token = line[match.start():].split()[0] if line[match.start():].split() else ""
                    if pattern is ABSOLUTE_PATH and match.group() == "/tmp/" and temp_ok:
                        continue
                    hits.append(f"{path}:{number}: {token or match.group()}")
    assert not hits, report("references to something outside the repository", hits)


# a path cited at a commit as git names it, COMMIT:PATH (`git show 977c9c0:PATH`): it must exist there
AT_COMMIT = re.compile(r"\b([0-9a-f]{7,40}):$")


def mentioned_paths(line: str) -> list[str]:
    """Repository paths with a file extension named on one line, placeholders left out; a path
    cited at a commit comes as ``COMMIT:PATH``."""
    out = []
    for match in REPO_PATH.finditer(line):
        token = match.group().rstrip(".")
        if any(mark in token for mark in PLACEHOLDER_MARKS) or not PATH_END.search(token):
            continue
        at = AT_COMMIT.search(line[:match.start()])
        out.append(f"{at.group(1)}:{token}" if at else token)
    return out


def exists_at_commit(spec: str) -> bool:
    return subprocess.run(["git", "cat-file", "-e", spec], cwd=ROOT, capture_output=True).returncode == 0


@lru_cache(maxsize=1)
def full_history() -> bool:
    """Whether the checkout has its history (a shallow clone cannot check COMMIT:PATH citations)."""
    out = subprocess.run(["git", "rev-parse", "--is-shallow-repository"], cwd=ROOT,
                         capture_output=True, text=True)
    return out.returncode == 0 and out.stdout.strip() == "false"


def test_mentioned_repository_paths_exist():
    files = set(repository_files())
    hits = []
    for path, lines in text_files():
        for number, line in enumerate(lines, 1):
            for token in mentioned_paths(line):
                if ":" in token:
                    found = exists_at_commit(token) or not full_history()
                else:
                    found = token in files or (ROOT / token).exists()
                if not found:
                    hits.append(f"{path}:{number}: {token}")
    assert not hits, report("mentioned paths that do not exist", hits)


def design_sections() -> set[str]:
    text = (ROOT / DESIGN_DOC).read_text(encoding="utf-8")
    return set(HEADING.findall(text))


def test_design_citations_name_existing_sections():
    sections = design_sections()
    assert {"1", "2", "3", "5", "6", "7", "8"} <= sections, sorted(sections)
    hits = []
    for path, lines in text_files():
        for number, line in enumerate(lines, 1):
            cited = [s for m in CITATION.finditer(line) for s in SECTION_NUMBER.findall(m.group(1))]
            if path == DESIGN_DOC:  # the page's own cross-references: every "§N" on it
                cited = SECTION_NUMBER.findall(line)
            hits.extend(f"{path}:{number}: §{s}" for s in cited if s not in sections)
    assert not hits, report("citations of docs/design.md sections that do not exist", hits)


def test_the_rules_catch_what_they_are_for():
    """The patterns find the references they exist to find, and pass the ones they allow."""
    assert PARENT_PATH.search("see ../" + "shared/x.txt")
    assert ABSOLUTE_PATH.search("read /" + "work/main/README.md")
    assert not ABSOLUTE_PATH.search("speed in m/s/ and https://doi.org/10.3390/x and ~/.cache/m/")
    assert not ABSOLUTE_PATH.search('f"{name}/root/"')
    assert mentioned_paths("`mamtp_mj/sim2d/pursuit2d.py`.") == ["mamtp_mj/sim2d/pursuit2d.py"]
    assert mentioned_paths("results/sim2sim_*/x.json configs/NAME.toml runs/a/b.pt") == []
    assert mentioned_paths("docs/") == []
    old = "configs" + "/train/x.toml"  # split, so that this file does not cite it
    assert mentioned_paths(f"git show 977c9c0:{old}") == [f"977c9c0:{old}"]
    assert mentioned_paths(f"see 977c9c0: {old}") == [old]
    cited = [s for m in CITATION.finditer("docs/design.md §3 and §8, docs/design.md §3.2")
             for s in SECTION_NUMBER.findall(m.group(1))]
    assert cited == ["3", "8", "3.2"]


def test_a_path_at_a_commit_is_looked_up_there():
    repository_files()  # skips outside a git checkout
    if not full_history():
        pytest.skip("a shallow clone")
    assert exists_at_commit("977c9c0:" + "configs/train/3v3_dao_matd3_margin" + ".toml")
    assert not exists_at_commit("977c9c0:" + "configs/train/x" + ".toml")
