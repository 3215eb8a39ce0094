"""Runs a native mesher in a child process, so that its crash cannot kill the caller.

Run as a script: ``python _worker.py IN.npz OUT.npz``. It imports only numpy, json and
the one backend it runs (never the deformtet package), reads the PLC and options from IN.npz and
writes ``points``/``tets`` (or ``error``) to OUT.npz.
"""
from __future__ import annotations

import os
import sys

if __name__ == "__main__":
    # Run as a script, this file's folder is on sys.path; it holds deformtet's tetgen.py, which
    # would shadow the tetgen package.
    _HERE = os.path.dirname(os.path.abspath(__file__))
    sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _HERE]

import json
import signal
import traceback

import numpy as np


def run_tetgen(vertices, faces, switches):
    import tetgen

    tg = tetgen.TetGen(np.ascontiguousarray(vertices, dtype=np.float64),
                       np.ascontiguousarray(faces, dtype=np.int32))
    nodes, elems, _attr, _markers = tg.tetrahedralize(switches=switches)
    return {"points": np.asarray(nodes, dtype=np.float64), "tets": np.asarray(elems, np.int64)}


def run_ftetwild(vertices, faces, kwargs):
    import pytetwild

    points, tets = pytetwild.tetrahedralize(np.ascontiguousarray(vertices, dtype=np.float64),
                                            np.ascontiguousarray(faces, dtype=np.int32),
                                            **kwargs)
    return {"points": np.asarray(points, dtype=np.float64), "tets": np.asarray(tets, np.int64)}


def run_crash(vertices, faces, sig):
    """Test hook: die by a signal, as a crashing native library would."""
    os.kill(os.getpid(), int(sig))


def run_fail(vertices, faces, message):
    """Test hook: fail with an exception, as a refusing backend would."""
    raise RuntimeError(str(message))


RUNNERS = {"tetgen": run_tetgen, "ftetwild": run_ftetwild, "crash": run_crash,
           "fail": run_fail}


def main(argv):
    src, dst = argv[1], argv[2]
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C
    with np.load(src, allow_pickle=False) as z:
        backend = str(z["backend"])
        options = json.loads(str(z["options"]))
        vertices, faces = z["vertices"], z["faces"]
    tmp = dst + ".tmp.npz"
    try:
        result = RUNNERS[backend](vertices, faces, options)
        np.savez(tmp, **result)
    except Exception as exc:  # noqa: BLE001 - everything goes back to the parent
        np.savez(tmp, error=np.array(f"{type(exc).__name__}: {exc}"),
                 trace=np.array(traceback.format_exc(limit=3)))
    os.replace(tmp, dst)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
