"""The tree reads bottom to top as the layers, no import runs upward, and no imports form a cycle.

``mamtp.controllers`` (``mamtp.controllers.atomic``, the atomic write, at its bottom) <-
``mamtp_mj.files`` <- ``mamtp_mj.config`` <- ``mamtp_mj.task`` <- ``mamtp_mj.rules`` <-
``mamtp_mj.episode`` <- ``mamtp_mj.sim2d`` <- ``mamtp_mj.sim3d`` <- ``mamtp_mj.evaluation`` (and
the PettingZoo adapter, and the package facade ``mamtp_mj``) <- ``mamtp.training`` <- ``mamtp``
(command line, benchmarks, studies). The folders ``controllers/`` and ``training/`` are the
packages ``mamtp.controllers`` and ``mamtp.training`` (pyproject.toml's package-dir).
A module may import its own layer and the layers below it, never one above. Within a layer the
modules' imports form no cycle. Function-local (lazy) imports count for both rules: a lazy
import still runs the imported module, and a pair of modules that import each other, lazily or
not, is one module in two files. The edges are the modules an import statement names; the
parent packages Python also runs on the way are not edges of their own.
The tests only read the source tree; the probes parse source text given with a module name.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

# (module prefix, layer); the longest matching prefix decides
LAYERS = {
    "mamtp.controllers": 0,  # mamtp.controllers.atomic: the atomic write, used by every layer
    "mamtp_mj.files": 1,  # writers and output checks on mamtp.controllers.atomic
    "mamtp_mj.config": 2,
    "mamtp_mj.task": 3,
    "mamtp_mj.rules": 4,
    "mamtp_mj.allocation": 4,
    "mamtp_mj.episode": 5,  # the task's episode: above the rules, below every dynamics
    "mamtp_mj.sim2d": 6,
    "mamtp_mj.sim3d": 7,
    "mamtp_mj.evaluation": 8,
    "mamtp_mj.pettingzoo_env": 8,
    "mamtp_mj": 8,  # the package facade (lazy public names)
    "mamtp.training": 9,
    "mamtp": 10,
}
# the folders of the import packages (pyproject.toml maps controllers/ and training/ into mamtp)
FOLDERS = {"mamtp.controllers": "controllers", "mamtp_mj": "mamtp_mj", "mamtp.training": "training",
           "mamtp": "mamtp"}


def layer_of(module: str) -> int | None:
    """The layer of a dotted module name of the project, or None for a third-party module."""
    matches = [p for p in LAYERS if module == p or module.startswith(p + ".")]
    return LAYERS[max(matches, key=len)] if matches else None


def module_name(path: Path) -> str:
    """The dotted import name of a project file (``training/run.py``: ``mamtp.training.run``)."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    package = next(name for name, folder in FOLDERS.items() if folder == parts[0])
    return ".".join([package, *parts[1:]])


def source_path(dotted: str) -> Path:
    """Where a dotted project name lives in the tree (a package folder, or a module less .py)."""
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):  # the longest package prefix with a folder of its own
        folder = FOLDERS.get(".".join(parts[:cut]))
        if folder is not None:
            return ROOT.joinpath(folder, *parts[cut:])
    return ROOT.joinpath(*parts)


def imported_modules(path: Path) -> list[tuple[int, str]]:
    """(line, dotted module) of every import in the file, submodules of ``from X import y`` included."""
    return imports_of(path.read_text(), module_name(path), path.name == "__init__.py", str(path))


def imports_of(source: str, module: str, is_package: bool = False,
               filename: str = "<probe>") -> list[tuple[int, str]]:
    """(line, dotted module) of every import in ``source``, the text of the module ``module``
    (a package's ``__init__`` when ``is_package``); relative imports resolved against it."""
    tree = ast.parse(source, filename=filename)
    package = module if is_package else module.rpartition(".")[0]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative import
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            out.append((node.lineno, base))
            out += [(node.lineno, f"{base}.{alias.name}") for alias in node.names
                    if _is_project_module(f"{base}.{alias.name}")]
    return out


def _is_project_module(dotted: str) -> bool:
    where = source_path(dotted)
    return where.with_suffix(".py").exists() or where.is_dir()


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle of ``graph`` (module -> the modules it imports) as ``[a, b, ..., a]``,
    or None when it has none. A depth-first search without recursion; edges to modules outside
    the graph are ignored."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    for root in sorted(graph):
        if root in state:
            continue
        path, stack = [root], [iter(sorted(graph[root]))]
        state[root] = 1
        while stack:
            nxt = next(stack[-1], None)
            if nxt is None:
                state[path.pop()] = 2
                stack.pop()
            elif nxt in graph and state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            elif nxt in graph and nxt not in state:
                state[nxt] = 1
                path.append(nxt)
                stack.append(iter(sorted(graph[nxt])))
    return None


def import_graph() -> dict[str, set[str]]:
    """Every project module -> the project modules it imports (itself left out)."""
    files = {module_name(p): p for p in project_files()}
    return {m: {t for _, t in imported_modules(p) if t in files and t != m} for m, p in files.items()}


