"""The shape of the code: what may import what, private names kept private, functions a reader can hold.

docs/architecture.md states the rules these check.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("blocks", "systems", "studies")
#: The longest function body (docstring excluded) in blocks/ and systems/, and of a study's ``run``.
MAX_LINES, MAX_RUN_LINES = 80, 100


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


MODULES = _modules()


def _package_of(module: str, path: Path) -> str:
    return module if path.name == "__init__.py" else module.rpartition(".")[0]


def _absolute(node: ast.ImportFrom, module: str, path: Path) -> str:
    if not node.level:
        return node.module or ""
    base = _package_of(module, path).split(".")
    base = base[: len(base) - (node.level - 1)]
    return ".".join([*base, node.module] if node.module else base)


def _imports(module: str, path: Path):
    """``(imported module, name or None, line)`` for every import of a project module."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            target = _absolute(node, module, path)
            for alias in node.names:
                yield target, alias.name, node.lineno
        elif isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, None, node.lineno


def _is_project(name: str) -> bool:
    return name.split(".")[0] in PACKAGES


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def test_no_private_name_is_imported_across_modules():
    found = []
    for module, path in MODULES.items():
        for target, name, line in _imports(module, path):
            if not _is_project(target):
                continue
            parts = target.split(".")
            if any(_private(p) for p in parts) or (name is not None and _private(name) and target != module):
                found.append(f"{path.relative_to(ROOT)}:{line}: {target}{'' if name is None else ' import ' + name}")
    assert not found, "private names imported across modules:\n" + "\n".join(found)


def _layer(module: str) -> str:
    parts = module.split(".")
    return f"{parts[0]}.maglev" if len(parts) > 1 and parts[1] == "maglev" else parts[0]


#: Which layer may import which: the engine never imports the paper's code or the studies, blocks
#: never import systems.
ALLOWED = {
    "blocks": {"blocks"},
    "blocks.maglev": {"blocks", "blocks.maglev"},
    "systems": {"blocks", "systems"},
    "systems.maglev": {"blocks", "blocks.maglev", "systems", "systems.maglev"},
    "studies": {"blocks", "blocks.maglev", "systems", "systems.maglev", "studies"},
}


#: The deprecation shims of the names that moved to the maglev packages (one release).
SHIMS = {("blocks", "blocks.maglev"), ("systems", "systems.maglev")}


def test_layers_import_only_what_they_may():
    found = []
    for module, path in MODULES.items():
        mine = _layer(module)
        for target, name, line in _imports(module, path):
            if not _is_project(target):
                continue
            full = target if name is None or f"{target}.{name}" not in MODULES else f"{target}.{name}"
            if (module, full) in SHIMS:
                continue
            if _layer(full) not in ALLOWED[mine]:
                found.append(f"{path.relative_to(ROOT)}:{line}: {mine} imports {full}")
    assert not found, "\n".join(found)


def test_the_engine_exports_the_engine_only():
    import blocks
    import blocks.maglev
    import systems
    import systems.maglev

    assert not set(systems.__all__) & set(systems.maglev.__all__)
    assert not set(blocks.__all__) & set(blocks.maglev.__all__)
    assert "Diagram" in systems.__all__ and "paper_loop" not in systems.__all__


def _body_lines(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    body = fn.body
    if body and isinstance(body[0], ast.Expr) and isinstance(getattr(body[0], "value", None), ast.Constant):
        body = body[1:]  # the docstring
    if not body:
        return 0
    return body[-1].end_lineno - body[0].lineno + 1


def _functions(path: Path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            yield node


@pytest.mark.parametrize("pkg", ["blocks", "systems"])
def test_library_functions_fit_in_a_readers_head(pkg):
    long = [
        f"{path.relative_to(ROOT)}:{fn.lineno} {fn.name}: {n} lines"
        for module, path in MODULES.items()
        if module.split(".")[0] == pkg
        for fn in _functions(path)
        if (n := _body_lines(fn)) > MAX_LINES
    ]
    assert not long, f"functions over {MAX_LINES} lines:\n" + "\n".join(long)


#: Functions long by design, and why.
LONG_BY_DESIGN = {
    "studies.fused_paper.fused_paper": "the hand-fused loop the bench measures the compiler against is one function",
}


def test_each_study_run_reads_as_a_pipeline():
    long = [
        f"{path.relative_to(ROOT)}:{fn.lineno} {fn.name}: {n} lines"
        for module, path in MODULES.items()
        if module.split(".")[0] == "studies"
        for fn in _functions(path)
        if (n := _body_lines(fn)) > (MAX_RUN_LINES if fn.name == "run" else MAX_LINES)
        and f"{module}.{fn.name}" not in LONG_BY_DESIGN
    ]
    assert not long, "\n".join(long)
