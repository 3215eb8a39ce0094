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


# ------------------------------------------------------------------ errors a user can cause
import os  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

_SCENE = '''
import deformtet as dt, fields
def scene():
    return dt.Scene(name="cli_case", surfaces=["elephant.off"], field={field},
                    camera={camera}, frames=3, width=16, height=16,
                    build={{"backend": "tetgen"}}{extra})
'''


def _script(tmp_path, name, field="None", camera="((0.0, 0.0, 1.2), (0.0, 0.0, 0.0))",
            extra="", text=None):
    p = tmp_path / name
    p.write_text(text if text is not None else
                 _SCENE.format(field=field, camera=camera, extra=extra))
    return str(p)


def _cases(tmp_path):
    empty = tmp_path / "empty.off"
    empty.write_text("")
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a mesh")
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    good = _script(tmp_path, "good.py")
    return [
        (["animate", str(tmp_path / "missing.py")], "does not exist"),
        (["animate", str(tmp_path)], "is not a scene script"),
        (["animate", _script(tmp_path, "syntax.py", text="def scene(:\n")], "syntax error"),
        (["animate", _script(tmp_path, "noscene.py", text="x = 1\n")], "defines no scene()"),
        (["animate", _script(tmp_path, "raises.py", text="def scene():\n    1 / 0\n")],
         "ZeroDivisionError"),
        (["animate", good, "--size", "0"], "must be at least 1"),
        (["animate", good, "--policy", "retry"], "invalid choice"),
        (["animate", good, "--baselines", "kd,optix"], "unknown baseline"),
        (["animate", _script(tmp_path, "eye.py", camera="((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))")],
         "eye and target coincide"),
        (["animate", _script(tmp_path, "far.py", camera="((0.0, 0.0, 40.0), (0.0, 0.0, 0.0))",
                             extra=', domain=[[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]]')],
         "outside the tetrahedralized domain"),
        (["animate", _script(tmp_path, "strong.py", field="fields.Twist() * 1e308")],
         "too strong"),
        (["animate", good, "--threads", "999"], "threads must be in"),
        (["build", str(empty)], "empty"),
        (["build", "elephant.off", "-O", "no_such_option=1"], "unknown build option"),
        (["build", "elephant-with-holes.off", "--backend", "tetgen"], "open"),
        (["build", "elephant.off", "--backend", "tetgen", "--out",
          str(blocker / "m.npz")], str(blocker)),
        (["view", str(garbage)], "not a readable TetMesh file"),
        (["check", str(tmp_path / "missing.py")], "does not exist"),
    ]


def test_every_user_error_is_one_line_with_status_2_and_leaves_no_output(tmp_path):
    """Each error a user can cause, through the installed command in a fresh process: exit
    status 2, ONE line on stderr naming the problem, no traceback, and nothing written into the
    output folder."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    for args, needle in _cases(tmp_path):
        out = tmp_path / "out"
        extra = ["--out", str(out)] if args[0] == "animate" else []
        run = subprocess.run([sys.executable, "-m", "deformtet.pipeline.cli", *args, *extra],
                             capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)
        err = [line for line in run.stderr.splitlines()
               if line.strip() and not line.startswith("Warp CUDA warning")]
        assert run.returncode == 2, (args, run.returncode, run.stderr[-2000:])
        assert len(err) == 1, (args, err)
        assert needle.lower() in err[0].lower(), (args, err[0])
        assert "Traceback" not in run.stderr, args
        assert not out.exists(), (args, list(out.rglob("*")))


def test_debug_shows_the_traceback(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    run = subprocess.run([sys.executable, "-m", "deformtet.pipeline.cli", "--debug", "build",
                          str(tmp_path / "missing.off")], capture_output=True, text=True,
                         env=env, cwd=tmp_path, timeout=300)
    assert run.returncode != 0 and "Traceback" in run.stderr
