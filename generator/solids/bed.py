"""The print bed's defaults: size, free border and gap between pieces (mm).

Kept apart from :mod:`interlock.solids.plate` (which needs numpy) so the command line's parser and the
option defaults (:mod:`interlock.options`) can name them without loading numpy; ``plate`` re-exports them.
"""

from __future__ import annotations

__all__ = ["DEFAULT_GAP", "DEFAULT_MARGIN", "DEFAULT_PLATE"]

#: Default bed (width, depth) in mm.
DEFAULT_PLATE: tuple[float, float] = (220.0, 220.0)
#: Default free border (mm) on every side of the bed: a default skirt (6 mm out, 1 loop) stays on the bed.
DEFAULT_MARGIN = 8.0
#: Default gap (mm) between neighbouring pieces on a plate.
DEFAULT_GAP = 5.0
