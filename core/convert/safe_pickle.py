"""Loading a FLAME pickle without running its code: an allow-list unpickler.

A pickle can name any importable callable and call it while loading (``os.system`` included).
FLAME's ``generic_model.pkl`` (2020) and ``flame2023*.pkl`` hold numpy arrays, a scipy sparse
matrix and chumpy ``Ch`` objects (written under Python 2). This unpickler resolves only:

* numpy's array reconstruction (``numpy.core.multiarray._reconstruct``/``scalar``, also under
  ``numpy._core``), ``numpy.ndarray`` and ``numpy.dtype``;
* ``copy_reg._reconstructor`` / ``copyreg._reconstructor`` — only for the stand-ins below;
* ``_codecs.encode`` — only latin-1 text to bytes (how protocol 2 stores bytes), and ``bytes()``
  without arguments (an empty array's data);
* ``chumpy.ch.Ch`` and chumpy's other array classes, and ``scipy.sparse`` matrix classes — as
  inert stand-ins (:class:`Stand`) that keep the pickled state, so no chumpy is needed and no
  constructor of those libraries runs.

Any other global — a hostile pickle — raises :class:`UnsafePickle` naming it. Every array a
pickle builds is checked before memory is touched (:mod:`core.files.limits`: a valid shape, at
most ``MOMO_PRT_MAX_ARRAY_BYTES``, raw data of exactly that size), and a sparse matrix's parts
(``data``, ``indices``, ``indptr``, its shape) are checked against each other before it is made
dense.
"""
from __future__ import annotations

import io
import pickle

import numpy as np

from ..files.limits import array_bytes, max_array_bytes


class UnsafePickle(pickle.UnpicklingError):
    pass


def _checked_size(shape, dtype, what) -> int:
    """Bytes of an array the pickle asks for; UnsafePickle where it is not a valid shape or over
    the limit."""
    try:
        n = array_bytes(shape, dtype)
    except (ValueError, TypeError) as e:
        raise UnsafePickle(f"{what}: not a valid array ({e})") from None
    if n > max_array_bytes():
        raise UnsafePickle(f"{what}: asks for an array of {n / 2**30:.3g} GiB (shape {tuple(shape)}), over the limit "
                           f"of {max_array_bytes() / 2**30:.3g} GiB (MOMO_PRT_MAX_ARRAY_BYTES)")
    return n


class _CheckedArray(np.ndarray):
    """What the pickle's arrays are reconstructed as: its state (shape, dtype, raw data) is checked
    before numpy sets it."""

    def __setstate__(self, state):
        if not isinstance(state, tuple) or len(state) not in (4, 5):
            raise UnsafePickle("numpy array: its pickled state is not (shape, dtype, order, data)")
        shape, dtype, _, raw = state[-4:]
        if not isinstance(dtype, np.dtype):
            raise UnsafePickle("numpy array: its pickled dtype is not a numpy dtype")
        n = _checked_size(shape, dtype, "numpy array")
        if dtype.hasobject:
            if not isinstance(raw, list) or len(raw) != n // dtype.itemsize:
                raise UnsafePickle(f"numpy array: object data does not match its shape {tuple(shape)}")
        elif not isinstance(raw, (bytes, bytearray)) or len(raw) != n:
            raise UnsafePickle(f"numpy array: {len(raw) if isinstance(raw, (bytes, bytearray)) else 'no'} bytes of "
                               f"data for shape {tuple(shape)} of {dtype} ({n} bytes)")
        super().__setstate__(state)


_NUMPY_RECONSTRUCT = np.zeros(1).__reduce__()[0]


def _ndarray(*args, **kwargs):
    """``numpy.ndarray`` as a pickle may name it: the subtype marker of numpy's reconstructor;
    called (``ndarray(shape, dtype)``), a checked empty array."""
    shape = args[0] if args else kwargs.get("shape", ())
    dtype = np.dtype(args[1] if len(args) > 1 else kwargs.get("dtype", float))
    _checked_size(shape, dtype, "numpy.ndarray")
    return np.zeros(shape, dtype).view(_CheckedArray)


def _reconstruct(subtype, shape, dtype):
    """numpy's array reconstructor, only for ``numpy.ndarray`` and a small starting shape."""
    if subtype is not _ndarray:
        raise UnsafePickle(f"numpy reconstruction of {subtype!r} is not allowed")
    _checked_size(shape, np.dtype(dtype) if not isinstance(dtype, bytes) else np.uint8, "numpy array")
    return _NUMPY_RECONSTRUCT(_CheckedArray, shape, dtype)


