"""Work arrays kept from one substep to the next.

A grid-sized temporary allocated afresh for each call costs more than the work it holds where the
water is small: the operating system maps and zeroes its pages on first touch. A ``Scratch`` keeps
one flat float64 buffer per name, grown to the largest request, and hands out C-contiguous views of
its first cells, so that the calls of one stage share them (the four fields of an advection). Its
arrays are temporaries only: nothing that outlives the call that asked for it may be one (a view is
overwritten by the next request of that name).
"""

from __future__ import annotations

import math
import sys

import numpy as np
from numba import prange

from bubblebatch.jit import kernel

# Zero-kept names that stages which never run at once share: BFECC's q^ and q~ (advect.py), the
# pressure solve's r and z (pcg.py). Each call puts its zeros back before it returns, so the next
# user finds the view zero; sharing keeps two grid-sized buffers fewer between substeps.
SHARED_ZEROS = ("zeros_0", "zeros_1")


@kernel(parallel="auto")
def _copy_flat(src, dst):
    # dst = src for two C-contiguous arrays of one size (np.copyto runs on one thread)
    for t in prange(src.shape[0]):
        dst[t] = src[t]


def copy_into(dst: np.ndarray, src: np.ndarray) -> None:
    """dst[...] = src, on the kernel threads when both are C-contiguous float64 of one shape."""
    if (dst.shape == src.shape and dst.dtype == src.dtype == np.float64 and dst.flags.c_contiguous
            and src.flags.c_contiguous):
        _copy_flat(src.reshape(-1), dst.reshape(-1))
    else:
        np.copyto(dst, src)


class Scratch:
    """Named reusable float64 buffers; ``empty(name, shape)`` is a view with undefined contents."""

    def __init__(self):
        self._flat: dict[str, np.ndarray] = {}

    def _view(self, name: str, shape, new) -> np.ndarray:
        # the first cells of the buffer ``name``, made by ``new(size)`` when missing or too small
        shape = tuple(int(n) for n in shape)
        size = math.prod(shape)
        buf = self._flat.get(name)
        if buf is None or buf.size < size:
            buf = new(size)
            self._flat[name] = buf
        return buf[:size].reshape(shape)

    def empty(self, name: str, shape) -> np.ndarray:
        """A view named ``name`` with undefined contents."""
        return self._view(name, shape, np.empty)

    def zeros(self, name: str, shape) -> np.ndarray:
        """A view named ``name`` that is all zeros, for callers that put back the zeros they overwrote
        before the name's next request (so that no request pays for clearing the view). A name is used
        either this way or with ``empty``, never both."""
        return self._view(name, shape, np.zeros)

    def copy(self, name: str, a: np.ndarray) -> np.ndarray:
        """A view named ``name`` holding a copy of ``a``."""
        out = self.empty(name, a.shape)
        copy_into(out, a)
        return out

    def release(self, prefix: str = "") -> None:
        """Drop the buffers whose names start with ``prefix`` (all of them by default)."""
        for name in [n for n in self._flat if n.startswith(prefix)]:
            del self._flat[name]

    @property
    def nbytes(self) -> int:
        return sum(b.nbytes for b in self._flat.values())


class Recycled:
    """The state arrays a substep replaced, kept for the next substep to write its new state into.

    A substep makes new u, v, w and φ and drops the old ones; new arrays of the grid's size cost the
    page faults of first touch on every substep. Kept here instead, the replaced arrays are handed
    back as the next substep's outputs, whose contents do not matter (every output is written whole
    before it is read), so the bits are the same. An array is handed back only while nothing else
    holds it (no reference and no view outside this pool): a caller that kept the old ``u`` of the
    water solver gets it unchanged, and the substep then makes a new one.
    """

    def __init__(self):
        self._kept: dict[str, np.ndarray] = {}

    def keep(self, name: str, a: np.ndarray) -> None:
        self._kept[name] = a

    def take(self, name: str, shape) -> np.ndarray | None:
        """The kept array ``name`` if it has ``shape`` and nobody else holds it (it leaves the pool), else None."""
        a = self._kept.pop(name, None)
        # two references: `a` and getrefcount's argument (a view elsewhere holds one more, on its base)
        if a is None or a.shape != tuple(shape) or sys.getrefcount(a) > 2:
            return None
        return a

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in self._kept.values())


def check_out(out: np.ndarray, shape) -> np.ndarray:
    """``out``, checked to be an array a kernel can write a result of ``shape`` into: writeable,
    C-contiguous float64 of that shape (ValueError otherwise)."""
    shape = tuple(int(n) for n in shape)
    if out.shape != shape or out.dtype != np.float64 or not out.flags.c_contiguous or not out.flags.writeable:
        raise ValueError(f"out must be a writeable C-contiguous float64 array of shape {shape}")
    return out


def empty(scratch: Scratch | None, name: str, shape) -> np.ndarray:
    """``scratch.empty(name, shape)``, or a fresh array without a scratch."""
    return np.empty(shape) if scratch is None else scratch.empty(name, shape)


def zeros(scratch: Scratch | None, name: str, shape) -> np.ndarray:
    """``scratch.zeros(name, shape)`` (whose zeros the caller puts back), or a fresh zero array."""
    return np.zeros(shape) if scratch is None else scratch.zeros(name, shape)


def copy(scratch: Scratch | None, name: str | None, a: np.ndarray) -> np.ndarray:
    """``scratch.copy(name, a)``, or a fresh copy of ``a`` without a scratch or a name."""
    if scratch is None or name is None:
        out = np.empty(a.shape, a.dtype)
        copy_into(out, a)
        return out
    return scratch.copy(name, a)
