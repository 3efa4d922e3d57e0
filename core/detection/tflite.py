"""A small TensorFlow Lite model runner in numpy: reads a ``.tflite`` flatbuffer and evaluates
its graph with float32 arithmetic.

It covers the operators MediaPipe's face detector, face mesh and iris models use (CONV_2D,
DEPTHWISE_CONV_2D, ADD, RELU, PRELU, PAD, MAX_POOL_2D, RESHAPE, CONCATENATION, DEQUANTIZE
of float16 weights); any other operator is refused when the model loads, naming it. Tensors
are NHWC, as in TFLite. Written so the landmark detector needs no compiled runtime: it runs
in every Blender's Python with its own numpy (1.x or 2.x). The tests check it against the
LiteRT interpreter (``ai-edge-litert``) on the same inputs.

The flatbuffer layout follows TFLite's ``schema.fbs``: a table is located through its vtable
(field *i* at vtable slot 4 + 2·i), vectors and strings are a uint32 length followed by the
elements, all little endian.
"""
from __future__ import annotations

import struct

import numpy as np
from numpy.lib.stride_tricks import as_strided

from ..errors import MomoError


class TFLiteModelError(MomoError):
    pass


# BuiltinOperator codes of schema.fbs
ADD, CONCATENATION, CONV_2D, DEPTHWISE_CONV_2D, DEQUANTIZE = 0, 2, 3, 4, 6
MAX_POOL_2D, RELU, RESHAPE, PAD, PRELU = 17, 19, 22, 34, 54
_OP_NAMES = {ADD: "ADD", CONCATENATION: "CONCATENATION", CONV_2D: "CONV_2D",
             DEPTHWISE_CONV_2D: "DEPTHWISE_CONV_2D", DEQUANTIZE: "DEQUANTIZE", MAX_POOL_2D: "MAX_POOL_2D",
             RELU: "RELU", RESHAPE: "RESHAPE", PAD: "PAD", PRELU: "PRELU"}
_DTYPES = {0: np.float32, 1: np.float16, 2: np.int32, 3: np.uint8, 4: np.int64, 9: np.int8}
SAME, VALID = 0, 1
_ACT_NONE, _ACT_RELU, _ACT_RELU_N1_TO_1, _ACT_RELU6 = 0, 1, 2, 3


class _Table:
    """A flatbuffer table: typed access to field *i* (0-based, in schema order)."""

    __slots__ = ("buf", "pos", "vtable", "vsize")

    def __init__(self, buf, pos):
        self.buf, self.pos = buf, pos
        self.vtable = pos - struct.unpack_from("<i", buf, pos)[0]
        self.vsize = struct.unpack_from("<H", buf, self.vtable)[0]

    def _offset(self, field):
        slot = 4 + 2 * field
        if slot >= self.vsize:
            return 0
        return struct.unpack_from("<H", self.buf, self.vtable + slot)[0]

    def scalar(self, field, fmt, default=0):
        o = self._offset(field)
        return struct.unpack_from("<" + fmt, self.buf, self.pos + o)[0] if o else default

    def _target(self, field):
        o = self._offset(field)
        if not o:
            return None
        at = self.pos + o
        return at + struct.unpack_from("<I", self.buf, at)[0]

    def table(self, field):
        t = self._target(field)
        return None if t is None else _Table(self.buf, t)

    def vector(self, field, dtype):
        t = self._target(field)
        if t is None:
            return np.zeros(0, dtype)
        n = struct.unpack_from("<I", self.buf, t)[0]
        return np.frombuffer(self.buf, dtype, n, t + 4)

    def tables(self, field):
        t = self._target(field)
        if t is None:
            return []
        n = struct.unpack_from("<I", self.buf, t)[0]
        out = []
        for i in range(n):
            at = t + 4 + 4 * i
            out.append(_Table(self.buf, at + struct.unpack_from("<I", self.buf, at)[0]))
        return out

    def string(self, field):
        raw = self.vector(field, np.uint8)
        return bytes(raw).decode("utf-8", "replace")


def _activation(x, kind):
    if kind == _ACT_NONE:
        return x
    if kind == _ACT_RELU:
        return np.maximum(x, 0.0, out=x)
    if kind == _ACT_RELU6:
        return np.clip(x, 0.0, 6.0, out=x)
    if kind == _ACT_RELU_N1_TO_1:
        return np.clip(x, -1.0, 1.0, out=x)
    raise TFLiteModelError(f"fused activation {kind} is not supported")


