"""The command line (``deformtet.pipeline.cli``)."""
import pytest

from deformtet.pipeline.cli import _bench_scripts, main


def test_bench_finds_the_checkout_benchmarks():
    """``deformtet bench NAME`` runs ``bench/bench_NAME.py`` of the source checkout: the lookup
    must find the repository's bench folder from the module's own place in the package."""
    names = set(_bench_scripts())
    assert {"walk", "frame", "baselines", "build", "fields", "validate"} <= names, names
    assert "tradeoff" not in names  # the study runs in-process, not as a script


def test_unknown_benchmark_names_the_available_ones(capsys):
    with pytest.raises(SystemExit, match="unknown benchmark 'nosuch'.*walk"):
        main(["bench", "nosuch"])
