"""Seeing a diagram: a table of its structure, Graphviz text, and a picture drawn without Graphviz.

``describe`` lists the blocks (kind, ports with sizes, state, sample period,
delays, feedthrough), the connections and the exposed ports, nested diagrams
after their parent. ``to_dot`` writes the same structure for Graphviz's
``dot``. ``draw`` renders it with ``dot`` when that program is on the PATH,
and otherwise with matplotlib: a layered drawing (a Sugiyama layout) in which
each diagram's blocks stand in columns by their topological layer, edges
spanning several layers pass between the blocks of the layers they cross,
feedback edges return below the blocks, and nested diagrams are drawn as
clusters holding their own layout. ``Diagram.describe``, ``str(diagram)``,
``Diagram.to_dot`` and ``Diagram.draw`` call these.
"""

from __future__ import annotations

import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from blocks import Block

__all__ = ["DiagramLike", "describe", "draw", "figure", "layered", "to_dot"]


class DiagramLike(Protocol):
    """What this module reads of a ``systems.Diagram`` (which imports it): its blocks, wiring and exposed ports."""

    blocks: dict
    connections: list[tuple[str, str]]
    exposed_inputs: dict[str, list[str]]
    exposed_outputs: dict[str, str]

    @property
    def inputs(self) -> tuple: ...

    @property
    def outputs(self) -> tuple: ...


def _end(addr: str) -> tuple[str, str]:
    """``("c", "y")`` of a checked address ``"c.y"`` or of an entry ``"c.y[1]"``: the block and its port."""
    head, _, port = addr.rpartition(".")
    return head, port.split("[")[0]


# -- what a block is, in words -----------------------------------------------------------------


def ports(ports_) -> str:
    """``"u:1, y:3"``: port names with their sizes."""
    return ", ".join(f"{p.name}:{p.size}" for p in ports_) or "-"


def state_text(blk: Block) -> str:
    """``"continuous 2 (q, p)"``, ``"discrete 1 (x)"`` or ``"-"``."""
    if not blk.n_states:
        return "-"
    return f"{blk.state_kind} {blk.n_states} ({', '.join(blk.state_names)})"


def period_text(blk: Block) -> str:
    """A discrete block's sample period, ``"0.01 s"`` or ``"every step"``; ``"-"`` for the others."""
    if blk.state_kind != "discrete":
        return "-"
    return "every step" if blk.sample_period is None else f"{blk.sample_period:g} s"


def feedthrough_text(blk: Block) -> str:
    """``"yes"`` (every output reads every input now), ``"no"``, or the pairs that do, ``"y<-u1"``."""
    ft = blk.feedthrough
    if not ft.size or not ft.any():
        return "no" if blk.inputs else "-"
    if ft.all():
        return "yes"
    return ", ".join(
        f"{o.name}<-{i.name}" for a, o in enumerate(blk.outputs) for b, i in enumerate(blk.inputs) if ft[a, b]
    )


def delays_text(blk: Block) -> str:
    return ", ".join(f"{dl.port} by {dl.delay:g} s" for dl in blk.delays) or "-"


def _table(header: list[str], rows: list[list[str]], indent: str = "  ") -> list[str]:
    widths = [max(len(r[c]) for r in [header, *rows]) for c in range(len(header))]

    def line(cells: list[str]) -> str:
        return indent + "  ".join(v.ljust(w) for v, w in zip(cells, widths)).rstrip()

    return [line(header), line(["-" * w for w in widths]), *map(line, rows)]


