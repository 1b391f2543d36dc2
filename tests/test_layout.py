"""The package's layout: subpackages by concept, imports flowing one way.

model <- controllers <- sim <- margins <- {tuning, reports, identification} <- cli (and the
public API in __init__): the gate (tuning/check) asks the margins. The base modules (errors,
display, outdir, version, _numba_cache, defaults, phases) import nothing of the package's
concepts. Read from the source's import statements (ast), not by importing anything.
"""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "tunebench"
BASE = ("errors", "display", "outdir", "version", "_numba_cache", "defaults", "phases")
LAYERS = {
    **dict.fromkeys(BASE, 0),
    "model": 1,
    "controllers": 2,
    "sim": 3,
    "margins": 4,
    "tuning": 5,
    "reports": 5,
    "identification": 5,
    "pages": 6,
    "cli": 7,
    "__init__": 7,
    "__main__": 8,
}


def _concept(module: str) -> str:
    """``tunebench.sim.batch`` -> ``sim``; ``tunebench`` -> ``__init__``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _imports(path: Path) -> list[tuple[str, int]]:
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("tunebench"):
            if node.module == "tunebench":
                found += [(f"tunebench.{a.name}", node.lineno) for a in node.names]
            else:
                found.append((node.module, node.lineno))
        elif isinstance(node, ast.Import):
            found += [(a.name, node.lineno) for a in node.names if a.name.startswith("tunebench")]
    return found


MODULES = sorted(PACKAGE.rglob("*.py"))


def test_every_module_belongs_to_a_known_concept():
    for path in MODULES:
        parts = path.relative_to(PACKAGE).with_suffix("").parts
        assert parts[0] in LAYERS, f"{path}: not in a known subpackage or base module"


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_flow_one_way(path):
    mine = path.relative_to(PACKAGE).with_suffix("").parts[0]
    for module, line in _imports(path):
        other = _concept(module)
        if other == "__version__":
            other = "__init__"
        assert other in LAYERS, f"{path}:{line} imports {module}, of no known concept"
        if other == mine or (other in BASE and mine in BASE):
            continue  # within a concept, and among the base modules
        assert LAYERS[other] < LAYERS[mine], f"{path}:{line} imports {module} ({other}) upward"


def test_the_layer_check_sees_an_upward_import(tmp_path):
    """The check above can fail: a model module importing the simulator is caught."""
    bad = tmp_path / "plant.py"
    bad.write_text("from tunebench.sim.batch import simulate\n", encoding="utf-8")
    ((module, _),) = _imports(bad)
    assert LAYERS[_concept(module)] > LAYERS["model"]


def test_plots_does_not_import_bench():
    tree = ast.parse((PACKAGE / "reports" / "plots.py").read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            imported.add(node.module or "")
            imported.update(f"{node.module}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Import):
            imported.update(a.name for a in node.names)
    assert "tunebench.reports.bench" not in imported
