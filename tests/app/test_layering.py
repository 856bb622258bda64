"""The tree reads bottom to top as the layers, and no import runs upward.

``mamtp_mj.files`` (atomic writes) <- ``controllers`` <- ``mamtp_mj.config`` <- ``mamtp_mj.task``
<- ``mamtp_mj.rules`` <- ``mamtp_mj.sim2d`` <- ``mamtp_mj.sim3d`` <- ``mamtp_mj.evaluation`` (and
the PettingZoo adapter, and the package facade ``mamtp_mj``) <- ``training`` <- ``mamtp``
(command line, benchmarks, studies).
A module may import its own layer and the layers below it, never one above; function-local
(lazy) imports count too.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

# (module prefix, layer); the longest matching prefix decides
LAYERS = {
    "mamtp_mj.files": 0,  # atomic writes: imports nothing of the project, used by every layer
    "controllers": 1,
    "mamtp_mj.config": 2,
    "mamtp_mj.task": 3,
    "mamtp_mj.rules": 4,
    "mamtp_mj.allocation": 4,
    "mamtp_mj.episode": 4.5,  # the task's episode: above the rules, below every dynamics
    "mamtp_mj.sim2d": 5,
    "mamtp_mj.sim3d": 6,
    "mamtp_mj.evaluation": 7,
    "mamtp_mj.pettingzoo_env": 7,
    "mamtp_mj": 7,  # the package facade (lazy public names)
    "training": 8,
    "mamtp": 9,
}
PACKAGES = ("controllers", "mamtp_mj", "training", "mamtp")


def layer_of(module: str) -> int | None:
    """The layer of a dotted module name of the project, or None for a third-party module."""
    matches = [p for p in LAYERS if module == p or module.startswith(p + ".")]
    return LAYERS[max(matches, key=len)] if matches else None


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imported_modules(path: Path) -> list[tuple[int, str]]:
    """(line, dotted module) of every import in the file, submodules of ``from X import y`` included."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = module_name(path) if path.name == "__init__.py" else module_name(path).rpartition(".")[0]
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
                    if (ROOT / Path(*f"{base}.{alias.name}".split("."))).with_suffix(".py").exists()
                    or (ROOT / Path(*f"{base}.{alias.name}".split("."))).is_dir()]
    return out


def project_files() -> list[Path]:
    return sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py"))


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


@pytest.mark.parametrize("module, layer", [("mamtp_mj.rules.events", 4), ("mamtp.cli", 9),
                                           ("mamtp_mj", 7), ("numpy", None), ("mamtp_mjx", None)])
def test_layer_of_matches_the_longest_prefix(module, layer):
    assert layer_of(module) == layer


def test_an_upward_import_is_caught():
    probe = ROOT / "mamtp_mj" / "rules" / "_layering_probe.py"
    probe.write_text("def f():\n    from training.run import train\n    return train\n")
    try:
        found = [t for _, t in imported_modules(probe) if (layer_of(t) or 0) > layer_of("mamtp_mj.rules")]
    finally:
        probe.unlink()
    assert found == ["training.run"]