def describe(diagram: DiagramLike | Block, name: str | None = None) -> str:
    """A text table of ``diagram``: blocks, ports with sizes, connections, exposed ports, states, sample periods.

    Nested diagrams follow their parent, each under its path.

    Examples
    --------
    >>> from blocks import Gain, Integrator
    >>> from systems import Diagram
    >>> d = Diagram(); _ = d.add("k", Gain(2.0)); _ = d.add("i", Integrator())
    >>> d.connect("k.y", "i.u"); d.expose_input("r", "k.u"); d.expose_output("y", "i.y")
    >>> print(describe(d))  # doctest: +NORMALIZE_WHITESPACE
    Diagram: 2 blocks (2 leaf blocks), inputs r:1, outputs y:1
    <BLANKLINE>
    Blocks
      name  kind        inputs  outputs  state             sample period  delays  feedthrough
      ----  ----------  ------  -------  ----------------  -------------  ------  -----------
      k     Gain        u:1     y:1      -                 -              -       yes
      i     Integrator  u:1     y:1      continuous 1 (x)  -              -       no
    Connections
      k.y -> i.u
    Exposed inputs
      r:1 -> k.u
    Exposed outputs
      y:1 <- i.y
    """
    if isinstance(diagram, Block):
        return f"{diagram.kind}: inputs {ports(diagram.inputs)}, outputs {ports(diagram.outputs)}"
    lines = [_summary(diagram, name)]
    _describe_level(diagram, name or "", lines)
    return "\n".join(lines)


def _summary(d: DiagramLike, name: str | None) -> str:
    n_leaves = sum(1 for _ in _leaves(d))
    head = "Diagram" if name is None else f"Diagram {name!r}"
    return (
        f"{head}: {len(d.blocks)} blocks ({n_leaves} leaf blocks), inputs {ports(d.inputs)}, outputs {ports(d.outputs)}"
    )


def _leaves(d: DiagramLike):
    for b in d.blocks.values():
        if not isinstance(b, Block):
            yield from _leaves(b)
        else:
            yield b


def _describe_level(d: DiagramLike, path: str, lines: list[str]) -> None:
    rows = []
    for n, b in d.blocks.items():
        if not isinstance(b, Block):
            rows.append([n, f"Diagram ({len(b.blocks)} blocks)", ports(b.inputs), ports(b.outputs), "", "", "", ""])
        else:
            rows.append([n, b.kind, ports(b.inputs), ports(b.outputs), state_text(b), period_text(b),
                         delays_text(b), feedthrough_text(b)])  # fmt: skip
    header = ["name", "kind", "inputs", "outputs", "state", "sample period", "delays", "feedthrough"]
    lines += ["", "Blocks", *_table(header, rows)]
    fanout: dict[str, list[str]] = {}
    for src, dst in d.connections:
        fanout.setdefault(src, []).append(dst)
    lines += ["Connections", *(f"  {s} -> {', '.join(ds)}" for s, ds in fanout.items())] if fanout else []
    if d.exposed_inputs:
        lines += [
            "Exposed inputs",
            *(f"  {p.name}:{p.size} -> {', '.join(d.exposed_inputs[p.name])}" for p in d.inputs),
        ]
    if d.exposed_outputs:
        lines += ["Exposed outputs", *(f"  {p.name}:{p.size} <- {d.exposed_outputs[p.name]}" for p in d.outputs)]
    for n, b in d.blocks.items():
        if not isinstance(b, Block):
            sub = f"{path}.{n}" if path else n
            lines += ["", _summary(b, sub)]
            _describe_level(b, sub, lines)


# -- Graphviz ----------------------------------------------------------------------------------


def _dot_id(path: str) -> str:
    return '"' + path.replace('"', r"\"") + '"'


def _dot_label(text: str) -> str:
    return text.replace("\\", "\\\\").replace("{", r"\{").replace("}", r"\}").replace("|", r"\|").replace("<", r"\<")


def _dot_block(path: str, name: str, b: Block) -> str:
    ins = "|".join(f"<i_{p.name}> {_dot_label(p.name)}" for p in b.inputs)
    outs = "|".join(f"<o_{p.name}> {_dot_label(p.name)}" for p in b.outputs)
    tags = " ".join(_tags(b))
    middle = f"{_dot_label(name)}\\n{b.kind}" + (f"\\n{_dot_label(tags)}" if tags else "")
    fields = "|".join(f for f in (f"{{{ins}}}" if ins else "", middle, f"{{{outs}}}" if outs else "") if f)
    fill = {"continuous": "#dbe9f6", "discrete": "#fde3c8"}.get(b.state_kind, "white")
    return f'{_dot_id(path)} [shape=record, style=filled, fillcolor="{fill}", label="{{{fields}}}"];'


