"""FFT lengths pocketfft (``scipy.fft``) transforms fastest, for zero-padded convolutions."""

from __future__ import annotations

import functools
import math

__all__ = ["fast_fft_length"]


@functools.lru_cache(maxsize=256)
def fast_fft_length(minimum: int) -> int:
    """The smallest 2^a 3^b 5^c >= ``minimum`` (>= 1).

    ``scipy.fft.next_fast_len`` also returns lengths with factors 7 and 11, which pocketfft
    transforms 1.4-2x slower than the next 5-smooth length (measured at 3.6e3 and 1.2e5
    points, the sizes of the range-angle chirp-z transform and of one simulated capture).
    """
    m = max(int(minimum), 1)
    best = 1 << (m - 1).bit_length()
    five = 1
    while five < best:
        three = five
        while three < best:
            length = three << max(0, math.ceil(math.log2(m / three)))
            while length < m:  # guard the float log2 at exact powers of two
                length *= 2
            best = min(best, length)
            three *= 3
        five *= 5
    return best
