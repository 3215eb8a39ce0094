"""The trade-off study's ``refit`` part (tets against refit and rebuilt BVHs) at its tiny level.

Timings are never asserted: only what the numbers must satisfy whatever the machine (every method
rendered the same frames, hit faces agree, rebuilds happen where validation fails, totals are
the sums of the frames).
"""
import csv
import json

import numpy as np
import pytest

import deformtet as dt
from deformtet.pipeline.study import refit
from deformtet.pipeline.study.report import run_study

pytestmark = [
    pytest.mark.skipif(not dt.has_warp(), reason="the warp extra is not installed"),
    pytest.mark.skipif(not dt.has_embree(), reason="the embree extra is not installed"),
    pytest.mark.skipif(not dt.has_tetgen(), reason="the tetgen extra builds the scene quickly"),
]

TINY = refit.levels()["tiny"]


@pytest.fixture(scope="module")
def tiny_refit(tmp_path_factory):
    out = tmp_path_factory.mktemp("tradeoff_refit")
    res = run_study("tiny", out, parts=("refit",), progress=False,
                    command="deformtet bench tradeoff --tiny --parts refit")
    methods = json.loads((out / "refit_methods.json").read_text())
    frames = json.loads((out / "refit_frames.json").read_text())
    return res, out, methods, frames


def _case(rows, scene, strength):
    return [r for r in rows if r["scene"] == scene and r["strength"] == strength]


def test_tables_plots_and_report_are_written(tiny_refit):
    res, out, methods, frames = tiny_refit
    for stem in ("refit_methods", "refit_frames"):
        with open(out / f"{stem}.csv") as fh:
            assert len(list(csv.DictReader(fh))) == len(json.loads(
                (out / f"{stem}.json").read_text()))
    part = res["parts"]["refit"]
    assert [p.name for p in part.plots] == ["refit_cost.png", "refit_decay.png"]
    for p in part.plots:
        assert p.exists() and p.stat().st_size > 5000
    report = (out / "REPORT.md").read_text()
    assert "## Deforming meshes" in report and "refit_cost.png" in report
    assert "deformtet bench tradeoff --tiny --parts refit" in report
    # one methods row per case, strength and method
    keys = [(r["scene"], r["strength"], r["method"]) for r in methods]
    assert len(keys) == len(set(keys))
    assert set(keys) == {(n, s, m) for n in TINY["scenes"] for s in TINY["strengths"]
                         for m in refit.METHODS}
    # the notes name the thread count and every strength
    assert any(f"{refit.THREADS} thread" in n for n in part.notes)
    assert any(n.startswith("CPU time / wall time") for n in part.notes)
    for name in TINY["scenes"]:
        for s in TINY["strengths"]:
            assert any(n.startswith(f"{name} {s:g}x (") for n in part.notes)
    assert "### Headline" in report


def test_every_method_rendered_the_same_frames_and_agrees_with_the_walk(tiny_refit):
    _, _, methods, frames = tiny_refit
    for name in TINY["scenes"]:
        for s in TINY["strengths"]:
            fr = _case(frames, name, s)
            rows = _case(methods, name, s)
            assert [r["frame"] for r in fr] == list(range(1, len(fr) + 1))
            assert {r["frames"] for r in rows} == {len(fr)}
            for r in fr:
                for m in refit.METHODS:
                    assert r[f"{m}_render_ms"] > 0 and r[f"{m}_ms"] > 0, (m, r["frame"])
                    assert r[f"{m}_cpu_over_wall"] > 0
                    if m != "tets":
                        assert r[f"{m}_agreement"] >= 0.999, (m, r["frame"])
                assert r["lost_rays"] == 0
                # rebuilds are TetGen's: the constrained triangles stay the animation's
                assert r["n_triangles"] == rows[0]["n_triangles"]
            assert all(r["status"] == "ok" and r["failed_frame"] is None for r in rows)