def _padding(size, k, stride, mode):
    """(output size, pad before, pad after) along one axis, as TFLite computes them."""
    if mode == SAME:
        out = -(-size // stride)
        total = max((out - 1) * stride + k - size, 0)
        return out, total // 2, total - total // 2
    return (size - k) // stride + 1, 0, 0


def _windows(x, kh, kw, stride_h, stride_w, mode, fill=0.0):
    """(N, Ho, Wo, kh, kw, C) view of the padded input's sliding windows."""
    n, h, w, c = x.shape
    ho, pt, pb = _padding(h, kh, stride_h, mode)
    wo, pl, pr = _padding(w, kw, stride_w, mode)
    if pt or pb or pl or pr:
        x = np.pad(x, ((0, 0), (pt, pb), (pl, pr), (0, 0)), constant_values=fill)
    s = x.strides
    return as_strided(x, (n, ho, wo, kh, kw, c), (s[0], s[1] * stride_h, s[2] * stride_w, s[1], s[2], s[3]),
                      writeable=False)


def conv2d(x, filt, bias, stride_h, stride_w, mode):
    """NHWC convolution; ``filt`` is (Cout, kh, kw, Cin) as TFLite stores it."""
    cout, kh, kw, cin = filt.shape
    if kh == 1 and kw == 1 and mode in (SAME, VALID):
        xs = x[:, ::stride_h, ::stride_w, :]
        out = xs.reshape(-1, cin) @ filt.reshape(cout, cin).T
        out = out.reshape(xs.shape[:3] + (cout,))
    else:
        win = _windows(x, kh, kw, stride_h, stride_w, mode)
        n, ho, wo = win.shape[:3]
        cols = np.ascontiguousarray(win).reshape(n * ho * wo, kh * kw * cin)
        out = (cols @ filt.reshape(cout, kh * kw * cin).T).reshape(n, ho, wo, cout)
    if bias is not None:
        out += bias
    return out.astype(np.float32, copy=False)


def depthwise_conv2d(x, filt, bias, stride_h, stride_w, mode, multiplier):
    """NHWC depthwise convolution; ``filt`` is (1, kh, kw, Cin·multiplier)."""
    _, kh, kw, cout = filt.shape
    if multiplier != 1:
        x = np.repeat(x, multiplier, axis=3)
    n, h, w, c = x.shape
    ho, pt, pb = _padding(h, kh, stride_h, mode)
    wo, pl, pr = _padding(w, kw, stride_w, mode)
    if pt or pb or pl or pr:
        x = np.pad(x, ((0, 0), (pt, pb), (pl, pr), (0, 0)))
    out = np.zeros((n, ho, wo, cout), np.float32)
    for i in range(kh):       # a few (≤ 25) whole-image multiply-adds instead of a per-pixel loop
        for j in range(kw):
            out += x[:, i:i + stride_h * (ho - 1) + 1:stride_h, j:j + stride_w * (wo - 1) + 1:stride_w, :] * filt[0, i, j]
    if bias is not None:
        out += bias
    return out


def max_pool2d(x, kh, kw, stride_h, stride_w, mode):
    return _windows(x, kh, kw, stride_h, stride_w, mode, fill=-np.inf).max(axis=(3, 4))


class TFLiteModel:
    """A loaded ``.tflite`` model. ``run(inputs)`` evaluates subgraph 0.

    ``inputs`` maps input names (or indices) to arrays of the declared shape; the result maps
    output names to float32 arrays. Constant tensors (weights) are decoded once at load.
    """

    def __init__(self, data: bytes, source: str = "<model>"):
        self.source = source
        try:
            self._load(bytes(data))
        except TFLiteModelError:
            raise
        except (struct.error, ValueError, IndexError) as e:
            raise TFLiteModelError(f"{source}: not a readable TFLite model ({e})") from None

    @classmethod
    def from_file(cls, path):
        try:
            with open(path, "rb") as f:
                data = f.read()
        except OSError as e:
            raise TFLiteModelError(f"{path}: cannot read model file: {e.strerror}") from None
        return cls(data, str(path))

    def _load(self, buf):
        if len(buf) < 8 or buf[4:8] != b"TFL3":
            raise TFLiteModelError(f"{self.source}: not a TFLite model (no TFL3 identifier)")
        model = _Table(buf, struct.unpack_from("<I", buf, 0)[0])
        codes = []
        for oc in model.tables(1):
            code = max(oc.scalar(0, "b"), oc.scalar(3, "i"))
            codes.append(code)
        buffers = []
        for b in model.tables(4):
            data = b.vector(0, np.uint8)
            offset, size = b.scalar(1, "Q"), b.scalar(2, "Q")
            if offset > 1:
                data = np.frombuffer(buf, np.uint8, size, offset)
            buffers.append(data)
        sub = model.tables(2)[0]
        self.tensor_names, self.tensor_shapes = [], []
        self.constants = {}
        for i, t in enumerate(sub.tables(0)):
            shape = tuple(int(s) for s in t.vector(0, np.int32))
            kind = t.scalar(1, "b")
            name = t.string(3)
            self.tensor_names.append(name)
            self.tensor_shapes.append(shape)
            bi = t.scalar(2, "I")
            if bi < len(buffers) and len(buffers[bi]):
                if kind not in _DTYPES:
                    raise TFLiteModelError(f"{self.source}: tensor '{name}' has unsupported type {kind}")
                arr = np.frombuffer(buffers[bi].tobytes(), _DTYPES[kind]).reshape(shape)
                self.constants[i] = arr.astype(np.float32) if arr.dtype == np.float16 else arr
        self.inputs = [int(i) for i in sub.vector(1, np.int32)]
        self.outputs = [int(i) for i in sub.vector(2, np.int32)]
        self.ops = []
        for op in sub.tables(3):
            code = codes[op.scalar(0, "I")]
            if code not in _OP_NAMES:
                raise TFLiteModelError(f"{self.source}: operator {code} is not supported by the numpy runner")
            ins = [int(i) for i in op.vector(1, np.int32)]
            outs = [int(i) for i in op.vector(2, np.int32)]
            self.ops.append(self._prepare(code, ins, outs, op.table(4)))

    def _prepare(self, code, ins, outs, opt):
        """An op as (function of the value list, output index), with its options and weights bound."""
        C = self.constants
        if code == DEQUANTIZE:
            if ins[0] in C:       # float16 weights: decoded at load time
                C[outs[0]] = C[ins[0]].astype(np.float32)
                return None
            return (lambda v, a=ins[0]: v[a].astype(np.float32)), outs[0]
        if code in (CONV_2D, DEPTHWISE_CONV_2D):
            mode, sw, sh = opt.scalar(0, "b"), opt.scalar(1, "i"), opt.scalar(2, "i")
            if code == CONV_2D:
                act, dw, dh = opt.scalar(3, "b"), opt.scalar(4, "i", 1), opt.scalar(5, "i", 1)
                mult = None
            else:
                mult, act = opt.scalar(3, "i"), opt.scalar(4, "b")
                dw, dh = opt.scalar(5, "i", 1), opt.scalar(6, "i", 1)
            if (dw, dh) != (1, 1):
                raise TFLiteModelError(f"{self.source}: dilated convolutions are not supported")
            w_i, b_i = ins[1], ins[2] if len(ins) > 2 else -1

            def run(v, x=ins[0]):
                w = v[w_i]
                b = v[b_i] if b_i >= 0 else None
                if mult is None:
                    y = conv2d(v[x], w, b, sh, sw, mode)
                else:
                    y = depthwise_conv2d(v[x], w, b, sh, sw, mode, mult)
                return _activation(y, act)
            return run, outs[0]
        if code == MAX_POOL_2D:
            mode, sw, sh = opt.scalar(0, "b"), opt.scalar(1, "i"), opt.scalar(2, "i")
            fw, fh, act = opt.scalar(3, "i"), opt.scalar(4, "i"), opt.scalar(5, "b")
            return (lambda v, x=ins[0]: _activation(max_pool2d(v[x], fh, fw, sh, sw, mode), act)), outs[0]
        if code == ADD:
            act = opt.scalar(0, "b") if opt is not None else 0
            return (lambda v, a=ins[0], b=ins[1]: _activation(np.add(v[a], v[b], dtype=np.float32), act)), outs[0]
        if code == RELU:
            return (lambda v, a=ins[0]: np.maximum(v[a], 0.0)), outs[0]
        if code == PRELU:
            return (lambda v, a=ins[0], al=ins[1]: np.where(v[a] >= 0, v[a], v[a] * v[al]).astype(np.float32)), outs[0]
        if code == PAD:
            def pad(v, a=ins[0], p=ins[1]):
                return np.pad(v[a], [tuple(int(q) for q in row) for row in np.asarray(v[p])])
            return pad, outs[0]
        if code == RESHAPE:
            declared = self.tensor_shapes[outs[0]]
            if len(ins) > 1 and ins[1] in C:
                declared = tuple(int(s) for s in C[ins[1]])
            elif opt is not None:
                declared = tuple(int(s) for s in opt.vector(0, np.int32)) or declared
            return (lambda v, a=ins[0]: v[a].reshape(declared)), outs[0]
        if code == CONCATENATION:
            axis, act = opt.scalar(0, "i"), opt.scalar(1, "b")
            return (lambda v, xs=tuple(ins): _activation(np.concatenate([v[i] for i in xs], axis=axis), act)), outs[0]
        raise TFLiteModelError(f"{self.source}: operator {_OP_NAMES.get(code, code)} is not supported")

    def input_shape(self, index=0):
        return self.tensor_shapes[self.inputs[index]]

    def run(self, *arrays) -> dict:
        """Evaluate with the model inputs in order; returns {output name: float32 array}."""
        if len(arrays) != len(self.inputs):
            raise TFLiteModelError(f"{self.source}: expected {len(self.inputs)} inputs, got {len(arrays)}")
        v = dict(self.constants)
        for i, a in zip(self.inputs, arrays):
            a = np.asarray(a, np.float32)
            if a.shape != self.tensor_shapes[i]:
                raise TFLiteModelError(f"{self.source}: input '{self.tensor_names[i]}' must have shape "
                                       f"{self.tensor_shapes[i]}, got {a.shape}")
            v[i] = a
        for prepared in self.ops:
            if prepared is None:
                continue
            fn, out = prepared
            v[out] = fn(v)
        return {self.tensor_names[i]: np.asarray(v[i], np.float32) for i in self.outputs}


__all__ = ["TFLiteModel", "TFLiteModelError", "conv2d", "depthwise_conv2d", "max_pool2d"]
