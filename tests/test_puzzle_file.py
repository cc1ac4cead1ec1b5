"""puzzle.json: round trip, byte-determinism, and one clear BadInputError line for every malformed file."""

from __future__ import annotations

import copy
import json
import random
from pathlib import Path

import numpy as np
import pytest
from conftest import three_piece
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from interlock.errors import BadInputError
from interlock.puzzle import Puzzle
from interlock.puzzle_file import puzzle_document, puzzle_schema, read_puzzle_json, write_puzzle_json


def small_puzzle() -> Puzzle:
    """Three pieces on a 3x3x4 grid: a bar key (1), a single voxel (2) and a base (3) (conftest.three_piece)."""
    labels, steps = three_piece()
    return Puzzle(labels, 2.5, np.array([0.1, -3.0, 1.0 / 3.0]), tuple(steps), seed=42)


SOURCE = {"file": "bunny.off", "sha256": "ab" * 32}
FILES = {i: {"stl": f"pieces/piece-{i:02d}.stl"} for i in (1, 2, 3)}
VOLUMES = {1: 26.5, 2: 13.25, 3: 370.1234567890123}


def small_document(extra=None) -> dict:
    return puzzle_document(small_puzzle(), 0.15, SOURCE, FILES, VOLUMES, extra=extra)


# --------------------------------------------------------------------------------------------------
# writing and reading back


def test_round_trip(tmp_path):
    puzzle = small_puzzle()
    path = tmp_path / "puzzle.json"
    write_puzzle_json(path, small_document(extra={"generator": {"name": "interlock", "version": "0.1.0"}}))
    record = read_puzzle_json(path)
    assert np.array_equal(record.puzzle.labels, puzzle.labels)
    assert record.puzzle.labels.shape == (3, 3, 4)
    assert record.puzzle.pitch == 2.5
    assert record.puzzle.origin.tolist() == [0.1, -3.0, 1.0 / 3.0]
    assert record.puzzle.disassembly == puzzle.disassembly
    assert record.puzzle.seed == 42 and record.puzzle.key == 1
    assert record.clearance == 0.15 and record.source == SOURCE
    assert [p["volume"] for p in record.pieces] == [26.5, 13.25, 370.1234567890123]
    assert [p["direction"] for p in record.pieces] == ["+x", "+z", None]
    assert record.pieces[2]["files"] == {"stl": "pieces/piece-03.stl"}
    assert record.raw["generator"] == {"name": "interlock", "version": "0.1.0"}  # unknown keys kept


def test_output_is_byte_deterministic(tmp_path):
    first, second, third = tmp_path / "a.json", tmp_path / "b.json", tmp_path / "c.json"
    write_puzzle_json(first, small_document())
    # The same content with keys inserted in another order and voxels listed in another order.
    shuffled = {k: v for k, v in reversed(list(small_document().items()))}
    for piece in shuffled["pieces"]:
        random.Random(piece["id"]).shuffle(piece["voxels"])
    shuffled["grid"] = dict(reversed(list(shuffled["grid"].items())))
    write_puzzle_json(second, shuffled)
    # And what the reader returns, written again.
    write_puzzle_json(third, read_puzzle_json(first).raw)
    assert first.read_bytes() == second.read_bytes() == third.read_bytes()
    text = first.read_text()
    assert text.endswith("}\n") and not text.endswith("\n\n")
    assert list(json.loads(text)) == ["format", "version", "units", "grid", "clearance", "seed", "source", "key",
                                      "pieces", "disassembly"]
    # Each piece's voxels on one line, sorted; floats in their shortest round-trip form.
    voxel_lines = [line for line in text.splitlines() if '"voxels"' in line]
    assert len(voxel_lines) == 3
    assert voxel_lines[0].strip() == '"voxels": [[1, 1, 2], [2, 1, 2]],'
    assert '"origin": [0.1, -3.0, 0.3333333333333333]' in text
    assert '"volume": 370.1234567890123,' in text


def test_extra_fields_cannot_replace_standard_ones():
    with pytest.raises(ValueError):
        small_document(extra={"key": 2})


def test_schema_is_package_data():
    schema = puzzle_schema()
    assert schema["properties"]["format"] == {"const": "interlock-puzzle"}
    assert "voxels" in schema["properties"]["pieces"]["items"]["required"]


# --------------------------------------------------------------------------------------------------
# malformed files


def mutate(change):
    """A valid document with ``change`` applied to it (a function of the document)."""
    document = copy.deepcopy(small_document())
    change(document)
    return document


