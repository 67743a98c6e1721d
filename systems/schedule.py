"""From a (nested) diagram to a flat schedule: leaves, order, and array layout.

The schedule is computed once and shared by the interpreted engine, the
python-control bridge and the compiler. It holds no simulation state: every
run allocates its own arrays from the layout here.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass, field

import numpy as np

from blocks import Block, Param, param_index

from .diagram import Diagram, split_address, split_element
from .errors import DiagramError, suggest

_PORT_ELEMENT = param_index("PortElement", "index")


class PortElement(Block):
    """``y = u[index]``: one entry of a vector output, where a diagram connects or exposes ``"c.y[1]"``.

    ``Schedule.build`` adds one leaf of it, named by the entry (``"c.y[1]"``),
    for each entry a connection or an exposed output reads, so the engines,
    the compiler and the python-control bridge see a plain leaf.

    Examples
    --------
    >>> PortElement(1, 3).evaluate(0.0, u=[4.0, 5.0, 6.0])[0].tolist()
    [5.0]
    """

    linear = True
    param_index = _PORT_ELEMENT

    def __init__(self, index: int, size: int) -> None:
        super().__init__(
            inputs={"u": size},
            outputs={"y": 1},
            params={"index": Param(float(index), structural="the entry selected, which the wiring names")},
        )

    @staticmethod
    def output(t, x, u, p, y):
        y[0] = u[int(p[_PORT_ELEMENT.index])]


@dataclass
class Leaf:
    """A leaf block of the flattened diagram and where its data live."""

    name: str  # full path, e.g. "obs.grad"
    block: Block
    y: slice  # its outputs in the signal vector
    u: slice  # its kernel input vector in the input buffer (ports, then delayed copies)
    x: slice  # its state in the continuous or the discrete state vector
    p: slice  # its parameters in the parameter vector
    out_index: dict[str, slice] = field(default_factory=dict)
    in_index: dict[str, slice] = field(default_factory=dict)
    gather_dst: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.intp))
    gather_src: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.intp))

    @property
    def state_kind(self) -> str:
        """``"none"``, ``"continuous"`` or ``"discrete"``: its block's (``Block.kind`` is the class name)."""
        return self.block.state_kind


@dataclass
class DelayLine:
    """A delayed input copy: ``dst`` receives ``src`` (both in the input buffer) ``delay`` s late."""

    leaf: str
    port: str
    src: np.ndarray
    dst: np.ndarray
    delay: float
    initial: float


@dataclass
class Flat:
    leaves: list[tuple[str, Block]]
    feeds: dict[tuple[str, str], tuple[str, str]]  # leaf input -> leaf output
    aliases: dict[str, tuple[str, str]]  # any output or input address -> leaf output
    top_inputs: dict[str, list[tuple[str, str]]]  # top diagram's exposed inputs -> leaf inputs
    top_outputs: dict[str, tuple[str, str]]
    # every exposed input, nested ("loop.r") or of the top diagram ("r") -> its targets ("loop.ctrl.q_ref")
    exposed_targets: dict[str, list[str]] = field(default_factory=dict)
    input_aliases: dict[str, list[tuple[str, str]]] = field(default_factory=dict)  # input address -> leaf inputs
    # the PortElement leaves ("c.y[1]") -> the leaf output they read an entry of, and the entry
    elements: dict[str, tuple[tuple[str, str], int]] = field(default_factory=dict)

    def input_names(self, leaf_inputs: list[tuple[str, str]]) -> list[str]:
        """The inputs as the user sees them: behind a nested diagram's exposed input, that input.

        A leaf input fed through an exposed input is named by the outermost one,
        ``"loop.r (exposed input 'r' of diagram 'loop', feeding loop.ctrl.q_ref)"``,
        each such input once; any other keeps its path, ``"loop.ctrl.k.u"``.
        """
        outermost: dict[tuple[str, str], str] = {}
        for addr in sorted(self.exposed_targets, key=lambda a: a.count(".")):
            for leaf_in in self.input_aliases[addr]:
                outermost.setdefault(leaf_in, addr)
        names: list[str] = []
        for leaf_in in leaf_inputs:
            addr = outermost.get(leaf_in)
            if addr is None:
                names.append(f"{leaf_in[0]}.{leaf_in[1]}")
                continue
            owner, _, port = addr.rpartition(".")
            where = f"diagram {owner!r}" if owner else "the top diagram"
            name = f"{addr} (exposed input {port!r} of {where}, feeding {', '.join(self.exposed_targets[addr])})"
            if name not in names:
                names.append(name)
        return names


