"""Loading a FLAME pickle without running its code: an allow-list unpickler.

A pickle can name any importable callable and call it while loading (``os.system`` included).
FLAME's ``generic_model.pkl`` (2020) and ``flame2023*.pkl`` hold numpy arrays, a scipy sparse
matrix and chumpy ``Ch`` objects (written under Python 2). This unpickler resolves only:

* numpy's array reconstruction (``numpy.core.multiarray._reconstruct``/``scalar``, also under
  ``numpy._core``), ``numpy.ndarray`` and ``numpy.dtype``;
* ``copy_reg._reconstructor`` / ``copyreg._reconstructor`` — only for the stand-ins below;
* ``_codecs.encode`` — only latin-1 text to bytes (how protocol 2 stores bytes);
* ``chumpy.ch.Ch`` and chumpy's other array classes, and ``scipy.sparse`` matrix classes — as
  inert stand-ins (:class:`Stand`) that keep the pickled state, so no chumpy is needed and no
  constructor of those libraries runs.

Any other global — a hostile pickle — raises :class:`UnsafePickle` naming it.
"""
from __future__ import annotations

import io
import pickle

import numpy as np


class UnsafePickle(pickle.UnpicklingError):
    pass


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
            from scipy import sparse
            cls = sparse.csr_matrix if "csr" in self.name else sparse.csc_matrix
            return cls((s["data"], s["indices"], s["indptr"]), shape=s.get("_shape", s.get("shape"))).toarray()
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


_NUMPY = {
    ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
    ("numpy", "ndarray"), ("numpy", "dtype"),
}


class _Unpickler(pickle.Unpickler):
    def find_class(self, module, name):
        if (module, name) in _NUMPY:
            if name == "_reconstruct":
                return np.zeros(1).__reduce__()[0]          # numpy's own array reconstructor
            if name == "scalar":
                return np.float64(0).__reduce__()[0]        # numpy's own scalar reconstructor
            return getattr(np, name)
        if (module, name) == ("_codecs", "encode"):
            return _latin1_bytes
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
