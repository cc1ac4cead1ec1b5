"""Small hand-made puzzles for the exporter tests (no partitioner needed), and a helper to find programs."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import textwrap
from pathlib import Path

import numpy as np
import pytest

from interlock.puzzle import DisassemblyStep, Puzzle


def three_piece_cube(pitch: float = 10.0, origin=(1.0, 2.0, 3.0)) -> Puzzle:
    """A 3x3x3 cube in three pieces: an L tetromino on top (key), a stepped 7-cell piece, a 16-cell base."""
    labels = np.full((3, 3, 3), 3, dtype=np.int64)
    for cell in [(0, 2, 2), (1, 2, 2), (2, 2, 2), (0, 1, 2)]:
        labels[cell] = 1
    for cell in [(0, 0, 2), (1, 0, 2), (2, 0, 2), (1, 1, 2), (2, 1, 2), (2, 0, 1), (2, 1, 1)]:
        labels[cell] = 2
    return Puzzle(labels=labels, pitch=pitch, origin=np.array(origin, dtype=np.float64),
                  disassembly=(DisassemblyStep(1, "+z"), DisassemblyStep(2, "+z")))


def cup_and_plug(pitch: float = 8.0) -> Puzzle:
    """A 4x4x3 block: a 2x2x2 plug (key, slides +z) in a cup with a floor (a piece with an inner pocket)."""
    labels = np.full((4, 4, 3), 2, dtype=np.int64)
    labels[1:3, 1:3, 1:3] = 1
    return Puzzle(labels=labels, pitch=pitch, origin=np.array([-5.0, 0.0, 0.0]),
                  disassembly=(DisassemblyStep(1, "+z"),))


def two_cubes(pitch: float = 10.0) -> Puzzle:
    """Two single-cell pieces side by side."""
    labels = np.array([1, 2], dtype=np.int64).reshape(2, 1, 1)
    return Puzzle(labels=labels, pitch=pitch, origin=np.zeros(3), disassembly=(DisassemblyStep(1, "+x"),))


def bar_and_block(pitch: float = 10.0) -> Puzzle:
    """A 1x1x3 standing bar (key) beside a 1x2x3 block: the bar should be laid on its long side."""
    labels = np.full((1, 3, 3), 2, dtype=np.int64)
    labels[0, 0, :] = 1
    return Puzzle(labels=labels, pitch=pitch, origin=np.zeros(3), disassembly=(DisassemblyStep(1, "-y"),))


SAMPLES = {"three_piece_cube": three_piece_cube, "cup_and_plug": cup_and_plug}


def require_program(name: str) -> str:
    """The path of an external program, or skip the test with a clear reason."""
    path = shutil.which(name)
    if path is None:
        pytest.skip(f"{name} is not installed (external program test)")
    return path


# freecadcmd exits 0 even when a script raises: the wrapper catches everything and exits 1 itself.
_FREECAD_CHECK = r'''
import json, os, traceback
try:
    import FreeCAD
    doc = FreeCAD.openDocument(os.environ["CHECK_FCSTD"])
@@BODY@@
    with open(os.environ["CHECK_OUT"], "w") as f:
        json.dump(result, f)
except BaseException:
    traceback.print_exc()
    os._exit(1)
'''


def freecad_check(fcstd: Path, body: str, tmp_path: Path, timeout: float = 600, **env: str) -> dict:
    """Open ``fcstd`` in the real freecadcmd, run ``body`` there and return the ``result`` it sets.

    ``body`` is Python run inside freecadcmd with ``doc`` (the opened document), ``json`` and ``os`` at hand
    and ``env`` added to the environment; it must assign a JSON-serialisable ``result``. Skips the test when
    freecadcmd is absent; fails with FreeCAD's output when the script raised or wrote no result.
    """
    program = require_program("freecadcmd")
    out = tmp_path / "freecad-check.json"
    out.unlink(missing_ok=True)
    script = tmp_path / "freecad_check.py"
    script.write_text(_FREECAD_CHECK.replace("@@BODY@@", textwrap.indent(textwrap.dedent(body).strip("\n"), "    ")))
    run = subprocess.run([program, str(script)], env=dict(os.environ, CHECK_FCSTD=str(fcstd), CHECK_OUT=str(out), **env),
                         capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL)
    assert run.returncode == 0 and out.is_file(), run.stdout[-2000:] + run.stderr[-2000:]
    return json.loads(out.read_text())


FREECAD_LIB = Path("/usr/lib/freecad-python3/lib")
SYSTEM_PYTHON = Path("/usr/bin/python3")

FREECAD_SCRIPT = r'''
import json, os, sys, traceback
sys.path.append(os.environ["FREECAD_LIB"])
try:
    import FreeCAD, FreeCADGui
    FreeCADGui.setupWithoutGUI()
    import ImportGui  # Import.insert crashes on assemblies in FreeCAD 0.20 without a GUI; ImportGui does not
    doc = FreeCAD.newDocument("check")
    ImportGui.insert(os.environ["INTERLOCK_STEP"], doc.Name, merge=False, useLinkGroup=False)
    shapes = {}
    for obj in doc.Objects:
        if obj.TypeId == "Part::Feature" and obj.Shape.Solids:
            shape = obj.Shape.copy()
            shape.Placement = obj.getGlobalPlacement()
            shapes[obj.Label] = shape
    labels = sorted(shapes)
    result = {
        "pieces": {n: {"solids": len(s.Solids), "valid": s.isValid(), "volume": s.Volume} for n, s in shapes.items()},
        "pairs": [[a, b, shapes[a].common(shapes[b]).Volume, shapes[a].distToShape(shapes[b])[0]]
                  for a in labels for b in labels if a < b],
    }
    with open(os.environ["INTERLOCK_OUT"], "w") as f:
        json.dump(result, f)
except Exception:
    traceback.print_exc()
    sys.stderr.flush()
    os._exit(1)
os._exit(0)
'''


def freecad_step_report(step: Path, tmp_path: Path) -> dict:
    """Open a STEP file in FreeCAD (its Debian python module) and return, per solid-bearing object label, the
    solid count, validity and volume, and for every pair the common volume and distance; skip without FreeCAD."""
    if not (SYSTEM_PYTHON.is_file() and (FREECAD_LIB / "FreeCAD.so").is_file()):
        pytest.skip(f"FreeCAD's python module is not installed in {FREECAD_LIB}")
    script = tmp_path / "check_step.py"
    script.write_text(FREECAD_SCRIPT)
    result_path = tmp_path / "freecad-result.json"
    env = dict(os.environ, FREECAD_LIB=str(FREECAD_LIB), INTERLOCK_STEP=str(step), INTERLOCK_OUT=str(result_path))
    env.pop("PYTHONPATH", None)
    run = subprocess.run([str(SYSTEM_PYTHON), str(script)], env=env, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    return json.loads(result_path.read_text())
def layered_bar(layers: int = 100, pitch: float = 2.0) -> Puzzle:
    """A ``layers`` x 2 x 2 bar in one piece per layer; each piece also takes one cell of the next layer.

    Piece ``j + 1`` owns layer ``j`` except the cell that piece ``j`` took, plus one cell of layer ``j + 1``
    (alternately corner (0, 0) and (1, 1) of the 2 x 2 section), so every piece is a non-box solid of 4 cells
    (5 for the first, 3 for the last) that needs a real fuse. It is NOT an interlocking puzzle: it exists to drive the CAD
    exporters on many pieces quickly.
    """
    labels = np.zeros((layers, 2, 2), dtype=np.int64)
    for j in range(layers):
        labels[j] = j + 1
    for j in range(layers - 1):
        corner = (0, 0) if j % 2 == 0 else (1, 1)
        labels[j + 1][corner] = j + 1
    steps = tuple(DisassemblyStep(p, "+x") for p in range(1, layers))
    return Puzzle(labels=labels, pitch=pitch, origin=np.zeros(3), disassembly=steps)


def prusa_slice(path, plate: tuple[float, float], out_dir) -> tuple[str, tuple[float, float, float, float]]:
    """Slice ``path`` with PrusaSlicer's default configuration on a ``plate`` bed (skip when it is absent).

    ``--dont-arrange`` keeps the objects where the 3MF puts them, as PrusaSlicer's GUI does when it opens a
    3MF (its command line would otherwise re-arrange them with its own spacing).

    Returns PrusaSlicer's output and the (min x, max x, min y, max y) of every extruding move in the G-code,
    skirt included. Asserts that it exited 0 and printed no warning or error.
    """
    import re
    import subprocess
    from pathlib import Path

    slicer = require_program("prusa-slicer")
    w, d = plate
    gcode = Path(out_dir) / (Path(path).stem + ".gcode")
    proc = subprocess.run([slicer, "--export-gcode", "--dont-arrange", "--bed-shape", f"0x0,{w:g}x0,{w:g}x{d:g},0x{d:g}",
                           "-o", str(gcode), str(path)], capture_output=True, text=True, timeout=600,
                          stdin=subprocess.DEVNULL)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0 and gcode.is_file(), log
    for word in ("warning", "error", "empty layer", "outside"):
        assert word not in log.lower(), log
    xs, ys = [], []
    x = y = None
    number = r"(-?\d+(?:\.\d*)?)"
    for line in gcode.read_text().splitlines():
        if not line.startswith("G1 "):
            continue
        mx, my, me = (re.search(axis + number, line) for axis in (r" X", r" Y", r" E"))
        if mx:
            x = float(mx.group(1))
        if my:
            y = float(my.group(1))
        if me and float(me.group(1)) > 0 and (mx or my) and x is not None and y is not None:
            xs.append(x)
            ys.append(y)
    assert xs, "no extrusion in the G-code"
    return log, (min(xs), max(xs), min(ys), max(ys))