def to_dot(diagram: DiagramLike | Block) -> str:
    """Graphviz ``dot`` text of ``diagram``: blocks as records with their ports, nested diagrams as clusters.

    Render it with ``dot -Tsvg``; ``draw`` does when ``dot`` is installed.

    Examples
    --------
    >>> from blocks import Gain
    >>> from systems import Diagram
    >>> d = Diagram(); _ = d.add("k", Gain(2.0)); d.expose_input("r", "k.u")
    >>> print(to_dot(d).splitlines()[0])
    digraph diagram {
    """
    lines = ["digraph diagram {", "  rankdir=LR;", '  node [fontname="Helvetica", fontsize=10];']
    if isinstance(diagram, Block):
        lines.append("  " + _dot_block("block", "block", diagram))
    else:
        _dot_level(diagram, "", lines, "  ")
    lines.append("}")
    return "\n".join(lines)


def _dot_port(d: DiagramLike, prefix: str, addr: str, direction: str) -> str:
    """The dot endpoint of ``addr`` of ``d``: a block's record port, or a nested diagram's exposed port node."""
    head, port = _end(addr)
    b = d.blocks[head]
    if not isinstance(b, Block):
        return _dot_id(f"{prefix}{head}.{port}")
    return f"{_dot_id(prefix + head)}:{'i' if direction == 'input' else 'o'}_{port}"


def _dot_level(d: DiagramLike, prefix: str, lines: list[str], ind: str) -> None:
    for name, b in d.blocks.items():
        path = prefix + name
        if not isinstance(b, Block):
            lines += [
                f"{ind}subgraph {_dot_id('cluster_' + path)} {{",
                f'{ind}  label="{path} (Diagram)"; style=dashed;',
            ]
            for p in b.inputs:
                lines.append(
                    f'{ind}  {_dot_id(path + "." + p.name)} [shape=circle, width=0.15, label="", xlabel="{p.name}"];'
                )
            for p in b.outputs:
                lines.append(
                    f'{ind}  {_dot_id(path + "." + p.name)} [shape=circle, width=0.15, label="", xlabel="{p.name}"];'
                )
            _dot_level(b, path + ".", lines, ind + "  ")
            for n, targets in b.exposed_inputs.items():
                for t in targets:
                    lines.append(f"{ind}  {_dot_id(path + '.' + n)} -> {_dot_port(b, path + '.', t, 'input')};")
            for n, src in b.exposed_outputs.items():
                lines.append(
                    f'{ind}  {_dot_port(b, path + ".", src, "output")} -> {_dot_id(path + "." + n)} [label="{src}"];'
                )
            lines.append(f"{ind}}}")
        else:
            lines.append(ind + _dot_block(path, name, b))
    for src, dst in d.connections:
        lines.append(
            f'{ind}{_dot_port(d, prefix, src, "output")} -> {_dot_port(d, prefix, dst, "input")} [label="{src}"];'
        )
    if not prefix:  # the top diagram's exposed ports
        for n, targets in d.exposed_inputs.items():
            lines.append(f'{ind}{_dot_id("in " + n)} [shape=plaintext, label="{n}"];')
            lines += [f"{ind}{_dot_id('in ' + n)} -> {_dot_port(d, '', t, 'input')};" for t in targets]
        for n, src in d.exposed_outputs.items():
            lines.append(f'{ind}{_dot_id("out " + n)} [shape=plaintext, label="{n}"];')
            lines.append(f'{ind}{_dot_port(d, "", src, "output")} -> {_dot_id("out " + n)} [label="{src}"];')


# -- the layered layout --------------------------------------------------------------------------

#: Sizes in inches (the drawing's unit): a port's pitch, a text line, the gaps between layers and nodes
PITCH, LINE, GAP, SPACE, LANE, PAD = 0.22, 0.17, 0.9, 0.35, 0.09, 0.25


def _tags(b: Block) -> list[str]:
    """The short marks of a block: its state, sample period, delays and feedthrough."""
    tags = []
    if b.n_states:
        tags.append(f"{'cont' if b.state_kind == 'continuous' else 'disc'} x{b.n_states}")
    if b.state_kind == "discrete":
        tags.append("T every step" if b.sample_period is None else f"T={b.sample_period:g}s")
    tags += [f"delay {dl.delay:g}s" for dl in b.delays]
    if b.inputs:
        tags.append("ft" if b.feedthrough.any() else "no ft")
    return tags


