"""Load pickles from the internet without running anything in them.

``pickle.load`` calls whatever global a file names (``os.system``, ``builtins.eval`` ...), so a
downloaded pickle is a program. ``load_data_pickle`` resolves globals through an allow-list of
pure-data constructors only: numpy arrays, dtypes and scalars, and builtin containers and
scalars. Any other global stops the load before it is called, with a ``SourceError`` naming the
file and the global. BridgeData V2's ``obs_dict.pkl`` / ``policy_out.pkl`` need nothing more.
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
        return DataUnpickler(io.BytesIO(data), encoding="latin1").load()
    except ForbiddenGlobal as exc:
        raise SourceError(
            f"pickle refers to {exc.module}.{exc.name}, which is not plain data (numpy arrays, dicts, lists, "
            "scalars); refused without running it",
            path=str(path),
            episode=episode,
        ) from None
    except Exception as exc:  # truncated or corrupt: EOFError, UnpicklingError, ValueError, ...
        raise SourceError(f"unreadable pickle: {type(exc).__name__}: {exc}", path=str(path), episode=episode) from None