def _leaf_output(d: Diagram, prefix: str, addr: str, elements: dict | None = None) -> tuple[str, str]:
    """The leaf output behind output ``addr`` of diagram ``d`` (at path ``prefix``), through exposed outputs.

    An entry ``"c.y[1]"`` is the output ``y`` of the ``PortElement`` leaf
    named by the entry of the leaf output behind ``c.y``, recorded in
    ``elements`` (its name -> the leaf output and the index).
    """
    head, port = split_address(addr)
    port, i = split_element(port)
    b = d.blocks[head]
    if isinstance(b, Block):
        leaf = (prefix + head, port)
    else:
        leaf = _leaf_output(b, prefix + head + ".", b.exposed_outputs[port], elements)
    if i is None:
        return leaf
    name = f"{leaf[0]}.{leaf[1]}[{i}]"
    if elements is not None:
        elements.setdefault(name, (leaf, i))
    return name, "y"


def _leaf_inputs(d: Diagram, prefix: str, addr: str) -> list[tuple[str, str]]:
    """The leaf inputs behind input ``addr`` of diagram ``d`` (at path ``prefix``), through exposed inputs."""
    head, port = split_address(addr)
    b = d.blocks[head]
    if isinstance(b, Block):
        return [(prefix + head, port)]
    return [leaf for t in b.exposed_inputs[port] for leaf in _leaf_inputs(b, prefix + head + ".", t)]


def flatten(diagram: Diagram) -> Flat:
    """Resolve nesting into leaf blocks and leaf-to-leaf feeds."""
    if isinstance(diagram, Block):
        d = Diagram()
        d.add("block", diagram)
        diagram = d
    if not isinstance(diagram, Diagram):
        raise DiagramError(f"expected a Diagram, got {type(diagram).__name__}")
    leaves: list[tuple[str, Block]] = []
    feeds: dict[tuple[str, str], tuple[str, str]] = {}
    aliases: dict[str, tuple[str, str]] = {}
    input_aliases: dict[str, list[tuple[str, str]]] = {}

    exposed_targets: dict[str, list[str]] = {}
    elements: dict[str, tuple[tuple[str, str], int]] = {}
    inside: dict[int, str] = {}  # the diagrams being walked (by id) -> their paths, to catch self-nesting

    def walk(d: Diagram, prefix: str) -> None:
        inside[id(d)] = prefix[:-1]
        for name, b in d.blocks.items():
            if isinstance(b, Block):
                leaves.append((prefix + name, b))
            else:
                if id(b) in inside:
                    raise DiagramError(_nesting_message(inside, id(b), prefix + name))
                walk(b, prefix + name + ".")
                for n, ts in b.exposed_inputs.items():
                    exposed_targets[f"{prefix}{name}.{n}"] = [f"{prefix}{name}.{t}" for t in ts]
            for p in b.outputs:
                aliases[f"{prefix}{name}.{p.name}"] = _leaf_output(d, prefix, f"{name}.{p.name}", elements)
            for p in b.inputs:
                input_aliases[f"{prefix}{name}.{p.name}"] = _leaf_inputs(d, prefix, f"{name}.{p.name}")
        for src, dst in d.connections:
            s = _leaf_output(d, prefix, src, elements)
            for leaf_in in _leaf_inputs(d, prefix, dst):
                feeds[leaf_in] = s
        del inside[id(d)]

    walk(diagram, "")
    for addr, targets in input_aliases.items():
        src = feeds.get(targets[0]) if targets else None
        if src is not None:
            aliases.setdefault(addr, src)
    top_inputs = {
        n: [leaf for t in ts for leaf in _leaf_inputs(diagram, "", t)] for n, ts in diagram.exposed_inputs.items()
    }
    top_outputs = {n: _leaf_output(diagram, "", s, elements) for n, s in diagram.exposed_outputs.items()}
    for n, s in top_outputs.items():
        aliases.setdefault(n, s)
    for n, ts in diagram.exposed_inputs.items():
        exposed_targets[n] = list(ts)
        input_aliases[n] = top_inputs[n]
    blocks = dict(leaves)
    for name, (src, i) in elements.items():  # an entry's source leaf is listed before it
        blocks[name] = PortElement(i, blocks[src[0]].output_port(src[1]).size)
        leaves.append((name, blocks[name]))
        feeds[(name, "u")] = src
    return Flat(leaves, feeds, aliases, top_inputs, top_outputs, exposed_targets, input_aliases, elements)