def _text_width(text: str, size: float) -> float:
    return 0.6 * size / 72.0 * len(text)  # an average glyph is about 0.6 em wide


@dataclass
class Node:
    """A box of the layered layout: a block, a nested diagram's cluster, an exposed port or an edge's bend."""

    key: str
    kind: str  # "block", "cluster", "in", "out" or "dummy"
    w: float
    h: float
    inputs: dict[str, float] = field(default_factory=dict)  # port -> y below the box's top
    outputs: dict[str, float] = field(default_factory=dict)
    element: object = None  # the Block, the cluster's Layout, or the exposed port's name
    layer: int = 0
    x: float = 0.0
    y: float = 0.0


@dataclass
class Edge:
    src: str  # node key
    src_port: str
    dst: str
    dst_port: str
    label: str
    back: bool = False


def _block_node(key: str, name: str, b: Block) -> Node:
    lines = [(name, 9.0), (b.kind, 8.0), (" ".join(_tags(b)), 7.0)]
    ports_w = max((_text_width(p.name, 7.0) for p in b.inputs), default=0.0) + max(
        (_text_width(p.name, 7.0) for p in b.outputs), default=0.0
    )
    w = max(1.0, max(_text_width(t, s) for t, s in lines) + 0.3, ports_w + 0.5)
    head = 3 * LINE + 0.1
    n = max(len(b.inputs), len(b.outputs), 1)
    node = Node(key, "block", w, head + n * PITCH + 0.05, element=b)
    node.inputs = {p.name: head + (i + 0.5) * PITCH for i, p in enumerate(b.inputs)}
    node.outputs = {p.name: head + (i + 0.5) * PITCH for i, p in enumerate(b.outputs)}
    return node


