"""Seeing a diagram: the table (describe), Graphviz text (to_dot) and the drawing without Graphviz (draw)."""

from __future__ import annotations

import os
import re
import stat

import control
import pytest
from matplotlib.text import Text

from blocks import Constant, Delay, DiscreteLTI, Gain, Integrator, LowPass, Sum
from systems import Diagram, drawing
from systems.maglev import paper_loop

PNG = b"\x89PNG\r\n\x1a\n"


def names(d: Diagram) -> set[str]:
    """Every block name of ``d`` and of its nested diagrams."""
    out = set()
    for n, b in d.blocks.items():
        out.add(n)
        if isinstance(b, Diagram):
            out |= names(b)
    return out


def nested() -> Diagram:
    """Three levels: a PI inside a controller inside a loop, with feedback, a vector port and a sampled block."""
    pi = Diagram()
    pi.add("kp", Gain(2.0))
    pi.add("ki", Integrator())
    pi.add("add", Sum("++"))
    pi.connect("kp.y", "add.u1")
    pi.connect("ki.y", "add.u2")
    pi.expose_input("e", "kp.u", "ki.u")
    pi.expose_output("u", "add.y")
    ctrl = Diagram()
    ctrl.add("err", Sum("+-"))
    ctrl.add("pi", pi)
    ctrl.add("zoh", DiscreteLTI(control.ss([[0.0]], [[0.0]], [[0.0]], [[1.0]], 0.01), 0.01))
    ctrl.connect("err.y", "pi.e")
    ctrl.connect("pi.u", "zoh.u")
    ctrl.expose_input("r", "err.u1")
    ctrl.expose_input("y", "err.u2")
    ctrl.expose_output("u", "zoh.y")
    d = Diagram()
    d.add("ref", Constant(1.0))
    d.add("ctrl", ctrl)
    d.add("plant", LowPass(5.0))
    d.add("lag", Delay(0.02))
    d.add("vec", Constant([1.0, 2.0]))
    d.add("pick", Gain(1.0))
    d.connect("ref.y", "ctrl.r")
    d.connect("ctrl.u", "plant.u")
    d.connect("plant.y", "lag.u")
    d.connect("lag.y", "ctrl.y")
    d.connect("vec.y[1]", "pick.u")
    d.expose_output("y", "plant.y")
    return d


@pytest.fixture(params=["paper", "nested"])
def diagram(request):
    return paper_loop() if request.param == "paper" else nested()


def test_png_names_every_block(diagram, tmp_path):
    path = tmp_path / "d.png"
    fig = diagram.draw(path, renderer="matplotlib")
    assert path.read_bytes()[:8] == PNG and path.stat().st_size > 10_000
    texts = {t.get_text() for t in fig.findobj(Text)}
    clusters = {t[: -len(" (Diagram)")] for t in texts if t.endswith(" (Diagram)")}
    assert names(diagram) <= texts | clusters
    kinds = {b.kind for b in diagram.blocks.values() if not isinstance(b, Diagram)}
    assert kinds <= texts


def test_svg_names_every_block_as_text(diagram, tmp_path):
    path = tmp_path / "d.svg"
    diagram.draw(path)  # no dot on the PATH here (or found: then dot draws it, as text too)
    svg = path.read_text()
    assert svg.lstrip().startswith("<?xml") and "<svg" in svg and svg.rstrip().endswith("</svg>")
    shown = set(re.findall(r">([^<>]+)</text>", svg)) | set(re.findall(r"<text[^>]*>\s*([^<>]+?)\s*<", svg))
    missing = {n for n in names(diagram) if not any(n == s.strip() or s.strip().startswith(n + " ") for s in shown)}
    assert not missing, missing


def test_nested_diagrams_are_clusters_and_feedback_is_marked():
    d = nested()
    lay = drawing.layered(d)
    assert lay.nodes["ctrl"].kind == "cluster"
    inner = lay.nodes["ctrl"].element
    assert inner.nodes["pi"].kind == "cluster" and set(inner.nodes["pi"].element.nodes) >= {"kp", "ki", "add"}
    # the loop ctrl -> plant -> lag -> ctrl returns by one feedback edge; every other edge goes one layer on
    back = [e for e in lay.edges if e.back]
    assert [(e.src, e.dst) for e in back] == [("lag", "ctrl")]
    for e in lay.edges:
        if not e.back:
            assert lay.nodes[e.dst].layer == lay.nodes[e.src].layer + 1, e
    # the cluster's ports are its exposed ones, on its border
    assert set(lay.nodes["ctrl"].inputs) == {"r", "y"} and set(lay.nodes["ctrl"].outputs) == {"u"}
    # an entry of a vector port is drawn from its port, labelled with the entry
    assert ("vec", "y") in lay.labels and lay.labels[("vec", "y")] == "vec.y[1]"


