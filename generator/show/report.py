"""``report.md`` and the table printed at the end of ``interlock make``.

Both read one :class:`Summary` (a typed dict: plain JSON for ``--json``) that the pipeline fills in as it
goes. Every key is optional; a missing section is left out of the report. Lengths are mm, volumes mm^3, times
seconds. :func:`pieces_summary` and :func:`grid_summary` build the ``pieces`` and ``grid`` entries from the
shared types. The report holds no timestamp; only the timings change from run to run.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TypedDict

import numpy as np

from ..errors import OutputError
from ..puzzle import Puzzle, VoxelGrid
from ..text_safe import markdown, printable


class InputSummary(TypedDict, total=False):
    """The input mesh after checks and repairs."""

    file: str                  # the file name, or "(built-in demo model)"
    sha256: str | None
    triangles: int
    volume: float              # of the (repaired, scaled) mesh
    extents_mm: list[float]
    scale: float               # applied by ``size``
    up: str                    # the model axis turned to +z (``--up``)
    repairs: list[str]         # e.g. "merged 12 duplicate vertices"
    repair: dict | None        # what ``--repair`` changed (holes_closed, area_added_mm2, ...); None if not asked


class GridSummary(TypedDict, total=False):
    """The voxel grid; fill ratio = voxels * pitch^3 / mesh_volume."""

    shape: list[int]
    pitch: float
    voxels: int
    mesh_volume: float
    notes: list[str]           # e.g. "kept the largest component"


class PuzzleSummary(TypedDict, total=False):
    pieces: int
    seed: int
    clearance: float
    key: int


class PieceSummary(TypedDict, total=False):
    id: int
    voxels: int
    volume: float              # exact, after the clearance erosion
    direction: str | None      # None for the last piece
    neighbours: list[int]      # ids it touches face to face


class CheckSummary(TypedDict):
    name: str
    ok: bool
    detail: str


class OverhangSummary(TypedDict):
    piece: int
    area_mm2: float            # faces facing down above the plate, as the plate lays the piece
    over_piece_mm2: float      # of which the piece's own material is below
    height_mm: float           # highest such face above the plate


class FirstPrintSummary(TypedDict, total=False):
    """The facts behind the report's "First print" guide (``interlock.pipeline.first_print``)."""

    plate_file: str | None     # "plate-1.3mf" when written
    plate_files: list[str]     # every plate file, in order
    edit_file: str | None      # "puzzle.scad" (or "assembly.step")
    plate: list[float]         # width, depth mm
    pitch: float
    cells_along: int           # cells along the grid's longest side
    overhangs: list[OverhangSummary]


class Summary(TypedDict, total=False):
    """The run summary behind the summary table, ``report.md`` and ``--json``."""

    title: str                 # heading; default: the input file's stem
    warnings: list[str]        # printability warnings, one line each (interlock.advice)
    first_print: FirstPrintSummary
    input: InputSummary
    grid: GridSummary
    puzzle: PuzzleSummary
    pieces: list[PieceSummary]
    verification: list[CheckSummary]
    partition: dict            # the partitioner's own statistics
    timings: dict[str, float]  # stage -> seconds, in stage order
    out_dir: str | None        # None until written
    labels: dict               # --labels (issue 20): interlock.solids.labels.labels_summary
    files: list[str]           # relative to the output folder
    images: list[str]          # embedded in this order
    smooth: dict               # smooth surface only: cells, lost volume, triangles, decimation
    plates: dict               # print plates: interlock.solids.plate.layout_summary (with 3mf)


#: Captions of the pictures ``render_all`` writes; others get their file name.
IMAGE_CAPTIONS = {
    "assembled.png": "Assembled",
    "exploded.png": "Exploded along the removal directions",
    "pieces.png": "Every piece",
    "disassembly.png": "Disassembly, step by step",
    "disassembly.gif": "Disassembly (animation)",
    "source.png": "Input mesh and its voxels",
}