class Layout:
    """The layered layout of one diagram, its nested diagrams as clusters with layouts of their own.

    Attributes
    ----------
    nodes : dict of str to Node
        Every node by key: the diagram's blocks by name, its exposed inputs
        ``"in:r"`` and outputs ``"out:y"``, and edge bends ``"~k"``.
    edges : list of Edge
        Between nodes, each spanning one layer, or back (feedback) edges.
    w, h : float
        The extent in inches.
    """

    def __init__(self, diagram: DiagramLike, name: str = "", nested: bool = False) -> None:
        self.diagram, self.name, self.nested = diagram, name, nested
        self.nodes: dict[str, Node] = {}
        self.edges: list[Edge] = []
        self.labels: dict[tuple[str, str], str] = {}  # (node, port) -> the signal name drawn at it
        self._nodes()
        self._edges()
        self._rank()
        self._order()
        self._place()

    # -- nodes and edges ---------------------------------------------------------------------
    def _nodes(self) -> None:
        d = self.diagram
        for n in d.exposed_inputs:
            w = _text_width(n, 8.0) + 0.3
            self.nodes[f"in:{n}"] = Node(f"in:{n}", "in", w, PITCH, outputs={"y": PITCH / 2}, element=n)
        for n, b in d.blocks.items():
            if not isinstance(b, Block):
                sub = Layout(b, n, nested=True)
                node = Node(n, "cluster", sub.w, sub.h, element=sub)
                node.inputs = {k[3:]: sub.nodes[k].y + PITCH / 2 for k in sub.nodes if k.startswith("in:")}
                node.outputs = {k[4:]: sub.nodes[k].y + PITCH / 2 for k in sub.nodes if k.startswith("out:")}
                self.nodes[n] = node
            else:
                self.nodes[n] = _block_node(n, n, b)
        for n in d.exposed_outputs:
            w = _text_width(n, 8.0) + 0.3
            self.nodes[f"out:{n}"] = Node(f"out:{n}", "out", w, PITCH, inputs={"u": PITCH / 2}, element=n)

    def _edges(self) -> None:
        d = self.diagram

        for src, dst in d.connections:
            self.edges.append(Edge(*_end(src), *_end(dst), src))
        for n, targets in d.exposed_inputs.items():
            self.edges += [Edge(f"in:{n}", "y", *_end(t), n) for t in targets]
        for n, src in d.exposed_outputs.items():
            self.edges.append(Edge(*_end(src), f"out:{n}", "u", src))
        for e in self.edges:
            self.labels.setdefault((e.src, e.src_port), e.label)

    # -- layers: feedback edges found by a depth-first search, then longest paths -------------
    def _rank(self) -> None:
        keys = list(self.nodes)
        succ: dict[str, list[Edge]] = {k: [] for k in keys}
        indeg = dict.fromkeys(keys, 0)
        for e in self.edges:
            succ[e.src].append(e)
            indeg[e.dst] += 1
        state: dict[str, int] = {}  # 1 on the stack, 2 done
        for root in [k for k in keys if indeg[k] == 0] + keys:
            if root in state:
                continue
            stack = [(root, iter(succ[root]))]
            state[root] = 1
            while stack:
                k, it = stack[-1]
                e = next(it, None)
                if e is None:
                    state[k] = 2
                    stack.pop()
                elif state.get(e.dst) == 1:
                    e.back = True
                elif e.dst not in state:
                    state[e.dst] = 1
                    stack.append((e.dst, iter(succ[e.dst])))
        self._longest_paths(keys)

    def _longest_paths(self, keys: list[str]) -> None:
        forward = [e for e in self.edges if not e.back]
        preds: dict[str, list[str]] = {k: [] for k in keys}
        for e in forward:
            preds[e.dst].append(e.src)
        layer: dict[str, int] = {}
        for k in keys:  # longest paths, depth first without recursion (the forward edges have no cycle)
            todo = [k]
            while todo:
                top = todo[-1]
                missing = [p for p in preds[top] if p not in layer]
                if missing:
                    todo += missing
                    continue
                todo.pop()
                layer[top] = 1 + max((layer[p] for p in preds[top]), default=-1)
        base = 1 if self.diagram.exposed_inputs else 0
        for k in keys:
            node = self.nodes[k]
            node.layer = 0 if node.kind == "in" else layer[k] + (0 if preds[k] else base)
            if node.kind == "out" or preds[k] or node.kind == "in":
                continue
            consumers = [layer[e.dst] for e in forward if e.src == k]
            if consumers:  # a source stands just before its first consumer
                node.layer = max(base, min(consumers) - 1)
        for k in keys:  # a block fed only by terminals keeps its longest path after them
            if preds[k] and self.nodes[k].kind != "out":
                self.nodes[k].layer = max(self.nodes[k].layer, 1 + max(self.nodes[p].layer for p in preds[k]))
        self._place_outputs(preds)
        self._split_long_edges()

    def _place_outputs(self, preds: dict[str, list[str]]) -> None:
        """A cluster's exposed outputs on its right, after every block; the top diagram's beside their source."""
        last = max((n.layer for n in self.nodes.values() if n.kind != "out"), default=0) + 1
        for k, n in self.nodes.items():
            if n.kind == "out":
                n.layer = last if self.nested else 1 + max((self.nodes[p].layer for p in preds[k]), default=0)

    def _split_long_edges(self) -> None:
        """Edges over more than one layer pass through a bend node in each layer between; ``chains`` keeps them."""
        segments, self.chains, k = [], [], 0
        for e in self.edges:
            a, b = self.nodes[e.src].layer, self.nodes[e.dst].layer
            if e.back or b - a <= 1:
                segments.append(e)
                self.chains.append([e])
                continue
            chain, prev, port = [], e.src, e.src_port
            for lay in range(a + 1, b):
                key = f"~{k}"
                k += 1
                self.nodes[key] = Node(key, "dummy", 0.0, 0.12, {"u": 0.06}, {"y": 0.06}, layer=lay)
                chain.append(Edge(prev, port, key, "u", e.label))
                prev, port = key, "y"
            chain.append(Edge(prev, port, e.dst, e.dst_port, e.label))
            segments += chain
            self.chains.append(chain)
        self.edges = segments

    # -- order within the layers: barycentres, down and up ------------------------------------
    def _order(self) -> None:
        n_layers = max(n.layer for n in self.nodes.values()) + 1 if self.nodes else 0
        self.layers: list[list[str]] = [[] for _ in range(n_layers)]
        for k, n in self.nodes.items():
            self.layers[n.layer].append(k)
        forward = [e for e in self.edges if not e.back]
        for sweep in range(4):
            down = sweep % 2 == 0
            for i in range(1, n_layers) if down else range(n_layers - 2, -1, -1):
                near = self.layers[i - 1] if down else self.layers[i + 1]
                if self.layers[i] and self.nodes[self.layers[i][0]].kind != "in":
                    self.layers[i].sort(key=_barycentre(forward, near, self.layers[i], down))

    # -- coordinates ---------------------------------------------------------------------------
    def _place(self) -> None:
        top = 0.35 if self.nested else 0.0  # a cluster's title band
        self.gap_x, x = [], PAD if self.nested else 0.0
        gaps = self._gap_widths()
        for i, keys in enumerate(self.layers):
            width = max((self.nodes[k].w for k in keys), default=0.0)
            for k in keys:
                n = self.nodes[k]
                n.x = x
                if n.kind == "dummy":
                    n.w = width
            x += width
            self.gap_x.append(x)  # where the gap after layer i starts
            x += gaps[i] if i < len(gaps) else 0.0
        for keys in self.layers:
            self._stack(keys, top + PAD)
        self._fit_terminals(x)
        self._channels()
        self.w = x + (PAD if self.nested else 0.0)
        bottom = max([n.y + n.h for n in self.nodes.values()] + list(self.channel.values()) + [top + PAD])
        self.h = bottom + PAD

    def _channels(self) -> None:
        """The height at which each feedback edge returns: below the blocks of the layers it spans."""
        self.channel: dict[int, float] = {}
        for j, e in enumerate(e for e in self.edges if e.back):
            lo, hi = sorted((self.nodes[e.dst].layer, self.nodes[e.src].layer))
            below = max(n.y + n.h for n in self.nodes.values() if lo <= n.layer <= hi)
            self.channel[id(e)] = below + 0.15 + j * LANE

    def _gap_widths(self) -> list[float]:
        lanes = [0] * len(self.layers)
        for e in self.edges:
            a, b = self.nodes[e.src].layer, self.nodes[e.dst].layer
            lanes[a] += 1
            if e.back and b > 0:
                lanes[b - 1] += 1
        return [GAP + LANE * n for n in lanes]

    def _stack(self, keys: list[str], top: float) -> None:
        """Nodes of one layer top to bottom, each near its predecessors' ports, none overlapping."""
        y = top
        for k in keys:
            n = self.nodes[k]
            wanted = [self._port_y(e.src, e.src_port, True) - n.inputs.get(e.dst_port, 0.0)
                      for e in self.edges if e.dst == k and not e.back and self.nodes[e.src].layer < n.layer]  # fmt: skip
            n.y = max(y, float(np.mean(wanted)) if wanted else y)
            y = n.y + n.h + (0.1 if n.kind == "dummy" else SPACE)

    def _fit_terminals(self, width: float) -> None:
        """A cluster's exposed ports sit on its border."""
        if not self.nested:
            return
        for n in self.nodes.values():
            if n.kind == "in":
                n.x = 0.0
            elif n.kind == "out":
                n.x = width + PAD - n.w

    def _port_y(self, key: str, port: str, output: bool) -> float:
        n = self.nodes[key]
        return n.y + (n.outputs if output else n.inputs).get(port, n.h / 2)

    def port(self, key: str, port: str, output: bool) -> tuple[float, float]:
        """Where an edge leaves (``output``) or enters node ``key`` at ``port``."""
        n = self.nodes[key]
        return (n.x + n.w if output else n.x), self._port_y(key, port, output)

    def routes(self) -> list[tuple[Edge, list[tuple[float, float]]]]:
        """Every connection as one polyline through its bends; feedback returns below the blocks it passes."""
        lanes: dict[int, int] = {}

        def bend(layer: int) -> float:  # a vertical run of its own in the gap after ``layer``
            lanes[layer] = lanes.get(layer, 0) + 1
            return self.gap_x[layer] + 0.2 + LANE * (lanes[layer] - 1)

        out = []
        for chain in sorted(self.chains, key=lambda c: self.port(c[0].src, c[0].src_port, True)[1]):
            pts: list[tuple[float, float]] = []
            for e in chain:
                (x1, y1), (x2, y2) = self.port(e.src, e.src_port, True), self.port(e.dst, e.dst_port, False)
                a, b = self.nodes[e.src].layer, self.nodes[e.dst].layer
                if e.back:
                    yb, xm, xb = self.channel[id(e)], bend(a), bend(b - 1) if b > 0 else x2 - 0.2
                    leg = [(x1, y1), (xm, y1), (xm, yb), (xb, yb), (xb, y2), (x2, y2)]
                elif abs(y1 - y2) < 1e-9:
                    leg = [(x1, y1), (x2, y2)]
                else:
                    xm = bend(a)
                    leg = [(x1, y1), (xm, y1), (xm, y2), (x2, y2)]
                pts += leg
            out.append((chain[0], chain[-1], pts))
        return out


