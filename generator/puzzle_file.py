"""``puzzle.json``: the contract between the generator and every tool that reads a finished puzzle.

The document (version 1; lengths in millimetres)::

    {"format": "interlock-puzzle", "version": 1, "units": "mm",
     "grid": {"shape": [nx, ny, nz], "pitch": P, "origin": [x0, y0, z0]},
     "clearance": C, "seed": S, "source": {"file": "bunny.off", "sha256": "..."},
     "key": 1,
     "pieces": [{"id": 1, "voxels": [[i, j, k], ...], "volume": V, "direction": "+z",
                 "files": {"stl": "pieces/piece-01.stl"}}, ...],
     "disassembly": [{"piece": 1, "direction": "+z"}, ...]}

``volume`` is the analytic volume (mm^3) of the eroded, printable piece; ``direction`` is null for the
last piece, which stays. File names in ``files`` are relative to the folder holding ``puzzle.json``.
Readers ignore keys they do not know, so later writers may add fields (``"generator": {...}``).

The structure is stated in ``puzzle_schema.json`` (package data); :func:`read_puzzle_json` checks it
and the cross-field rules a schema cannot express, and turns every problem into one
:class:`~interlock.errors.BadInputError` line naming the file and the JSON path of the bad field.
:func:`write_puzzle_json` is byte-deterministic, so two runs with the same seed give identical files.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np

from .errors import BadInputError, OutputError
from .puzzle import DIRECTION_NAMES, MAX_CELLS, DisassemblyStep, Puzzle

FORMAT = "interlock-puzzle"
VERSION = 1
_TOP_ORDER = ("format", "version", "units", "grid", "clearance", "seed", "source", "key", "pieces",
              "disassembly")
_GRID_ORDER = ("shape", "pitch", "origin")
_SOURCE_ORDER = ("file", "sha256")
_PIECE_ORDER = ("id", "voxels", "volume", "direction", "files")
_STEP_ORDER = ("piece", "direction")


@dataclass(frozen=True)
class PuzzleRecord:
    """A ``puzzle.json`` read back: the puzzle itself plus the fields that only the file holds.

    ``pieces`` is the document's piece list as read (dicts with ``id``, ``voxels``, ``volume``,
    ``direction``, ``files``...); ``raw`` is the whole parsed document, unknown keys included.
    """

    puzzle: Puzzle
    clearance: float
    source: dict
    pieces: list[dict]
    raw: dict


# --------------------------------------------------------------------------------------------------
# writing


def puzzle_document(
    puzzle: Puzzle,
    clearance: float,
    source: dict,
    piece_files: Mapping[int, Mapping[str, str]],
    piece_volumes: Mapping[int, float],
    extra: Mapping | None = None,
) -> dict:
    """The ``puzzle.json`` document of a puzzle, as plain JSON types in the contract's key order.

    ``piece_files`` maps a piece id to its files (``{"stl": "pieces/piece-01.stl"}``), relative to the
    folder of ``puzzle.json``; ``piece_volumes`` maps a piece id to the analytic volume of its
    printable (eroded) solid. Pieces missing from either mapping get no such field. ``extra`` adds
    top-level fields after the standard ones; it may not replace them.
    """
    labels = np.asarray(puzzle.labels)
    ids = [int(i) for i in np.unique(labels) if i > 0]
    directions = {int(step.piece): str(step.direction) for step in puzzle.disassembly}
    pieces = []
    for pid in ids:
        piece: dict[str, Any] = {"id": pid, "voxels": _sorted_voxels(np.argwhere(labels == pid))}
        if pid in piece_volumes:
            piece["volume"] = float(piece_volumes[pid])
        piece["direction"] = directions.get(pid)
        if pid in piece_files:
            piece["files"] = {str(k): str(v) for k, v in piece_files[pid].items()}
        pieces.append(piece)
    document: dict[str, Any] = {
        "format": FORMAT,
        "version": VERSION,
        "units": "mm",
        "grid": {
            "shape": [int(s) for s in labels.shape],
            "pitch": float(puzzle.pitch),
            "origin": [float(v) for v in np.asarray(puzzle.origin, dtype=float).reshape(3)],
        },
        "clearance": float(clearance),
        "seed": int(puzzle.seed),
        "source": dict(source),
        "key": int(puzzle.key),
        "pieces": pieces,
        "disassembly": [{"piece": int(s.piece), "direction": str(s.direction)} for s in puzzle.disassembly],
    }
    for name, value in (extra or {}).items():
        if name in document:
            raise ValueError(f"puzzle_document: extra field {name!r} would replace a standard field")
        document[str(name)] = value
    return document


def write_puzzle_json(path: Path, document: dict) -> None:
    """Write ``document`` to ``path``, byte-deterministically.

    Keys come in the contract's order (unknown keys after, sorted), voxel lists are sorted and each
    piece's voxels sit on one line, floats are written with ``repr`` (shortest round-trip form), and
    the file ends with a newline. The file is written beside its final name and renamed into place.
    Raises :class:`~interlock.errors.OutputError` when it cannot be written.
    """
    path = Path(path)
    text = _render(_canonical(document, ()), 0) + "\n"
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text, encoding="utf-8", newline="\n")
        os.replace(tmp, path)
    except OSError as err:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise OutputError(f"cannot write {path}: {err.strerror or err}") from None


def _sorted_voxels(voxels: Any) -> list[list[int]]:
    arr = np.asarray(voxels, dtype=np.int64).reshape(-1, 3)
    arr = arr[np.lexsort((arr[:, 2], arr[:, 1], arr[:, 0]))]
    return arr.tolist()


def _ordered(mapping: Mapping, order: tuple[str, ...]) -> list[tuple[str, Any]]:
    known = [(k, mapping[k]) for k in order if k in mapping]
    rest = sorted((str(k), v) for k, v in mapping.items() if k not in order)
    return known + rest


def _canonical(value: Any, where: tuple) -> Any:
    """Plain JSON types with dicts as ordered item lists; ``where`` is the key path (for ordering)."""
    if isinstance(value, Mapping):
        order: tuple[str, ...] = ()
        if where == ():
            order = _TOP_ORDER
        elif where == ("grid",):
            order = _GRID_ORDER
        elif where == ("source",):
            order = _SOURCE_ORDER
        elif where == ("pieces", "*"):
            order = _PIECE_ORDER
        elif where == ("disassembly", "*"):
            order = _STEP_ORDER
        items = _ordered(value, order) if order else sorted((str(k), v) for k, v in value.items())
        out = {}
        for k, v in items:
            if where == ("pieces", "*") and k == "voxels":
                out[k] = _sorted_voxels(v)
            else:
                out[k] = _canonical(v, where + (k,))
        return out
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_canonical(v, where + ("*",)) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        f = float(value)
        if not math.isfinite(f):
            raise ValueError(f"puzzle.json cannot hold the non-finite number {f} (at {'.'.join(map(str, where))})")
        return f
    if value is None or isinstance(value, str):
        return value
    raise TypeError(f"puzzle.json cannot hold a {type(value).__name__} (at {'.'.join(map(str, where))})")


def _is_flat(value: Any) -> bool:
    """Scalars, lists of scalars and lists of lists of scalars go on one line, as do dicts of scalars."""
    if isinstance(value, dict):
        return all(not isinstance(v, (dict, list)) for v in value.values())
    if isinstance(value, list):
        return all(not isinstance(v, dict) and (not isinstance(v, list) or
                                                all(not isinstance(w, (dict, list)) for w in v))
                   for v in value)
    return True


def _render(value: Any, indent: int) -> str:
    if _is_flat(value):
        return json.dumps(value, ensure_ascii=False, allow_nan=False, separators=(", ", ": "))
    pad = "  " * (indent + 1)
    end = "  " * indent
    if isinstance(value, dict):
        if not value:
            return "{}"
        body = ",\n".join(f"{pad}{json.dumps(k, ensure_ascii=False)}: {_render(v, indent + 1)}"
                          for k, v in value.items())
        return "{\n" + body + "\n" + end + "}"
    body = ",\n".join(pad + _render(v, indent + 1) for v in value)
    return "[\n" + body + "\n" + end + "]"


# --------------------------------------------------------------------------------------------------
# reading


class _BadNumber(ValueError):
    """A number JSON cannot hold (NaN, Infinity) or a float literal too large for a double."""


def _reject_constant(name: str) -> Any:
    raise _BadNumber(f"{name} is not a JSON number")


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise _BadNumber(f"the number {_one_line(text, 40)} is too large")
    return value


def _finite(value: Any) -> bool:
    try:
        return math.isfinite(float(value))
    except OverflowError:
        return False


def _strict_integer(checker: Any, instance: Any) -> bool:
    return isinstance(instance, int) and not isinstance(instance, bool)


def puzzle_schema() -> dict:
    """The JSON schema of ``puzzle.json`` version 1 (``resources/puzzle_schema.json``)."""
    return json.loads(resources.files("interlock.resources").joinpath("puzzle_schema.json").read_text("utf-8"))


@lru_cache(maxsize=1)
def _validator() -> Any:
    """The schema validator, with the per-voxel rule taken out: :func:`_check_voxels` applies it in a
    plain loop, since jsonschema takes seconds over the tens of thousands of voxels of a big puzzle."""
    schema = puzzle_schema()
    schema["properties"]["pieces"]["items"]["properties"]["voxels"].pop("items")
    base = jsonschema.Draft202012Validator
    cls = jsonschema.validators.extend(base, type_checker=base.TYPE_CHECKER.redefine("integer", _strict_integer))
    return cls(schema)


def read_puzzle_json(path: Path) -> PuzzleRecord:
    """Read and check a ``puzzle.json``; every problem is one :class:`BadInputError` line.

    The line names the file and the JSON path of the bad field, e.g.
    ``"puzzle.json: pieces[3].voxels[0]: expected 3 integers, got [1, 2]"``. Checked beyond the
    schema: voxels inside ``grid.shape``, no voxel listed twice or in two pieces, piece ids numbering
    the pieces 1..K, ``key`` and every step naming a piece, ``key`` being the first step's piece, and
    each piece's ``direction`` matching its step (null for a piece with none). Whether the puzzle is a
    valid interlocking puzzle is :mod:`interlock.core.verify`'s business, not the reader's.
    """
    path = Path(path)
    name = str(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as err:
        raise BadInputError(f"{name}: cannot read: {err.strerror or err}") from None
    except UnicodeDecodeError as err:
        raise BadInputError(f"{name}: not UTF-8 text (byte {err.start}); expected a JSON document") from None
    try:
        return _parse(text, name)
    except BadInputError:
        raise
    except RecursionError:
        raise BadInputError(f"{name}: the JSON is nested too deeply to be a puzzle file") from None


def _parse(text: str, name: str) -> PuzzleRecord:
    try:
        doc = json.loads(text, parse_constant=_reject_constant, parse_float=_finite_float)
    except json.JSONDecodeError as err:
        raise BadInputError(f"{name}: line {err.lineno}, column {err.colno}: {err.msg} (not valid JSON)") from None
    except ValueError as err:  # _BadNumber, or an integer literal longer than Python converts
        raise BadInputError(f"{name}: {_one_line(str(err))} (not valid JSON)") from None
    if not isinstance(doc, dict):
        raise BadInputError(f"{name}: expected a JSON object, got {_show(doc)}")
    if "format" in doc and doc["format"] != FORMAT:
        raise BadInputError(f"{name}: format: expected {json.dumps(FORMAT)}, got {_show(doc['format'])}; "
                            f"this is not an interlock puzzle file")
    version = doc.get("version")
    if isinstance(version, int) and not isinstance(version, bool) and version > VERSION:
        raise BadInputError(f"{name}: version {version} is newer than this interlock understands ({VERSION}); "
                            f"upgrade interlock")
    error = jsonschema.exceptions.best_match(_validator().iter_errors(doc))
    if error is not None:
        where, what = _describe(error, doc)
        raise BadInputError(f"{name}: {where}: {what}")
    _check_voxels(doc, name)
    return _build(doc, name)


def _check_voxels(doc: dict, name: str) -> None:
    """Each voxel is a list of 3 non-negative integers (the schema's voxel rule, applied fast)."""
    for n, piece in enumerate(doc["pieces"]):
        for m, voxel in enumerate(piece["voxels"]):
            if type(voxel) is list and len(voxel) == 3 and type(voxel[0]) is int and type(voxel[1]) is int \
                    and type(voxel[2]) is int:
                if voxel[0] >= 0 and voxel[1] >= 0 and voxel[2] >= 0:
                    continue
                raise BadInputError(f"{name}: pieces[{n}].voxels[{m}]: {_show(voxel)} is outside the grid "
                                    f"(indices start at 0)")
            raise BadInputError(f"{name}: pieces[{n}].voxels[{m}]: expected 3 integers, got {_show(voxel)}")


def _build(doc: dict, name: str) -> PuzzleRecord:
    """The cross-field checks and the Puzzle; ``doc`` already matches the schema."""

    def bad(where: str, what: str) -> BadInputError:
        return BadInputError(f"{name}: {where}: {what}")

    shape = tuple(doc["grid"]["shape"])
    cells = math.prod(shape)
    if cells > MAX_CELLS:
        raise bad("grid.shape", f"{list(shape)} is {cells} cells, more than interlock handles ({MAX_CELLS})")
    numbers = [("grid.pitch", doc["grid"]["pitch"]), ("clearance", doc["clearance"])]
    numbers += [(f"grid.origin[{axis}]", v) for axis, v in enumerate(doc["grid"]["origin"])]
    numbers += [(f"pieces[{n}].volume", p["volume"]) for n, p in enumerate(doc["pieces"]) if "volume" in p]
    for where, value in numbers:
        if not _finite(value):
            raise bad(where, f"expected a finite number, got {_show(value)}")

    pieces = doc["pieces"]
    count = len(pieces)
    owner: dict[int, int] = {}
    for n, piece in enumerate(pieces):
        pid = piece["id"]
        if pid > count:
            raise bad(f"pieces[{n}].id", f"{pid} is not in 1..{count}; ids number the {count} pieces 1..{count}")
        if pid in owner:
            raise bad(f"pieces[{n}].id", f"{pid} is also the id of pieces[{owner[pid]}]")
        owner[pid] = n

    labels = np.zeros(shape, dtype=np.int32)
    dims = np.array(shape, dtype=np.int64)
    for n, piece in enumerate(pieces):
        voxels = piece["voxels"]
        # The schema guarantees non-negative integers; bound them before numpy sees them.
        for m, voxel in enumerate(voxels):
            if voxel[0] >= shape[0] or voxel[1] >= shape[1] or voxel[2] >= shape[2]:
                raise bad(f"pieces[{n}].voxels[{m}]", f"{_show(voxel)} is outside the grid of shape {list(shape)}")
        idx = np.asarray(voxels, dtype=np.int64).reshape(-1, 3)
        flat = np.ravel_multi_index(idx.T, dims)
        _, first, counts = np.unique(flat, return_index=True, return_counts=True)
        if (counts > 1).any():
            seen = np.zeros(len(flat), dtype=bool)
            seen[first] = True
            m = int(np.flatnonzero(~seen)[0])
            raise bad(f"pieces[{n}].voxels[{m}]", f"{_show(voxels[m])} is listed twice in piece {piece['id']}")
        taken = labels.reshape(-1)[flat]
        if taken.any():
            m = int(np.flatnonzero(taken)[0])
            raise bad(f"pieces[{n}].voxels[{m}]", f"{_show(voxels[m])} is also in piece {int(taken[m])}")
        labels.reshape(-1)[flat] = piece["id"]

    steps = doc["disassembly"]
    step_of: dict[int, int] = {}
    for s, step in enumerate(steps):
        if step["piece"] not in owner:
            raise bad(f"disassembly[{s}].piece", f"{step['piece']} is not the id of a piece")
        step_of.setdefault(step["piece"], s)
    key = doc["key"]
    if key not in owner:
        raise bad("key", f"{key} is not the id of a piece")
    if steps and key != steps[0]["piece"]:
        raise bad("key", f"{key} is not the piece of the first disassembly step ({steps[0]['piece']})")
    for n, piece in enumerate(pieces):
        if "direction" not in piece:
            continue
        s = step_of.get(piece["id"])
        expected = None if s is None else steps[s]["direction"]
        if piece["direction"] != expected:
            told = "no step (null)" if s is None else f"disassembly[{s}].direction {json.dumps(expected)}"
            raise bad(f"pieces[{n}].direction", f"{_show(piece['direction'])} disagrees with {told}")

    grid = doc["grid"]
    puzzle = Puzzle(
        labels=labels,
        pitch=float(grid["pitch"]),
        origin=np.array(grid["origin"], dtype=float),
        disassembly=tuple(DisassemblyStep(int(s["piece"]), str(s["direction"])) for s in steps),
        seed=int(doc["seed"]),
    )
    return PuzzleRecord(puzzle=puzzle, clearance=float(doc["clearance"]), source=dict(doc["source"]),
                        pieces=list(pieces), raw=doc)


# --------------------------------------------------------------------------------------------------
# error messages

_TYPE_WORDS = {"integer": "an integer", "number": "a number", "string": "a string", "object": "an object",
               "array": "a list", "null": "null", "boolean": "true or false"}
#: Fields that are fixed triples: an error anywhere inside one is reported for the whole triple.
_TRIPLES = {("grid", "shape"): "3 positive integers", ("grid", "origin"): "3 numbers"}


def _path_text(path: Any) -> str:
    text = ""
    for part in path:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else str(part))
    return text or "(document)"