def _nesting_message(inside: dict[int, str], again: int, path: str) -> str:
    """``diagram nests itself: a -> a.b -> a.b.a``: from the diagram met again to where it is met."""
    paths = list(inside.values())  # outermost first: dicts keep insertion order
    chain = [p or "(top)" for p in paths[paths.index(inside[again]) :]] + [path]
    return (
        f"diagram nests itself: {' -> '.join(chain)}, and {path} is {chain[0]} again; "
        "a diagram cannot contain itself, directly or through its sub-diagrams"
    )


def topological_order(deps: list[set[int]]) -> list[int]:
    """Kahn's algorithm on ``deps[i]`` (the nodes ``i`` depends on), stable in index order.

    Nodes on or behind a cycle are left out: a result shorter than ``deps`` means a loop.
    """
    users: list[list[int]] = [[] for _ in deps]
    for i, ds in enumerate(deps):
        for j in ds:
            users[j].append(i)
    count = [len(ds) for ds in deps]
    ready = [i for i, c in enumerate(count) if c == 0]
    heapq.heapify(ready)
    order = []
    while ready:
        i = heapq.heappop(ready)
        order.append(i)
        for j in users[i]:
            count[j] -= 1
            if count[j] == 0:
                heapq.heappush(ready, j)
    return order


def _order(leaves: list[tuple[str, Block]], feeds) -> list[int]:
    """Topological order of the leaves by direct feedthrough; stable in insertion order."""
    index = {name: i for i, (name, _) in enumerate(leaves)}
    deps: list[set[int]] = [set() for _ in leaves]
    for i, (name, blk) in enumerate(leaves):
        for j, port in enumerate(blk.inputs):
            if blk.feedthrough[:, j].any() and (name, port.name) in feeds:
                deps[i].add(index[feeds[(name, port.name)][0]])
    order = topological_order(deps)
    if len(order) < len(leaves):
        cycle = _cycle(deps, set(order))
        names = [f"{leaves[i][0]} ({leaves[i][1].kind})" for i in cycle]
        hints = [_default_feedthrough_hint(*leaves[i]) for i in dict.fromkeys(cycle)]
        raise DiagramError("algebraic loop through blocks " + " -> ".join(names) + "".join(h for h in hints if h))
    return order


def _cycle(deps, done) -> list[int]:
    """One cycle among the blocks left unordered, in signal-flow order, its first block repeated last."""
    start = next(i for i in range(len(deps)) if i not in done)
    path, seen = [start], {start: 0}
    node = start
    while True:
        node = next(j for j in deps[node] if j not in done)
        if node in seen:
            return list(reversed(path[seen[node] :] + [node]))
        seen[node] = len(path)
        path.append(node)


# Packages whose blocks declare their feedthrough on purpose, default or not.
_LIBRARY_PACKAGES = ("blocks", "systems", "studies")


def _default_feedthrough_hint(name: str, block: Block) -> str:
    """A hint for a block in an algebraic loop that may only be there by leaving ``feedthrough`` at its default.

    ``block.feedthrough_declared`` (when the base class records it) tells whether
    the constructor passed ``feedthrough``; without it, a block of a class outside
    the library with feedthrough everywhere is taken to have left the default.
    """
    declared = getattr(block, "feedthrough_declared", None)
    if declared is None:
        library = type(block).__module__.split(".")[0] in _LIBRARY_PACKAGES
        declared = library or not block.feedthrough.all()
    if declared:
        return ""
    n_out, n_in = block.feedthrough.shape
    return (
        f"; block {name!r} ({block.kind}) declares feedthrough by default (every output depends on every input "
        f"at the same instant): if its outputs do not read its inputs directly, pass feedthrough=False to "
        f"super().__init__, or a bool matrix of shape ({n_out}, {n_in}) (outputs x inputs) marking the pairs that do"
    )