def neighbours(labels: np.ndarray) -> dict[int, list[int]]:
    """For each piece id, the sorted ids of the pieces it shares at least one voxel face with."""
    labels = np.asarray(labels)
    pairs: set[tuple[int, int]] = set()
    for axis in range(3):
        a = np.moveaxis(labels, axis, 0)[:-1].ravel()
        b = np.moveaxis(labels, axis, 0)[1:].ravel()
        touching = (a != b) & (a > 0) & (b > 0)
        for x, y in np.unique(np.stack([a[touching], b[touching]], axis=1), axis=0):
            pairs.add((int(x), int(y)))
    out: dict[int, set[int]] = {int(p): set() for p in np.unique(labels) if p > 0}
    for x, y in pairs:
        out[x].add(y)
        out[y].add(x)
    return {p: sorted(n) for p, n in sorted(out.items())}


def pieces_summary(puzzle: Puzzle, volumes: Mapping[int, float] | None = None) -> list[PieceSummary]:
    """The ``pieces`` entries of a summary. ``volumes`` (e.g. the eroded meshes' volumes) default to
    the voxel volume."""
    counts = np.bincount(np.asarray(puzzle.labels).ravel(), minlength=puzzle.piece_count + 1)
    touching = neighbours(puzzle.labels)
    rows = []
    for pid in range(1, puzzle.piece_count + 1):
        volume = volumes[pid] if volumes is not None and pid in volumes else counts[pid] * puzzle.pitch**3
        rows.append({"id": pid, "voxels": int(counts[pid]), "volume": float(volume),
                     "direction": puzzle.direction_of(pid), "neighbours": touching.get(pid, [])})
    return rows


def grid_summary(grid: VoxelGrid) -> GridSummary:
    """The ``grid`` entry of a summary."""
    return {"shape": list(grid.shape), "pitch": float(grid.pitch), "voxels": grid.count,
            "mesh_volume": float(grid.mesh_volume), "notes": list(grid.notes)}


def fill_ratio(grid: Mapping) -> float | None:
    """Voxel volume over mesh volume, or None when the mesh volume is unknown."""
    mesh_volume = float(grid.get("mesh_volume") or 0.0)
    if mesh_volume <= 0 or "voxels" not in grid or "pitch" not in grid:
        return None
    return grid["voxels"] * float(grid["pitch"]) ** 3 / mesh_volume


def _cell(value) -> str:
    return re.sub(r"(?<!\\)\|", r"\\|", str(value)).replace("\n", " ")


def _md_table(header: Sequence[str], rows: Sequence[Sequence], align: str) -> list[str]:
    marks = {"l": ":---", "r": "---:", "c": ":---:"}
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join(marks[a] for a in align) + " |"]
    lines += ["| " + " | ".join(_cell(v) for v in row) + " |" for row in rows]
    return lines


