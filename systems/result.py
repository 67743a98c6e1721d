"""``Result``: recorded signals of a run, addressed by name; saved as npz, exported to pandas, CSV, xarray, plotted."""

from __future__ import annotations

import csv
import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from .errors import suggest


class Result:
    """Time grid ``t`` and recorded signals, ``res["block.port"]``.

    A scalar port gives an array of shape ``(len(t),)``, a vector port
    ``(len(t), n)``, and its entry ``res["c.y[1]"]`` one column. Exposed ports
    of nested diagrams and inputs can be used as aliases of the outputs that
    drive them.
    """

    def __init__(self, t: np.ndarray, data: dict[str, np.ndarray], aliases: dict[str, str] | None = None, info=None):
        self.t = np.asarray(t)
        self._data = dict(data)
        self.info = dict(info or {})
        self._aliases: dict[str, str] = {}
        self._aliases = {k: v for k, v in (aliases or {}).items() if k not in self._data and self._find(v) is not None}

    @property
    def signals(self) -> list[str]:
        """The recorded signal names (aliases excluded)."""
        return list(self._data)

    def _find(self, name: str) -> np.ndarray | None:
        """The samples of ``name``: a recorded signal, an alias, or an entry ``"c.y[1]"`` of a vector one."""
        name = self._aliases.get(name, name)
        if name in self._data:
            return self._data[name]
        base, bracket, rest = name.rpartition("[")
        if bracket and rest.endswith("]") and rest[:-1].isdigit():
            arr, i = self._find(base), int(rest[:-1])
            if arr is not None and arr.ndim - ("runs" in self.info) == 1:
                return arr if i == 0 else None  # the one entry of a scalar
            if arr is not None and arr.shape[-1] > i:
                return arr[..., i]
        return None

    def _width(self, samples: np.ndarray) -> int:
        """The entries of a signal's ``samples``: 1 for a scalar port, ``n`` for a vector one.

        A batch's stacked Result (``info["runs"]``) has a leading run axis.
        """
        return samples.shape[-1] if samples.ndim - ("runs" in self.info) == 2 else 1

    def __getitem__(self, name: str) -> np.ndarray:
        found = self._find(name) if isinstance(name, str) else None
        if found is None:
            names = list(self._data) + list(self._aliases)
            raise KeyError(f"signal {name!r} was not recorded{suggest(str(name), names)}")
        return found

    def __contains__(self, name: str) -> bool:
        return isinstance(name, str) and self._find(name) is not None

    def __len__(self) -> int:
        return self.t.size

    def save(self, path: str | Path) -> None:
        """Write an ``.npz`` with the time grid, the signals and the metadata.

        ``info`` may hold numbers, strings, None, numpy arrays and scalars, and
        lists, tuples and dicts of them: ``load`` gives them back with their
        types. Anything else cannot round-trip and is refused, naming its key,
        before the file is written.
        """
        arrays: dict[str, np.ndarray] = {}
        meta = {
            "format": FORMAT,
            "aliases": self._aliases,
            "info": _encode(self.info, "info", arrays),
            "signals": list(self._data),
        }
        signals = {f"sig:{k}": v for k, v in self._data.items()}
        with open(path, "wb") as f:  # an open file keeps the name as given (numpy would append .npz)
            np.savez_compressed(f, t=self.t, _meta=np.array(json.dumps(meta)), **arrays, **signals)

    @classmethod
    def load(cls, path: str | Path) -> Result:
        """The Result saved in ``path`` by ``save`` (``.npz`` may be left out).

        Raises
        ------
        FileNotFoundError
            No such file.
        ValueError
            The file is not one ``save`` wrote, or is damaged (truncated,
            altered, empty); the message names it and what is wrong.
        """
        path = Path(path)
        if not path.exists() and path.with_name(path.name + ".npz").exists():
            path = path.with_name(path.name + ".npz")
        if not path.is_file():
            raise FileNotFoundError(f"Result.load: no file {str(path)!r}")
        try:
            z = np.load(path, allow_pickle=False)
        except Exception as err:  # empty (EOFError), not a zip (numpy's pickle hint), truncated (BadZipFile)
            raise ValueError(f"Result.load: {path} is not an npz file written by Result.save ({_why(err)})") from None
        if not isinstance(z, np.lib.npyio.NpzFile):
            raise ValueError(f"Result.load: {path} holds a single .npy array, not an npz file written by Result.save")
        try:
            with z:
                return cls._read(z)
        except _NotAResult as err:
            raise ValueError(f"Result.load: {path} is not a Result written by Result.save: {err}") from None
        except Exception as err:  # a damaged entry: CRC, zlib or npy header errors
            raise ValueError(f"Result.load: {path} is damaged ({_why(err)})") from None

    @classmethod
    def _read(cls, z) -> Result:
        if "_meta" not in z.files:
            raise _NotAResult(f"it has no '_meta' entry (its entries: {', '.join(z.files[:8]) or 'none'})")
        try:
            meta = json.loads(str(z["_meta"]))
            names, aliases, info = meta["signals"], meta["aliases"], meta["info"]
        except (ValueError, KeyError, TypeError) as err:
            raise _NotAResult(f"its '_meta' entry is not the metadata Result.save writes ({_why(err)})") from None
        missing = [k for k in ["t", *(f"sig:{n}" for n in names)] if k not in z.files]
        if missing:
            raise _NotAResult(f"entries {', '.join(map(repr, missing))} listed in its metadata are missing")
        data = {k: z[f"sig:{k}"] for k in names}
        return cls(z["t"], data, aliases, _decode(info, z))

    # -- tables -------------------------------------------------------------------------------
    def columns(self, signals: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        """Every scalar column of ``signals`` (all recorded by default): ``name``, or ``name[i]`` for a vector port.

        Examples
        --------
        >>> res = Result([0.0, 1.0], {"a": np.zeros(2), "v": np.ones((2, 2))})
        >>> list(res.columns())
        ['a', 'v[0]', 'v[1]']
        """
        out = {}
        for name in self.signals if signals is None else _names(signals):
            arr = self[name]
            if self._width(arr) == 1 and arr.ndim - ("runs" in self.info) == 1:
                out[name] = arr
            else:
                out.update((f"{name}[{i}]", arr[..., i]) for i in range(arr.shape[-1]))
        return out

    def to_pandas(self, signals: Sequence[str] | None = None):
        """A ``pandas.DataFrame`` indexed by time ``t`` [s], a column per scalar (``name[i]`` for vectors).

        The run's metadata (``info``: step, method, engine, ...) is in the
        frame's ``attrs``. A batch's stacked Result is indexed by ``(run, t)``.
        Needs pandas: ``pip install "levitas[tables]"``.

        Examples
        --------
        >>> res = Result([0.0, 0.5], {"a": np.array([1.0, 2.0]), "v": np.eye(2)}, info={"dt": 0.5})
        >>> df = res.to_pandas()
        >>> df.columns.tolist(), df.index.name, df.attrs["dt"]
        (['a', 'v[0]', 'v[1]'], 't', 0.5)
        """
        pd = _optional("pandas", "Result.to_pandas")
        cols = self.columns(signals)
        if "runs" in self.info:
            runs = int(self.info["runs"])
            index = pd.MultiIndex.from_product([range(runs), self.t], names=["run", "t"])
            frame = pd.DataFrame({k: v.reshape(-1) for k, v in cols.items()}, index=index)
        else:
            frame = pd.DataFrame(cols, index=pd.Index(self.t, name="t"))
        frame.attrs.update(_plain(self.info))
        return frame

    def to_csv(self, path: str | Path, signals: Sequence[str] | None = None) -> None:
        """Write the time ``t`` [s] and every scalar column (``columns``) as CSV, to 17 significant digits.

        One header row, then one row per sample (``run, t, ...`` for a batch's
        stacked Result); the numbers read back exactly. Needs no pandas. The
        metadata stays in ``info`` (``save`` keeps it).
        """
        cols = self.columns(signals)
        stacked = "runs" in self.info
        head = (["run"] if stacked else []) + ["t", *cols]
        if stacked:
            runs = int(self.info["runs"])
            lead = [np.repeat(np.arange(runs), self.t.size), np.tile(self.t, runs)]
        else:
            lead = [self.t]
        table = np.column_stack(lead + [v.reshape(-1) for v in cols.values()])
        with open(path, "w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(head)
            for row in table:
                writer.writerow([repr(float(v)) for v in row])

    def to_xarray(self, signals: Sequence[str] | None = None):
        """An ``xarray.Dataset`` of the signals over coordinate ``t`` [s] (and ``run``), ``info`` in its attrs.

        A vector port ``v`` has a second dimension ``v_entry``. Needs xarray:
        ``pip install "levitas[tables]"``.
        """
        xr = _optional("xarray", "Result.to_xarray")
        lead = ("run", "t") if "runs" in self.info else ("t",)
        variables = {}
        for name in self.signals if signals is None else _names(signals):
            arr = self[name]
            vector = arr.ndim > len(lead)
            variables[name] = ((*lead, f"{name}_entry") if vector else lead, arr)
        coords = {"t": self.t}
        if "runs" in self.info:
            coords["run"] = np.arange(int(self.info["runs"]))
        return xr.Dataset(variables, coords=coords, attrs=_plain(self.info))

    # -- a scope -----------------------------------------------------------------------------
    def plot(
        self,
        signals: Sequence[str] | None = None,
        *,
        groups: Sequence[Sequence[str]] | Mapping[str, Sequence[str]] | None = None,
        units: Mapping[str, str] | None = None,
        title: str | None = None,
        figsize: tuple[float, float] | None = None,
    ):
        """A scope: the signals against time [s], one axis per group; returns the ``matplotlib`` Figure.

        Parameters
        ----------
        signals : list of str, optional
            The signals to show, one axis each (all recorded by default).
            Entries are names too, ``"c.y[1]"``.
        groups : list of lists of str, or mapping of title to list, optional
            The signals of each axis instead (a mapping titles the axes).
        units : mapping of str to str, optional
            A unit per signal for the axis labels (``"q [m]"`` for one
            signal, the units for several), beside those the run recorded
            in ``info["units"]`` (from blocks declaring ``output_units``).
        title, figsize
            The figure's title and size in inches.

        Notes
        -----
        A vector port draws a line per entry; a batch's stacked Result a line
        per run. Legends sit to the right of their axis, off the data.

        Examples
        --------
        >>> res = Result(np.linspace(0, 1, 11), {"a": np.zeros(11), "b": np.ones((11, 2))})
        >>> fig = res.plot(groups={"both": ["a", "b"]}, units={"a": "m"})
        >>> len(fig.axes), fig.axes[0].get_xlabel(), fig.axes[0].get_ylabel()
        (1, 't [s]', 'm')
        """
        from matplotlib.figure import Figure

        panels = _panels(self, signals, groups)
        known = {**dict(self.info.get("units") or {}), **dict(units or {})}
        fig = Figure(figsize=figsize or (8.0, 1.0 + 2.2 * len(panels)), layout="constrained")
        axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
        for ax, (label, names) in zip(axes, panels):
            for name in names:
                self._draw(ax, name)
            ax.set_ylabel(_axis_label(names, known))
            if label:
                ax.set_title(label, loc="left", fontsize="medium")
            ax.grid(True, alpha=0.3)
            if len(ax.get_lines()) > 1:
                ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize="small")
        axes[-1].set_xlabel("t [s]")
        if title:
            fig.suptitle(title)
        return fig

    def _draw(self, ax, name: str) -> None:
        """The lines of signal ``name`` on ``ax``: one per entry, per run."""
        arr = self[name]
        stacked = "runs" in self.info
        runs = arr if stacked else arr[None]
        for r, samples in enumerate(runs):
            entries = samples[:, None] if samples.ndim == 1 else samples
            for i in range(entries.shape[1]):
                label = name if entries.shape[1] == 1 else f"{name}[{i}]"
                label = f"{label} (run {r})" if stacked else label
                ax.plot(self.t, entries[:, i], label=label, lw=1.0)

    def __repr__(self) -> str:
        span = f"t in [{self.t[0]:g}, {self.t[-1]:g}]" if self.t.size else "empty"
        return f"<Result: {len(self._data)} signals, {self.t.size} samples, {span}>"


def _names(signals) -> list[str]:
    if isinstance(signals, str):
        return [signals]
    names = list(signals)
    if not all(isinstance(n, str) for n in names):
        raise TypeError(f"signals must be a signal name or a list of them, got {signals!r}")
    return names


def _optional(module: str, who: str):
    """Import the optional package ``module``, or an ImportError naming the extra that installs it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise ImportError(
            f'{who} needs {module}, which is not installed: pip install "levitas[tables]" (or pip install {module})'
        ) from None


def _plain(info: Mapping) -> dict:
    """``info`` as attributes of a table: numpy scalars as Python numbers, the rest as it is."""
    return {k: v.item() if isinstance(v, np.generic) else v for k, v in info.items()}


def _panels(res: Result, signals, groups) -> list[tuple[str | None, list[str]]]:
    """``(title, names)`` of every axis of ``Result.plot``, the names checked against ``res``."""
    if groups is not None and signals is not None:
        raise ValueError("plot: pass signals (one axis each) or groups (the signals of each axis), not both")
    if groups is None:
        panels = [(None, [n]) for n in (res.signals if signals is None else _names(signals))]
    elif isinstance(groups, Mapping):
        panels = [(str(k), _names(v)) for k, v in groups.items()]
    else:
        panels = [(None, _names(g)) for g in groups]
    if not panels or not all(names for _, names in panels):
        raise ValueError("plot: nothing to draw; name at least one signal in each group")
    for _, names in panels:
        for n in names:
            res[n]  # a KeyError naming the signal and the close names
    return panels


def _axis_label(names: list[str], units: Mapping[str, str]) -> str:
    """``"q [m]"`` for one signal; the units of several, ``"m, m/s"`` (their legend names them)."""
    found = [units.get(n) or units.get(n.rpartition("[")[0]) for n in names]
    if len(names) == 1:
        return f"{names[0]} [{found[0]}]" if found[0] else names[0]
    return ", ".join(dict.fromkeys(u for u in found if u))


#: Version of the npz layout ``save`` writes (1: info values typed, arrays as entries ``info:<n>``)
FORMAT = 1


class _NotAResult(Exception):
    """An npz file that ``Result.save`` did not write."""


def _why(err: Exception) -> str:
    return f"{type(err).__name__}: {err}"


def _encode(value, where: str, arrays: dict[str, np.ndarray]):
    """``value`` as JSON, its numpy arrays and scalars moved to ``arrays`` (the npz entries ``info:<n>``).

    Tuples, dicts with other than string keys and numpy values are tagged so
    that ``_decode`` gives them back as they were. ``where`` names the value
    in the error for one that cannot be saved.
    """
    if isinstance(value, (np.ndarray, np.generic)):
        arr = np.asarray(value)
        if arr.dtype.hasobject:
            raise TypeError(f"Result.save: {where} is an array of Python objects, which an npz file cannot hold")
        key = f"info:{len(arrays)}"
        arrays[key] = arr
        return {"__array__": key, "scalar": isinstance(value, np.generic)}
    if value is None or type(value) in (bool, int, float, str):  # exact types: JSON gives back no subclass
        return value
    if type(value) in (list, tuple):
        items = [_encode(v, f"{where}[{i}]", arrays) for i, v in enumerate(value)]
        return items if isinstance(value, list) else {"__tuple__": items}
    if type(value) is dict:
        if all(type(k) is str and not k.startswith("__") for k in value):
            return {k: _encode(v, f"{where}[{k!r}]", arrays) for k, v in value.items()}
        return {"__items__": [[_encode(k, f"a key of {where}", arrays), _encode(v, f"{where}[{k!r}]", arrays)]
                              for k, v in value.items()]}  # fmt: skip
    raise TypeError(
        f"Result.save: {where} is a {type(value).__name__} ({value!r:.80}), which cannot be saved and loaded back; "
        "keep info to numbers, strings, None, numpy arrays and scalars, and lists, tuples and dicts of them"
    )


def _decode(value, z):
    """The value ``_encode`` wrote, with the arrays read from npz file ``z``."""
    if isinstance(value, list):
        return [_decode(v, z) for v in value]
    if not isinstance(value, dict):
        return value
    if set(value) == {"__array__", "scalar"}:
        arr = z[value["__array__"]]
        return arr[()] if value["scalar"] else arr
    if set(value) == {"__tuple__"}:
        return tuple(_decode(v, z) for v in value["__tuple__"])
    if set(value) == {"__items__"}:
        return {_decode(k, z): _decode(v, z) for k, v in value["__items__"]}
    return {k: _decode(v, z) for k, v in value.items()}
