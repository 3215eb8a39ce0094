"""Drop numba's cached kernels when the source of any kernel module has changed.

numba stamps a cached function with its own source file only (modification time and size),
while the machine code it stores holds everything it inlines or calls from other modules.  After
an edit of ``_walk_kernels.py`` alone, the packet kernel cached from ``_packet_kernels.py`` would
still carry the old walk helpers, silently (numba's documentation lists this among caching's
limitations).  So at import the sources of the modules holding kernels are hashed together, and
when the hash differs from the one stored beside their cache, their cached kernels are deleted:
they are compiled again on first use.
"""
from __future__ import annotations

import hashlib
import os

#: The package's modules that define numba kernels (their cache files start with these names).
KERNEL_MODULES = ("_coverage_kernels", "_kdtree_kernels", "_packet_kernels", "_raytri",
                  "_shade_kernels", "_smooth", "_walk_kernels", "_winding", "metrics",
                  "predicates", "validate")
STAMP_NAME = "deformtet-kernels.sha1"


def kernel_sources_digest(pkg_dir: str) -> str:
    """SHA-1 of the kernel modules' sources, in ``KERNEL_MODULES`` order."""
    h = hashlib.sha1()
    for m in KERNEL_MODULES:
        with open(os.path.join(pkg_dir, m + ".py"), "rb") as f:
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


def check_kernel_cache(pkg_dir: str | None = None, cache_dir: str | None = None) -> int:
    """Delete the kernel modules' cached kernels in cache_dir (default: numba's directory for
    this package) unless the stamp there matches the sources; write the new stamp.  Returns the
    number of files deleted; never raises for file-system trouble (the cache is then left as
    it is)."""
    pkg_dir = pkg_dir or os.path.dirname(os.path.abspath(__file__))
    try:
        digest = kernel_sources_digest(pkg_dir)
        if cache_dir is None:
            cache_dir = numba_cache_dir(os.path.join(pkg_dir, KERNEL_MODULES[0] + ".py"))
        if cache_dir is None or not os.path.isdir(cache_dir):
            return 0
        stamp = os.path.join(cache_dir, STAMP_NAME)
        try:
            with open(stamp) as f:
                if f.read().strip() == digest:
                    return 0
        except OSError:
            pass
        prefixes = tuple(m + "." for m in KERNEL_MODULES)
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
    except OSError:
        return 0
