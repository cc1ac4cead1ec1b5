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
    assert {"song", "records", "scaling", "cad", "cad_baseline", "whole_run"} <= kinds
    corpus = [c for c in results["cases"] if c["kind"] == "corpus"]
    if bench._SHARED_MODELS.is_dir():
        assert corpus
    else:
        assert "skipped" in results["summaries"]["corpus"]
    assert set(results["summaries"]) == {"song", "records", "corpus", "scaling", "cad", "verification", "whole_run"}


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


@pytest.mark.slow
def test_quick_whole_run_makes_the_puzzle_twice_as_a_child_process(quick_run):
    """The whole-run case runs ``interlock make`` both ways: the yardstick writes meshes only and no pictures,
    the default run every default format and the six pictures; both verified, CPU seconds measured."""
    _, out, results, _ = quick_run
    case = next(c for c in results["cases"] if c["kind"] == "whole_run")
    assert case["status"] == "ok" and case["success"] is True
    low, high = case["whole_run"]["yardstick"], case["whole_run"]["default"]
    assert low["exit_code"] == high["exit_code"] == 0
    assert low["args"][-3:] == list(bench.WHOLE_RUN_YARDSTICK)
    assert low["images"] == 0 and high["images"] == 6
    assert high["files"] > low["files"]
    assert "render" in high["timings"] and "render" not in low["timings"]
    assert "export step" in high["timings"] and "export step" not in low["timings"]
    for run in (low, high):
        assert run["wall_seconds"] > 0 and run["cpu_seconds"] > 0 and run["timings"]["partition"] >= 0
    assert case["ratio_wall"] == pytest.approx(high["wall_seconds"] / low["wall_seconds"])
    assert case["ratio_cpu"] == pytest.approx(high["cpu_seconds"] / low["cpu_seconds"])
    assert "## 7. Whole run" in (out / "BENCHMARKS.md").read_text()


def _whole_record(label: str, status: str = "ok") -> dict:
    rec = bench._base_record(bench.Case("whole_run", label, "cube", pieces=4))
    runs = {"yardstick": {"wall_seconds": 2.0, "cpu_seconds": 3.0, "timings": {"partition": 0.5, "solids": 1.0}},
            "default": {"wall_seconds": 5.0, "cpu_seconds": 9.0, "timings": {"partition": 0.5, "render": 2.0}}}
    rec.update(status=status, whole_run=runs, ratio_wall=2.5, ratio_cpu=3.0,
               error=None if status == "ok" else "interlock make exited 3")
    return rec


def test_the_whole_run_table_has_two_rows_per_case_and_the_ratios():
    lines = bench._whole_run_markdown([_whole_record("cube"), _whole_record("cow", status="error")])
    assert lines[0].startswith("## 7. Whole run")
    rows = [line for line in lines if line.startswith("| cube") or line.startswith("| cow")]
    assert len(rows) == 3  # yardstick and default for the cube, one failure row for the cow
    default = next(r for r in rows if "| default |" in r).split(" | ")
    assert "2.5 / 3" in default  # wall / CPU ratio
    assert default[-2] == "2.5"  # other: 5 s of wall, 2.5 s of it inside the timed stages
    assert "interlock make exited 3" in rows[-1]
    assert bench._whole_run_markdown([]) == []


def test_only_runs_one_known_section():
    with pytest.raises(bench.BadInputError, match="--only 'nope'"):
        bench.run_bench(quick=True, out_dir=Path("/nonexistent/never-made"), only="nope")
    assert "whole-run" in bench.SECTIONS


def test_the_full_plan_measures_the_cube_and_the_shared_models_or_says_why_not():
    plan = bench._plan(quick=False)
    labels = [c.label for c in plan.whole_run]
    assert labels[0].startswith("cube 25^3") and plan.whole_run[0].pieces == 100
    for name, pieces in ((bench.BUNNY, 75), (bench.COW, 8)):
        made = [c for c in plan.whole_run if c.model.endswith(name)]
        if bench._shared(name) is not None:
            assert len(made) == 1 and made[0].pieces == pieces
        else:
            assert not made and any(name in note for note in plan.notes)


def test_a_whole_run_reports_a_failed_make_and_stops_a_late_one_with_its_workers(tmp_path):
    import subprocess
    import time

    import trimesh

    failed = bench._make_once(str(tmp_path / "missing.stl"), ["--pieces", "4"], tmp_path / "out", timeout=120)
    assert failed["exit_code"] == 2 and "missing.stl" in failed["error"]
    model = tmp_path / "block.stl"
    trimesh.creation.box(extents=(20.0, 20.0, 20.0)).export(model)
    late = tmp_path / "late"
    with pytest.raises(subprocess.TimeoutExpired):
        bench._make_once(str(model), ["--voxels", "8", "--pieces", "6"], late, timeout=0.5)
    time.sleep(0.5)
    left = subprocess.run(["pgrep", "-f", str(late)], capture_output=True, text=True)
    assert left.stdout.strip() == "", "the make (or a worker of it) outlived its timeout"
