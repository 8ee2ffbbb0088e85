"""Every format round-trips; LPS flips x and y; names are sanitised; writes are atomic."""

import numpy as np
import pytest
import trimesh

from meshsmooth.errors import ParameterError
from meshsmooth.export import export, mesh_to_bytes, write_atomic
from meshsmooth.mesh import Mesh
from meshsmooth.naming import case_name_from_filename, output_filename, sanitize_name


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


@pytest.mark.parametrize("raw, clean", [
    ("../../etc/passwd", "passwd"), ("C:\\Users\\x\\scan 1.nii.gz", "scan_1.nii.gz"),
    ("Pätient (2).nii", "Patient_2_.nii"), ("...", "case"), ("", "case"), ("a/b/../..", "case"),
])
def test_sanitize(raw, clean):
    assert sanitize_name(raw) == clean


def test_output_and_case_names():
    assert case_name_from_filename("BraTS-GLI-00001-000-seg.nii.gz") == "BraTS-GLI-00001-000-seg"
    assert output_filename("../x y", "whole tumor", "STL") == "x_y_whole_tumor.stl"
    assert output_filename("c", "a/..", "stl") == "c_mesh.stl"  # nothing left of the name
