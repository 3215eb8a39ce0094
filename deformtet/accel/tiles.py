"""Image tiles: the order in which the render driver traces camera rays, and the smaller tiles
whose rays share a walk prefix.

Camera rays are traced in square tiles of ``TILE`` pixels (tiles row by row, pixels row by row
inside a tile): neighbouring rays then visit the same tets, nodes or triangles one after
another, whatever the accelerator.  The tet walk certifies the tets every ray of a
``PREFIX_TILE``-pixel tile walks in common and walks them once per tile.  Every array here is
cached per image shape (one per animation) and read-only.
"""
from __future__ import annotations

import functools

import numpy as np

#: Side of the square tiles camera rays are traced in (pixels).
TILE = 16
#: Side of the tiles whose rays share a walk prefix (a divisor of ``TILE``).
PREFIX_TILE = 8


def tile_order(height: int, width: int, tile: int = TILE) -> np.ndarray:
    """(height * width,) int64: row-major pixel indices in tile-major order (tiles row by row,
    pixels row by row inside a tile).  Read-only, cached per shape."""
    return _tile_order(int(height), int(width), int(tile))


@functools.lru_cache(maxsize=8)
def _tile_order(height: int, width: int, tile: int) -> np.ndarray:
    i, j = np.divmod(np.arange(height * width), width)
    ti, tj = i // tile, j // tile
    n_tj = -(-width // tile)
    key = ((ti * n_tj + tj) * tile + (i % tile)) * tile + (j % tile)
    out = np.argsort(key, kind="stable").astype(np.int64)
    out.flags.writeable = False
    return out


@functools.lru_cache(maxsize=8)
def tile_order_writable(height: int, width: int) -> np.ndarray:
    """:func:`tile_order` as a writable array (numba kernels take writable arrays): shared and
    cached, so never to be written."""
    return np.array(tile_order(height, width), dtype=np.int64)


@functools.lru_cache(maxsize=16)
def tile_corners(height: int, width: int, tile: int = TILE) -> np.ndarray:
    """(nt, 4) int64 row-major indices of each tile's corner pixels (top left, top right,
    bottom left, bottom right), tiles numbered row by row.  Read-only, cached."""
    n_ti, n_tj = -(-height // tile), -(-width // tile)
    ti, tj = np.divmod(np.arange(n_ti * n_tj), n_tj)
    r0, c0 = ti * tile, tj * tile
    r1, c1 = np.minimum(r0 + tile, height) - 1, np.minimum(c0 + tile, width) - 1
    out = np.stack([r0 * width + c0, r0 * width + c1, r1 * width + c0, r1 * width + c1],
                   axis=1).astype(np.int64)
    out.flags.writeable = False
    return out


@functools.lru_cache(maxsize=16)
def pixel_tiles(height: int, width: int, tile: int = TILE) -> np.ndarray:
    """(height * width,) int64: the tile (numbered row by row) of every row-major pixel.
    Read-only, cached."""
    n_tj = -(-width // tile)
    i, j = np.divmod(np.arange(height * width), width)
    out = ((i // tile) * n_tj + j // tile).astype(np.int64)
    out.flags.writeable = False
    return out


@functools.lru_cache(maxsize=8)
def prefix_tile_of_ray(height: int, width: int) -> np.ndarray:
    """(height * width,) int64: the prefix tile (``PREFIX_TILE``) of every camera ray in tile
    order.  Read-only, cached."""
    out = pixel_tiles(height, width, PREFIX_TILE)[tile_order(height, width)]
    out.flags.writeable = False
    return out


@functools.lru_cache(maxsize=8)
def corner_rows(n_tiles: int) -> np.ndarray:
    """(n_tiles, 4) int64 0, 1, ..., 4 n_tiles - 1: the rows of the tiles' corner directions
    when they are made in :func:`tile_corners` order.  Read-only, cached."""
    out = np.arange(4 * n_tiles, dtype=np.int64).reshape(n_tiles, 4)
    out.flags.writeable = False
    return out
