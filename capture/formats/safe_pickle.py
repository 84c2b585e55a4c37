"""Load pickled numpy data (``np.save(..., allow_pickle=True)`` files) without running any code.

A pickle names functions to call; a hostile or damaged one can run code or, through numpy's own
``ndarray.__setstate__``, crash the interpreter. This unpickler resolves only the few names numpy
pickles of arrays use and maps them to stand-ins: an array is rebuilt here with ``np.frombuffer``
after its shape, dtype and byte count agree. Anything else is refused. The pure-Python unpickler
is used: fuzzing the C one with damaged bytes crashed the interpreter (bytearray buffer errors).

Supported: numeric, bool, str (U/S) and object arrays; numpy scalars; dict, list, tuple, set, str,
bytes, int, float, bool, None.

Public API, for readers of other pickled formats (articap.solvers.model_files reads MANO pickles):

- `load(f)`: the object in `f`, arrays as real ndarrays.
- `Unpickler`: the allow-list unpickler. A subclass may override `find_class` to allow more names
  (stand-ins of its own, never the real classes) and must end with ``super().find_class(...)`` so
  that numpy's names keep their stand-ins and everything else is still refused.
- `ArrayStandIn`: what a pickled ndarray becomes until `materialise`; a subclass may override
  `__setstate__` to normalise a state (e.g. Python 2's latin1 str bytes) before ``super().__setstate__``.
- `scalar(dtype, data)`: the numpy scalar of `data` bytes; wrap it to normalise `data` the same way.
- `materialise(obj)`: `obj` with every stand-in inside (arrays, dtypes; through dict, list, tuple)
  replaced by the real numpy value; call it on whatever a subclass's own stand-ins receive as state.
Every refusal is a `pickle.UnpicklingError`.
"""
from __future__ import annotations

import io
import math
import pickle
import struct

import numpy as np

__all__ = ["load", "Unpickler", "ArrayStandIn", "scalar", "materialise", "LOAD_ERRORS"]

# What `load` (the pure-Python pickle machinery plus the stand-ins here) raises on damaged bytes,
# measured by feeding it ~55000 truncated, byte-flipped and random-byte pickles of ARCTIC dicts
# (protocols 2 and 4) and MANO-like chumpy pickles: UnpicklingError, EOFError, KeyError (unknown
# opcode), IndexError / AttributeError / TypeError (opcodes applied to the wrong objects),
# ValueError (with UnicodeDecodeError / UnicodeEncodeError), struct.error, MemoryError (a huge
# claimed length). Anything else from inside `load` is a bug in articap.
LOAD_ERRORS = (pickle.UnpicklingError, EOFError, KeyError, IndexError, AttributeError, TypeError, ValueError,
               struct.error, MemoryError)

_KINDS = "biufcUS?O"
_MAX_ITEMS = 1 << 31


class _Dtype:
    """Stand-in for numpy.dtype(spec, align, copy) + __setstate__((version, byteorder, ...))."""

    def __init__(self, spec, align=False, copy=True):
        if not isinstance(spec, str):
            raise pickle.UnpicklingError(f"unsupported dtype spec {spec!r}")
        self.spec, self.order = spec, "|"

    def __setstate__(self, state):
        if isinstance(state, tuple) and len(state) > 1 and state[1] in ("<", ">", "|", "="):
            self.order = state[1]

    def real(self) -> np.dtype:
        dt = np.dtype(self.spec)
        if dt.kind not in _KINDS or dt.fields is not None or dt.subdtype is not None:
            raise pickle.UnpicklingError(f"unsupported dtype {self.spec!r}")
        return dt.newbyteorder(self.order) if self.order in "<>" else dt


def _to_dtype(d) -> np.dtype:
    if not isinstance(d, _Dtype):
        raise pickle.UnpicklingError("array without a dtype")
    return d.real()


def _shape(shape) -> tuple[int, ...]:
    if not (isinstance(shape, tuple) and all(isinstance(n, int) and 0 <= n < _MAX_ITEMS for n in shape)):
        raise pickle.UnpicklingError(f"bad array shape {shape!r}")
    if math.prod(shape) >= _MAX_ITEMS:
        raise pickle.UnpicklingError(f"array shape {shape} too large")
    return shape


def _from_bytes(data, dtype: np.dtype, shape, fortran: bool) -> np.ndarray:
    if not isinstance(data, (bytes, bytearray)):
        raise pickle.UnpicklingError("array data is not bytes")
    n = math.prod(shape)
    if len(data) != n * dtype.itemsize:
        raise pickle.UnpicklingError(f"array of shape {shape} {dtype} needs {n * dtype.itemsize} bytes, "
                                     f"has {len(data)}")
    return np.frombuffer(bytes(data), dtype=dtype, count=n).reshape(shape, order="F" if fortran else "C").copy()