def _barycentre(forward: list[Edge], near: list[str], here: list[str], down: bool):
    """The sort key of a layer's nodes: the mean position of their neighbours in the ``near`` layer."""
    ref = {k: j for j, k in enumerate(near)}
    pos = {k: j for j, k in enumerate(here)}

    def key(k: str) -> float:
        if down:
            found = [ref[e.src] for e in forward if e.dst == k and e.src in ref]
        else:
            found = [ref[e.dst] for e in forward if e.src == k and e.dst in ref]
        return float(np.mean(found)) if found else float(pos[k])

    return key


def layered(diagram: DiagramLike) -> Layout:
    """The layered layout ``draw`` draws (inches, y downward)."""
    return Layout(diagram)


# -- drawing with matplotlib ---------------------------------------------------------------------

_FILL = {"continuous": "#dbe9f6", "discrete": "#fde3c8", "none": "#ffffff"}


def _draw_layout(ax, lay: Layout, x0: float, y0: float) -> None:
    from matplotlib.patches import FancyBboxPatch, Rectangle

    for k, n in lay.nodes.items():
        x, y = x0 + n.x, y0 + n.y
        if n.kind == "block":
            b = n.element
            ax.add_patch(FancyBboxPatch((x, y), n.w, n.h, boxstyle="round,pad=0,rounding_size=0.05",
                                        fc=_FILL[b.state_kind], ec="#333333", lw=1.8 if b.inputs and not b.has_feedthrough() else 1.0))  # fmt: skip
            ax.text(x + n.w / 2, y + 0.05, k, ha="center", va="top", fontsize=9, fontweight="bold")
            ax.text(x + n.w / 2, y + 0.05 + LINE, b.kind, ha="center", va="top", fontsize=8)
            ax.text(
                x + n.w / 2, y + 0.05 + 2 * LINE, " ".join(_tags(b)), ha="center", va="top", fontsize=7, color="#555555"
            )
            for p, py in n.inputs.items():
                ax.text(x + 0.05, y + py, p, ha="left", va="center", fontsize=7)
            for p, py in n.outputs.items():
                ax.text(x + n.w - 0.05, y + py, p, ha="right", va="center", fontsize=7)
        elif n.kind == "cluster":
            sub: Layout = n.element
            ax.add_patch(Rectangle((x, y), n.w, n.h, fc="#f6f6f6", ec="#777777", ls="--", lw=1.0))
            ax.text(
                x + 0.1, y + 0.08, f"{k} (Diagram)", ha="left", va="top", fontsize=9, fontweight="bold", color="#444444"
            )
            _draw_layout(ax, sub, x, y)
        elif n.kind in ("in", "out"):
            _draw_terminal(ax, n, x, y, lay.nested)
    _draw_edges(ax, lay, x0, y0)


