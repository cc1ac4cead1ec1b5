"""The six axis directions a piece may slide along: the one axis table of the package.

Plain Python (no numpy), so the command line's parser can list the names without loading numpy;
:mod:`interlock.puzzle` re-exports everything here beside its numpy helpers (``direction_vector``).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["DIRECTIONS", "DIRECTION_NAMES", "DIRECTION_VECTORS", "Direction"]


@dataclass(frozen=True)
class Direction:
    """One of the six axis directions a piece may slide along.

    Attributes
    ----------
    name : str
        ``"+x"``, ``"-x"``, ``"+y"``, ``"-y"``, ``"+z"`` or ``"-z"`` (the name puzzle.json uses).
    axis : int
        0, 1 or 2 for x, y, z.
    sign : int
        +1 or -1.
    """

    name: str
    axis: int
    sign: int

    @property
    def vector(self) -> tuple[int, int, int]:
        """The unit integer vector, e.g. ``(0, 0, 1)`` for ``+z``."""
        v = [0, 0, 0]
        v[self.axis] = self.sign
        return (v[0], v[1], v[2])


#: The six directions in their canonical order (+x, -x, +y, -y, +z, -z): the one axis table of the package.
DIRECTIONS: tuple[Direction, ...] = tuple(Direction(f"{'+' if sign > 0 else '-'}{'xyz'[axis]}", axis, sign)
                                          for axis in range(3) for sign in (1, -1))
DIRECTION_NAMES: tuple[str, ...] = tuple(d.name for d in DIRECTIONS)
DIRECTION_VECTORS: dict[str, tuple[int, int, int]] = {d.name: d.vector for d in DIRECTIONS}