class ArrayStandIn:
    """Stand-in for numpy._core.multiarray._reconstruct(ndarray, (0,), b'b') + __setstate__.

    `array` is None until `__setstate__((version, shape, dtype, fortran, data))` checks the state
    and builds the ndarray (`materialise` then returns it); subclasses may normalise `state` first.
    """

    def __init__(self, *args):
        self.array = None

    def __setstate__(self, state):
        if not (isinstance(state, tuple) and len(state) == 5):
            raise pickle.UnpicklingError("bad ndarray state")
        _, shape, dtype, fortran, data = state
        shape, dtype = _shape(shape), _to_dtype(dtype)
        if dtype.kind == "O":
            if not isinstance(data, list) or len(data) != math.prod(shape):
                raise pickle.UnpicklingError("bad object array data")
            self.array = _object_array(data).reshape(shape, order="F" if fortran else "C")
        else:
            self.array = _from_bytes(data, dtype, shape, bool(fortran))


def _object_array(items: list) -> np.ndarray:
    out = np.empty(len(items), dtype=object)
    for i, v in enumerate(items):  # item by item: numpy would broadcast nested sequences
        out[i] = v
    return out


def scalar(dtype, data=None):
    """numpy._core.multiarray.scalar(dtype, data): one value of `dtype` from its `data` bytes."""
    dt = _to_dtype(dtype)
    if dt.kind == "O":
        raise pickle.UnpicklingError("object scalar")
    return _from_bytes(data, dt, (1,), False)[0]


def _frombuffer(buf, dtype, shape, order):
    arr = ArrayStandIn()
    arr.array = _from_bytes(bytes(buf), _to_dtype(dtype) if isinstance(dtype, _Dtype) else np.dtype("u1"),
                            _shape(tuple(shape)), order == "F")
    return arr


def _latin1(text, encoding="latin1"):
    """_codecs.encode as protocol-2 pickles use it for bytes."""
    if not isinstance(text, str) or encoding not in ("latin1", "latin-1"):
        raise pickle.UnpicklingError("unsupported _codecs.encode call")
    return text.encode("latin1")


_NAMES = {
    ("_codecs", "encode"): _latin1,
    ("numpy._core.multiarray", "_reconstruct"): ArrayStandIn,
    ("numpy._core.multiarray", "scalar"): scalar,
    ("numpy._core.numeric", "_frombuffer"): _frombuffer,
    ("numpy", "ndarray"): ArrayStandIn,
    ("numpy", "dtype"): _Dtype,
    ("builtins", "set"): set,
    ("builtins", "frozenset"): frozenset,
    ("collections", "OrderedDict"): dict,
}


class Unpickler(pickle._Unpickler):  # the pure-Python one: damaged input cannot reach C code paths
    """Allow-list unpickler: numpy's array names map to stand-ins, a few builtins pass, all else is refused.

    Subclasses extend `find_class` (see the module docstring) and pass ``encoding=`` as pickle does.
    """

    def find_class(self, module, name):
        if module.startswith("numpy.core"):  # numpy 1 wrote numpy.core.*
            module = "numpy._core" + module[len("numpy.core"):]
        try:
            return _NAMES[(module, name)]
        except KeyError:
            raise pickle.UnpicklingError(f"refers to {module}.{name}, which numpy data never holds; not loaded "
                                         "(a pickle can run code)") from None


def materialise(obj, depth=0):
    """`obj` with stand-ins replaced by real numpy arrays / dtypes, through dict, list and tuple."""
    if depth > 50:
        raise pickle.UnpicklingError("nesting too deep")
    if isinstance(obj, ArrayStandIn):
        if obj.array is None:
            raise pickle.UnpicklingError("array without state")
        obj = obj.array
        if obj.dtype == object:
            return _object_array([materialise(v, depth + 1) for v in obj.ravel().tolist()]).reshape(obj.shape)
        return obj
    if isinstance(obj, _Dtype):
        return obj.real()
    if isinstance(obj, dict):
        return {materialise(k, depth + 1): materialise(v, depth + 1) for k, v in obj.items()}
    if isinstance(obj, list):
        return [materialise(v, depth + 1) for v in obj]
    if isinstance(obj, tuple):
        return tuple(materialise(v, depth + 1) for v in obj)
    return obj


def load(f: io.BufferedIOBase):
    """The object pickled in `f` (numpy arrays as real arrays); raises on anything else."""
    return materialise(Unpickler(f).load())
