"""numba stamps a cached kernel with its own source file only, so the package drops its cached
kernels when any kernel module's source changes (``deformtet._kernel_cache``)."""
import os

from deformtet import _kernel_cache as kc


def _fake_cache(d, names):
    for n in names:
        with open(os.path.join(d, n), "wb") as f:
            f.write(b"x")


def test_kernel_cache_is_dropped_when_a_kernel_source_changes(tmp_path):
    pkg = tmp_path / "pkg"
    cache = tmp_path / "cache"
    pkg.mkdir()
    cache.mkdir()
    for m in kc.KERNEL_MODULES:
        (pkg / f"{m}.py").parent.mkdir(parents=True, exist_ok=True)
        (pkg / f"{m}.py").write_text(f"# {m}\n")
    kernels = ["walk._walk-604.py311.nbi", "walk._walk-604.py311.1.nbc",
               "packets._packet_chunk-400.py311.nbi"]
    others = ["fields_helpers.f-1.py311.nbi", "walk.cpython-311.pyc"]
    _fake_cache(cache, kernels + others)
    # no stamp yet: the kernels' cache files go, the rest stays, and a stamp is written
    assert kc.check_kernel_cache(str(pkg), str(cache)) == len(kernels)
    assert sorted(os.listdir(cache)) == sorted(others + [kc.STAMP_NAME])
    stamp = (cache / kc.STAMP_NAME).read_text().strip()
    assert stamp == kc.kernel_sources_digest(str(pkg))
    # the same sources: new cache files are kept
    _fake_cache(cache, kernels)
    assert kc.check_kernel_cache(str(pkg), str(cache)) == 0
    assert all((cache / n).exists() for n in kernels)
    # an edit of one module (as of the walk's kernels, whose helpers the packet kernel
    # inlines) drops every kernel module's cache, the packet kernel's included
    (pkg / "accel" / "_kernels" / "walk.py").write_text("# edited\n")
    assert kc.check_kernel_cache(str(pkg), str(cache)) == len(kernels)
    assert not any((cache / n).exists() for n in kernels)
    assert (cache / kc.STAMP_NAME).read_text().strip() != stamp


def test_kernel_cache_check_covers_every_kernel_module():
    """Every module of the package that compiles numba code is in KERNEL_MODULES."""
    pkg = os.path.dirname(kc.__file__)
    found = set()
    for root, _, names in os.walk(pkg):
        for name in names:
            if name.endswith(".py") and name != "_kernel_cache.py":
                with open(os.path.join(root, name)) as f:
                    src = f.read()
                if "njit" in src or "@intrinsic" in src:
                    found.add(os.path.relpath(os.path.join(root, name[:-3]), pkg).replace(os.sep, "/"))
    assert found and found <= set(kc.KERNEL_MODULES), found - set(kc.KERNEL_MODULES)
    # and every listed module exists (a stale entry would make the digest fail at import)
    missing = [m for m in kc.KERNEL_MODULES
               if not os.path.exists(os.path.join(pkg, *m.split("/")) + ".py")]
    assert not missing, missing
    # and the package's own stamp is current after import, beside every kernel module's cache
    import deformtet  # noqa: F401

    for m in kc.KERNEL_MODULES:
        d = kc.numba_cache_dir(os.path.join(pkg, *m.split("/")) + ".py")
        with open(os.path.join(d, kc.STAMP_NAME)) as f:
            assert f.read().strip() == kc.kernel_sources_digest(pkg)
