"""The code in docs/architecture.md runs as written."""

import re
from pathlib import Path

import pytest

DOC = Path(__file__).resolve().parents[1] / "docs" / "architecture.md"


def test_architecture_examples_run():
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)
    assert len(blocks) >= 2
    namespace: dict = {}
    exec(compile("\n".join(blocks), str(DOC), "exec"), namespace)  # noqa: S102
    res = namespace["res"]
    # nested LowPass(10) then Gain(2) on a unit step: 2 (1 - e^{-10 t}); RK4 at dt = 1e-3 is exact to ~1e-12
    import numpy as np

    np.testing.assert_allclose(res["filt.y"], 2 * (1 - np.exp(-10 * res.t)), atol=1e-9)
    np.testing.assert_array_equal(res["filt.y"], 2 * res["filt.f.y"])


@pytest.mark.slow  # runs every docstring example, compiled ones included
def test_docstring_examples_run():
    # every Examples section of the library is a doctest: an example that drifts from the code fails here
    import doctest
    import importlib
    import pkgutil

    failed, attempted = [], 0
    for pkg in ("blocks", "systems", "studies"):
        top = importlib.import_module(pkg)
        for info in [None, *pkgutil.walk_packages(top.__path__, prefix=f"{pkg}.")]:
            if info is not None and info.name.endswith("__main__"):
                continue
            module = top if info is None else importlib.import_module(info.name)
            result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
            attempted += result.attempted
            if result.failed:
                failed.append(module.__name__)
    assert attempted > 50 and not failed, failed


def test_sensorless_example_runs_and_holds_the_ball():
    doc = DOC.parent / "sensorless.md"
    (block,) = re.findall(r"```python\n(.*?)```", doc.read_text(), flags=re.S)
    namespace: dict = {}
    exec(compile(block, str(doc), "exec"), namespace)  # noqa: S102
    res = namespace["res"]
    assert res.t[-1] == 10.0  # a lost ball would have stopped the run (magnet) ...
    assert -3e-3 < res["q"].min() and res["q"].max() < 2e-3  # ... or shown here (the reference is 0 / -1 mm)


def test_docs_stand_on_the_repository_alone():
    # a reader of the repository has no folder outside it: the paper is cited, not pointed at
    root = Path(__file__).resolve().parents[1]
    pages = [root / "README.md", *sorted((root / "docs").glob("*.md"))]
    for page in pages:
        text = page.read_text()
        for outside in ("../shared", "/work/", "NOTES.md"):
            assert outside not in text, f"{page.name} names {outside!r}, outside the repository"
    paper = (root / "docs" / "paper.md").read_text()
    assert "Conference on Decision and Control" in paper and "2018" in paper
