"""Running a native mesher, by default in a child process so that its crash cannot kill us.

TetGen and fTetWild are C++ libraries; on input that breaks their assumptions they can die by a
signal (a segmentation fault) rather than raise. :func:`run_isolated` runs one in a fresh
interpreter (``_worker.py``, which imports only numpy and the mesher) and turns a signal into a
:class:`BackendCrash`, a refusal into a :class:`BackendError`. :func:`run_backend` is what the
backends call: isolated or in this process, with the time limit :func:`set_timeout` set.
"""
from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from .errors import BackendCrash, BackendError

#: Per-build time limit in seconds (None: no limit); set by tetrahedralize(timeout=...).
_TIMEOUT = {"seconds": None}


def set_timeout(seconds: float | None) -> None:
    """Limit every following isolated mesher run to ``seconds`` (None: no limit)."""
    _TIMEOUT["seconds"] = None if seconds is None else float(seconds)


def _estimate_seconds(backend: str, n_tri: int, options: dict) -> float:
    """A rough run-time estimate for the progress display (measured on 2 cores)."""
    if backend == "tetgen":
        return 5e-5 * n_tri + (6e-4 * n_tri if options.get("quality") else 0.0)
    return 2e-3 * n_tri + 5.0


def run_isolated(backend: str, vertices, faces, options, *, desc: str | None = None,
                 progress: bool | None = None, timeout: float | None = None) -> dict:
    """Run a native backend in a child process; return its arrays.

    The child is a fresh interpreter running ``_worker.py``; arrays travel through temporary
    npz files, so the caller's ``__main__`` is never re-imported.

    Raises
    ------
    BackendCrash
        The child died by a signal.
    BackendError
        The backend raised (its message is included), or ``timeout`` seconds passed.
    """
    import subprocess
    import tempfile

    worker = Path(__file__).with_name("_worker.py")
    estimate = _estimate_seconds(backend, len(faces), options if isinstance(options, dict) else {})
    show = progress if progress is not None else estimate > 3.0
    with tempfile.TemporaryDirectory(prefix="deformtet-build-") as tmp:
        src, dst = os.path.join(tmp, "in.npz"), os.path.join(tmp, "out.npz")
        np.savez(src, backend=np.array(backend), options=np.array(json.dumps(options)),
                 vertices=np.asarray(vertices, dtype=np.float64),
                 faces=np.asarray(faces, dtype=np.int64))
        bar = None
        if show:
            from tqdm.auto import tqdm

            bar = tqdm(total=round(estimate, 1), desc=desc or f"{backend} build", unit="s",
                       bar_format="{desc}: {elapsed} elapsed, estimate ~{total}s {bar}",
                       file=sys.stderr, leave=False, mininterval=1.0,
                       disable=None if progress is None else False)
        start = time.perf_counter()
        # cwd: fTetWild writes scratch STL files into the working directory
        proc = subprocess.Popen([sys.executable, str(worker), src, dst], cwd=tmp,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        try:
            while True:
                try:
                    _, err = proc.communicate(timeout=0.25)
                    break
                except subprocess.TimeoutExpired:
                    pass
                elapsed = time.perf_counter() - start
                if bar is not None:
                    bar.n = min(round(elapsed, 1), bar.total)
                    bar.refresh()
                if timeout is not None and elapsed > timeout:
                    proc.kill()
                    proc.wait()
                    raise BackendError(f"{backend} did not finish within {timeout:.0f} s; try a "
                                       "larger epsilon/edge length or the other backend")
        except BaseException:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            raise
        finally:
            if bar is not None:
                bar.close()
        code = proc.returncode
        if code < 0:
            raise BackendCrash(backend, -code)
        if code != 0 or not os.path.exists(dst):
            tail = (err or b"").decode(errors="replace").strip().splitlines()[-3:]
            raise BackendError(f"{backend} exited with status {code} without a result: "
                               + " | ".join(tail))
        with np.load(dst, allow_pickle=False) as z:
            if "error" in z:
                raise BackendError(f"{backend} failed: {z['error']}")
            return {k: z[k] for k in z.files}


def run_backend(backend, vertices, faces, options, isolate, progress, desc):
    """Run ``backend`` on the PLC, in a child process when ``isolate``; return its arrays.

    Raises
    ------
    BackendCrash, BackendError
        As :func:`run_isolated` (in this process, a crash kills the caller instead).
    """
    if isolate:
        return run_isolated(backend, vertices, faces, options, progress=progress, desc=desc,
                            timeout=_TIMEOUT["seconds"])
    from ._worker import RUNNERS

    try:
        return RUNNERS[backend](vertices, faces, options)
    except Exception as exc:
        raise BackendError(f"{backend} failed: {type(exc).__name__}: {exc}") from exc
