"""Seeded standard normals drawn ahead in blocks, for one robot or for B robots.

A NumPy Generator's normals drawn a block at a time continue the very sequence they would
as drawn one sample at a time (``standard_normal((n, w))`` fills row after row), so
drawing ahead changes no number; it only saves a call per sample.
"""

from __future__ import annotations

import numpy as np


class DrawAhead:
    """Draws of ``width`` standard normals from one generator, as Python floats."""

    def __init__(self, rng: np.random.Generator, width: int, block: int = 256):
        self._rng = rng
        self._width = width
        self._block = block
        self._rows: list[list[float]] = []
        self._next = 0

    def next(self) -> list[float]:
        """What ``rng.standard_normal(width)`` would return next, as a list."""
        if self._next == len(self._rows):
            self._rows = self._rng.standard_normal((self._block, self._width)).tolist()
            self._next = 0
        row = self._rows[self._next]
        self._next += 1
        return row


class NormalStreams:
    """Standard normals of B independent generators, ``width`` per draw, drawn ahead.

    Column k of :meth:`take` is what generator k's ``standard_normal(width)`` returns next.
    """

    def __init__(self, n_robots: int, width: int, block: int = 256):
        self.width = width
        self.block = block
        self._generators: list[np.random.Generator | None] = [None] * n_robots
        self._buffer = np.zeros((block, width, n_robots))
        self._next = np.full(n_robots, block)
        self._robots = np.arange(n_robots)

    def seed(self, robot: int, generator: np.random.Generator) -> None:
        """Give robot ``robot`` a fresh generator (its buffered draws are dropped)."""
        self._generators[robot] = generator
        self._next[robot] = self.block

    def take(self, mask: np.ndarray | None = None) -> np.ndarray:
        """The next draw (width, B) of the robots in ``mask`` (all if None); the columns of
        the others are meaningless and their streams do not advance."""
        nxt = self._next
        if nxt.max() >= self.block:
            due = np.flatnonzero(nxt >= self.block)
            self._refill([r for r in due if self._generators[r] is not None])
        first = nxt[0]
        if first < self.block and (nxt == first).all():  # robots in step: a view
            draws = self._buffer[first]
        else:
            draws = self._buffer[np.minimum(nxt, self.block - 1), :, self._robots].T
        nxt += 1 if mask is None else mask
        return draws

    def _refill(self, robots: list[int]) -> None:
        """Draw the next block of these robots: contiguous per robot, then one transposed
        copy into the (block, width, B) buffer."""
        if not robots:
            return
        fresh = np.empty((len(robots), self.block, self.width))
        for row, robot in zip(fresh, robots, strict=True):
            self._generators[robot].standard_normal((self.block, self.width), out=row)
        target = slice(None) if len(robots) == len(self._generators) else robots
        self._buffer[:, :, target] = fresh.transpose(1, 2, 0)
        self._next[robots] = 0
