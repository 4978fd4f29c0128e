"""The weighted sum of a float16 field's photos, decoded on the fly (compiled with numba).

``out[k, p] = Σᵢ w[k, i] · value(bits[i, p])`` for the float16 planes of `ffls.field`, whose
stored values are all positive *normal* float16 numbers.  For those, the float32 with the same
value has the bits ``(bits << 13) + (112 << 23)``: the 10 mantissa bits move to the top of
float32's 23, and the exponent is rebased from float16's bias 15 to float32's 127 (IEEE 754-2008,
binary16 and binary32 formats).  The decode is therefore exact, two integer operations per value.

Why compiled: numpy's float16 cast costs ~1.2 ns per value here and a numpy shift-then-sgemv
pass ~0.3 ns (each a separate pass over a scratch block); the fused loop below decodes four
photos' rows of a sub-block into L1, adds them into an accumulator that stays in L2, and reads
each photo's row sequentially over a large pixel block so the hardware prefetcher keeps up.
Measured (`benchmarks/speed.py`) it runs at about the float32 sgemv's time while reading half
the bytes.

Without numba (a platform with no wheels) `ffls.relight` falls back to a numpy blockwise path.
"""

from __future__ import annotations

import importlib.util
import threading

import numpy as np
from numpy.typing import NDArray

# numba is a dependency; the check keeps ffls usable where its wheels do not exist.  It is
# imported on first use only: it costs 0.2 s, which every other command would pay.
AVAILABLE = importlib.util.find_spec("numba") is not None
# Sub-block of pixels decoded at once: 4 rows × 2048 × 4 bytes = 32 KB, inside L1 (measured best
# of 1024/2048/4096 at N = 200, 1 MP).
SUB_PIXELS = 2048
# Accumulator bytes per thread: (K, block) float32 kept in L2; 256 KB ⇒ 65536 pixels for one map
# (measured: 32768…131072 pixel blocks all within 5 %, 8192 and below 30–40 % slower because each
# photo's row is then read in page-sized pieces).
ACCUMULATOR_BYTES = 256 * 1024
_LOCK = threading.Lock()  # numba's default thread pool must not be entered from two threads


def pixel_block(k: int, n_pixels: int, threads: int) -> int:
    """Pixels per parallel block: the accumulator fits `ACCUMULATOR_BYTES`, a multiple of
    `SUB_PIXELS`, and there are at least two blocks per thread when the image allows."""
    block = max(SUB_PIXELS, ACCUMULATOR_BYTES // (4 * max(k, 1)))
    per_thread = -(-n_pixels // max(2 * threads, 1))
    block = min(block, max(SUB_PIXELS, per_thread))
    return -(-block // SUB_PIXELS) * SUB_PIXELS


def weighted_sum(bits: NDArray[np.uint16], weights: NDArray[np.float32],
                 out: NDArray[np.float32], threads: int = 2) -> None:
    """``out = weights @ value(bits)`` for one channel's plane.

    Parameters
    ----------
    bits : (N, P) uint16, C-contiguous — the float16 bits of positive normal values.
    weights : (K, N) float32, C-contiguous.
    out : (K, P) float32, C-contiguous — written in place.
    threads : int — numba threads (at most numba's configured maximum).
    """
    if not AVAILABLE:
        raise RuntimeError("numba is not installed")
    import numba

    from ffls._float16_kernel import product
    k = weights.shape[0]
    block = pixel_block(k, bits.shape[1], threads)
    with _LOCK:
        previous = numba.get_num_threads()
        numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))
        try:
            product(bits, weights, out, block, SUB_PIXELS)
        finally:
            numba.set_num_threads(previous)
