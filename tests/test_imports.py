"""The import graph of the project's own modules, read from the source (top-level and function-level
imports alike): layers import only downwards, and no two modules import each other."""

from __future__ import annotations

import ast
from pathlib import Path

CHECKOUT = Path(__file__).resolve().parents[1]
#: Lower layers first: a module may import its own layer and those before it.
LAYERS = ("ugg", "schemas", "workers", "orchestration", "pipeline")


def import_graph(root: Path = CHECKOUT) -> dict[str, set[str]]:
    """Module name → the project modules it imports (a package's own submodules importing it aside)."""
    files = {}
    for layer in LAYERS:
        for path in (root / layer).rglob("*.py"):
            name = ".".join(path.relative_to(root).with_suffix("").parts)
            files[name.removesuffix(".__init__")] = path
    graph = {}
    for name, path in files.items():
        imported = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [node.module, *(f"{node.module}.{alias.name}" for alias in node.names)]
            elif isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            else:
                continue
            imported |= {t for t in targets if t in files and t != name and not name.startswith(t + ".")}
        graph[name] = imported
    return graph


def mutual_imports(graph: dict[str, set[str]]) -> list[tuple[str, str]]:
    return sorted({tuple(sorted((a, b))) for a, targets in graph.items() for b in targets if a in graph[b]})


def test_no_two_modules_import_each_other():
    graph = import_graph()
    assert len(graph) > 100 and mutual_imports(graph) == []


def test_layers_import_only_downwards():
    rank = {layer: i for i, layer in enumerate(LAYERS)}
    upwards = [f"{a} -> {b}" for a, targets in import_graph().items() for b in targets
               if rank[b.split(".")[0]] > rank[a.split(".")[0]]]
    assert upwards == []


def test_the_check_sees_a_cycle_inside_a_function(tmp_path):
    (tmp_path / "workers").mkdir()
    (tmp_path / "workers" / "a.py").write_text("from workers.b import thing\n")
    (tmp_path / "workers" / "b.py").write_text("def later():\n    from workers import a\n")
    assert mutual_imports(import_graph(tmp_path)) == [("workers.a", "workers.b")]