@dataclass
class Schedule:
    """The flat structure of a diagram: leaves in execution order and array layout."""

    flat: Flat
    leaves: list[Leaf]  # in execution order
    n_signals: int
    n_inputs: int
    n_cont: int
    n_disc: int
    n_params: int
    delays: list[DelayLine]
    unconnected: list[str]

    @classmethod
    def build(cls, diagram: Diagram) -> Schedule:
        flat = flatten(diagram)
        order = _order(flat.leaves, flat.feeds)
        y_off = u_off = xc_off = xd_off = p_off = 0
        leaves: dict[str, Leaf] = {}
        for name, blk in flat.leaves:
            ny, nu, nx, npar = blk.output_width, blk.input_width, blk.n_states, blk.p.size
            if blk.state_kind == "continuous":
                xs = slice(xc_off, xc_off + nx)
                xc_off += nx
            else:
                xs = slice(xd_off, xd_off + nx)
                xd_off += nx
            leaf = Leaf(name, blk, slice(y_off, y_off + ny), slice(u_off, u_off + nu), xs, slice(p_off, p_off + npar))
            o = y_off
            for port in blk.outputs:
                leaf.out_index[port.name] = slice(o, o + port.size)
                o += port.size
            o = u_off
            for port in blk.inputs:
                leaf.in_index[port.name] = slice(o, o + port.size)
                o += port.size
            y_off, u_off, p_off = y_off + ny, u_off + nu, p_off + npar
            leaves[name] = leaf
        unconnected = []
        for name, blk in flat.leaves:
            leaf = leaves[name]
            dst, src = [], []
            for port in blk.inputs:
                feed = flat.feeds.get((name, port.name))
                if feed is None:
                    unconnected.append(f"{name}.{port.name}")
                    continue
                s = leaves[feed[0]].out_index[feed[1]]
                d = leaf.in_index[port.name]
                dst.extend(range(d.start, d.stop))
                src.extend(range(s.start, s.stop))
            leaf.gather_dst = np.array(dst, dtype=np.intp)
            leaf.gather_src = np.array(src, dtype=np.intp)
        delays = []
        for name, blk in flat.leaves:
            leaf = leaves[name]
            o = leaf.u.start + sum(p.size for p in blk.inputs)
            for dl in blk.delays:
                s = leaf.in_index[dl.port]
                n = s.stop - s.start
                delays.append(
                    DelayLine(name, dl.port, np.arange(s.start, s.stop), np.arange(o, o + n), dl.delay, dl.initial)
                )
                o += n
        ordered = [leaves[flat.leaves[i][0]] for i in order]
        return cls(flat, ordered, y_off, u_off, xc_off, xd_off, p_off, delays, unconnected)

    # -- lookups -----------------------------------------------------------
    def leaf(self, name: str) -> Leaf:
        for leaf in self.leaves:
            if leaf.name == name:
                return leaf
        raise DiagramError(f"unknown block {name!r}{suggest(str(name), [lf.name for lf in self.leaves])}")

    def signal(self, addr: str, entries: bool = False) -> tuple[str, slice]:
        """The canonical leaf output name and its slice in the signal vector for any address.

        With ``entries``, an entry of a vector output, ``"c.y[1]"``, is an
        address too: its name is the entry of the canonical output
        (``"c.y[1]"``), its slice that one entry. Without, such an address is
        refused with an error saying so: the caller takes whole ports.

        Examples
        --------
        >>> from blocks import Constant
        >>> sched = Schedule.build(Constant([1.0, 2.0]))
        >>> sched.signal("block.y"), sched.signal("block.y[1]", entries=True)
        (('block.y', slice(0, 2, None)), ('block.y[1]', slice(1, 2, None)))
        """
        if not isinstance(addr, str):
            raise DiagramError(f"a signal name is a string such as 'block.port', got {addr!r} ({type(addr).__name__})")
        if addr in self.flat.aliases:
            leaf_name, port = self.flat.aliases[addr]
            if entries and leaf_name in self.flat.elements:
                (src, src_port), i = self.flat.elements[leaf_name]
                start = self.leaf(src).out_index[src_port].start + i
                return leaf_name, slice(start, start + 1)
            return f"{leaf_name}.{port}", self.leaf(leaf_name).out_index[port]
        head, _, port = addr.rpartition(".")
        if head and ("[" in port or "]" in port):
            return self._entry(addr, head, port, entries)
        names = list(self.flat.aliases)
        raise DiagramError(f"unknown signal {addr!r}{suggest(addr, names)}")

    def _entry(self, addr: str, head: str, port: str, entries: bool) -> tuple[str, slice]:
        """``signal`` of an entry ``"c.y[1]"`` of a vector output."""
        base, i = split_element(port, addr)
        if not entries:
            raise DiagramError(
                f"{addr!r} selects an entry of {head}.{base}; this takes whole outputs: name {head}.{base} "
                "(its entries come as [0], [1], ...) or expose the entry as an output of the diagram"
            )
        name, s = self.signal(f"{head}.{base}", entries=True)
        n = s.stop - s.start
        if i >= n:
            raise DiagramError(f"{addr!r}: output {head}.{base} has {n} entr{'y' if n == 1 else 'ies'} (0 .. {n - 1})")
        return (name, s) if n == 1 else (f"{name}[{i}]", slice(s.start + i, s.start + i + 1))

    def initial_params(self) -> np.ndarray:
        P = np.zeros(self.n_params)
        for leaf in self.leaves:
            P[leaf.p] = leaf.block.p
        return P

    def param_index(self, addr: str) -> slice:
        """The slice of parameter ``"block.param"`` in the parameter vector."""
        if not isinstance(addr, str) or "." not in addr:
            raise DiagramError(
                f"a parameter is named 'block.param' (e.g. 'ctrl.k'), got {addr!r} ({type(addr).__name__})"
            )
        head, _, name = addr.rpartition(".")
        leaf = self.leaf(head)
        if name not in leaf.block.param_slices:
            blk = leaf.block
            hint = ""
            if blk.n_states and (name == "x0" or name in blk.state_names):
                state = name if name in blk.state_names else blk.state_names[0]
                hint = (
                    f"; initial states are not parameters: pass simulate(..., x0={{'{head}.{state}': value}}) "
                    f"(its states: {', '.join(map(repr, blk.state_names))}), or x0={{'{head}': [...]}} for all"
                )
            raise DiagramError(
                f"block {head!r} ({blk.kind}) has no parameter {name!r}{suggest(name, blk.param_names)}{hint}"
            )
        s = leaf.block.param_slices[name]
        return slice(leaf.p.start + s.start, leaf.p.start + s.stop)

    def initial_states(self) -> tuple[np.ndarray, np.ndarray]:
        xc, xd = np.zeros(self.n_cont), np.zeros(self.n_disc)
        for leaf in self.leaves:
            (xc if leaf.state_kind == "continuous" else xd)[leaf.x] = leaf.block.x0
        return xc, xd

    def late_gather(self) -> tuple[np.ndarray, np.ndarray]:
        """``(dst, src)`` of the gather after a stage's outputs, in execution order.

        Every input pair, less those a fed block gathered just before its own
        output from a block that ran before it: those values have not changed
        since. A held discrete block gathers only at its hits, so it keeps all
        its pairs.
        """
        position = np.zeros(self.n_signals, dtype=np.intp)
        for i, leaf in enumerate(self.leaves):
            position[leaf.y] = i
        dst, src = [], []
        for i, leaf in enumerate(self.leaves):
            blk = leaf.block
            fresh = (
                leaf.gather_dst.size
                and blk.has_feedthrough()
                and not (leaf.state_kind == "discrete" and blk.hold_output)
            )
            for d, g in zip(leaf.gather_dst, leaf.gather_src):
                if not (fresh and position[g] < i):
                    dst.append(int(d))
                    src.append(int(g))
        return np.array(dst, dtype=np.intp), np.array(src, dtype=np.intp)

    def read_signals(self) -> set[int]:
        """Indices of the signals some block reads: the sources of every input gather.

        Nothing else looks at a signal after stage 0 of a step (the finite check,
        the recording, the guards and ``u(t_k)`` of the discrete updates are all
        taken there), so at the later stages an output outside this set needs
        not be computed: both engines skip it (``docs/compiler.md``).
        """
        return {int(g) for leaf in self.leaves for g in leaf.gather_src}

    def check_connected(self) -> None:
        if self.unconnected:
            names = self.flat.input_names([tuple(u.rsplit(".", 1)) for u in self.unconnected])
            raise DiagramError(
                f"{len(names)} unconnected input(s): {', '.join(names)}; "
                "connect each to an output (a Constant for a fixed value)"
            )
