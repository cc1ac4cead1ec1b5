"""The benchmark suite: the quick run writes every kind of case with its documented fields (no timing checks)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from benchmarks import bench
from interlock.solids.erosion import eroded_volume

REPO_ROOT = Path(__file__).resolve().parents[1]

#: The fields results.json promises for every puzzle case (song, corpus, scaling); written out here on purpose,
#: so a change in the bench that drops one fails this test.
PUZZLE_FIELDS = {
    "kind", "label", "model", "grid_shape", "voxels", "pieces_asked", "pieces_reached", "seed", "success",
    "status", "error", "verification", "times", "runs", "peak_rss_mb", "start_rss_mb", "piece_cv",
    "fill_ratio", "time_limit", "wall_seconds",
}
STAGES = {"load", "voxelize", "partition", "verify", "meshes", "solids", "export_stl", "export_step",
          "export_3mf", "export_scad", "export_freecad", "export_burr", "render"}


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    root_report = REPO_ROOT / "BENCHMARKS.md"
    before = root_report.read_bytes() if root_report.exists() else None
    out = tmp_path_factory.mktemp("bench")
    code = bench.run_bench(quick=True, out_dir=out)
    after = root_report.read_bytes() if root_report.exists() else None
    return code, out, json.loads((out / "results.json").read_text()), before == after


@pytest.mark.slow
def test_quick_suite_writes_every_kind_of_case(quick_run):
    code, out, results, root_untouched = quick_run
    assert code == 0
    assert root_untouched, "--quick must never rewrite BENCHMARKS.md at the repository root"
    assert (out / "BENCHMARKS.md").is_file()
    kinds = {c["kind"] for c in results["cases"]}
    assert {"song", "records", "scaling", "cad", "cad_baseline"} <= kinds
    corpus = [c for c in results["cases"] if c["kind"] == "corpus"]
    if bench._SHARED_MODELS.is_dir():
        assert corpus
    else:
        assert "skipped" in results["summaries"]["corpus"]
    assert set(results["summaries"]) == {"song", "records", "corpus", "scaling", "cad", "verification"}


@pytest.mark.slow
def test_quick_puzzle_cases_carry_the_documented_fields(quick_run):
    _, _, results, _ = quick_run
    puzzles = [c for c in results["cases"] if c["kind"] in ("song", "corpus", "scaling")]
    assert puzzles
    for case in puzzles:
        assert set(case) >= PUZZLE_FIELDS, PUZZLE_FIELDS - set(case)
        assert set(case["times"]) == STAGES
        if case["success"]:
            assert case["pieces_reached"] == case["pieces_asked"]
            assert case["verification"]["ok"] is True
            assert case["voxels"] == int(np.prod(case["grid_shape"])) or case["model"] != "cube"
            assert case["times"]["partition"] is not None and case["times"]["verify"] is not None
            assert case["piece_cv"] >= 0 and case["peak_rss_mb"] > 0
    song = results["cases"][0]
    assert song["kind"] == "song" and song["success"]
    # the full-pipeline case times every exporter
    assert all(song["times"][s] is not None for s in STAGES - {"load", "voxelize", "render"})


@pytest.mark.slow
def test_quick_records_scaling_cad_and_verification_summaries(quick_run):
    _, _, results, _ = quick_run
    record = next(c for c in results["cases"] if c["kind"] == "records")
    assert record["song_record"] == 8 and record["attempts"]
    reached = [a["pieces"] for a in record["attempts"] if a["success"]]
    assert record["record"] == (max(reached) if reached else None)
    assert reached == list(range(3, 3 + len(reached)))  # K went up one at a time from 3
    for series in ("grid", "pieces"):
        assert len(results["summaries"]["scaling"][series]["points"]) == 3
        assert "exponent" in results["summaries"]["scaling"][series]["fit"]
    cad = results["summaries"]["cad"]
    assert cad["ours_status"] == "ok" and cad["ours_valid"] is True
    assert cad["voxels"] == 512
    assert set(cad["methods"]) == {"sequential", "multi"}
    for method in cad["methods"].values():
        assert method["subset_voxels"] > 0 and method["valid"] is True
        assert method["vs_ours_subset"] > 0 and method["linear_estimate_seconds"] > 0
        # the inset-box union keeps the concave-edge slivers the exact erosion removes: never smaller
        assert method["volume"] >= method["exact_volume"] - 1e-6
    verification = results["summaries"]["verification"]
    assert verification["cases"] >= 1 and verification["all_verified"] is True


def test_fit_exponent_recovers_a_power_law():
    x = np.array([10.0, 20.0, 40.0, 80.0])
    fit = bench.fit_exponent(x, 3.0 * x**1.5)
    assert fit["exponent"] == pytest.approx(1.5)
    assert fit["r2"] == pytest.approx(1.0)
    assert fit["points"] == 4
    assert bench.fit_exponent([5.0], [1.0])["exponent"] is None
    assert bench.fit_exponent([5.0, 10.0], [None, 2.0])["points"] == 1


def test_inset_boxes_fuse_to_the_exact_erosion_of_a_convex_piece():
    cells = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]])
    boxes = bench.inset_boxes(cells, pitch=2.0, clearance=0.1)
    assert len(boxes) == 3
    # the inner box keeps both shared faces; the end boxes are inset on their free ends only
    assert sorted(round(b.bounding_box().size.X, 6) for b in boxes) == [1.9, 1.9, 2.0]
    fused = boxes[0].fuse(*boxes[1:]).clean()
    assert fused.volume == pytest.approx(eroded_volume(cells, 2.0, 0.1))
    assert len(fused.faces()) == 6


def test_a_case_that_outlives_its_timeout_is_recorded_not_fatal():
    runner = bench._Runner()
    case = bench.Case("song", "cube 30^3", "cube", pieces=400, cube=30, time_limit=120, timeout=1.5)
    rec = runner.run("puzzle", case)
    assert rec["status"] == "timeout" and rec["success"] is False
    assert "1 s" in rec["error"] or "2 s" in rec["error"]


def test_a_full_run_keeps_the_hand_measured_sections_of_benchmarks_md():
    existing = "# old tables\n\n" + bench.HAND_MARKER + "\n\n## By hand\n\n| a | b |\n"
    out = bench.with_hand_sections("# new tables\n", existing)
    assert out.startswith("# new tables\n") and "# old tables" not in out
    assert out.endswith(bench.HAND_MARKER + "\n\n## By hand\n\n| a | b |\n")
    assert bench.with_hand_sections("# new\n", "# no marker\n") == "# new\n"
    assert bench.with_hand_sections("# new\n", None) == "# new\n"
    assert bench.HAND_MARKER in (bench._REPO_ROOT / "BENCHMARKS.md").read_text()
