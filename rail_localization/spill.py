"""Per-sample arrays kept on disk, not in RAM: ``.npy`` files read back slice by slice.

The post-processor's poses of every method (positions (N, 3), quaternions (N, 4)) are the
largest per-sample arrays of a bag. With a spill directory (inside the output's temporary
directory, removed with it) they are written there chunk by chunk (`SpillWriter`) and read
back by the writers and the evaluation one chunk at a time (`SpilledArray`): each access maps
the file, copies the rows asked for and unmaps it, so the process keeps no page of the file
(the kernel's page cache holds it, freely reclaimed). The numbers are those written, bit for
bit. A `SpilledArray` pickles as its path and shape (a child process reads the same file).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


class SpilledArray:
    """A float64 (N, width) array in the ``.npy`` file ``path``. Indexing (an int, a slice,
    an index or boolean array, or such a key then columns) gives an ndarray read from the
    file; ``numpy.asarray`` the whole array."""

    def __init__(self, path: str | Path, shape: tuple[int, ...]) -> None:
        self.path = Path(path)
        self._shape = tuple(int(v) for v in shape)

    def __len__(self) -> int:
        return self._shape[0]

    @property
    def shape(self) -> tuple[int, ...]:
        """The array's shape, e.g. (N, 3)."""
        return self._shape

    @property
    def ndim(self) -> int:
        """Number of dimensions."""
        return len(self._shape)

    @property
    def T(self) -> FloatArray:  # noqa: N802 (numpy's name)
        """``numpy.asarray(self).T``."""
        return np.asarray(self).T

    def __getitem__(self, key: Any) -> FloatArray:
        if self._shape[0] == 0:
            return np.zeros(self._shape)[key]
        mm = np.load(self.path, mmap_mode="r")
        try:
            return np.array(mm[key], dtype=np.float64)  # a copy: the map is closed below
        finally:
            del mm

    def __array__(self, dtype: Any = None, copy: Any = None) -> FloatArray:
        out = self[slice(None)]
        return out if dtype is None else out.astype(dtype)

    def reshape(self, *shape: int) -> FloatArray:
        """``numpy.asarray(self).reshape(*shape)``."""
        return np.asarray(self).reshape(*shape)

    def __repr__(self) -> str:
        return f"SpilledArray({str(self.path)!r}, {self._shape})"


class SpillWriter:
    """A new ``.npy`` file of float64 (N, width), or (N,) for a None width, at ``path``
    filled chunk by chunk
    (`write`: plain file writes, no map kept), then `close` gives its `SpilledArray`. Rows
    not written are zero."""

    def __init__(self, path: str | Path, n: int, width: int | None) -> None:
        self.path = Path(path)
        self.shape: tuple[int, ...] = (int(n),) if width is None else (int(n), int(width))
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if n == 0:
            np.save(self.path, np.zeros(self.shape))
            self.offset = 0
        else:  # the header and a sparse file of the right size; the map closed at once
            mm = np.lib.format.open_memmap(self.path, mode="w+", dtype="<f8", shape=self.shape)
            self.offset = int(mm.offset)
            del mm
        self._fh: Any = self.path.open("r+b")

    def write(self, a: int, rows: FloatArray) -> None:
        """Rows ``a : a + len(rows)`` (float64, ``width`` columns)."""
        rows = np.ascontiguousarray(rows, dtype="<f8")
        if rows.size == 0:
            return
        if rows.shape[1:] != self.shape[1:] or a < 0 or a + len(rows) > self.shape[0]:
            raise ValueError(f"{self.path}: rows {a}:{a + len(rows)} {rows.shape} do not fit")
        self._fh.seek(self.offset + a * (self.shape[1] if len(self.shape) > 1 else 1) * 8)
        self._fh.write(rows.tobytes())

    def close(self) -> SpilledArray:
        """The file as a `SpilledArray` (the file closed)."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None
        return SpilledArray(self.path, self.shape)


def spill_array(path: str | Path, a: Any) -> SpilledArray:
    """The float64 array ``a`` (any shape) written whole to the ``.npy`` file ``path``, as
    a `SpilledArray` (the caller then drops ``a``: nothing of it stays in memory)."""
    arr = np.ascontiguousarray(a, dtype="<f8")
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    np.save(p, arr)
    return SpilledArray(p, arr.shape)