def _sparse_dense(name, s) -> np.ndarray:
    """A pickled scipy.sparse CSR/CSC matrix's state as a dense array, its parts checked first:
    a 2-D shape within the limit, ``indptr`` of the major dimension + 1 non-decreasing entries from
    0 to ``len(indices)`` = ``len(data)``, every index within the minor dimension."""
    shape = s.get("_shape", s.get("shape"))
    if not isinstance(shape, tuple) or len(shape) != 2:
        raise UnsafePickle(f"scipy.sparse.{name}: shape {shape!r} is not two numbers")
    _checked_size(shape, np.float64, f"scipy.sparse.{name}")
    data, indices, indptr = (np.asarray(s[k]) for k in ("data", "indices", "indptr"))
    rows, cols = (int(n) for n in shape)
    major, minor = (rows, cols) if "csr" in name else (cols, rows)
    if data.ndim != 1 or indices.ndim != 1 or indptr.ndim != 1 or data.dtype.kind not in "fiub" \
            or indices.dtype.kind not in "iu" or indptr.dtype.kind not in "iu":
        raise UnsafePickle(f"scipy.sparse.{name}: data, indices and indptr are not 1-D number arrays")
    if len(indptr) != major + 1 or len(indices) != len(data) or (len(indptr) and (
            indptr[0] != 0 or indptr[-1] != len(indices) or (np.diff(indptr.astype(np.int64)) < 0).any())):
        raise UnsafePickle(f"scipy.sparse.{name}: indptr does not index its {len(indices)} entries")
    if len(indices) and (indices.min() < 0 or indices.max() >= minor):
        axis = "columns" if "csr" in name else "rows"
        raise UnsafePickle(f"scipy.sparse.{name}: an index lies outside its {minor} {axis}")
    from scipy import sparse
    cls = sparse.csr_matrix if "csr" in name else sparse.csc_matrix
    return cls((data, indices, indptr), shape=(rows, cols)).toarray()


class Stand:
    """An inert stand-in for a chumpy or scipy.sparse object: ``state`` is what was pickled."""

    module = name = ""

    def __setstate__(self, state):
        self.state = state

    def array(self):
        """The numbers: a chumpy Ch's ``x``, or a sparse matrix as a dense array."""
        s = self.state if isinstance(getattr(self, "state", None), dict) else {}
        if "x" in s:
            return np.asarray(s["x"])
        if {"data", "indices", "indptr"} <= set(s):
            return _sparse_dense(self.name, s)
        raise UnsafePickle(f"{self.module}.{self.name}: no array in the pickled state")


_STANDS = {}


def _stand(module, name):
    key = (module, name)
    if key not in _STANDS:
        _STANDS[key] = type(name, (Stand,), {"module": module, "name": name})
    return _STANDS[key]


def _reconstructor(cls, base, state):
    if not (isinstance(cls, type) and issubclass(cls, Stand)):
        raise UnsafePickle(f"copyreg._reconstructor of {cls!r} is not allowed")
    return object.__new__(cls)


def _latin1_bytes(text, encoding="latin1"):
    """Protocol-2 pickles written by Python 3 store bytes as ``_codecs.encode(str, 'latin1')``."""
    if encoding.replace("-", "").lower() != "latin1" or not isinstance(text, str):
        raise UnsafePickle(f"_codecs.encode with {encoding!r} is not allowed")
    return text.encode("latin1")


def _empty_bytes(*args):
    """``bytes()``: how a protocol-2 pickle written by Python 3 stores the data of an empty array."""
    if args:
        raise UnsafePickle("bytes(...) with arguments is not allowed")
    return b""


_NUMPY = {
    ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
    ("numpy", "ndarray"), ("numpy", "dtype"),
}


class _Unpickler(pickle.Unpickler):
    def find_class(self, module, name):
        if (module, name) in _NUMPY:
            if name == "_reconstruct":
                return _reconstruct                          # numpy's own, on checked arrays
            if name == "scalar":
                return np.float64(0).__reduce__()[0]        # numpy's own scalar reconstructor
            return _ndarray if name == "ndarray" else np.dtype
        if (module, name) == ("_codecs", "encode"):
            return _latin1_bytes
        if (module, name) in (("__builtin__", "bytes"), ("builtins", "bytes")):
            return _empty_bytes
        if (module, name) in (("copy_reg", "_reconstructor"), ("copyreg", "_reconstructor")):
            return _reconstructor
        if module.startswith("chumpy.") or module == "chumpy":
            return _stand(module, name)
        if module.startswith("scipy.sparse") and name.endswith("_matrix"):
            return _stand(module, name)
        raise UnsafePickle(f"the pickle asks for {module}.{name}, which a face model does not hold; refused")


def load(data: bytes):
    """The object of a pickle (Python 2 pickles decoded as latin-1, as their numpy arrays need)."""
    return _Unpickler(io.BytesIO(data), encoding="latin1").load()
