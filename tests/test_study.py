"""The trade-off study's driver (``deformtet bench tradeoff``) at its tiny level."""
import csv
import json

import numpy as np
import pytest

from deformtet.pipeline.cli import main
from deformtet.pipeline.study import tetra
from deformtet.pipeline.study.common import image_error, markdown_table, write_table
from deformtet.pipeline.study.report import run_study


@pytest.fixture(scope="module")
def tiny_tetra(tmp_path_factory):
    out = tmp_path_factory.mktemp("tradeoff")
    return run_study("tiny", out, parts=("tetra",), progress=False), out


def test_tetra_tables_and_plots(tiny_tetra):
    res, out = tiny_tetra
    rows = json.loads((out / "tetra_builds.json").read_text())
    assert {r["config"] for r in rows} == {c[0] for c in tetra.configs("tiny", "tiny-sphere")}
    assert all(r["status"] == "ok" for r in rows), rows
    with open(out / "tetra_builds.csv") as fh:
        assert len(list(csv.DictReader(fh))) == len(rows)
    for r in rows:
        assert r["lost"] == 0 and r["step_cap_hits"] == 0
        assert r["n_tets"] > 0 and r["render_ms"] > 0 and r["tets_per_ray"] > 1
        if r["backend"] == "tetgen":
            # exact constrained surface: the walk's image is the oracle's image of the input
            assert r["hitmiss_diff"] == 0.0
            assert r["depth_err_max_rel"] < 1e-9
        else:
            assert 0.0 <= r["hitmiss_diff"] < 0.05
            assert 0.0 < r["hausdorff_rel"] < 0.05
    prec = json.loads((out / "tetra_precision.json").read_text())
    assert [p["precision"] for p in prec] == ["float64", "float32"]
    assert prec[0]["depth_err_max_rel_vs_float64"] == 0.0
    assert prec[1]["lost"] == 0 and prec[1]["face_diff_vs_float64"] < 0.01
    for p in res["parts"]["tetra"].plots:
        assert p.exists() and p.stat().st_size > 5000
    report = (out / "REPORT.md").read_text()
    assert tetra.DEFAULT_TETGEN in report and "tetra_pareto.png" in report


def test_image_error_counts():
    ref = np.array([1.0, np.inf, 2.0, np.inf])
    e = image_error(ref, np.array([1.5, 3.0, 2.0, np.inf]))
    assert e["hitmiss_diff"] == 0.25 and e["n_both"] == 2
    assert e["depth_err_mean"] == pytest.approx(0.25) and e["depth_err_max"] == 0.5


def test_write_table_nonfinite(tmp_path):
    write_table([{"a": 1.0, "b": float("inf")}, {"a": np.float32(2), "c": "x"}], tmp_path / "t")
    rows = json.loads((tmp_path / "t.json").read_text())
    assert rows[0]["b"] is None and rows[1]["a"] == 2.0
    assert (tmp_path / "t.csv").read_text().splitlines()[0] == "a,b,c"
    md = markdown_table(rows)
    assert md.count("\n") == 4


def test_cli_rejects_unknown(capsys):
    with pytest.raises(SystemExit):
        main(["bench", "no-such-benchmark"])
    with pytest.raises(SystemExit):
        main(["bench", "tradeoff", "--bogus"])
    with pytest.raises(ValueError, match="unknown study part"):
        run_study("tiny", "unused", parts=("nope",))


def test_cli_adds_a_part_to_an_earlier_report(tiny_tetra, capsys):
    """A later run of one part into the same folder keeps the parts run before."""
    _, out = tiny_tetra
    assert main(["bench", "tradeoff", "--tiny", "--parts", "extremes", "--out", str(out)]) == 0
    report = (out / "REPORT.md").read_text()
    assert "## Numerical stability at the extremes" in report
    assert "## Tetrahedralization settings" in report  # kept from the fixture's run
    assert "deformtet bench tradeoff --tiny" in report
    cases = json.loads((out / "extremes_cases.json").read_text())
    f64 = [c for c in cases if c["precision"] == "float64" and c.get("rays")]
    assert f64 and all(c["lost"] == 0 and c["wrong_hits"] == 0 for c in f64)
    assert "report:" in capsys.readouterr().out