def _size(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return str(n)


def _relative(path, out_dir: Path) -> str:
    p = Path(path)
    if p.is_absolute():
        try:
            p = p.resolve().relative_to(out_dir.resolve())
        except ValueError:
            return p.as_posix()
    return p.as_posix()


def _direction(value) -> str:
    return value if value else "stays"


def _piece_rows(pieces: Sequence[Mapping]) -> list[list[str]]:
    return [[str(p["id"]), str(p.get("voxels", "")), f"{float(p['volume']):.1f}" if "volume" in p else "",
             _direction(p.get("direction")), " ".join(str(n) for n in p.get("neighbours", []))] for p in pieces]


def plate_digest(plates: Mapping) -> str:
    """One line on the print plates: count, files, tallest piece, pieces that need support."""
    pieces = plates.get("pieces") or []
    tall = max(pieces, key=lambda p: p["height"]) if pieces else None
    supported = [p for p in pieces if p["support"] > 0]
    files = plates.get("files") or []
    text = f"plates: {plates.get('plates', 0)} of {plates['plate'][0]:g} x {plates['plate'][1]:g} mm"
    text += f" ({', '.join(files)})" if files else ""
    if tall is not None:
        text += f", tallest piece {tall['id']} at {tall['height']:.1f} mm"
    text += f", {len(supported)} piece(s) need support" if supported else ", no piece needs support"
    return text


def _plate_lines(plates: Mapping | None) -> list[str]:
    """The report's print-plate section (see interlock.solids.plate.layout_summary for the keys)."""
    if not plates:
        return []
    lines = ["## Print plates", "", plate_digest(plates) + f"; margin {float(plates['margin']):g} mm, "
             f"gap {float(plates['gap']):g} mm. Each piece rests on its cheapest face: least unsupported area, "
             "then lowest, then largest contact.", ""]
    lines += [f"- **warning** {w}" for w in plates.get("warnings") or []]
    if plates.get("warnings"):
        lines.append("")
    rows = [[str(p["id"]), str(p["plate"]), f"{p['height']:.1f}", f"{p['support']:.1f}", f"{p['contact']:.1f}"]
            for p in plates.get("pieces") or []]
    lines += _md_table(["piece", "plate", "height mm", "support mm^2", "contact mm^2"], rows, "rrrrr") + [""]
    return lines


def labels_markdown(labels: Mapping) -> list[str]:
    """The report's "Engraved numbers" section (``--labels``): where each piece's number is cut."""
    rows = [(r["piece"], r["text"], r["face"], f"{float(r['digit_height_mm']):g}", f"{float(r['depth_mm']):g}")
            for r in labels.get("engraved") or []]
    lines = ["## Engraved numbers", "",
             "Each number is cut into a face the piece shares with another piece, so it is hidden when the puzzle "
             "is assembled; it helps to sort the pieces before assembly.", ""]
    lines += _md_table(["piece", "number", "face", "digits mm", "depth mm"], rows, "rrlrr") + [""]
    if labels.get("skipped"):
        lines += [f"Not labelled (no room): pieces {', '.join(str(p) for p in labels['skipped'])}.", ""]
    return lines


def report_markdown(summary: Mapping, out_dir: Path = Path(".")) -> str:
    """The report as Markdown text (see :func:`write_report`)."""
    out_dir = Path(out_dir)
    source = summary.get("input") or {}
    title = summary.get("title") or (Path(source["file"]).stem if source.get("file") else "puzzle")
    lines = [f"# Interlock puzzle: {markdown(title)}", ""]
    puzzle = summary.get("puzzle") or {}
    if puzzle:
        bits = [f"{k} {puzzle[k]}" for k in ("pieces", "key", "seed") if k in puzzle]
        if "clearance" in puzzle:
            bits.append(f"clearance {float(puzzle['clearance']):g} mm")
        lines += ["Puzzle: " + ", ".join(bits) + ".", ""]
    warnings = summary.get("warnings") or []
    if warnings:
        lines += ["## Warnings", ""] + [f"- {_cell(w)}" for w in warnings] + [""]
    if summary.get("first_print"):
        lines += first_print_markdown(summary)
    if summary.get("labels"):  # issue 20
        lines += labels_markdown(summary["labels"])
    if source:
        rows = [("file", markdown(source["file"]))] if "file" in source else []
        if "sha256" in source:
            rows.append(("sha256", f"`{source['sha256']}`"))
        if "bytes" in source:
            rows.append(("size", _size(int(source["bytes"]))))
        if "triangles" in source:
            rows.append(("triangles", f"{int(source['triangles'])}"))
        if "volume" in source:
            rows.append(("volume", f"{float(source['volume']):.1f} mm^3"))
        if "up" in source:
            rows.append(("up", f"{source['up']} of the file points up (+z)"))
        repairs = source.get("repairs")
        rows.append(("repairs", markdown("; ".join(repairs)) if repairs else "none"))
        lines += ["## Input", ""] + _md_table(["", "value"], rows, "ll") + [""]
    grid = summary.get("grid") or {}
    if grid:
        rows = []
        if "shape" in grid:
            rows.append(("shape", " x ".join(str(s) for s in grid["shape"])))
        if "pitch" in grid:
            rows.append(("pitch", f"{float(grid['pitch']):g} mm"))
        if "voxels" in grid:
            rows.append(("voxels", str(grid["voxels"])))
            if "pitch" in grid:
                rows.append(("voxel volume", f"{grid['voxels'] * float(grid['pitch']) ** 3:.1f} mm^3"))
        if grid.get("mesh_volume"):
            rows.append(("mesh volume", f"{float(grid['mesh_volume']):.1f} mm^3"))
        ratio = fill_ratio(grid)
        if ratio is not None:
            rows.append(("fill ratio", f"{ratio:.3f} (voxel volume / mesh volume)"))
        if grid.get("notes"):
            rows.append(("notes", markdown("; ".join(grid["notes"]))))
        lines += ["## Voxel grid", ""] + _md_table(["", "value"], rows, "ll") + [""]
    smooth = summary.get("smooth") or {}
    if smooth:
        lines += ["## Smooth surface", "", smooth_line(smooth) + ".", ""]
    pieces = summary.get("pieces") or []
    if pieces:
        lines += ["## Pieces", "", "Numbered in removal order: piece 1 is the key, the last piece stays.", ""]
        lines += _md_table(["piece", "voxels", "volume mm^3", "direction", "neighbours"], _piece_rows(pieces),
                           "rrrll") + [""]
    lines += _plate_lines(summary.get("plates"))
    checks = summary.get("verification") or []
    if checks:
        passed = sum(1 for c in checks if c.get("ok"))
        lines += ["## Verification", "", f"{passed} of {len(checks)} checks passed.", ""]
        for c in checks:
            detail = f": {markdown(c['detail'])}" if c.get("detail") else ""
            lines.append(f"- **{'PASS' if c.get('ok') else 'FAIL'}** {markdown(c['name'])}{detail}")
        lines.append("")
    timings = summary.get("timings") or {}
    if timings:
        rows = [(stage, f"{float(t):.2f}") for stage, t in timings.items()]
        rows.append(("**total**", f"**{sum(float(t) for t in timings.values()):.2f}**"))
        lines += ["## Timings", ""] + _md_table(["stage", "seconds"], rows, "lr") + [""]
    files = summary.get("files") or []
    if files:
        lines += ["## Files", ""]
        lines += [f"- [{_relative(f, out_dir)}]({_relative(f, out_dir)})" for f in files] + [""]
    images = summary.get("images") or []
    if images:
        lines += ["## Pictures", ""]
        for image in images:
            rel = _relative(image, out_dir)
            caption = IMAGE_CAPTIONS.get(Path(rel).name, Path(rel).name)
            lines += [f"### {caption}", "", f"![{caption}]({rel})", ""]
    return "\n".join(lines).rstrip("\n") + "\n"


def _axis_words(direction: str) -> str:
    words = {"+z": "upwards", "-z": "downwards"}
    return f"{direction} ({words[direction]})" if direction in words else direction


def _opposite(direction: str) -> str:
    return ("-" if direction[0] == "+" else "+") + direction[1:]


def first_print_markdown(summary: Mapping) -> list[str]:
    """The ``## First print`` section: which file to slice and to edit, supports for this puzzle's plate,
    clearance for FDM and resin, a rule of thumb for size/voxels/pieces, this run's time, and how to
    assemble (the disassembly in reverse)."""
    from ..advice import FDM_CLEARANCE_MM, GOOD_CELL_MM, MIN_CELL_MM, NOZZLE_MM, RESIN_CLEARANCE_MM

    guide = summary.get("first_print") or {}
    pieces = summary.get("pieces") or []
    puzzle = summary.get("puzzle") or {}
    grid = summary.get("grid") or {}
    lines = ["## First print", ""]
    plate_file, edit_file = guide.get("plate_file"), guide.get("edit_file")
    plate = guide.get("plate") or []
    if plate_file:
        size = f" ({float(plate[0]):g} x {float(plate[1]):g} mm)" if len(plate) == 2 else ""
        more = guide.get("plate_files") or [plate_file]
        then = f" (then {', '.join(f'`{name}`' for name in more[1:])})" if len(more) > 1 else ""
        lines.append(f"- **Slice `{plate_file}`**{then}: every piece lies on the face that needs the least support "
                     f"and height, on the plate{size}. The files in `pieces/` are in assembled position (they "
                     f"overlap in a slicer); use one of them only to reprint a single piece.")
    else:
        lines.append("- **Slice the files in `pieces/`** one at a time (they are in assembled position and "
                     "overlap if loaded together); add `3mf` to `--formats` for a ready plate.")
    if edit_file:
        what = ("the cell size and the clearance are variables at the top" if edit_file.endswith(".scad")
                else "the assembled B-rep solids, for a CAD program")
        lines.append(f"- **Edit `{edit_file}`** to change the pieces ({what}).")
    overhangs = guide.get("overhangs") or []
    needing = [o for o in overhangs if float(o.get("area_mm2", 0.0)) > 0.0]
    if overhangs and not needing:
        lines.append("- **Supports: none needed.** On the plate no piece has a face that points down in mid-air.")
    elif needing:
        listed = ", ".join(f"piece {o['piece']} ({float(o['area_mm2']):.0f} mm^2, up to "
                           f"{float(o['height_mm']):.0f} mm high)" for o in needing)
        on_piece = [o["piece"] for o in needing if float(o.get("over_piece_mm2", 0.0)) > 0.0]
        where = ("\"support on build plate only\" is enough" if not on_piece else
                 f"pieces {', '.join(str(p) for p in on_piece)} need supports that start on the piece itself, "
                 f"so allow supports everywhere")
        lines.append(f"- **Supports: yes** for faces that point down in mid-air as the pieces lie on the plate: "
                     f"{listed}; {where}. Remove supports carefully: any left-over nub on a sliding face makes "
                     f"the puzzle jam.")
    clearance = puzzle.get("clearance")
    this = f"this puzzle was cut with {float(clearance):g} mm per face (a {2 * float(clearance):g} mm gap); " \
        if clearance is not None else ""
    lines.append(f"- **Clearance**: {this}for FDM with a {NOZZLE_MM:g} mm nozzle use "
                 f"`--clearance {FDM_CLEARANCE_MM[0]:g}` to `{FDM_CLEARANCE_MM[1]:g}` (more if pieces bind); "
                 f"for resin (MSLA) `{RESIN_CLEARANCE_MM[0]:g}` to `{RESIN_CLEARANCE_MM[1]:g}`. Print a small "
                 f"puzzle first to tune it for your printer.")
    pitch = grid.get("pitch") or guide.get("pitch")
    cells = guide.get("cells_along")
    voxels = grid.get("voxels")
    here = ""
    if pitch and cells:
        here = f" Here: {cells} cells of {float(pitch):.3g} mm along the longest side"
        if voxels and pieces:
            here += f", {voxels} voxels in {len(pieces)} pieces (about {int(voxels) // len(pieces)} each)"
        here += "."
    lines.append(f"- **Size, voxels, pieces**: cells of about {GOOD_CELL_MM:g} mm print well (never under "
                 f"{MIN_CELL_MM:g} mm with a {NOZZLE_MM:g} mm nozzle), so `--size` is about `--voxels` x "
                 f"{GOOD_CELL_MM:g} mm (e.g. `--voxels 12 --size 100`). Give each piece at least about 10 voxels: "
                 f"`--pieces` up to the voxel count / 10.{here}")
    timings = summary.get("timings") or {}
    if timings:
        total = sum(float(t) for t in timings.values())
        drawn = float(timings.get("render", 0.0))
        cut = float(timings.get("partition", 0.0))
        pictures = (f", pictures {drawn:.0f} s; `--no-render` skips them" if drawn else "")
        lines.append(f"- **Run time**: this run took {total:.0f} s (cutting {cut:.1f} s{pictures}). More voxels and more pieces take longer; if the search "
                     f"gives up, use fewer `--voxels` or `--pieces` or a longer `--time-limit`.")
    moving = [p for p in pieces if p.get("direction")]
    stays = [p for p in pieces if not p.get("direction")]
    if pieces and stays:
        picture = " (`disassembly.png` shows the steps the other way round)" if "disassembly.png" in (
            summary.get("images") or []) else ""
        lines += ["", f"**Assembling** is the disassembly in reverse{picture}. Directions are the model's axes; "
                      f"+z is up as the model stands:", ""]
        shown = " as in `assembled.png`" if "assembled.png" in (summary.get("images") or []) else ""
        lines.append(f"1. Put piece {stays[0]['id']} (the one that stays) in front of you, standing{shown}.")
        for n, piece in enumerate(sorted(moving, key=lambda p: -int(p["id"])), start=2):
            out = piece["direction"]
            inward = _opposite(out)
            key = " (the key, last: it locks everything)" if int(piece["id"]) == puzzle.get("key", 1) else ""
            lines.append(f"{n}. Slide piece {piece['id']}{key} in from the {out} side, moving it along "
                         f"{_axis_words(inward)} in one straight push.")
    return lines + [""]


def write_report(summary: Mapping, out_dir: Path) -> Path:
    """Write ``out_dir/report.md`` from ``summary`` (keys in the module docstring); links are
    relative to ``out_dir``, so the folder can be moved or zipped."""
    out_dir = Path(out_dir)
    path = out_dir / "report.md"
    try:
        path.write_text(report_markdown(summary, out_dir), encoding="utf-8")
    except OSError as err:
        raise OutputError(f"cannot write {path}: {err.strerror or err}") from err
    return path


def smooth_line(smooth: Mapping) -> str:
    """One line on a smooth-surface run: cells, volume lost, triangles and STEP decimation."""
    text = (f"smooth surface: {smooth.get('cover_cells')} cells meet the model, {smooth.get('core_cells')} lie wholly "
            f"inside; lost {float(smooth.get('lost_volume', 0.0)):.1f} mm^3 "
            f"({100 * float(smooth.get('lost_share', 0.0)):.2f} % of the model: {smooth.get('dropped_cells', 0)} cells "
            f"no piece could take, {smooth.get('thin_wall_cells', 0)} thinner than the {float(smooth.get('min_wall', 0)):g} "
            f"mm wall, fragments {float(smooth.get('lost_fragment_volume', 0.0)):.2f} mm^3); "
            f"{smooth.get('triangles')} triangles")
    if "step_triangle_budget" in smooth:
        text += (f"; STEP budget {smooth['step_triangle_budget']} triangles a piece, "
                 f"{smooth.get('step_triangles_decimated', 0)} decimated")
    if smooth.get("skipped_formats"):
        text += f"; not written in smooth mode: {', '.join(smooth['skipped_formats'])}"
    return text


def summary_table(summary: Mapping) -> str:
    """The plain-text summary printed at the end of ``interlock make``: one fixed-width row per
    piece, then the verification result and the total time."""
    pieces = summary.get("pieces") or []
    header = ["piece", "voxels", "volume mm^3", "direction", "neighbours"]
    rows = _piece_rows(pieces)
    widths = [max([len(header[i])] + [len(r[i]) for r in rows]) for i in range(5)]
    right = (True, True, True, False, False)

    def fmt(cells: Sequence[str]) -> str:
        return "  ".join(c.rjust(w) if r else c.ljust(w) for c, w, r in zip(cells, widths, right)).rstrip()

    lines = []
    source = summary.get("input") or {}
    if source.get("up"):
        lines.append(f"up: the model's {source['up']} axis was turned to +z" if source["up"] != "+z" else
                     "up: +z, as in the file (use --up to turn the model)")
    repair = source.get("repair")
    if repair and repair.get("repaired"):
        lines.append(f"repair: closed {repair['holes_closed']} holes, removed {repair['non_manifold_edges']} "
                     f"non-manifold edges, area {float(repair['area_added_mm2']):+.4g} mm^2, volume "
                     f"{float(repair['volume_added_mm3']):+.4g} mm^3")
    if rows:
        lines += [fmt(header), fmt(["-" * w for w in widths])] + [fmt(r) for r in rows]
    checks = summary.get("verification") or []
    if checks:
        failed = [c["name"] for c in checks if not c.get("ok")]
        lines.append(f"verification: {len(checks) - len(failed)}/{len(checks)} passed"
                     + (f"; FAILED: {', '.join(failed)}" if failed else ""))
    grid = summary.get("grid") or {}
    if grid.get("shape"):
        ratio = fill_ratio(grid)
        lines.append(f"grid: {'x'.join(str(n) for n in grid['shape'])} cells of {float(grid['pitch']):.4g} mm, "
                     f"{grid.get('voxels')} voxels" + (f", fill {ratio:.3f} of the mesh volume" if ratio else ""))
    if summary.get("smooth"):
        lines.append(smooth_line(summary["smooth"]))
    plates = summary.get("plates")
    if plates:
        lines.append(plate_digest(plates))
        lines += [f"warning: {w}" for w in plates.get("warnings") or []]
    timings = summary.get("timings") or {}
    if timings:
        stages = ", ".join(f"{name} {float(t):.2f}" for name, t in timings.items())
        lines.append(f"time: {sum(float(t) for t in timings.values()):.1f} s ({stages})")
    if summary.get("out_dir"):
        lines.append(f"wrote: {printable(summary['out_dir'])}")
    return "\n".join(lines)
