"""The built-in demo model: a valid volume with a tunnel, voxelizing into one thick solid."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from interlock.core.default_model import DEFAULT_NAME, default_model
from interlock.core.load import prepare_mesh
from interlock.core.voxelize import voxelize


def test_is_a_volume_of_the_stated_size():
    mesh = default_model()
    assert mesh.is_volume
    assert mesh.bounds.tolist() == [[0, 0, 0], [60, 45, 42]]
    assert mesh.euler_number == 0  # genus 1: the tunnel
    # block + step - tunnel (an 18 x 9 rectangle under half of a 48-gon of radius 9)
    tunnel = 18 * 9 + 0.5 * (0.5 * 48 * 9**2 * np.sin(2 * np.pi / 48))
    assert mesh.volume == pytest.approx(60 * 45 * 30 + 36 * 45 * 12 - tunnel * 45, rel=1e-9)


def test_is_deterministic():
    a, b = default_model(), default_model()
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)


def test_passes_the_loader_checks_unrepaired():
    loaded = prepare_mesh(default_model(), DEFAULT_NAME)
    assert loaded.repairs == ()
    assert loaded.name == "demo" and loaded.source_file is None


def two_thick(filled: np.ndarray) -> bool:
    """True when every filled cell belongs to a fully filled 2 x 2 x 2 block."""
    covered = np.zeros_like(filled)
    for di in range(filled.shape[0] - 1):
        for dj in range(filled.shape[1] - 1):
            for dk in range(filled.shape[2] - 1):
                if filled[di:di + 2, dj:dj + 2, dk:dk + 2].all():
                    covered[di:di + 2, dj:dj + 2, dk:dk + 2] = True
    return bool(np.array_equal(covered, filled))


@pytest.mark.parametrize("voxels", [10, 11, 12])
def test_voxelizes_into_one_thick_solid_with_a_through_hole(voxels):
    grid = voxelize(default_model(), voxels=voxels)
    assert 400 <= grid.count <= 900
    assert grid.notes == ()
    _, parts = ndimage.label(grid.filled)
    assert parts == 1
    # every slice across the tunnel (constant y) has an enclosed hole, the same one: the hole goes through
    holes = [ndimage.binary_fill_holes(grid.filled[:, j, :]) & ~grid.filled[:, j, :]
             for j in range(grid.shape[1])]
    assert holes[0].sum() >= 4
    assert all(np.array_equal(h, holes[0]) for h in holes)
    if voxels == 10:
        assert grid.count == 424
        assert holes[0].sum() == 9  # a 3 x 3 cell tunnel
        assert two_thick(grid.filled)
