"""Re-voxelisation (meshsmooth.metrics.revoxelize) against an independent inside test: VTK's
vtkSelectEnclosedPoints, at voxel centres of smoothed surfaces, the sample's and the real
BraTS cases' (single-label and the conforming multi-label surface)."""

from __future__ import annotations

import numpy as np
import pytest

import meshsmooth as ms
from meshsmooth.metrics.revoxelize import voxelize_mesh

vtk = pytest.importorskip("vtk")


def _vtk_inside(vertices, faces, points):
    from vtk.util.numpy_support import numpy_to_vtk, vtk_to_numpy

    pts = vtk.vtkPoints()
    pts.SetData(numpy_to_vtk(np.ascontiguousarray(points, dtype=np.float64), deep=True))
    cloud = vtk.vtkPolyData()
    cloud.SetPoints(pts)
    surf = vtk.vtkPolyData()
    sp = vtk.vtkPoints()
    sp.SetData(numpy_to_vtk(np.ascontiguousarray(vertices, dtype=np.float64), deep=True))
    surf.SetPoints(sp)
    cells = vtk.vtkCellArray()
    cells.SetData(
        3, numpy_to_vtk(np.ascontiguousarray(faces, dtype=np.int64).ravel(), deep=True, array_type=vtk.VTK_ID_TYPE)
    )
    surf.SetPolys(cells)
    sel = vtk.vtkSelectEnclosedPoints()
    sel.SetInputData(cloud)
    sel.SetSurfaceData(surf)
    sel.SetTolerance(1e-9)
    sel.Update()
    return vtk_to_numpy(sel.GetOutput().GetPointData().GetArray("SelectedPoints")).astype(bool)


def _check(volume, meshes, n=4000, seed=0):
    ijk = np.argwhere(np.ones(volume.labels.shape, bool))
    world = ijk @ volume.affine[:3, :3].T + volume.affine[:3, 3]
    rng = np.random.default_rng(seed)
    for mesh in meshes:
        inside = voxelize_mesh(mesh.vertices, mesh.faces, volume.labels.shape, volume.affine)
        # Voxel centres in the mesh's box, where the two tests can disagree.
        lo, hi = mesh.vertices.min(0) - 1.0, mesh.vertices.max(0) + 1.0
        pick = np.flatnonzero(np.all((world >= lo) & (world <= hi), axis=1))
        pick = rng.choice(pick, size=min(n, len(pick)), replace=False)
        ours = inside[tuple(ijk[pick].T)].astype(bool)
        theirs = _vtk_inside(mesh.vertices, mesh.faces, world[pick])
        assert 0 < theirs.sum() < len(pick)  # both kinds of points are tested
        assert np.array_equal(ours, theirs), (
            f"{mesh.name}: {int((ours != theirs).sum())} of {len(pick)} voxel centres disagree"
        )


@pytest.mark.parametrize("multilabel", [False, True])
def test_revoxelisation_agrees_with_vtk_on_the_sample(multilabel):
    vol = ms.load_sample()
    res = ms.run_pipeline(vol, multilabel=multilabel)
    _check(vol, [item.smoothed for item in res.items.values()], n=2000)


@pytest.mark.parametrize("multilabel", [False, True])
def test_revoxelisation_agrees_with_vtk_on_brats(brats_case, multilabel):
    _, path = brats_case
    vol = ms.load_labels(path)
    res = ms.run_pipeline(vol, multilabel=multilabel, selection=["whole_tumor", "non_enhancing", "necrotic"])
    _check(vol, [item.smoothed for item in res.items.values()])