def _at(doc: Any, path: Any) -> Any:
    for part in path:
        doc = doc[part]
    return doc


def _describe(error: jsonschema.ValidationError, doc: dict) -> tuple[str, str]:
    """(JSON path, what is wrong) for a schema error, in the words a user can act on."""
    path = list(error.absolute_path)
    for pattern, words in _TRIPLES.items():
        n = len(pattern)
        if tuple(path[:n]) == pattern:
            return _path_text(pattern), f"expected {words}, got {_show(_at(doc, pattern))}"
    where = _path_text(path)
    value = error.instance
    kind = error.validator
    if kind == "required":
        missing = [f for f in error.validator_value if isinstance(value, dict) and f not in value]
        field = missing[0] if missing else "?"
        return (f"{where}.{field}" if path else field), "missing"
    if kind == "type":
        types = error.validator_value if isinstance(error.validator_value, list) else [error.validator_value]
        return where, f"expected {' or '.join(_TYPE_WORDS.get(t, t) for t in types)}, got {_show(value)}"
    if kind == "const":
        return where, f"expected {json.dumps(error.validator_value)}, got {_show(value)}"
    if kind == "enum":
        if path and path[-1] == "direction":
            names = ", ".join(DIRECTION_NAMES)
            tail = " (or null for the last piece)" if None in error.validator_value else ""
            return where, f"unknown direction {_show(value)}; expected one of {names}{tail}"
        return where, f"expected one of {', '.join(json.dumps(v) for v in error.validator_value)}, got {_show(value)}"
    if kind == "minimum":
        return where, f"expected a number >= {error.validator_value}, got {_show(value)}"
    if kind == "exclusiveMinimum":
        return where, f"expected a number > {error.validator_value}, got {_show(value)}"
    if kind == "minItems":
        return where, f"expected at least {error.validator_value} item(s), got none" if not value else \
            f"expected at least {error.validator_value} items, got {len(value)}"
    if kind == "maxItems":
        return where, f"expected at most {error.validator_value} items, got {len(value)}"
    if kind == "pattern":
        if path and path[-1] == "sha256":
            return where, f"expected 64 lowercase hex digits, got {_show(value)}"
        return where, f"does not match {error.validator_value}: {_show(value)}"
    if kind == "minLength":
        return where, f"expected a non-empty string, got {_show(value)}"
    return where, _one_line(error.message)


def _one_line(text: str, limit: int = 80) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _show(value: Any, limit: int = 60) -> str:
    """A short JSON rendering of a value for an error line."""
    try:
        text = json.dumps(value, ensure_ascii=False, separators=(", ", ": "))
    except (TypeError, ValueError, RecursionError):
        text = f"<{type(value).__name__}>"
    return _one_line(text, limit)
