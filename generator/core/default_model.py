"""The built-in demo model: a stepped block with an arched tunnel, built with manifold3d CSG.

It is 60 x 45 x 42 mm: a 30 mm high block with a 12 mm step on the left of its top, and under the step a
round-topped tunnel (18 mm wide, 18 mm high) running right through along y. The tunnel roof is an overhang
and the hole gives the model genus 1. Every wall, floor and roof is at least 12 mm thick: two cells at
``--voxels 10`` (6 mm).
"""

from __future__ import annotations

import manifold3d
import numpy as np
import trimesh

__all__ = ["DEFAULT_NAME", "default_model"]

#: Model name used for output folders.
DEFAULT_NAME = "demo"

_LENGTH, _DEPTH, _HEIGHT = 60.0, 45.0, 30.0    # the block
_STEP_LENGTH, _STEP_HEIGHT = 36.0, 12.0         # the raised step on the left of the top
_WALL = 12.0                                    # left wall and floor beside/under the tunnel
_TUNNEL = 18.0                                  # tunnel width and height (its top is a half circle)
_SEGMENTS = 48                                  # facets of the full circle the arch is cut from


def default_model() -> trimesh.Trimesh:
    """The demo model as a watertight, outward-wound mesh in mm, with its minimum corner at the origin."""
    Manifold = manifold3d.Manifold
    block = Manifold.cube([_LENGTH, _DEPTH, _HEIGHT])
    step = Manifold.cube([_STEP_LENGTH, _DEPTH, _STEP_HEIGHT]).translate([0.0, 0.0, _HEIGHT])

    radius = _TUNNEL / 2
    spring = _WALL + _TUNNEL - radius            # height where the round top begins
    through = _DEPTH + 2.0                       # cut past both faces so no sliver faces remain
    walls = Manifold.cube([_TUNNEL, through, spring - _WALL]).translate([_WALL, -1.0, _WALL])
    arch = (Manifold.cylinder(through, radius, radius, _SEGMENTS)
            .rotate([-90.0, 0.0, 0.0])           # axis along +y, from y = 0 to y = through
            .translate([_WALL + radius, -1.0, spring]))
    solid = (block + step) - (walls + arch)

    out = solid.to_mesh64()
    mesh = trimesh.Trimesh(vertices=np.asarray(out.vert_properties, dtype=np.float64)[:, :3],
                           faces=np.asarray(out.tri_verts, dtype=np.int64), process=True)
    return mesh  # manifold3d output is closed and wound outward