def project_files() -> list[Path]:
    return sorted(p for folder in FOLDERS.values() for p in (ROOT / folder).rglob("*.py"))


def test_every_project_module_has_a_layer():
    missing = [module_name(p) for p in project_files() if layer_of(module_name(p)) is None]
    assert not missing, f"modules outside the layer table: {missing}"


def test_no_import_runs_upward():
    upward = []
    for path in project_files():
        own = layer_of(module_name(path))
        for line, target in imported_modules(path):
            theirs = layer_of(target)
            if theirs is not None and theirs > own:
                upward.append(f"{path.relative_to(ROOT)}:{line} ({module_name(path)}, layer {own}) "
                              f"imports {target} (layer {theirs})")
    assert not upward, "imports that run upward:\n" + "\n".join(upward)


def test_models_hold_only_mjcf_and_their_readme():
    kinds = {p.suffix for p in (ROOT / "models").iterdir() if p.is_file()}
    assert kinds <= {".xml", ".md", ".py"}, kinds
    code = [p for p in (ROOT / "models").glob("*.py") if p.name != "__init__.py"]
    assert not code, f"models/ is data: {code}"


@pytest.mark.parametrize("module, layer", [("mamtp_mj.rules.events", 4), ("mamtp.cli", 10),
                                           ("mamtp_mj", 8), ("mamtp.training.run", 9),
                                           ("mamtp.controllers.atomic", 0), ("numpy", None),
                                           ("mamtp_mjx", None), ("training.run", None)])
def test_layer_of_matches_the_longest_prefix(module, layer):
    assert layer_of(module) == layer


@pytest.mark.parametrize("path, module", [("training/run.py", "mamtp.training.run"),
                                          ("controllers/__init__.py", "mamtp.controllers"),
                                          ("mamtp/cli.py", "mamtp.cli"),
                                          ("mamtp_mj/rules/events.py", "mamtp_mj.rules.events")])
def test_folders_map_to_their_import_names_and_back(path, module):
    assert module_name(ROOT / path) == module
    where = ROOT / path
    assert source_path(module) == (where.parent if where.name == "__init__.py" else where.with_suffix(""))


PROBE = "def f():\n    from mamtp.training.run import train\n    return train\n"


def test_an_upward_import_is_caught():
    """A lazy import of the trainer from the rules' layer is found, with nothing written."""
    found = [t for _, t in imports_of(PROBE, "mamtp_mj.rules._layering_probe")
             if (layer_of(t) or 0) > layer_of("mamtp_mj.rules")]
    assert found == ["mamtp.training.run"]


def test_relative_imports_resolve_against_the_given_module():
    source = "from . import events\nfrom ..task import TaskConfig\n"
    assert [t for _, t in imports_of(source, "mamtp_mj.rules.probe")] == [
        "mamtp_mj.rules", "mamtp_mj.rules.events", "mamtp_mj.task"]
    assert [t for _, t in imports_of("from . import events\n", "mamtp_mj.rules", is_package=True)] == [
        "mamtp_mj.rules", "mamtp_mj.rules.events"]


def test_the_import_graph_has_no_cycle():
    cycle = find_cycle(import_graph())
    assert cycle is None, "modules that import each other: " + " -> ".join(cycle or [])


@pytest.mark.parametrize("graph, cycle", [
    ({"a": {"b"}, "b": {"c"}, "c": set()}, None),
    ({"a": {"b", "c"}, "b": {"c"}, "c": set()}, None),  # a diamond is no cycle
    ({"a": {"b"}, "b": {"a"}}, ["a", "b", "a"]),
    ({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}, ["a", "b", "c", "a"]),
    ({"x": {"y"}, "y": {"z"}, "z": {"y"}}, ["y", "z", "y"]),
    ({"a": {"numpy"}, "numpy": set()} | {"b": {"torch"}}, None),  # outside the graph: ignored
])
def test_find_cycle_on_made_up_graphs(graph, cycle):
    assert find_cycle(graph) == cycle


def test_find_cycle_on_a_long_chain_closed_at_its_end():
    """Deep graphs need no recursion; the cycle returned closes on the module it starts from."""
    n = 5000
    graph = {f"m{i:05d}": {f"m{i + 1:05d}"} for i in range(n)} | {f"m{n:05d}": {"m02500"}}
    cycle = find_cycle(graph)
    assert cycle is not None and cycle[0] == cycle[-1] == "m02500" and len(cycle) == n - 2500 + 2


def test_the_cli_cycle_of_old_would_be_caught():
    """The pair that used to import each other (lazily, both ways) is a cycle to the detector."""
    edges = {m: {t for _, t in imports_of(src, m)} for m, src in [
        ("mamtp.cli", "def build():\n    from mamtp.experiments.run import add_parser\n"),
        ("mamtp.experiments.run", "def add_parser():\n    from mamtp.cli import _positive_int\n")]}
    assert find_cycle(edges) == ["mamtp.cli", "mamtp.experiments.run", "mamtp.cli"]
