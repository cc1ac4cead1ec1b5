"""Binary STL files of the eroded piece meshes, and the ``piece-NN`` file names every exporter shares."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import trimesh

from generator.errors import OutputError

__all__ = ["piece_filename", "piece_stem", "write_piece_stls", "PIECES_DIR"]

#: Sub-folder of the output folder that holds one file per piece.
PIECES_DIR = "pieces"


def piece_stem(piece: int, piece_count: int) -> str:
    """``piece-07`` for piece 7: two digits, more when there are 100 or more pieces, so names sort in order."""
    width = max(2, len(str(int(piece_count))))
    return f"piece-{int(piece):0{width}d}"


def piece_label(piece: int, piece_count: int, key: int = 1) -> str:
    """The display name of a piece in CAD and print files: ``piece-01 (key)`` for the key, ``piece-02`` else."""
    stem = piece_stem(piece, piece_count)
    return f"{stem} (key)" if piece == key else stem


def piece_filename(piece: int, piece_count: int, ext: str) -> str:
    """The file name of one piece, e.g. ``piece_filename(3, 12, "stl") == "piece-03.stl"``."""
    return f"{piece_stem(piece, piece_count)}.{ext.lstrip('.')}"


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
