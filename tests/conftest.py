"""Shared fixtures: a private build cache and small meshes built once per session."""
import os

import numpy as np
import pytest


@pytest.fixture(scope="session", autouse=True)
def _private_cache(tmp_path_factory):
    """Keep test builds out of the user's cache."""
    old = os.environ.get("DEFORMTET_CACHE")
    os.environ["DEFORMTET_CACHE"] = str(tmp_path_factory.mktemp("cache"))
    yield
    if old is None:
        os.environ.pop("DEFORMTET_CACHE", None)
    else:
        os.environ["DEFORMTET_CACHE"] = old


def kuhn_grid(n: int, scale: float = 1.0, offset=(0.0, 0.0, 0.0)):
    """Points and tets of an n^3-cell grid, each cube split into 6 Kuhn (Freudenthal) tets.

    Integer coordinates (times ``scale``, plus ``offset``): rays can pass exactly through
    vertices, edges and faces.
    """
    import itertools

    g = np.arange(n + 1)
    pts = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3).astype(float)
    idx = lambda i, j, k: (i * (n + 1) + j) * (n + 1) + k  # noqa: E731
    tets = []
    for i, j, k in itertools.product(range(n), repeat=3):
        for perm in itertools.permutations(range(3)):
            v = [i, j, k]
            path = [idx(*v)]
            for a in perm:
                v[a] += 1
                path.append(idx(*v))
            tets.append(path)
    return pts * scale + np.asarray(offset), np.asarray(tets)


@pytest.fixture(scope="session")
def kuhn():
    return kuhn_grid