def setter(*path_and_value):
    *path, value = path_and_value

    def change(document):
        target = document
        for part in path[:-1]:
            target = target[part]
        target[path[-1]] = value
    return change


def deleter(*path):
    def change(document):
        target = document
        for part in path[:-1]:
            target = target[part]
        del target[path[-1]]
    return change


MALFORMED = [
    (setter("pieces", 0, "voxels", 0, [1, 2]), "pieces[0].voxels[0]: expected 3 integers, got [1, 2]"),
    (setter("pieces", 2, "voxels", 3, [1.0, 2, 0]), "pieces[2].voxels[3]: expected 3 integers, got [1.0, 2, 0]"),
    (setter("pieces", 1, "voxels", 0, [True, 1, 1]), "pieces[1].voxels[0]: expected 3 integers, got [true, 1, 1]"),
    (setter("pieces", 1, "voxels", 0, [3, 0, 0]),
     "pieces[1].voxels[0]: [3, 0, 0] is outside the grid of shape [3, 3, 4]"),
    (setter("pieces", 1, "voxels", 0, [0, -1, 0]),
     "pieces[1].voxels[0]: [0, -1, 0] is outside the grid (indices start at 0)"),
    (setter("pieces", 1, "voxels", 0, [1, 1, 2]), "pieces[1].voxels[0]: [1, 1, 2] is also in piece 1"),
    (setter("pieces", 0, "voxels", [[1, 1, 2], [2, 1, 2], [1, 1, 2]]),
     "pieces[0].voxels[2]: [1, 1, 2] is listed twice in piece 1"),
    (setter("pieces", 0, "voxels", []), "pieces[0].voxels: expected at least 1 item(s), got none"),
    (setter("version", 2), "version 2 is newer than this interlock understands (1); upgrade interlock"),
    (setter("version", "1"), 'version: expected an integer, got "1"'),
    (setter("format", "stl"), 'format: expected "interlock-puzzle", got "stl"; this is not an interlock puzzle file'),
    (setter("units", "inch"), 'units: expected "mm", got "inch"'),
    (setter("disassembly", 1, "direction", "up"),
     'disassembly[1].direction: unknown direction "up"; expected one of +x, -x, +y, -y, +z, -z'),
    (setter("pieces", 0, "direction", "x"),
     'pieces[0].direction: unknown direction "x"; expected one of +x, -x, +y, -y, +z, -z (or null for the last '
     'piece)'),
    (setter("pieces", 0, "direction", "-x"), 'pieces[0].direction: "-x" disagrees with disassembly[0].direction "+x"'),
    (setter("pieces", 2, "direction", "-x"), 'pieces[2].direction: "-x" disagrees with no step (null)'),
    (deleter("grid"), "grid: missing"),
    (deleter("grid", "pitch"), "grid.pitch: missing"),
    (deleter("pieces", 1, "voxels"), "pieces[1].voxels: missing"),
    (setter("grid", "pitch", "2.5"), 'grid.pitch: expected a number, got "2.5"'),
    (setter("grid", "pitch", 0), "grid.pitch: expected a number > 0, got 0"),
    (setter("grid", "shape", [3, 3]), "grid.shape: expected 3 positive integers, got [3, 3]"),
    (setter("grid", "shape", [3, 0, 4]), "grid.shape: expected 3 positive integers, got [3, 0, 4]"),
    (setter("grid", "shape", [100000, 100000, 100000]), "grid.shape: [100000, 100000, 100000] is"),
    (setter("grid", "origin", [0, 0, "z"]), 'grid.origin: expected 3 numbers, got [0, 0, "z"]'),
    (setter("clearance", -0.1), "clearance: expected a number >= 0, got -0.1"),
    (setter("source", {"sha256": "xyz"}), 'source.sha256: expected 64 lowercase hex digits, got "xyz"'),
    (setter("pieces", 1, "id", 1), "pieces[1].id: 1 is also the id of pieces[0]"),
    (setter("pieces", 1, "id", 4), "pieces[1].id: 4 is not in 1..3; ids number the 3 pieces 1..3"),
    (setter("pieces", 1, "volume", -2.0), "pieces[1].volume: expected a number > 0, got -2.0"),
    (setter("pieces", 1, "files", {"stl": 7}), "pieces[1].files.stl: expected a string, got 7"),
    (setter("pieces", []), "pieces: expected at least 1 item(s), got none"),
    (setter("key", 2), "key: 2 is not the piece of the first disassembly step (1)"),
    (setter("key", 9), "key: 9 is not the id of a piece"),
    (setter("disassembly", 1, "piece", 5), "disassembly[1].piece: 5 is not the id of a piece"),
    (setter("disassembly", {"piece": 1}), 'disassembly: expected a list, got {"piece": 1}'),
    (setter("seed", 1.5), "seed: expected an integer, got 1.5"),
]


