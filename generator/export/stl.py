"""Binary STL files of the eroded piece meshes, one per piece under ``pieces/``."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import trimesh

from ..errors import OutputError
from ..puzzle import piece_filename

__all__ = ["write_piece_stls", "PIECES_DIR"]

#: Sub-folder of the output folder that holds one file per piece.
PIECES_DIR = "pieces"


def write_piece_stls(meshes: Mapping[int, trimesh.Trimesh], out_dir: Path) -> dict[int, Path]:
    """Write ``out_dir/pieces/piece-NN.stl`` (binary, zero header, so identical meshes give identical bytes).

    Piece ids are the keys of ``meshes``; the name width follows the largest id. Returns id -> path.
    """
    folder = Path(out_dir) / PIECES_DIR
    count = max(meshes) if meshes else 0
    paths: dict[int, Path] = {}
    try:
        folder.mkdir(parents=True, exist_ok=True)
        for piece in sorted(meshes):
            path = folder / piece_filename(piece, count, "stl")
            path.write_bytes(trimesh.exchange.stl.export_stl(meshes[piece]))
            paths[piece] = path
    except OSError as err:
        raise OutputError(f"cannot write STL files to {folder}: {err.strerror or err}") from err
    return paths
