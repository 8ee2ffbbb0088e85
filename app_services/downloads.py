"""What the Export page offers: mesh files (OBJ / STL / PLY, RAS or LPS), a zip of them, ``metrics.json``.

Everything is made in memory: nothing is written to disk.
"""

from __future__ import annotations

import io
import zipfile

import meshsmooth as ms
from meshsmooth.batch import dump_json
from meshsmooth.core import output_filename

__all__ = ["MIME_TYPES", "output_filename", "mesh_bytes", "export_record", "zip_bytes"]

#: MIME type of each export format.
MIME_TYPES = {"stl": "model/stl", "obj": "model/obj", "ply": "application/octet-stream"}


def mesh_bytes(mesh, fmt: str, frame: str) -> bytes:
    """The mesh file (:func:`meshsmooth.export`) in format ``fmt`` and coordinate frame ``frame`` (RAS or LPS)."""
    return ms.export(mesh, fmt, frame=frame)


def export_record(volume, schema_key: str, settings: tuple, notes) -> dict:
    """The ``metrics.json`` record of the current meshes, as the CLI writes it, without their metrics
    (``"meshes"`` is left empty for the page to fill).

    ``settings`` is ``(method, iterations, params, multilabel, min_component_voxels)`` as
    :func:`app_services.current_pairs` returns it; the record also says which header
    transform placed the voxels (:func:`meshsmooth.placement_record`) and the notes of
    the load and of the smoothing.
    """
    method, iterations, params, multilabel, min_voxels = settings
    return {
        "case": volume.name,
        "schema": schema_key,
        "settings": {
            "method": method,
            "iterations": iterations,
            "params": dict(params),
            "multilabel": multilabel,
            "min_component_voxels": min_voxels,
        },
        "volume": {**ms.placement_record(volume), "threshold": volume.meta.get("threshold")},
        "meshes": {},
        "notes": list(volume.meta.get("warnings", ())) + list(notes),
    }


def zip_bytes(case: str, meshes: dict, fmt: str, frame: str, record: dict) -> bytes:
    """A zip (in memory) of one file per mesh, named ``<case>_<label>.<fmt>``, plus ``metrics.json``
    (``record`` with the file of each mesh and the frame; :func:`meshsmooth.batch.dump_json`)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        files = {}
        for name, mesh in meshes.items():
            fname = output_filename(case, name, fmt)
            zf.writestr(fname, mesh_bytes(mesh, fmt, frame))
            files[name] = fname
        zf.writestr("metrics.json", dump_json({**record, "files": files, "frame": frame}))
    return buf.getvalue()