@pytest.mark.parametrize("change, message", MALFORMED, ids=[m for _, m in MALFORMED])
def test_malformed_document(tmp_path, change, message):
    path = tmp_path / "puzzle.json"
    path.write_text(json.dumps(mutate(change)))
    with pytest.raises(BadInputError) as caught:
        read_puzzle_json(path)
    text = str(caught.value)
    assert text.startswith(f"{path}: ")
    assert text[len(f"{path}: "):].startswith(message), text
    assert "\n" not in text


@pytest.mark.parametrize("content, message", [
    ('{"format": "interlock-puzzle",\n "version": 1,\n "units" "mm"}',
     "line 3, column 10: Expecting ':' delimiter (not valid JSON)"),
    ("", "line 1, column 1: Expecting value (not valid JSON)"),
    ('{"format": "interlock-puzzle", "version": NaN}', "NaN is not a JSON number (not valid JSON)"),
    ('{"format": "interlock-puzzle", "clearance": 1e999}', "the number 1e999 is too large (not valid JSON)"),
    ("[1, 2, 3]", "expected a JSON object, got [1, 2, 3]"),
    ("[" * 100000 + "]" * 100000, "the JSON is nested too deeply to be a puzzle file"),
])
def test_malformed_text(tmp_path, content, message):
    path = tmp_path / "puzzle.json"
    path.write_text(content)
    with pytest.raises(BadInputError) as caught:
        read_puzzle_json(path)
    assert str(caught.value) == f"{path}: {message}"


def test_unreadable_files(tmp_path):
    with pytest.raises(BadInputError, match=r"missing\.json: cannot read: No such file or directory$"):
        read_puzzle_json(tmp_path / "missing.json")
    binary = tmp_path / "binary.json"
    binary.write_bytes(b'{"format": "\xff"}')
    with pytest.raises(BadInputError, match=r"binary\.json: not UTF-8 text \(byte 12\)"):
        read_puzzle_json(binary)


# --------------------------------------------------------------------------------------------------
# fuzzing: the reader raises BadInputError or returns a record, nothing else

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(10**20), 10**20) | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=8) | st.sampled_from(["+x", "-z", "mm", "interlock-puzzle"]),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(
        st.sampled_from(["format", "version", "grid", "shape", "pitch", "origin", "pieces", "id", "voxels",
                         "direction", "piece", "key", "files", "stl"]) | st.text(max_size=5),
        children, max_size=4),
    max_leaves=20,
)


def paths_of(value, prefix=()):
    """Every path to a value inside a JSON document."""
    yield prefix
    if isinstance(value, dict):
        for k, v in value.items():
            yield from paths_of(v, prefix + (k,))
    elif isinstance(value, list):
        for i, v in enumerate(value[:4]):
            yield from paths_of(v, prefix + (i,))


VALID = small_document()
VALID_PATHS = [p for p in paths_of(VALID) if p]
FUZZ = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def read_or_bad(path: Path, text: str) -> None:
    path.write_text(text, encoding="utf-8")
    try:
        record = read_puzzle_json(path)
    except BadInputError as err:
        assert "\n" not in str(err) and str(err).startswith(str(path))
    else:
        assert record.puzzle.labels.ndim == 3


@FUZZ
@given(json_values)
def test_fuzz_random_documents(tmp_path, value):
    read_or_bad(tmp_path / "puzzle.json", json.dumps(value))


@FUZZ
@given(st.lists(st.tuples(st.sampled_from(VALID_PATHS), st.booleans(), json_values), min_size=1, max_size=3))
def test_fuzz_mutated_documents(tmp_path, edits):
    document = copy.deepcopy(VALID)
    for path, remove, value in edits:
        target = document
        try:
            for part in path[:-1]:
                target = target[part]
            if remove:
                del target[path[-1]]
            else:
                target[path[-1]] = value
        except (KeyError, IndexError, TypeError):
            continue  # an earlier edit removed or replaced this path
    read_or_bad(tmp_path / "puzzle.json", json.dumps(document))


@FUZZ
@given(st.lists(st.tuples(st.integers(0, 10**6), st.sampled_from(list('{}[]",:0-19.eE aZ\\'))), min_size=1,
                max_size=4))
def test_fuzz_mutated_text(tmp_path, edits):
    text = list(json.dumps(VALID))
    for where, char in edits:
        text[where % len(text)] = char
    read_or_bad(tmp_path / "puzzle.json", "".join(text))
