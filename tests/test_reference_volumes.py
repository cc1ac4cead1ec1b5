"""Reference puzzles: fixed (model, voxels, pieces, seed) cases with their committed per-piece voxel counts and
volumes, so any change that alters the output is seen. After an intended change, regenerate with
``INTERLOCK_REGENERATE_REFERENCE=1 pytest tests/test_reference_volumes.py`` and review the diff."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
import trimesh

from interlock.core.default_model import default_model
from interlock.core.load import prepare_mesh
from interlock.core.partition import PartitionOptions, partition
from interlock.core.voxelize import voxelize
from interlock.solids.erosion import eroded_volume

REFERENCE = Path(__file__).with_name("reference_volumes.json")
CLEARANCE = 0.1

CASES = {
    "box-40x30x20-v8-k6-s0": (lambda: trimesh.creation.box(extents=(40, 30, 20)), 8, 6, 0),
    "box-40x30x20-v8-k6-s7": (lambda: trimesh.creation.box(extents=(40, 30, 20)), 8, 6, 7),
    "demo-v10-k6-s0": (default_model, 10, 6, 0),
    "demo-v12-k8-s1": (default_model, 12, 8, 1),
    "cylinder-v10-k5-s0": (lambda: trimesh.creation.cylinder(radius=15, height=40, sections=48), 10, 5, 0),
}


def _measure(case: str) -> dict:
    make_mesh, voxels, pieces, seed = CASES[case]
    loaded = prepare_mesh(make_mesh(), name=case)
    grid = voxelize(loaded.mesh, voxels=voxels)
    puzzle = partition(grid, PartitionOptions(pieces=pieces, seed=seed))
    counts, volumes = [], []
    for piece in range(1, puzzle.piece_count + 1):
        cells = puzzle.piece_voxels(piece)
        counts.append(int(len(cells)))
        volumes.append(round(eroded_volume(cells, puzzle.pitch, CLEARANCE), 6))
    return {"grid": list(grid.shape), "pitch": round(grid.pitch, 9), "voxels": grid.count,
            "piece_voxels": counts, "piece_volumes": volumes,
            "directions": [s.direction for s in puzzle.disassembly]}


def test_reference_file_covers_every_case() -> None:
    if os.environ.get("INTERLOCK_REGENERATE_REFERENCE"):
        REFERENCE.write_text(json.dumps({c: _measure(c) for c in CASES}, indent=1) + "\n")
    assert set(json.loads(REFERENCE.read_text())) == set(CASES)


@pytest.mark.parametrize("case", sorted(CASES))
def test_output_matches_reference(case: str) -> None:
    expected = json.loads(REFERENCE.read_text())[case]
    measured = _measure(case)
    assert measured["grid"] == expected["grid"] and measured["voxels"] == expected["voxels"]
    assert measured["piece_voxels"] == expected["piece_voxels"]
    assert measured["directions"] == expected["directions"]
    np.testing.assert_allclose(measured["piece_volumes"], expected["piece_volumes"], rtol=1e-9)
    assert sum(measured["piece_voxels"]) == measured["voxels"]