def _draw_terminal(ax, n: Node, x: float, y: float, nested: bool) -> None:
    yc = y + PITCH / 2
    if n.kind == "in":
        ax.text(x + (0.12 if nested else 0.0), yc, n.element, ha="left", va="center", fontsize=8, fontstyle="italic")
        if nested:
            ax.plot([x], [yc], marker="o", ms=4, color="#555555")
    else:
        ax.text(
            x + n.w - (0.12 if nested else 0.0), yc, n.element, ha="right", va="center", fontsize=8, fontstyle="italic"
        )
        if nested:
            ax.plot([x + n.w], [yc], marker="o", ms=4, color="#555555")


def _draw_edges(ax, lay: Layout, x0: float, y0: float) -> None:
    drawn = set()
    for first, _last, pts in lay.routes():
        xs, ys = [x0 + p[0] for p in pts], [y0 + p[1] for p in pts]
        color = "#b03030" if first.back else "#2b4c7e"
        ax.plot(xs, ys, color=color, lw=0.9, solid_joinstyle="miter")
        ax.annotate("", xy=(xs[-1], ys[-1]), xytext=(xs[-1] - 0.12, ys[-1]),
                    arrowprops={"arrowstyle": "-|>", "color": color, "lw": 0.9, "shrinkA": 0, "shrinkB": 0})  # fmt: skip
        key = (first.src, first.src_port)
        if lay.nodes[first.src].kind != "in" and key not in drawn:
            drawn.add(key)
            ax.text(xs[0] + 0.04, ys[0] - 0.03, lay.labels.get(key, first.label), ha="left", va="bottom",
                    fontsize=6.5, color="#2b4c7e")  # fmt: skip