def test_totals_are_the_sums_of_the_frames(tiny_refit):
    _, _, methods, frames = tiny_refit
    for row in methods:
        fr = _case(frames, row["scene"], row["strength"])
        m = row["method"]
        assert row["total_s"] == pytest.approx(sum(r[f"{m}_ms"] for r in fr) / 1e3, rel=1e-9)
        assert row["median_ms"] == pytest.approx(np.median([r[f"{m}_ms"] for r in fr]))
        for r in fr:  # each frame's cost is its parts
            if m == "tets":
                parts = (r["tets_deform_ms"] + r["tets_validate_ms"] + r["tets_rebuild_ms"]
                         + r["tets_update_ms"] + r["tets_render_ms"])
            else:
                parts = r["surface_deform_ms"] + r[f"{m}_update_ms"] + r[f"{m}_render_ms"]
            assert r[f"{m}_ms"] == pytest.approx(parts, rel=1e-9)
        if m == "tets":
            assert row["rebuilds"] == sum(r["tets_rebuilds"] for r in fr)
            assert all(r["tets_rebuilt"] == (r["tets_rebuilds"] > 0) for r in fr)
            assert row["rebuild_s"] == pytest.approx(
                sum(r["tets_rebuild_ms"] for r in fr) / 1e3, rel=1e-9, abs=1e-12)
        if m == "warp_rebuild":
            assert row["rebuilds"] == len(fr)  # a new tree every frame
        if m == "warp_refit":
            assert row["total_over_warp_refit"] == pytest.approx(1.0)


def _first_invalid_frame(scene, strength):
    """The first frame whose advected points dt.validate refuses, advecting the rest mesh
    frame by frame without any rebuild (None when every frame is valid)."""
    from deformtet.pipeline.animate import advect_frame_fn, build_scene_mesh

    sc = refit.case_scene(scene, strength, TINY["size"], TINY.get("frames"), TINY.get("first"))
    mesh, _ = build_scene_mesh(sc, progress=False)
    advect = advect_frame_fn(sc)
    times = sc.times()
    for i in range(1, len(times)):
        p = advect(mesh.points, float(times[i - 1]), float(times[i]), 1)
        if not dt.validate(mesh, p).ok:
            return i
        mesh = mesh.with_points(p)
    return None


def test_rebuilds_happen_exactly_where_validation_fails(tiny_refit):
    _, _, methods, frames = tiny_refit
    cases = dict(refit.cases("tiny"))
    lo, hi = min(TINY["strengths"]), max(TINY["strengths"])
    for name, scene in cases.items():
        tets = {s: next(r for r in _case(methods, name, s) if r["method"] == "tets")
                for s in TINY["strengths"]}
        # the scene's own field does not invert over these frames (its policy is "stop")
        assert tets[lo]["rebuilds"] == 0 and tets[lo]["first_rebuild_frame"] is None
        assert tets[lo]["rebuild_s"] == 0.0
        # the strongest field does: the first rebuild is where validation first fails
        assert tets[hi]["rebuilds"] >= 1
        for s, row in tets.items():
            first = _first_invalid_frame(scene, s)
            assert row["first_rebuild_frame"] == first, (name, s)
            fr = _case(frames, name, s)
            rebuilt = [r["frame"] for r in fr if r["tets_rebuilt"]]
            assert row["failed_frame"] is None
            assert (rebuilt[0] if rebuilt else None) == first
            # the driver renders the rebuilt mesh's renumbered triangles: the refit tree is
            # built anew on exactly those frames, and ages by one frame otherwise
            ages = [r["warp_refit_age"] for r in fr]
            assert [r["frame"] for r in fr if r["warp_refit_age"] == 0] == rebuilt
            assert all(b == a + 1 for a, b in zip(ages, ages[1:]) if b != 0)


def test_a_case_the_tets_cannot_follow_stops_every_method(monkeypatch):
    """With no splitting of frames, a field so strong that a fresh mesh inverts within one
    frame stops the tets at that frame; no method renders it, and the rows say so."""
    monkeypatch.setattr(refit, "MAX_SPLIT", 1)
    name, scene = refit.cases("tiny")[0]
    case = refit.run_case(name, scene, 8.0, 16, frames=3)
    assert case["frames"] == [] and case["failed_frame"] == 1
    assert "tets stopped at frame 1" in case["status"]
    # frame 1 needed a rebuild (which inverted too): the first rebuild frame, in no row
    assert case["first_rebuild"] == 1 and case["stopped_rebuilds"] == 1
    rows = refit.method_rows(name, 8.0, case, 16)
    assert {r["frames"] for r in rows} == {0}
    assert all(r["total_s"] == 0.0 and r["failed_frame"] == 1 for r in rows)
    tets = next(r for r in rows if r["method"] == "tets")
    assert tets["rebuilds"] == 0 and tets["first_rebuild_frame"] == 1
    notes = refit._notes(rows, [], {"numba_threads": 1, "load_before": 0.0,
                                    "load_after": 0.0, "size": 16})
    assert any("no frame rendered" in n for n in notes)
