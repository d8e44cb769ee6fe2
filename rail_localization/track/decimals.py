"""Vectorised reader of plain rail rows, ``{indent}- [x, y, z]`` lines of YAML 1.1 decimals
(as ``write_track`` writes them): validated and converted with numpy, no per-number Python.

`read_rows` gives exactly what ``yaml.safe_load`` gives for such a block, or None when any
row is not in that form (the caller then lets the safe loader decide). Validation runs on the
bytes (character classes, allowed neighbours, one '.' and one exponent per number, the
exponent after the '.', no leading zero on an integer, per line number , number , number ]).
Conversion: the digits without the '.' as an int64 (numpy's integer parser), divided by an
exact power of ten in 64-bit extended precision (one rounding), then rounded to float64; a
quotient exactly on a float64 midpoint (the only place that double rounding can differ; found
from the 64-bit mantissa's low bits), a number with an exponent or more than 18 digits goes
through Python's ``float`` (correctly rounded) instead.
Without an 80-bit ``np.longdouble`` (x86) `available` is False and the caller keeps its own.
Why not ``np.fromstring(..., dtype=float, sep=" ")``, which is correctly rounded too: on
3·10⁶ ``%.4f`` numbers it took 2.6 s here against 0.7 s for the int64 parser plus 0.3 s for
the division, and a 10⁶-point line has 6·10⁶ numbers.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

# YAML 1.1 decimals that safe_load reads as numbers: the grammar of a plain row
NUM = r"[-+]?(?:[0-9]+\.[0-9]*(?:[eE][-+][0-9]+)?|0|[1-9][0-9]*)"

available = bool(np.finfo(np.longdouble).nmant >= 63)
_ROWS = 16384  # rows per vectorised block: temporaries stay a few MB
_MAX_DIGITS = 18  # digits that fit an int64 exactly
_MAX_POW = 27  # 10**27 = 2**27 · 5**27 with 5**27 < 2**63: exact in 64-bit extended

# character classes; a '\n' ends each line and counts as a space. Lookups go through
# bytes.translate (a C table pass, several times faster than a numpy gather)
_BAD, _SP, _COMMA, _RBR, _DIG, _DOT, _EXP, _SIGN = range(8)
_LUT = bytearray(256)
_LUT[ord(" ")] = _LUT[ord("\n")] = _SP
_LUT[ord(",")] = _COMMA
_LUT[ord("]")] = _RBR
_LUT[ord("0") : ord("9") + 1] = bytes([_DIG]) * 10
_LUT[ord(".")] = _DOT
_LUT[ord("e")] = _LUT[ord("E")] = _EXP
_LUT[ord("+")] = _LUT[ord("-")] = _SIGN
_CLASSES = bytes(_LUT)
# allowed neighbours (byte 8·a + b → 0 allowed, 1 not): a number starts with a sign or a
# digit and ends with a digit or a '.'; inside it SD DD DP DE PD PE ES
_DELIMS = (_SP, _COMMA, _RBR)
_PAIR = bytearray(b"\x01" * 256)
for _a, _b in [(d, e) for d in _DELIMS for e in (*_DELIMS, _SIGN, _DIG)] + [
    (_SIGN, _DIG),
    (_DIG, _DIG),
    (_DIG, _DOT),
    (_DIG, _EXP),
    (_DOT, _DIG),
    (_DOT, _EXP),
    (_EXP, _SIGN),
    *[(_DIG, d) for d in _DELIMS],
    *[(_DOT, d) for d in _DELIMS],
]:
    _PAIR[8 * _a + _b] = 0
_PAIRS = bytes(_PAIR)
# the integer parser's text: commas and brackets as spaces, the '.' deleted
_DIGITS = bytes.maketrans(b",]", b"  ")

_POW10_LD: NDArray[np.longdouble] = np.array(
    [5**k for k in range(_MAX_POW + 1)], dtype=np.uint64
).astype(np.longdouble) * np.array([2.0**k for k in range(_MAX_POW + 1)], dtype=np.longdouble)


def read_rows(
    data: NDArray[np.uint8], begins: NDArray[np.intp], ends: NDArray[np.intp], prefix: bytes
) -> FloatArray | None:
    """(N, 3) numbers of the lines ``data[begins[i]:ends[i]]`` (ASCII bytes, ``ends[i]`` the
    index of the line's newline, consecutive lines), each ``prefix`` (``{indent}- [``) then
    ``x, y, z]``, spaces around the numbers and after the bracket allowed; None if one is not."""
    out = np.empty((len(begins), 3))
    for a in range(0, len(begins), _ROWS):
        got = _block(data, begins[a : a + _ROWS], ends[a : a + _ROWS], prefix)
        if got is None:
            return None
        out[a : a + _ROWS] = got
    return out


def _block(
    data: NDArray[np.uint8], begins: NDArray[np.intp], ends: NDArray[np.intp], prefix: bytes
) -> FloatArray | None:
    n = len(begins)
    lo = int(begins[0])
    buf = data[lo : int(ends[-1]) + 1].copy()
    b, e = begins - lo, ends - lo
    for j, ch in enumerate(prefix):
        if not np.all(buf[b + j] == ch):
            return None
        buf[b + j] = 32  # the prefix reads as spaces from here on
    cls = np.frombuffer(buf.tobytes().translate(_CLASSES), dtype=np.uint8)
    if not np.all(cls):
        return None
    pair = cls[:-1] * np.uint8(8)  # 8·a + b of each neighbour pair (in place: one buffer)
    pair += cls[1:]
    if b"\x01" in pair.tobytes().translate(_PAIRS):
        return None
    tok = cls >= _DIG
    # token edges alternate start, stop (buf[0] is a prefix space, buf[-1] the newline)
    edges = np.flatnonzero(tok[1:] != tok[:-1]) + 1
    starts, stops = edges[0::2], edges[1::2]
    # every mark (neither space nor digit) in one pass over the bytes, then split by class
    marks = np.flatnonzero((cls != _SP) & (cls != _DIG))
    mark_cls = cls[marks]
    commas = marks[mark_cls == _COMMA]
    brackets = marks[mark_cls == _RBR]
    if len(starts) != 3 * n or len(commas) != 2 * n or len(brackets) != n:
        return None
    # sorted events, each line's own in order: all of them are number , number , number ]
    s3, c2 = starts.reshape(n, 3), commas.reshape(n, 2)
    if not (
        np.all(b < s3[:, 0])
        & np.all(s3[:, 0] < c2[:, 0])
        & np.all(c2[:, 0] < s3[:, 1])
        & np.all(s3[:, 1] < c2[:, 1])
        & np.all(c2[:, 1] < s3[:, 2])
        & np.all(s3[:, 2] < brackets)
        & np.all(brackets < e)
    ):
        return None
    dots, exps = marks[mark_cls == _DOT], marks[mark_cls == _EXP]
    values = _numbers(buf, cls, starts, stops, dots, exps)
    return None if values is None else values.reshape(n, 3)


def _numbers(
    buf: NDArray[np.uint8],
    cls: NDArray[np.uint8],
    starts: NDArray[np.intp],
    stops: NDArray[np.intp],
    dots: NDArray[np.intp],
    exps: NDArray[np.intp],
) -> FloatArray | None:
    """Values of the numbers buf[starts[k]:stops[k]] (neighbours already checked), or None if
    one is not in the grammar `NUM`; ``dots``, ``exps``: indices of every '.' and 'e'/'E' in
    ``buf``, ascending. ``buf`` is overwritten."""
    m = len(starts)
    if len(dots) == m and np.all((starts < dots) & (dots < stops)):
        tok_dot = np.arange(m)  # one '.' in every number (write_track's floats)
    else:
        tok_dot = np.searchsorted(starts, dots, side="right") - 1
    tok_exp = np.searchsorted(starts, exps, side="right") - 1
    if np.any(np.diff(tok_dot) <= 0) or np.any(np.diff(tok_exp) <= 0):
        return None  # two '.' or two exponents in one number
    dot_at = np.full(m, -1)
    dot_at[tok_dot] = dots
    if np.any((dot_at[tok_exp] < 0) | (dot_at[tok_exp] > exps)):
        return None  # an exponent without a '.' before it (YAML 1.1 reads 1e+5 as a string)
    signed = cls[starts] == _SIGN
    first = starts + signed
    if np.any((dot_at < 0) & (buf[first] == ord("0")) & (stops - first > 1)):
        return None  # an integer with a leading zero (YAML 1.1 reads 012 as octal)
    n_digits = stops - first - (dot_at >= 0)
    n_frac = np.where(dot_at >= 0, stops - dot_at - 1, 0)
    slow = n_digits > _MAX_DIGITS
    slow[tok_exp] = True
    slow_k = np.flatnonzero(slow)
    texts = [buf[starts[k] : stops[k]].tobytes() for k in slow_k]
    negative = signed & (buf[starts] == ord("-"))
    for k in slow_k:  # rare: read by float() below; a 0 for the integer parser here
        buf[starts[k]] = ord("0")
        buf[starts[k] + 1 : stops[k]] = 32
    mant = np.fromstring(buf.tobytes().translate(_DIGITS, b"."), dtype=np.int64, sep=" ")
    if len(mant) != m:
        return None
    scale = _POW10_LD[np.minimum(n_frac, _MAX_POW)]
    y = np.abs(mant).astype(np.longdouble) / scale
    z = y.astype(np.float64)
    redo = _on_midpoint(y, z) | (n_frac > _MAX_POW)
    out = np.where(negative, -z, z)
    for k, text in zip(slow_k, texts, strict=True):
        out[k] = _float(text)
    for k in np.flatnonzero(redo & ~slow):
        out[k] = _float(buf[starts[k] : stops[k]].tobytes())
    return out


def _ld_mantissa_words() -> bool:
    """Whether a np.longdouble array views as (mantissa, sign and exponent) uint64 pairs, the
    x86 80-bit layout in 16 bytes: checked on 1 + 2⁻⁵³, whose mantissa is 0x8000000000000400."""
    if not available or np.dtype(np.longdouble).itemsize != 16:
        return False
    one = np.array([1.0], dtype=np.longdouble) + np.longdouble(2.0) ** -53
    return bool(one.view(np.uint64)[0] == 0x8000000000000400)


_MANTISSA_WORDS = _ld_mantissa_words()


def _on_midpoint(y: NDArray[np.longdouble], z: FloatArray) -> NDArray[np.bool_]:
    """Where the 64-bit quotient ``y`` lies exactly halfway between two float64 (its low 11 of
    64 mantissa bits 10000000000): only there can rounding it to ``z`` = float64(y) differ
    from rounding the exact quotient once (elsewhere both give the same float64)."""
    if _MANTISSA_WORDS:
        low = y.view(np.uint64)[::2] & np.uint64(0x7FF)
        return np.asarray(low == np.uint64(0x400))
    # without the bit layout: |y - z| is half a float64 spacing (a quarter next to a power of
    # two, where the spacing below z is half the spacing above); a superset of the midpoints
    diff = np.abs(y - z.astype(np.longdouble))
    half = np.spacing(z).astype(np.longdouble) / 2
    return np.asarray((diff != 0) & ((diff == half) | (diff == half / 2)))


def _float(text: bytes) -> float:
    """Python's float of one number already checked against `NUM` (correctly rounded; an
    integer's float is that of its int, as numpy converts safe_load's ints)."""
    return float(text)
