"""The rooms of the package: which may import a CAD kernel, and that no two modules import each other."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "thicklayer"
KERNELS = ("cadquery", "OCP", "manifold3d", "trimesh", "FreeCAD", "Part")


def _imported_roots(path: Path) -> set[str]:
    """Top-level names of every absolute import in a module, at any depth (lazy imports too)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out


def test_only_the_kernel_imports_a_cad_kernel():
    outside = [p for p in PACKAGE.rglob("*.py") if "kernel" not in p.relative_to(PACKAGE).parts]
    assert len(outside) > 20  # the scan sees the package
    hits = {str(p.relative_to(PACKAGE)): sorted(_imported_roots(p) & set(KERNELS)) for p in outside}
    assert {k: v for k, v in hits.items() if v} == {}


def _fresh_modules(statement: str) -> set[str]:
    code = f"import sys; {statement}; print('\\n'.join(sorted(sys.modules)))"
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    return set(run.stdout.split())


@pytest.mark.parametrize("module", ["thicklayer.core", "thicklayer.planning"])
def test_pure_rooms_load_no_cad_kernel(module):
    loaded = _fresh_modules(f"import {module}")
    assert module in loaded
    assert {m.split(".")[0] for m in loaded} & set(KERNELS) == set()


def test_fabrication_commands_do_not_import_the_main_command_line():
    """No cycle thicklayer.cli <-> thicklayer.fabrication.cli: the fabrication commands are built from
    thicklayer.commands, and registering them into a fresh app needs no thicklayer.cli."""
    code = ("import typer, thicklayer.fabrication.cli as f; app = typer.Typer(); f.register(app); "
            "print(*(c.name for c in app.registered_commands))")
    loaded = _fresh_modules(code)
    assert "thicklayer.commands" in loaded
    assert "thicklayer.cli" not in loaded
    assert {"assembly", "gcode", "sheets"} <= loaded  # the three commands were registered


def test_main_command_line_holds_the_fabrication_commands():
    from typer.main import get_command

    from thicklayer import cli

    names = set(get_command(cli.app).commands)
    assert {"slice", "info", "build", "preview", "sheets", "gcode", "assembly"} <= names


def test_no_module_imports_a_private_name_of_another():
    """What two modules share is public in the module that owns it (no ``from .x import _y``)."""
    roots = [PACKAGE, PACKAGE.parent / "cad_plugins"]
    found = []
    for path in (p for r in roots for p in r.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            ours = isinstance(node, ast.ImportFrom) and (node.level > 0 or (node.module or "").startswith("thicklayer"))
            if ours:
                found += [f"{path.relative_to(PACKAGE.parent)}: {a.name}" for a in node.names
                          if a.name.startswith("_") and not a.name.startswith("__")]
    assert found == []
