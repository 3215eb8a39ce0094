"""Shared pieces of the trade-off study: results, tables, timing, reference images."""
from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

#: study sizes: ``tiny`` for the test suite, ``quick`` under 10 minutes, ``full`` for docs/
LEVELS = ("tiny", "quick", "full")


def check_level(level: str) -> str:
    if level not in LEVELS:
        raise ValueError(f"level must be one of {LEVELS}, got {level!r}")
    return level


@dataclass
class StudyResult:
    """What one part of the study measured.

    Attributes
    ----------
    name : str
        Part name (``tetra``, ``local``, ``integration``, ``extremes``).
    tables : dict of str to list of dict
        Each table is a list of rows (flat dicts of numbers and strings); written as
        ``<name>_<table>.csv`` and ``.json``.
    plots : list of Path
        PNG files the part wrote into its output folder.
    notes : list of str
        Markdown bullet lines stating what the numbers show (no leading ``- ``).
    seconds : float
        Wall time of the part.
    """

    name: str
    tables: dict = field(default_factory=dict)
    plots: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    seconds: float = 0.0


def _clean(v):
    if isinstance(v, (np.floating, float)):
        v = float(v)
        return v if math.isfinite(v) else None
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    return v


def write_table(rows: list, stem: Path) -> list:
    """Write rows as ``stem.csv`` and ``stem.json``; returns the two paths.

    Non-finite floats become empty CSV cells and JSON nulls.
    """
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    rows = [{k: _clean(v) for k, v in r.items()} for r in rows]
    keys: list = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with open(stem.with_suffix(".csv"), "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in keys})
    stem.with_suffix(".json").write_text(json.dumps(rows, indent=1) + "\n")
    return [stem.with_suffix(".csv"), stem.with_suffix(".json")]


def markdown_table(rows: list, columns: list | None = None, fmt: dict | None = None) -> str:
    """A GitHub markdown table of rows (floats in 4 significant digits unless ``fmt`` says)."""
    if not rows:
        return "(no rows)\n"
    columns = columns or list(dict.fromkeys(k for r in rows for k in r))
    fmt = fmt or {}

    def cell(k, v):
        if v is None or (isinstance(v, float) and not math.isfinite(v)):
            return ""
        if k in fmt:
            return format(v, fmt[k])
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    out = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    out += ["| " + " | ".join(cell(k, r.get(k)) for k in columns) + " |" for r in rows]
    return "\n".join(out) + "\n"


def median_seconds(fn, repeats: int = 5, warmup: int = 1) -> tuple:
    """(median wall seconds, last return value) of ``fn()``, after ``warmup`` untimed calls
    (numba compilation excluded)."""
    out = None
    for _ in range(warmup):
        out = fn()
    secs = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        out = fn()
        secs.append(time.perf_counter() - t0)
    return float(np.median(secs)), out


def reference_hits(vertices, faces, origins, directions):
    """Oracle nearest hits on a triangle soup: Embree (robust, float64 refine) when installed,
    otherwise the SAH kd-tree.  Returns ``(t (n,) inf = miss, face (n,) -1 = miss, name)``."""
    from ...accel.embree import EmbreeBVH, has_embree
    from ...accel.kdtree import KdTree

    if has_embree():
        acc, name = EmbreeBVH.from_triangles(vertices, faces), "embree"
    else:
        acc, name = KdTree.from_triangles(vertices, faces), "kdtree"
    hits = acc.intersect(origins, directions)
    return np.asarray(hits.t, float), np.asarray(hits.face, np.int64), name


def image_error(ref_t, t) -> dict:
    """Image error of a rendering's depth against a reference depth (inf = miss).

    Returns
    -------
    dict
        ``hitmiss_diff``: fraction of pixels whose hit/miss differs; ``depth_err_mean`` and
        ``depth_err_max``: absolute depth difference over pixels both hit (same units as t);
        ``n_both``: pixels both hit.
    """
    ref_t = np.asarray(ref_t, float).reshape(-1)
    t = np.asarray(t, float).reshape(-1)
    rh, h = np.isfinite(ref_t), np.isfinite(t)
    both = rh & h
    d = np.abs(ref_t[both] - t[both])
    return {
        "hitmiss_diff": float(np.mean(rh != h)),
        "depth_err_mean": float(d.mean()) if len(d) else float("nan"),
        "depth_err_max": float(d.max()) if len(d) else float("nan"),
        "n_both": int(both.sum()),
    }


def savefig(fig, path: Path) -> Path:
    """Save a matplotlib figure (Agg) and close it."""
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path
