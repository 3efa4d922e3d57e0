"""The fuzz tests' shared parts: a small valid mesh, and seeded mutations of a valid file (bit flips, bytes set to 0x00/0xff, cut
short, a chunk repeated, a number replaced by a huge, negative, non-finite or very long one in
text, eight random bytes planted in binary)."""
import random
import re

import numpy as np

NUMBERS = [b"1e308", b"-1e308", b"nan", b"inf", b"-99999999999", b"0", b"-0", b"1e-320", b"9" * 5000, b"3e38",
           b"4294967296", b"-1"]
TOKEN = re.compile(rb"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?")


def mutate(data: bytes, r: random.Random) -> bytes:
    b = bytearray(data)
    kind = r.randrange(6)
    if kind == 0 or not b:                                      # bit flips
        for _ in range(r.randint(1, 8)):
            if b:
                i = r.randrange(len(b))
                b[i] ^= 1 << r.randrange(8)
    elif kind == 1:                                             # bytes set to 0x00 / 0xff
        for _ in range(r.randint(1, 4)):
            i = r.randrange(len(b))
            b[i:i + r.randint(1, 8)] = bytes([r.choice((0, 255))]) * r.randint(1, 8)
    elif kind == 2:                                             # cut short
        del b[r.randrange(len(b)):]
    elif kind == 3:                                             # a chunk repeated
        i = r.randrange(len(b))
        j = min(len(b), i + r.randint(1, 64))
        b[i:i] = b[i:j] * r.randint(1, 4)
    else:                                                       # a number replaced (text) or planted (binary)
        tokens = list(TOKEN.finditer(bytes(b)))
        if tokens:
            m = r.choice(tokens)
            b[m.start():m.end()] = r.choice(NUMBERS)
        else:
            i = r.randrange(len(b))
            b[i:i + 8] = r.getrandbits(64).to_bytes(8, "little")
    return bytes(b)


def mesh(n=8):
    """A small face-like sheet (n² vertices, mm) and its triangles: the valid model files' mesh."""
    th, ph = np.meshgrid(np.linspace(-1.2, 1.2, n), np.linspace(-1.0, 1.0, n))
    P = np.stack([80 * np.sin(th) * np.cos(ph), 90 * np.sin(ph), 70 * np.cos(th) * np.cos(ph)], -1).reshape(-1, 3)
    i = np.arange(n * n).reshape(n, n)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, 1:].ravel(), i[1:, :-1].ravel()
    return P, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
