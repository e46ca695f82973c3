"""Load pickles from the internet without running anything in them.

``pickle.load`` calls whatever global a file names (``os.system``, ``builtins.eval`` ...), so a
downloaded pickle is a program. ``load_data_pickle`` resolves globals through an allow-list of
pure-data constructors only: numpy arrays, dtypes and scalars, and builtin containers and
scalars. Any other global stops the load before it is called, with a ``SourceError`` naming the
file and the global. BridgeData V2's ``obs_dict.pkl`` / ``policy_out.pkl`` need nothing more.

The allow-list alone is not enough: ``numpy.dtype.__setstate__`` trusts the flags a pickle gives
it, so a structured dtype holding an object field can claim "no objects", and the array's raw
bytes then become pointers that the first cast (``np.asarray(x, dtype=float)``) dereferences: a
segfault, or worse. So every loaded value is walked *before anything reads array data*: only
exact ``ndarray``s and numpy scalars of plain kinds (bool, int, float, complex, bytes, str,
datetime) pass; fields, sub-arrays, object/void kinds and ndarray subclasses are refused. The walk
reads only type and dtype metadata, never an element.
"""

from __future__ import annotations

import builtins
import codecs
import collections
import io
import pickle
from pathlib import Path
from typing import Any

import numpy as np

from uniskill_data.errors import SourceError


def _allowed() -> dict[tuple[str, str], Any]:
    from numpy._core import multiarray, numeric

    table: dict[tuple[str, str], Any] = {}
    # numpy < 2 wrote `numpy.core.*`, numpy >= 2 writes `numpy._core.*`: same functions.
    for package in ("numpy.core", "numpy._core"):
        table[(f"{package}.multiarray", "_reconstruct")] = multiarray._reconstruct
        table[(f"{package}.multiarray", "scalar")] = multiarray.scalar
        table[(f"{package}.numeric", "_frombuffer")] = numeric._frombuffer  # protocol-5 arrays
    table[("numpy", "ndarray")] = np.ndarray
    table[("numpy", "dtype")] = np.dtype
    for name in ("dict", "list", "tuple", "set", "frozenset", "int", "float", "complex", "bool", "str", "bytes",
                 "bytearray"):
        table[("builtins", name)] = getattr(builtins, name)
        table[("__builtin__", name)] = getattr(builtins, name)  # Python 2 pickles
    # Protocol-2 pickles store bytes as _codecs.encode(text, 'latin1'): a pure string function.
    table[("_codecs", "encode")] = codecs.encode
    table[("collections", "OrderedDict")] = collections.OrderedDict
    return table


class ForbiddenGlobal(pickle.UnpicklingError):
    def __init__(self, module: str, name: str):
        self.module, self.name = module, name
        super().__init__(f"{module}.{name}")


class DataUnpickler(pickle.Unpickler):
    """An Unpickler whose ``find_class`` admits only the allow-list."""

    _table: dict[tuple[str, str], Any] | None = None

    def find_class(self, module: str, name: str) -> Any:
        if DataUnpickler._table is None:
            DataUnpickler._table = _allowed()
        try:
            return DataUnpickler._table[(module, name)]
        except KeyError:
            raise ForbiddenGlobal(module, name) from None


def load_data_pickle(path: str | Path, *, episode: str | None = None) -> Any:
    """Unpickle ``path`` admitting only numpy arrays/dtypes/scalars and builtin containers."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise SourceError("file not found", path=str(path), episode=episode) from None
    except OSError as exc:
        raise SourceError(f"cannot read pickle: {exc}", path=str(path), episode=episode) from None
    try:
        # latin1 lets numpy arrays pickled under Python 2 load (their buffers are byte strings).
        value = DataUnpickler(io.BytesIO(data), encoding="latin1").load()
    except ForbiddenGlobal as exc:
        raise SourceError(
            f"pickle refers to {exc.module}.{exc.name}, which is not plain data (numpy arrays, dicts, lists, "
            "scalars); refused without running it",
            path=str(path),
            episode=episode,
        ) from None
    except Exception as exc:  # truncated or corrupt: EOFError, UnpicklingError, ValueError, ...
        raise SourceError(f"unreadable pickle: {type(exc).__name__}: {exc}", path=str(path), episode=episode) from None
    problem = unsafe_value(value)
    if problem:
        raise SourceError(f"pickle holds {problem}; refused before reading it", path=str(path), episode=episode)
    return value


# dtype kinds whose bytes are plain values: bool, int, uint, float, complex, bytes, str, m8, M8.
_PLAIN_KINDS = frozenset("biufcSUmM")
_CONTAINERS = (dict, list, tuple, set, frozenset)  # OrderedDict is a dict
_SCALARS = (str, bytes, bytearray, int, float, complex, bool, type(None))


def _dtype_problem(dt: Any, what: str) -> str | None:
    if type(dt) is not np.dtype and not isinstance(dt, np.dtype):
        return f"{what} with a dtype of type {type(dt).__name__}"
    # Each test reads one metadata attribute; any of them flags a dtype whose bytes are not
    # plain values (hasobject is tested too, but forged flags make it lie, hence the others).
    if dt.fields is not None or dt.names is not None:
        return f"{what} with a structured dtype (fields {list(dt.names or ())})"
    if dt.subdtype is not None:
        return f"{what} with a sub-array dtype"
    if dt.kind not in _PLAIN_KINDS or dt.hasobject:
        return f"{what} of dtype kind {dt.kind!r} ({dt.str}), not plain numbers or text"
    return None


def unsafe_value(value: Any) -> str | None:
    """What in ``value`` is not plain data (a description), or None. Iterative (a pickle can nest
    deeper than the recursion limit, or refer to itself); looks at types and dtypes only."""
    stack, seen = [value], set()
    while stack:
        x = stack.pop()
        t = type(x)
        if t in _SCALARS:
            continue
        if id(x) in seen:
            continue
        seen.add(id(x))
        if isinstance(x, np.ndarray):
            if t is not np.ndarray:
                return f"an ndarray subclass ({t.__module__}.{t.__name__})"
            problem = _dtype_problem(x.dtype, "an array")
            if problem:
                return problem
        elif isinstance(x, np.generic):
            problem = _dtype_problem(x.dtype, f"a numpy scalar ({t.__name__})")
            if problem:
                return problem
        elif isinstance(x, np.dtype):
            problem = _dtype_problem(x, "a bare dtype")
            if problem:
                return problem
        elif isinstance(x, dict):
            for k, v in x.items():
                stack.append(k)
                stack.append(v)
        elif isinstance(x, _CONTAINERS):
            stack.extend(x)
        elif isinstance(x, _SCALARS):  # subclasses of str/int/... cannot come from the allow-list
            return f"an instance of {t.__module__}.{t.__name__}"
        else:
            return f"an object of type {t.__module__}.{t.__name__}"
    return None
