"""Shared fixtures: the optional real-model corpus beside the repository, and small meshes built in code."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from interlock.cli import main
from interlock.puzzle import DisassemblyStep

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_MODELS = REPO_ROOT.parent / "shared" / "models"


def shared_model(name: str) -> Path:
    """Path of a model in ../shared/models, or skip the test with a clear reason when it is absent."""
    path = SHARED_MODELS / name
    if not path.is_file():
        pytest.skip(f"{path} is absent (../shared/models exists only beside the development checkout)")
    return path


def shared_models(prefix: str) -> list[Path]:
    """All models in ../shared/models whose name starts with ``prefix`` (empty when the folder is absent)."""
    if not SHARED_MODELS.is_dir():
        return []
    return sorted(p for p in SHARED_MODELS.iterdir() if p.name.startswith(prefix) and p.suffix != ".md"
                  and p.suffix != ".tsv")


@pytest.fixture
def shared_models_dir() -> Path:
    if not SHARED_MODELS.is_dir():
        pytest.skip(f"{SHARED_MODELS} is absent (it exists only beside the development checkout)")
    return SHARED_MODELS


def run_cli(capsys, *argv) -> tuple[int, str, str]:
    """Exit status, stdout and stderr of one ``interlock`` command run in-process."""
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def one_line(err: str) -> str:
    """The single stderr line of a failed command (asserting that there is exactly one, no traceback)."""
    assert err.endswith("\n") and err.count("\n") == 1, repr(err)
    assert "Traceback" not in err and err.startswith("interlock: ")
    return err.rstrip("\n")


def three_piece() -> tuple[np.ndarray, list[DisassemblyStep]]:
    """A 3-piece recursive interlocking puzzle on a 3x3x4 grid (x, y, z).

    Piece 3 (the base) is a 3x3 floor at z=0 with walls around the centre column (1, 1) at z=1 and
    z=2, except that the wall cell (2, 1, 2) is left open as a slot towards +x. On top it has a bar
    (2, 0..2, 3) standing on the wall cells (2, 0, 2) and (2, 2, 2), which caps the slot.
    Piece 2 is the single voxel (1, 1, 1) in the bottom of the well.
    Piece 1 (the key) is the bar (1, 1, 2)-(2, 1, 2) lying in the slot, above piece 2.

    Why only the key can move (the only subsets of 3 pieces, up to complement, are {1}, {2}, {3}):
      {1}:    +x is free (nothing beyond x=2 in that row): it moves. -x wall (0, 1, 2), +-y walls,
              -z piece 2 and the wall (2, 1, 1), +z the cap (2, 1, 3) block every other direction.
      {2}:    floor below, walls on four sides, piece 1 above: it cannot move.
      {1, 2} (= {3} moving the other way): -z floor, +-x and +-y walls at z=1 (around piece 2),
              +z the cap above (2, 1, 2): they cannot move together.
    Once the key is out, piece 2 leaves the well along +z: (1, 1, 2) and (1, 1, 3) are empty.
    """
    labels = np.zeros((3, 3, 4), dtype=np.int32)
    labels[:, :, 0:3] = 3
    labels[1, 1, 1:3] = 0
    labels[1, 1, 1] = 2
    labels[1, 1, 2] = labels[2, 1, 2] = 1
    labels[2, :, 3] = 3
    return labels, [DisassemblyStep(1, "+x"), DisassemblyStep(2, "+z")]
