"""Every format round-trips; LPS flips x and y; every file names its frame as 3D Slicer reads it;
names are sanitised; writes are atomic."""

import numpy as np
import pytest
import trimesh

from meshsmooth.core.errors import ParameterError
from meshsmooth.core.mesh import Mesh
from meshsmooth.core.naming import case_name_from_filename, output_filename, sanitize_name
from meshsmooth.io.mesh_writers import export, mesh_to_bytes, write_atomic


def sample_mesh():
    s = trimesh.creation.icosphere(2, radius=5.0)
    return Mesh(s.vertices + [10.0, -20.0, 30.0], s.faces, name="edema")


@pytest.mark.parametrize("fmt", ["stl", "obj", "ply"])
@pytest.mark.parametrize("frame", ["RAS", "LPS"])
def test_round_trip(tmp_path, fmt, frame):
    m = sample_mesh()
    path = export(m, tmp_path / f"x.{fmt}", frame=frame)
    back = trimesh.load(path, process=fmt == "stl")  # STL stores triangle soups: merge to compare
    expect = m.vertices * ([-1, -1, 1] if frame == "LPS" else 1)
    assert back.is_watertight
    assert back.volume == pytest.approx(trimesh.Trimesh(m.vertices, m.faces).volume, rel=1e-5)
    assert np.allclose(np.sort(back.vertices, 0), np.sort(expect, 0), atol=1e-4)
    assert mesh_to_bytes(m, fmt, frame=frame) == path.read_bytes()


def test_bytes_and_errors():
    m = sample_mesh()
    assert export(m, "stl")[:5] != b"solid"  # binary STL
    with pytest.raises(ParameterError, match="expected a suffix"):
        export(m, "out.vtk")
    with pytest.raises(ParameterError, match="frame"):
        export(m, "stl", frame="XYZ")


def test_write_atomic_leaves_no_partial_file(tmp_path, monkeypatch):
    target = tmp_path / "a.stl"
    write_atomic(target, b"old")

    class Boom(Exception):
        pass

    def explode(*a, **k):
        raise Boom()

    monkeypatch.setattr("os.replace", explode)
    with pytest.raises(Boom):
        write_atomic(target, b"new content")
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.stl"]


@pytest.mark.parametrize(
    "raw, clean",
    [
        ("../../etc/passwd", "passwd"),
        ("C:\\Users\\x\\scan 1.nii.gz", "scan_1.nii.gz"),
        ("Pätient (2).nii", "Patient_2_.nii"),
        ("...", "case"),
        ("", "case"),
        ("a/b/../..", "case"),
    ],
)
def test_sanitize(raw, clean):
    assert sanitize_name(raw) == clean


def test_output_and_case_names():
    assert case_name_from_filename("BraTS-GLI-00001-000-seg.nii.gz") == "BraTS-GLI-00001-000-seg"
    assert output_filename("../x y", "whole tumor", "STL") == "x_y_whole_tumor.stl"
    assert output_filename("c", "a/..", "stl") == "c_mesh.stl"  # nothing left of the name


# ----------------------------------------------------------------------------- frame tags (3D Slicer)


@pytest.mark.parametrize("fmt", ["stl", "obj", "ply"])
@pytest.mark.parametrize("frame", ["RAS", "LPS"])
def test_files_name_their_frame_where_vtk_and_slicer_read_it(tmp_path, fmt, frame):
    """3D Slicer takes a model file's frame from "SPACE=RAS"/"SPACE=LPS" in what VTK's
    readers return as the header (STL), the comment (OBJ) or the comments (PLY), and
    assumes LPS without one: an untagged RAS file would open rotated by 180 degrees."""
    vtk = pytest.importorskip("vtk")
    path = export(sample_mesh(), tmp_path / f"x.{fmt}", frame=frame)
    reader = {"stl": vtk.vtkSTLReader, "obj": vtk.vtkOBJReader, "ply": vtk.vtkPLYReader}[fmt]()
    reader.SetFileName(str(path))
    reader.Update()
    if fmt == "stl":
        text = reader.GetHeader()
    elif fmt == "obj":
        text = reader.GetComment()
    else:
        comments = reader.GetComments()
        text = "\n".join(comments.GetValue(i) for i in range(comments.GetNumberOfValues()))
    assert f"SPACE={frame}" in text
    other = "LPS" if frame == "RAS" else "RAS"
    assert f"SPACE={other}" not in text
    assert reader.GetOutput().GetNumberOfCells() == sample_mesh().n_faces


