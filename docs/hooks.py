"""MkDocs hooks: the pages generated from the code, the block catalogue and the gallery.

Neither is written into ``docs/``: the catalogue is read from the blocks
themselves (``blocks.catalogue``), and the gallery runs every script of
``examples/`` into a temporary folder; both reach the site as generated files.
"""

from __future__ import annotations

import ast
import runpy
import tempfile
from pathlib import Path

from mkdocs.structure.files import File, Files

ROOT = Path(__file__).resolve().parents[1]


def _catalogue() -> str:
    from blocks.catalogue import EXAMPLES, markdown
    from blocks.maglev.catalogue import EXAMPLES as PAPER

    intro = (
        "# Block catalogue\n\nEvery library block, read from the block itself (`blocks.catalogue.describe`) on "
        "the small instance the contract test compiles: its ports and their sizes, its parameters with their "
        "units, their valid values and their place in the parameter vector `p` (sizes of vector ports and "
        "array parameters are those of the example), its states, its direct feedthrough, when it runs, and "
        "where its kernels are not smooth (the python-control bridge refuses to linearize there).\n\n"
    )
    return (
        intro
        + markdown(EXAMPLES, "The generic library (`blocks`)")
        + "\n"
        + markdown(PAPER, "The paper's blocks (`blocks.maglev`)")
    )


def _gallery(out: Path) -> tuple[str, list[Path]]:
    parts = ["# Gallery\n\nEach example is a short script in `examples/`; the test suite runs it (tests/test_gallery.py) "
             "and the site shows what it wrote.\n"]  # fmt: skip
    figures = []
    for script in sorted((ROOT / "examples").glob("*.py")):
        doc = ast.get_docstring(ast.parse(script.read_text())) or script.stem
        title, _, body = doc.partition("\n")
        numbers = runpy.run_path(str(script))["main"](out)
        made = sorted(out.glob(f"{script.stem}*.png"))
        figures += made
        parts.append(f"## {title}\n\n{body.strip()}\n")
        parts += [f"![{script.stem}](gallery/{png.name})\n" for png in made]
        parts.append("What it measured: " + ", ".join(f"`{k}` = {v:.6g}" for k, v in numbers.items()) + "\n")
        parts.append(f"```python\n{script.read_text()}```\n")
    return "\n".join(parts), figures


def on_files(files: Files, config) -> Files:
    files.append(File.generated(config, "catalogue.md", content=_catalogue()))
    out = Path(tempfile.mkdtemp(prefix="levitas-gallery-"))
    page, figures = _gallery(out)
    files.append(File.generated(config, "gallery.md", content=page))
    for png in figures:
        files.append(File.generated(config, f"gallery/{png.name}", content=png.read_bytes()))
    return files