def figure(diagram: DiagramLike, title: str | None = None):
    """The matplotlib Figure of ``diagram``'s layered drawing (``draw`` without a file)."""
    from matplotlib.figure import Figure

    lay = Layout(diagram)
    margin, key = 0.4, 0.35
    w, h = lay.w + 2 * margin, lay.h + 2 * margin + key
    fig = Figure(figsize=(max(w, 4.0), max(h, 2.0)))
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_xlim(-margin, max(w, 4.0) - margin)
    ax.set_ylim(max(h, 2.0) - margin, -margin)
    ax.axis("off")
    _draw_layout(ax, lay, 0.0, 0.0)
    ax.text(0.0, lay.h + key, "fill: continuous state (blue), discrete (orange), none (white); thick border: no direct "
            "feedthrough (ft); red: feedback; labels: the signal leaving a port", fontsize=7, color="#555555")  # fmt: skip
    if title:
        ax.set_title(title)
    return fig


def draw(diagram: DiagramLike, path: str | Path | None = None, *, renderer: str = "auto", title: str | None = None):
    """Draw ``diagram`` as a block diagram; write it to ``path`` (``.svg``, ``.png``, ``.pdf``) if given.

    Parameters
    ----------
    path : str or Path, optional
        The file to write; its suffix sets the format.
    renderer : {"auto", "dot", "matplotlib"}
        ``"dot"`` runs Graphviz's ``dot`` on ``to_dot`` (it must be on the
        PATH); ``"matplotlib"`` draws the layered layout; ``"auto"`` uses
        ``dot`` for a file when it is installed, matplotlib otherwise.
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure or None
        The figure when matplotlib drew it (SVG text stays text), None when ``dot`` did.
    """
    if renderer not in ("auto", "dot", "matplotlib"):
        raise ValueError(f"renderer must be 'auto', 'dot' or 'matplotlib', got {renderer!r}")
    suffix = Path(path).suffix.lower().lstrip(".") if path is not None else ""
    if path is not None and suffix not in ("svg", "png", "pdf"):
        raise ValueError(f"draw: {str(path)!r} must end in .svg, .png or .pdf")
    dot = shutil.which("dot")
    if renderer == "dot" and (dot is None or path is None):
        raise ValueError("renderer='dot' needs Graphviz's dot program on the PATH and a path to write; "
                         "renderer='matplotlib' needs neither")  # fmt: skip
    if path is not None and dot is not None and renderer != "matplotlib":
        subprocess.run([dot, f"-T{suffix}", "-o", str(path)], input=to_dot(diagram), text=True, check=True)
        return None
    fig = figure(diagram, title)
    if path is not None:
        import matplotlib

        with matplotlib.rc_context({"svg.fonttype": "none"}):  # SVG text stays searchable text
            fig.savefig(path)
    return fig