@pytest.mark.parametrize("fmt", ["stl", "obj", "ply"])
@pytest.mark.parametrize("frame", ["RAS", "LPS"])
def test_load_mesh_takes_the_frame_the_file_names(fmt, frame):
    from meshsmooth.io.mesh_readers import file_frame, load_mesh

    m = sample_mesh()
    data = mesh_to_bytes(m, fmt, frame=frame)
    assert file_frame(data, fmt) == frame
    back = load_mesh(data, fmt=fmt)  # no frame given: the file's
    assert back.meta["frame_in"] == frame and back.meta["frame_source"] == "file"
    assert np.allclose(np.sort(back.vertices, 0), np.sort(m.vertices, 0), atol=1e-4)
    assert load_mesh(data, fmt=fmt, frame=frame).meta["frame_source"] == "argument"
    other = "LPS" if frame == "RAS" else "RAS"
    with pytest.raises(ParameterError, match=f"SPACE={frame}, but frame='{other}'"):
        load_mesh(data, fmt=fmt, frame=other)


def test_slicer_written_and_untagged_files():
    """A header as 3D Slicer writes it is read; an untagged file is RAS unless told."""
    from meshsmooth.io.mesh_readers import file_frame, load_mesh

    m = sample_mesh()
    lps = mesh_to_bytes(m, "stl", frame="LPS")
    slicer = b"3D Slicer output. SPACE=LPS".ljust(80, b" ") + lps[80:]
    back = load_mesh(slicer, fmt="stl")
    assert back.meta["frame_in"] == "LPS"
    assert np.allclose(np.sort(back.vertices, 0), np.sort(m.vertices, 0), atol=1e-4)
    untagged = bytes(80) + lps[80:]
    assert file_frame(untagged, "stl") is None
    plain = load_mesh(untagged, fmt="stl")
    assert plain.meta["frame_in"] == "RAS" and plain.meta["frame_source"] == "default"
    assert np.allclose(
        np.sort(load_mesh(untagged, fmt="stl", frame="LPS").vertices, 0), np.sort(m.vertices, 0), atol=1e-4
    )
    # ASCII STL and OBJ written elsewhere: the first line / the leading comments.
    ascii_stl = (
        b"solid x SPACE=LPS\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\n"
        b"vertex 0 1 0\nendloop\nendfacet\nendsolid x\n"
    )
    assert file_frame(ascii_stl, "stl") == "LPS"
    obj = b"# made by hand\n# SPACE=RAS\nv 0 0 0\nv 1 0 0\nv 0 1 0\n# SPACE=LPS\nf 1 2 3\n"
    assert file_frame(obj, "obj") == "RAS"  # only the comments before the first statement count
    with pytest.raises(ParameterError, match="expected 'RAS', 'LPS' or None"):
        load_mesh(lps, fmt="stl", frame="XYZ")


@pytest.mark.parametrize("kind", ["stl-binary", "stl-ascii", "ply"])
def test_files_written_as_3d_slicer_writes_them_load_in_their_frame(tmp_path, kind):
    """VTK's writers with the tag 3D Slicer gives them (header / comment "SPACE=LPS")."""
    vtk = pytest.importorskip("vtk")
    from vtk.util.numpy_support import vtk_to_numpy

    from meshsmooth.io.mesh_readers import load_mesh

    src = vtk.vtkSphereSource()
    src.SetCenter(10.0, -20.0, 30.0)
    src.Update()
    path = tmp_path / f"model.{kind[:3]}"
    if kind.startswith("stl"):
        writer = vtk.vtkSTLWriter()
        writer.SetHeader("3D Slicer output. SPACE=LPS")
    else:
        writer = vtk.vtkPLYWriter()
        writer.AddComment("SPACE=LPS")
    writer.SetFileName(str(path))
    writer.SetInputData(src.GetOutput())
    writer.SetFileTypeToASCII() if kind == "stl-ascii" else writer.SetFileTypeToBinary()
    writer.Write()
    m = load_mesh(path)
    assert m.meta["frame_in"] == "LPS" and m.meta["frame_source"] == "file"
    lps = vtk_to_numpy(src.GetOutput().GetPoints().GetData()).astype(float)
    assert np.allclose(m.vertices.mean(axis=0), lps.mean(axis=0) * [-1, -1, 1], atol=1e-4)


@pytest.mark.parametrize("seed", range(40))
def test_binary_stl_has_trimesh_s_bytes_after_the_header(seed):
    """The STL writer is NumPy; trimesh's exporter is the reference, degenerate faces included
    (their normal is zero), over scales from 1e-8 mm to 1e3 mm."""
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(3, 300)), int(rng.integers(0, 600))
    v = rng.normal(size=(n, 3)) * 10 ** rng.uniform(-8, 3)
    f = rng.integers(0, n, size=(m, 3))
    f[: m // 4, 1] = f[: m // 4, 0]
    ours = mesh_to_bytes(Mesh(v, f, name="x"), "stl")
    ref = bytes(trimesh.exchange.stl.export_stl(trimesh.Trimesh(v, f, process=False)))
    assert len(ours) == len(ref) == 84 + 50 * m
    assert ours[80:] == ref[80:]
    assert not ours.startswith(b"solid")
