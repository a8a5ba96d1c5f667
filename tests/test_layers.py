"""The package layers (issue #8): a module imports only from its own layer or below, lazily
or not, and only the CLI imports typer.

    cli -> experiments -> training -> agent | torcs | plots -> db -> common -> paths, machine
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "torcs_lab"
RANK = {"cli": 6, "experiments": 5, "training": 4, "agent": 3, "torcs": 3, "plots": 3, "db": 2,
        "common": 1, "paths": 0, "machine": 0}


def _imports(path: Path) -> list[str]:
    out = []
    for node in ast.walk(ast.parse(path.read_text())):  # function bodies too: lazy imports
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append(node.module)
    return out


def test_every_import_goes_down_the_layers() -> None:
    wrong = []
    modules = sorted(PACKAGE.rglob("*.py"))
    assert len(modules) > 40
    for path in modules:
        layer = path.relative_to(PACKAGE).parts[0].removesuffix(".py")
        if layer not in RANK:
            continue
        for name in _imports(path):
            parts = name.split(".")
            if parts[0] == "typer" and layer != "cli":
                wrong.append(f"{path.relative_to(PACKAGE)} imports {name} (only cli may)")
            if parts[0] == "torcs_lab" and len(parts) > 1 and parts[1] in RANK:
                dep = parts[1]
                if dep != layer and RANK[dep] >= RANK[layer]:
                    wrong.append(f"{path.relative_to(PACKAGE)} ({layer}) imports {name}")
    assert wrong == []
