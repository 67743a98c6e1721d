"""``Result``: recorded signals of a run, addressed by name, saved as npz."""

from __future__ import annotations

import json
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
            arr = self._find(base)
            if arr is not None and self._width(arr) > int(rest[:-1]):
                return arr[..., int(rest[:-1])]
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

    def __repr__(self) -> str:
        span = f"t in [{self.t[0]:g}, {self.t[-1]:g}]" if self.t.size else "empty"
        return f"<Result: {len(self._data)} signals, {self.t.size} samples, {span}>"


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
