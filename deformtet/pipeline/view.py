"""pyvista views of a TetMesh: a cutaway of the tets with the constrained faces highlighted.

As in the seed paper's Figures 3 and 10: the tets on one side of a clip plane are drawn (their
edges shown), exposing the interior tetrahedralization, with the constrained (surface)
triangles in a solid colour. ``screenshot=`` renders off-screen (no display needed).
"""
from __future__ import annotations

import numpy as np

from ..mesh.surfaces import InputError

COLOR_BY = ("labels", "quality", "volume_ratio")


def _quality(mesh, points):
    from ..mesh.metrics import dihedral_angles

    return dihedral_angles(points, mesh.tets).min(axis=1)


def show(mesh, points=None, *, clip: str = "x", clip_at: float = 0.5, color_by: str = "labels",
         screenshot=None, window_size=(1024, 768), show_surface: bool = True,
         cell_values=None, title: str | None = None):
    """Show (or screenshot) a cutaway of the tet mesh.

    Parameters
    ----------
    mesh : TetMesh
    points : (n, 3) float64, optional
        Positions to draw (default: ``mesh.points``), e.g. a deformed frame.
    clip : {"x", "y", "z", "none"}
        Keep the tets whose centroid lies below the plane ``axis = lo + clip_at * (hi - lo)``.
    color_by : {"labels", "quality", "volume_ratio"}
        Tet colouring: region label, minimum dihedral angle (degrees), or volume / rest volume.
    cell_values : (m,) float, optional
        Colour tets by these values instead (e.g. how often a walk visited each tet).
    screenshot : path, optional
        Render off-screen to this PNG and return the image array instead of opening a window.

    Returns
    -------
    (h, w, 3) uint8 image when ``screenshot`` is given, else None.
    """
    import pyvista as pv

    pts = mesh.points if points is None else np.asarray(points, dtype=np.float64)
    if clip not in ("x", "y", "z", "none"):
        raise InputError(f"clip must be x, y, z or none, got {clip!r}")
    if color_by not in COLOR_BY and cell_values is None:
        raise InputError(f"color_by must be one of {COLOR_BY}, got {color_by!r}")
    grid = mesh.to_pyvista(pts)
    if cell_values is not None:
        values, name = np.asarray(cell_values, dtype=np.float64), "value"
    elif color_by == "labels":
        values, name = mesh.labels.astype(np.float64), "label"
    elif color_by == "quality":
        values, name = _quality(mesh, pts), "min dihedral (deg)"
    else:
        values, name = mesh.volumes(pts) / mesh.volumes(mesh.rest_points), "volume ratio"
    grid.cell_data[name] = values
    # the clip plane is placed relative to the SURFACE's bounds (the interesting part)
    sv = pts[np.unique(mesh.surface_faces)] if len(mesh.surface_faces) else pts
    slo, shi = sv.min(axis=0), sv.max(axis=0)
    keep = np.ones(mesh.n_tets, dtype=bool)
    if clip != "none":
        a = "xyz".index(clip)
        cut = slo[a] + clip_at * (shi[a] - slo[a])
        keep = pts[mesh.tets].max(axis=1)[:, a] < cut + 1e-12 * np.ptp(pts[:, a])
        # only the tets near the surface: the large empty-space tets would hide the model
        near = ((pts[mesh.tets] > slo - 0.15 * (shi - slo)) &
                (pts[mesh.tets] < shi + 0.15 * (shi - slo))).all(axis=(1, 2))
        keep &= near
    off = screenshot is not None
    if off:  # off-screen: VTK's "bad X server connection" warning says nothing useful here
        _quiet_vtk()
    pl = pv.Plotter(off_screen=off, window_size=window_size)
    inner = keep & (mesh.labels > 0)
    outer = keep & (mesh.labels == 0)
    if inner.any():
        pl.add_mesh(grid.extract_cells(np.flatnonzero(inner)), scalars=name, show_edges=True,
                    edge_color="#222222", line_width=0.3, cmap="viridis", show_scalar_bar=True)
    if outer.any():
        pl.add_mesh(grid.extract_cells(np.flatnonzero(outer)), scalars=name, show_edges=True,
                    edge_color="#555555", line_width=0.2, opacity=0.35, cmap="viridis",
                    show_scalar_bar=not inner.any())
    if show_surface and len(mesh.surface_faces):
        faces = mesh.surface_faces
        if clip != "none":
            faces = faces[pts[faces].max(axis=1)[:, a] >= cut]
        surf = pv.PolyData(pts, np.hstack([np.full((len(faces), 1), 3), faces]).ravel())
        pl.add_mesh(surf, color="#e8a33d", show_edges=False, smooth_shading=True)
    pl.add_text(title or f"{mesh.n_tets} tets, {len(mesh.surface_faces)} constrained faces",
                font_size=10)
    pl.view_isometric()
    pl.reset_camera(bounds=[slo[0], shi[0], slo[1], shi[1], slo[2], shi[2]])
    if off:
        img = pl.screenshot(str(screenshot), return_img=True)
        pl.close()
        return img
    pl.show()
    return None


def _quiet_vtk():
    """Only VTK errors on stderr (off-screen rendering without a display logs a warning)."""
    try:
        from vtkmodules.vtkCommonCore import vtkLogger

        vtkLogger.SetStderrVerbosity(vtkLogger.VERBOSITY_ERROR)
    except ImportError:  # pragma: no cover - a VTK build without the logger
        pass