def test_feedthrough_sample_periods_and_delays_are_marked():
    fig = nested().draw()
    texts = {t.get_text() for t in fig.findobj(Text)}
    assert "cont x1 no ft" in texts  # the plant's state, no direct feedthrough
    assert "disc x1 T=0.01s ft" in texts  # the sampled block's period
    assert "delay 0.02s no ft" in texts
    assert {"ctrl (Diagram)", "pi (Diagram)"} <= texts


def test_to_dot_is_graphviz_text_of_every_block():
    text = nested().to_dot()
    assert text.startswith("digraph diagram {") and text.rstrip().endswith("}")
    assert text.count("{") == text.count("}")
    for path in ["ref", "ctrl.err", "ctrl.pi.kp", "ctrl.pi.ki", "ctrl.zoh", "plant", "lag"]:
        assert f'"{path}" [shape=record' in text, path
    assert 'subgraph "cluster_ctrl"' in text and 'subgraph "cluster_ctrl.pi"' in text
    assert '"lag":o_y -> "ctrl.y" [label="lag.y"];' in text
    assert '"vec":o_y -> "pick":i_u [label="vec.y[1]"];' in text


def test_draw_uses_dot_when_it_is_on_the_path(tmp_path, monkeypatch):
    fake = tmp_path / "bin" / "dot"
    fake.parent.mkdir()
    # a stand-in for Graphviz: records its arguments and input, writes the file it is asked for
    fake.write_text('#!/bin/sh\necho "$@" > "$0.args"\ncat > "$0.in"\nprintf "<svg/>" > "$3"\n')
    fake.chmod(fake.stat().st_mode | stat.S_IEXEC)
    monkeypatch.setenv("PATH", f"{fake.parent}{os.pathsep}{os.environ['PATH']}")
    out = tmp_path / "d.svg"
    assert nested().draw(out) is None
    assert out.read_text() == "<svg/>" and (tmp_path / "bin" / "dot.args").read_text().split()[0] == "-Tsvg"
    assert (tmp_path / "bin" / "dot.in").read_text() == nested().to_dot()
    assert nested().draw(out, renderer="matplotlib") is not None  # matplotlib still, when asked


def test_draw_errors_are_named(tmp_path, monkeypatch):
    with pytest.raises(ValueError, match=r"must end in .svg, .png or .pdf"):
        nested().draw(tmp_path / "d.jpg")
    with pytest.raises(ValueError, match=r"renderer must be 'auto', 'dot' or 'matplotlib', got 'tikz'"):
        nested().draw(renderer="tikz")
    monkeypatch.setenv("PATH", str(tmp_path))  # no dot there
    with pytest.raises(ValueError, match=r"renderer='dot' needs Graphviz's dot program on the PATH"):
        nested().draw(tmp_path / "d.svg", renderer="dot")


def test_describe_lists_blocks_ports_states_periods_connections_and_exposed_ports():
    d = nested()
    text = d.describe()
    assert str(d) == text and repr(d).startswith("<Diagram: 6 blocks")
    lines = text.splitlines()
    assert lines[0] == "Diagram: 6 blocks (10 leaf blocks), inputs -, outputs y:1"
    row = next(ln for ln in lines if ln.split()[:2] == ["plant", "LowPass"])
    assert row.split()[2:] == ["u:1", "y:1", "continuous", "1", "(x)", "-", "-", "no"]
    row = next(ln for ln in lines if ln.split()[:2] == ["lag", "Delay"])
    assert "u by 0.02 s" in row
    row = next(ln for ln in lines if ln.split()[:2] == ["zoh", "DiscreteLTI"])
    assert "discrete 1 (x)" in row and "0.01 s" in row
    assert "  vec.y[1] -> pick.u" in lines and "  lag.y -> ctrl.y" in lines
    assert "  y:1 <- plant.y" in lines
    assert "Diagram 'ctrl': 3 blocks (5 leaf blocks), inputs r:1, y:1, outputs u:1" in lines
    assert "Diagram 'ctrl.pi': 3 blocks (3 leaf blocks), inputs e:1, outputs u:1" in lines
    assert "  e:1 -> kp.u, ki.u" in lines


def test_a_bare_block_describes_its_ports():
    assert drawing.describe(Constant([1.0, 2.0])) == "Constant: inputs -, outputs y:2"
    assert '"block" [shape=record' in drawing.to_dot(Gain(1.0))
