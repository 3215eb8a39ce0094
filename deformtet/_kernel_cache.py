"""Drop numba's cached kernels when the source of any kernel module has changed.

numba stamps a cached function with its own source file only (modification time and size),
while the machine code it stores holds everything it inlines or calls from other modules.  After
an edit of the walk's kernels alone, the packet kernel cached from ``accel/_kernels/packets.py``
would still carry the old walk helpers, silently (numba's documentation lists this among
caching's limitations).  So at import the sources of the modules holding kernels are hashed
together, and when the hash differs from the one stored beside a module's cache, the cached
kernels of the kernel modules in that cache directory are deleted: they are compiled again on
first use.
"""
from __future__ import annotations

import hashlib
import os

#: The package's modules that define numba kernels, as paths relative to the package without
#: ``.py`` (their cache files start with the file's stem and a dot).
KERNEL_MODULES = ("accel/_kernels/coverage", "accel/_kernels/hitpoints", "accel/_kernels/kdop",
                  "accel/_kernels/kdtree", "accel/_kernels/kdtree_binned",
                  "accel/_kernels/kdtree_common", "accel/_kernels/kdtree_sweep",
                  "accel/_kernels/kdtree_trace", "accel/_kernels/locate",
                  "accel/_kernels/packets", "accel/_kernels/raytri", "accel/_kernels/tiles",
                  "accel/_kernels/walk", "accel/_kernels/walk_signs", "exact/predicates",
                  "exact/validate", "mesh/metrics", "mesh/smoothing", "mesh/winding",
                  "renderer/_kernels")
STAMP_NAME = "deformtet-kernels.sha1"


def kernel_sources_digest(pkg_dir: str) -> str:
    """SHA-1 of the kernel modules' sources, in ``KERNEL_MODULES`` order."""
    h = hashlib.sha1()
    for m in KERNEL_MODULES:
        with open(os.path.join(pkg_dir, *m.split("/")) + ".py", "rb") as f:
            h.update(m.encode() + b"\0" + f.read() + b"\0")
    return h.hexdigest()


def numba_cache_dir(py_file: str) -> str | None:
    """The directory numba caches the functions of py_file in (its own locators, in its
    order), or None when none is usable."""
    from numba.core import caching

    def probe():  # numba's locators read only the line number of the function
        pass

    for cls in caching.CacheImpl._locator_classes:
        loc = cls.from_function(probe, py_file)
        if loc is not None:
            return loc.get_cache_path()
    return None


def _drop_stale(cache_dir: str, stems, digest: str) -> int:
    """Delete the cache files of the modules ``stems`` in cache_dir unless its stamp is
    ``digest``; write the stamp.  Returns the number of files deleted."""
    stamp = os.path.join(cache_dir, STAMP_NAME)
    try:
        with open(stamp) as f:
            if f.read().strip() == digest:
                return 0
    except OSError:
        pass
    prefixes = tuple(s + "." for s in stems)
    removed = 0
    for name in os.listdir(cache_dir):
        if name.startswith(prefixes) and name.endswith((".nbi", ".nbc")):
            try:
                os.remove(os.path.join(cache_dir, name))
                removed += 1
            except OSError:
                pass
    tmp = f"{stamp}.{os.getpid()}.tmp"
    with open(tmp, "w") as f:
        f.write(digest + "\n")
    os.replace(tmp, stamp)
    return removed


def check_kernel_cache(pkg_dir: str | None = None, cache_dir: str | None = None) -> int:
    """Delete the kernel modules' cached kernels unless the stamp beside them matches the
    sources, and write the new stamp.  The kernels of each module are looked for in numba's
    cache directory for that module (or in ``cache_dir`` for all of them, when given).
    Returns the number of files deleted; never raises for trouble with the cache directories
    (the cache is then left as it is)."""
    pkg_dir = pkg_dir or os.path.dirname(os.path.abspath(__file__))
    # a kernel module missing from the package is a bug of this list, not file-system trouble:
    # it raises (FileNotFoundError) instead of leaving the guard silently off
    digest = kernel_sources_digest(pkg_dir)
    try:
        dirs: dict[str, list[str]] = {}
        for m in KERNEL_MODULES:
            py = os.path.join(pkg_dir, *m.split("/")) + ".py"
            d = cache_dir if cache_dir is not None else numba_cache_dir(py)
            if d is not None and os.path.isdir(d):
                dirs.setdefault(d, []).append(os.path.basename(m))
        return sum(_drop_stale(d, stems, digest) for d, stems in dirs.items())
    except OSError:
        return 0
