"""The time integration study (deformtet.pipeline.study.integration) at its ``tiny`` level."""
import math

import numpy as np
import pytest

from deformtet.pipeline.study import StudyResult
from deformtet.pipeline.study import integration

RK4_KEYS = {"case", "part", "points", "strength_scale", "setting", "status", "steps_per_frame",
            "courant", "seconds_per_frame", "evals_per_vertex_per_frame", "err_max", "err_rms",
            "order", "vol_total_drift", "vol_ratio_maxdev", "vol_err_vs_ref",
            "min_volume_ratio", "n_inverted", "first_inversion_frame", "message"}
SPLIT_KEYS = {"case", "method", "n_steps", "err_max", "err_rms", "evals_per_vertex_per_frame",
              "seconds_per_frame", "reversibility", "det_dev", "fd_floor", "vol_ratio_maxdev",
              "vol_err_vs_ref"}
INV_KEYS = {"case", "strength_scale", "setting", "steps_per_frame", "first_inversion_frame",
            "first_zero_t", "n_inverted", "min_volume_ratio_before"}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("integration")
    return integration.run("tiny", out, progress=False), out


def test_result_has_the_tables_and_keys(tiny):
    res, _ = tiny
    assert isinstance(res, StudyResult) and res.name == "integration"
    assert set(res.tables) == {"rk4", "split", "inversion", "equal_cost"}
    for name, keys in (("rk4", RK4_KEYS), ("split", SPLIT_KEYS), ("inversion", INV_KEYS)):
        rows = res.tables[name]
        assert rows, name
        for r in rows:
            assert keys <= set(r), (name, keys - set(r))
    parts = {(r["part"], r["strength_scale"] == 1.0) for r in res.tables["rk4"]}
    assert parts == {("frame", True), ("frame", False), ("animation", True)}
    assert {r["method"] for r in res.tables["split"]} == {"reference", "rk4", "split", "split4"}
    assert res.tables["equal_cost"]
    assert res.seconds > 0


def test_refused_steps_are_rows_with_the_message(tiny):
    res, _ = tiny
    refused = [r for r in res.tables["rk4"] if r["status"] == "refused"]
    assert refused, "the stressed case must reach the RK4 stability refusal"
    for r in refused:
        assert "step limit" in r["message"] and r["err_max"] is None
        assert r["setting"].startswith("n_steps=")


def test_references_are_converged(tiny):
    res, _ = tiny
    rk4 = res.tables["rk4"]
    for ref in (r for r in rk4 if r["status"] == "reference"):
        grp = [r for r in rk4 if r["status"] == "ok" and (r["case"], r["part"],
               r["strength_scale"]) == (ref["case"], ref["part"], ref["strength_scale"])]
        assert ref["err_max"] < 1e-2 * min(r["err_max"] for r in grp)


def test_rk4_error_falls_at_fourth_order(tiny):
    res, _ = tiny
    for scale in {r["strength_scale"] for r in res.tables["rk4"] if r["part"] == "frame"}:
        fixed = sorted(((int(r["setting"].split("=")[1]), r["err_max"])
                        for r in res.tables["rk4"] if r["part"] == "frame"
                        and r["strength_scale"] == scale and r["status"] == "ok"
                        and r["setting"].startswith("n_steps=")))
        ns, errs = zip(*fixed)
        assert all(b < a for a, b in zip(errs, errs[1:]))  # decreasing
        usable = [(n, e) for n, e in fixed if e > 1e-13]
        assert len(usable) >= 3
        for (n0, e0), (n1, e1) in zip(usable, usable[1:]):
            order = math.log(e0 / e1) / math.log(n1 / n0)
            assert 3.5 < order < 4.6, (scale, n0, n1, order)
    orders = [r["order"] for r in res.tables["rk4"] if r.get("order") is not None]
    assert orders and all(3.5 < o < 4.6 for o in orders)


def test_automatic_control_respects_cfl(tiny):
    res, _ = tiny
    for r in res.tables["rk4"]:
        if r["status"] == "ok" and r["setting"].startswith("cfl="):
            assert r["courant"] <= float(r["setting"][4:]) * (1 + 1e-9)


def test_splitting_preserves_volume_to_rounding_and_is_reversible(tiny):
    res, _ = tiny
    rows = [r for r in res.tables["split"] if r["method"] != "reference"]
    for r in rows:
        if r["method"] in ("split", "split4"):
            assert r["det_dev"] < 1e-9, r
            assert r["reversibility"] < 1e-12, r
    rk1 = next(r for r in rows if r["method"] == "rk4" and r["n_steps"] == 1)
    sp1 = next(r for r in rows if r["method"] == "split" and r["n_steps"] == 1)
    assert rk1["det_dev"] > 1e3 * sp1["det_dev"]
    assert rk1["reversibility"] > 1e3 * sp1["reversibility"]
    # orders: Strang 2, Yoshida 4 (error ratio on doubling the steps)
    for method, lo, hi in (("split", 1.7, 2.3), ("split4", 3.5, 4.6)):
        errs = [r["err_max"] for r in sorted((q for q in rows if q["method"] == method),
                                             key=lambda q: q["n_steps"])]
        orders = [math.log2(a / b) for a, b in zip(errs, errs[1:]) if b > 1e-12]
        assert orders and all(lo < o < hi for o in orders), (method, orders)


def test_inversion_rows(tiny):
    res, _ = tiny
    inv = res.tables["inversion"]
    assert any(r["first_inversion_frame"] is None for r in inv)
    hit = [r for r in inv if r["first_inversion_frame"] is not None]
    assert hit
    for r in hit:
        t_frame = r["first_inversion_frame_t"]
        assert r["n_inverted"] > 0 and 0.0 <= r["first_zero_t"] <= t_frame


def test_plots_and_notes(tiny):
    res, out = tiny
    names = {p.name for p in res.plots}
    assert names == {"integration_error_vs_cost.png", "integration_volume_vs_step.png"}
    for p in res.plots:
        assert p.parent == out and p.stat().st_size > 10_000
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert any(n.startswith("Recommended for preview") for n in res.notes)
    assert any(n.startswith("Recommended for final") for n in res.notes)
    assert not any(n.startswith("- ") for n in res.notes)


def test_finite_difference_determinant_of_a_linear_map():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(3, 3))
    p = rng.normal(size=(5, 3))
    delta = 1e-3
    stencil = integration._fd_points(p, delta)
    det = integration._fd_det(stencil @ A.T, len(p), delta)
    assert np.allclose(det, np.linalg.det(A), rtol=1e-9, atol=1e-12)


def test_loglog_interpolation():
    f = integration._interp_loglog
    assert f([1, 10], [1e-2, 1e-6], math.sqrt(10)) == pytest.approx(1e-4)
    assert f([1, 10], [1e-2, 1e-6], 20) is None


def test_bad_level(tmp_path):
    with pytest.raises(ValueError, match="level"):
        integration.run("huge", tmp_path)
