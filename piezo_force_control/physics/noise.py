"""Reproducible sensor noise: the same numbers whether drawn one at a time or in bulk."""
from __future__ import annotations

import numpy as np


class NoiseStream:
    """Standard-normal draws from one seeded stream, in fixed-size chunks.

    ``take(n)`` returns the next ``n`` numbers of the stream. Because the generator is
    always asked for whole chunks, the sequence does not depend on how the draws are
    split: the node (one sample per call) and ``simulate`` (all at once) see the same noise.
    """

    CHUNK = 4096

    def __init__(self, seed: int, stream: int):
        sequence = np.random.SeedSequence([int(seed), int(stream)])    # any size >= 0
        self._rng = np.random.Generator(np.random.PCG64(sequence))
        self._buffer = np.empty(0)
        self._pos = 0

    def take(self, n: int) -> np.ndarray:
        out = np.empty(n)
        filled = 0
        while filled < n:
            if self._pos >= self._buffer.size:
                self._buffer = self._rng.standard_normal(self.CHUNK)
                self._pos = 0
            k = min(n - filled, self._buffer.size - self._pos)
            out[filled:filled + k] = self._buffer[self._pos:self._pos + k]
            self._pos += k
            filled += k
        return out

    def next(self) -> float:
        if self._pos >= self._buffer.size:
            self._buffer = self._rng.standard_normal(self.CHUNK)
            self._pos = 0
        value = self._buffer[self._pos]
        self._pos += 1
        return float(value)
