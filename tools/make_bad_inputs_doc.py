"""Every bad input tried, and what the user sees: the source of ``docs/bad_inputs.md``.

Each case is run through the three front doors (the API ``load_labels``, the CLI
``meshsmooth run FILE --out DIR``, the app's Load page through
``streamlit.testing.v1.AppTest``) and the exact messages are collected. The
tests in ``tests/test_reliability.py`` check every outcome (error class, exit
status, one stderr line, nothing in ``--out``) and that ``docs/bad_inputs.md``
equals :func:`render` (regenerate it with ``python3 tools/make_bad_inputs_doc.py``).
"""

from __future__ import annotations

import contextlib
import functools
import gzip
import hashlib
import io
import json
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from tests.helpers_nifti import nifti_bytes, nifti_with_transforms, set_header_field  # noqa: E402

DOC_PATH = ROOT / "docs" / "bad_inputs.md"
LOAD_RESULTS = ROOT / "benchmarks" / "results" / "bench_load.json"
#: The gzip-bomb case lowers the decompression cap to this, so the test stays small.
BOMB_CAP = 16 << 20


def small_labels() -> np.ndarray:
    lab = np.zeros((8, 9, 10), np.uint8)
    lab[2:5, 3:6, 4:8] = 1
    lab[5:7, 3:6, 4:8] = 2
    return lab


@dataclass(frozen=True)
class BadNifti:
    """One bad label-map file: its bytes, the name it is uploaded under, what must come out."""

    key: str
    title: str
    filename: str
    make: object  # () -> bytes
    error: str  # name of the meshsmooth.core.errors class expected
    words: str  # a phrase the message must contain
    cap: int | None = None  # max_bytes for the loader (the bomb only)


def _raw() -> bytes:
    return nifti_bytes(small_labels(), gz=False)


def _gz(raw: bytes) -> bytes:
    return gzip.compress(raw, mtime=0)


def _with_data(arr, dtype=None) -> bytes:
    return nifti_bytes(arr, dtype=dtype)


def _nan():
    a = small_labels().astype(np.float32)
    a[0, 0, 0] = np.nan
    a[1, 1, 1] = np.nan
    return _with_data(a)


def _inf():
    a = small_labels().astype(np.float32)
    a[1, 1, 1] = np.inf
    return _with_data(a)


def _prob():
    a = small_labels().astype(np.float32) * 0.45
    a[a > 0] += 0.1 * np.random.default_rng(3).random(int((a > 0).sum()))
    return _with_data(a.astype(np.float32))


def _affine_header(**fields) -> bytes:
    raw = _raw()
    for k, v in fields.items():
        raw = set_header_field(raw, k, v)
    return _gz(set_header_field(raw, "qform_code", 0))


def _bomb() -> bytes:
    # A valid NIfTI header followed by 40 MiB of zeros: 40 KiB compressed.
    return gzip.compress(_raw()[:352] + b"\0" * (40 << 20), mtime=0)


NIFTI_CASES = [
    BadNifti("empty", "zero bytes", "empty.nii.gz", lambda: b"", "InputFileError", "empty"),
    BadNifti(
        "random",
        "random bytes named .nii.gz",
        "random.nii.gz",
        lambda: np.random.default_rng(0).bytes(5000),
        "InputFileError",
        "not a NIfTI",
    ),
    BadNifti(
        "random_gzip_magic",
        "random bytes after the gzip magic",
        "noise.nii.gz",
        lambda: b"\x1f\x8b" + np.random.default_rng(1).bytes(3000),
        "InputFileError",
        "gzip",
    ),
    BadNifti(
        "truncated_gz",
        "truncated .nii.gz (first half)",
        "cut.nii.gz",
        lambda: _gz(_raw())[: len(_gz(_raw())) // 2],
        "InputFileError",
        "truncated",
    ),
    BadNifti(
        "truncated_nii",
        "truncated .nii (last 100 bytes missing)",
        "cut.nii",
        lambda: _raw()[:-100],
        "InputFileError",
        "truncated",
    ),
    BadNifti(
        "gzip_not_nifti",
        "a valid gzip that is not NIfTI (text)",
        "notes.nii.gz",
        lambda: gzip.compress(b"patient notes " * 100, mtime=0),
        "InputFileError",
        "not a NIfTI",
    ),
    BadNifti(
        "analyze",
        "an ANALYZE/.hdr header (magic ni1)",
        "pair.nii",
        lambda: set_header_field(_raw(), "magic", b"ni1"),
        "InputFileError",
        ".hdr/.img",
    ),
    BadNifti(
        "inner_offset",
        "vox_offset inside the header (200)",
        "offset.nii.gz",
        lambda: _gz(set_header_field(_raw(), "vox_offset", 200)),
        "InputFileError",
        "inside its 352-byte header",
    ),
    BadNifti(
        "enormous",
        "header declaring 4000 x 4000 x 4000 voxels",
        "huge.nii.gz",
        lambda: _gz(set_header_field(_raw(), "dim", [3, 4000, 4000, 4000, 1, 1, 1, 1])),
        "ResourceLimitError",
        "before reading the data",
    ),
    BadNifti(
        "bomb",
        "gzip bomb (40 MiB of zeros in 40 KiB; cap lowered to 16 MiB)",
        "bomb.nii.gz",
        _bomb,
        "ResourceLimitError",
        "while decompressing",
        cap=BOMB_CAP,
    ),
    BadNifti("2d", "2D image", "slice.nii.gz", lambda: _with_data(small_labels()[:, :, 0]), "LabelMapError", "2D"),
    BadNifti(
        "4d",
        "4D image with 3 volumes",
        "series.nii.gz",
        lambda: _with_data(np.stack([small_labels()] * 3, -1)),
        "LabelMapError",
        "3 volumes",
    ),
    BadNifti(
        "complex",
        "complex-valued data",
        "complex.nii.gz",
        lambda: _with_data(small_labels().astype(np.complex64)),
        "LabelMapError",
        "complex64",
    ),
    BadNifti("nan", "NaN voxels", "nan.nii.gz", _nan, "LabelMapError", "NaN"),
    BadNifti("inf", "infinite voxels", "inf.nii.gz", _inf, "LabelMapError", "infinite"),
    BadNifti(
        "probability", "non-integer labels (a probability map)", "prob.nii.gz", _prob, "LabelMapError", "threshold"
    ),
    BadNifti(
        "negative",
        "negative labels",
        "neg.nii.gz",
        lambda: _with_data(small_labels().astype(np.int16) - 1),
        "LabelMapError",
        "negative",
    ),
    BadNifti(
        "background",
        "all background",
        "blank.nii.gz",
        lambda: _with_data(np.zeros((8, 9, 10), np.uint8)),
        "EmptyLabelError",
        "no foreground",
    ),
    BadNifti(
        "singular",
        "singular affine (a zero row)",
        "flat.nii.gz",
        lambda: _affine_header(srow_z=[0, 0, 0, 0]),
        "AffineError",
        "singular",
    ),
    BadNifti(
        "rank2",
        "non-invertible affine (two equal rows)",
        "rank2.nii.gz",
        lambda: _affine_header(srow_y=[1, 0, 0, 0], srow_x=[1, 0, 0, 0]),
        "AffineError",
        "singular",
    ),
    BadNifti(
        "nan_affine",
        "NaN in the affine",
        "nanaff.nii.gz",
        lambda: _affine_header(srow_x=[1, 0, 0, np.nan]),
        "AffineError",
        "NaN",
    ),
    BadNifti(
        "zero_pixdim",
        "a voxel size of 0 and no sform",
        "pixdim.nii.gz",
        lambda: _gz(
            set_header_field(
                set_header_field(set_header_field(_raw(), "pixdim", [1, 0, 1, 1, 1, 1, 1, 1]), "sform_code", 0),
                "qform_code",
                0,
            )
        ),
        "AffineError",
        "voxel sizes (pixdim) 0 x 1 x 1",
    ),
    BadNifti(
        "inf_affine",
        "infinite affine entry",
        "infaff.nii.gz",
        lambda: _affine_header(srow_y=[0, np.inf, 0, 0]),
        "AffineError",
        "infinite",
    ),
]


# ----------------------------------------------------------------------------- front doors
def api_outcome(case: BadNifti) -> tuple[str, str]:
    """(error class name, message) of ``load_labels`` on the case's bytes (``("", "")`` if it loads)."""
    from meshsmooth.core.errors import MeshsmoothError
    from meshsmooth.io.nifti import load_labels

    kwargs = {"max_bytes": case.cap} if case.cap else {}
    try:
        load_labels(case.make(), **kwargs)
    except MeshsmoothError as exc:
        return type(exc).__name__, str(exc)
    return "", ""


@contextlib.contextmanager
def _loader_cap(cap: int | None):
    """Lower ``load_labels``' default ``max_bytes`` (for the bomb through the CLI and the app)."""
    from meshsmooth.io import nifti as nifti

    if cap is None:
        yield
        return
    old = dict(nifti.load_labels.__kwdefaults__)
    nifti.load_labels.__kwdefaults__["max_bytes"] = cap
    try:
        yield
    finally:
        nifti.load_labels.__kwdefaults__.clear()
        nifti.load_labels.__kwdefaults__.update(old)


def cli_outcome(case: BadNifti) -> dict:
    """Run ``meshsmooth run FILE --out DIR`` in this process; exit status, stderr lines, files in --out."""
    from meshsmooth.cli.commands import main

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / case.filename
        path.write_bytes(case.make())
        out = Path(tmp) / "out"
        err, std = io.StringIO(), io.StringIO()
        with _loader_cap(case.cap), contextlib.redirect_stderr(err), contextlib.redirect_stdout(std):
            rc = main(["run", str(path), "--out", str(out), "--quiet"])
        written = sorted(p.name for p in out.rglob("*")) if out.exists() else []
    lines = [ln for ln in err.getvalue().splitlines() if ln.strip()]
    return {"rc": rc, "stderr": lines, "stdout": std.getvalue(), "written": written}


def app_outcome(case: BadNifti) -> list[str]:
    """``st.error`` texts of the app's Load page with the case's bytes injected as an upload."""
    from streamlit.testing.v1 import AppTest

    import app_state as S

    data = case.make()
    at = AppTest.from_file(str(ROOT / "pages" / "load.py"), default_timeout=60)
    at.session_state[S.SOURCE] = S.UPLOAD
    at.session_state[S.UPLOAD_NAME] = case.filename
    at.session_state[S.UPLOAD_BYTES] = data
    at.session_state[S.UPLOAD_DIGEST] = hashlib.sha256(data).hexdigest() + f":{case.cap}"
    with _loader_cap(case.cap):
        at.run()
    if at.exception:
        return [f"EXCEPTION: {e.message}" for e in at.exception]
    return [e.value for e in at.error]


def app_available() -> bool:
    return (ROOT / "pages" / "load.py").exists() and (ROOT / "app_state.py").exists()


@functools.cache
def nifti_outcomes() -> dict:
    """``{key: {"api": (cls, msg), "cli": {...}, "app": [...] or None}}`` for every case (computed once)."""
    out = {}
    with _quiet_streamlit():
        for case in NIFTI_CASES:
            out[case.key] = {
                "api": api_outcome(case),
                "cli": cli_outcome(case),
                "app": app_outcome(case) if app_available() else None,
            }
    return out


@contextlib.contextmanager
def _quiet_streamlit():
    import logging

    logger = logging.getLogger("streamlit")
    old = logger.level
    logger.setLevel(logging.ERROR)
    try:
        yield
    finally:
        logger.setLevel(old)


# ----------------------------------------------------------------------------- unusual but odd: schema
def schema_fallback_note() -> str:
    """What the user is told when labels lie outside every BraTS convention (labels 1, 5, 7)."""
    from meshsmooth.core.labels import detect_schema
    from meshsmooth.core.volume import LabelVolume

    lab = np.zeros((10, 10, 10), np.uint8)
    lab[2:4, 2:4, 2:4] = 1
    lab[5:7, 5:7, 5:7] = 5
    lab[2:4, 6:8, 6:8] = 7
    return detect_schema(LabelVolume(lab, np.eye(4), name="odd")).reason


# ----------------------------------------------------------------------------- unusual but odd: transforms
def transform_outcomes() -> list:
    """``(title, outcome)`` of label maps whose header transforms tools read differently:
    the warnings of ``load_labels`` (``meta['warnings']``; the same text in the run's
    notes and on the Load page), or its error."""
    from meshsmooth.core.errors import MeshsmoothError
    from meshsmooth.io.nifti import load_labels

    base = np.diag([-1.0, -1.0, 1.0, 1.0])
    moved = base.copy()
    moved[0, 3] = 2.0
    c, s_ = np.cos(np.radians(10)), np.sin(np.radians(10))
    rotated = base.copy()
    rotated[:3, :3] = np.array([[c, -s_, 0], [s_, c, 0], [0, 0, 1]]) @ base[:3, :3]
    sheared = base.copy()
    sheared[0, 1] = 0.2
    scaled = base.copy()
    scaled[:3, :3] *= 1.5
    cases = [
        ("sform (code 2, aligned) = the qform (code 1) moved 2 mm", (moved, 2, base, 1)),
        ("sform (code 1) rotated 10 degrees from the qform (code 1)", (rotated, 1, base, 1)),
        ("no transform (sform and qform codes 0)", (None, 0, None, 0)),
        ("sform with shear, no qform", (sheared, 1, None, 0)),
        ("sform of 1.5 mm voxels, pixdim 1 mm", (scaled, 1, None, 0, [1.0, 1.0, 1.0])),
        ("qform only, a negative pixdim", (None, 0, base, 1, [-1.0, 1.0, 1.0])),
    ]
    out = []
    for title, args in cases:
        try:
            warnings = load_labels(nifti_with_transforms(small_labels(), *args)).meta["warnings"]
            out.append((title, " / ".join(warnings) or "(no warning)"))
        except MeshsmoothError as exc:
            out.append((title, f"`{type(exc).__name__}`: {exc}"))
    return out


# ----------------------------------------------------------------------------- uploaded meshes
def _sphere():
    import trimesh

    s = trimesh.creation.icosphere(2, radius=10.0)
    return np.asarray(s.vertices), np.asarray(s.faces)


def _obj(v, f) -> bytes:
    lines = [f"v {float(x)!r} {float(y)!r} {float(z)!r}" for x, y, z in v] + [
        f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f
    ]
    return ("\n".join(lines) + "\n").encode()


def mesh_cases() -> dict:
    """``{key: (title, bytes, fmt)}`` of broken or odd uploaded meshes."""
    from meshsmooth.core.mesh import Mesh
    from meshsmooth.io.mesh_writers import export

    v, f = _sphere()
    nan_v = v.copy()
    nan_v[5] = np.nan
    two = np.r_[v, v + [30.0, 0, 0]]
    two_f = np.r_[f, f + len(v)]
    # Two spheres sharing one edge: glue the second's vertices 0,1 onto the first's edge (0,1).
    e = f[0, :2]
    shifted = v + [20.0, 0, 0]
    glued_v = np.r_[v, shifted]
    glued_f = np.r_[f, f + len(v)]
    e2 = f[0, :2] + len(v)
    glued_v[e2] = v[e]
    return {
        "mesh_empty": ("empty file", b"", "stl"),
        "mesh_no_faces": ("OBJ with vertices but no faces", _obj(v, f[:0]), "obj"),
        "mesh_bad_index": ("face index past the last vertex", _obj(v, f)[:-1] + b"\nf 1 2 999\n", "obj"),
        "mesh_nan": ("a NaN vertex", _obj(nan_v, f), "obj"),
        "mesh_garbage_stl": ("random bytes named .stl", np.random.default_rng(4).bytes(1000), "stl"),
        "mesh_degenerate": (
            "degenerate faces (repeated vertex, zero area)",
            _obj(np.r_[v, [(v[0] + v[1]) / 2]], np.r_[f, [[0, 0, 1], [0, 1, len(v)]]]),
            "obj",
        ),
        "mesh_duplicate": ("every face twice", _obj(v, np.r_[f, f]), "obj"),
        "mesh_two_sided": ("a triangle present with both windings", _obj(v, np.r_[f, f[:1, ::-1]]), "obj"),
        "mesh_inward": ("all faces wound inward", export(Mesh(v, f[:, ::-1]), "ply"), "ply"),
        "mesh_mixed_winding": (
            "a third of the faces flipped",
            _obj(v, np.where(np.arange(len(f))[:, None] % 3 == 0, f[:, ::-1], f)),
            "obj",
        ),
        "mesh_nonmanifold": (
            "two spheres sharing one edge (4 faces on it)",
            export(Mesh(glued_v, glued_f), "stl"),
            "stl",
        ),
        "mesh_open": ("open boundary (a sphere with 10 faces cut away)", _obj(v, f[10:]), "obj"),
        "mesh_stl_soup": ("binary STL (triangle soup, two spheres)", export(Mesh(two, two_f), "stl"), "stl"),
    }


@functools.cache
def mesh_outcomes() -> dict:
    """``{key: (title, "refused"|"repaired"|"accepted", message)}`` of :func:`meshsmooth.io.mesh_readers.load_mesh`."""
    from meshsmooth.core.errors import MeshsmoothError
    from meshsmooth.io.mesh_readers import load_mesh

    out = {}
    for key, (title, data, fmt) in mesh_cases().items():
        try:
            m = load_mesh(data, fmt=fmt, name=key)
        except MeshsmoothError as exc:
            out[key] = (title, "refused", f"{type(exc).__name__}: {exc}")
            continue
        rep = m.meta["repair"]
        text = "; ".join(rep["actions"] + [f"warning: {w}" for w in rep["warnings"]]) or "nothing to repair"
        status = "repaired" if rep["actions"] else ("accepted with a warning" if rep["warnings"] else "accepted")
        out[key] = (title, status, text)
    return out


# ----------------------------------------------------------------------------- smoothing parameters
PARAM_CASES = [
    ("iterations -1", "taubin", {"iterations": -1}),
    ("iterations 10^6", "taubin", {"iterations": 10**6}),
    ("iterations 2.5", "taubin", {"iterations": 2.5}),
    ("lam 0", "taubin", {"lam": 0.0}),
    ("lam -0.2", "taubin", {"lam": -0.2}),
    ("lam NaN", "taubin", {"lam": float("nan")}),
    ("mu -0.4 with lam 0.5 (mu >= -lam)", "taubin", {"lam": 0.5, "mu": -0.4}),
    ("mu = -lam", "taubin", {"lam": 0.5, "mu": -0.5}),
    ("mu positive", "taubin", {"mu": 0.3}),
    ("w_cross 1.5", "label_aware_taubin", {"w_cross": 1.5}),
    ("w_cross -0.1", "label_aware_taubin", {"w_cross": -0.1}),
    ("pass_band 0", "windowed_sinc", {"pass_band": 0.0}),
    ("unknown method", "gaussian", {}),
    ("unknown parameter", "taubin", {"sigma": 1.0}),
]


@functools.cache
def param_outcomes() -> dict:
    """``{title: (error class, message)}`` of ``meshsmooth.smoothing.methods.smooth`` on a small sphere."""
    from meshsmooth.core.errors import MeshsmoothError
    from meshsmooth.smoothing.methods import smooth

    v, f = _sphere()
    out = {}
    for title, method, params in PARAM_CASES:
        p = dict(params)
        iterations = p.pop("iterations", 5)
        if method == "label_aware_taubin":
            p["vertex_labels"] = np.ones(len(v), np.int64)
        try:
            smooth(v, f, method=method, iterations=iterations, **p)
        except MeshsmoothError as exc:
            out[title] = (type(exc).__name__, str(exc))
        else:
            out[title] = ("", "accepted")
    return out


# ----------------------------------------------------------------------------- names
NAME_CASES = [
    "../../etc/passwd.nii.gz",
    "C:\\Users\\dr x\\scan 01.nii.gz",
    "résumé (copy).nii.gz",
    "..nii.gz",
    "<script>alert(1)</script>.nii.gz",
    "a" * 300 + ".nii.gz",
    "\x00\x1b[31m.nii.gz",
]


def name_outcomes() -> list:
    """``[(upload name, case name, exported file name)]`` after sanitising."""
    from meshsmooth.core.naming import case_name_from_filename, output_filename

    return [
        (n, case_name_from_filename(n), output_filename(case_name_from_filename(n), "whole tumor/../x", "stl"))
        for n in NAME_CASES
    ]


# ----------------------------------------------------------------------------- rendering
def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _load_section() -> list:
    if not LOAD_RESULTS.exists():
        return [
            "",
            "## Server load",
            "",
            f"No figures yet: run `python3 benchmarks/bench_load.py` (writes {LOAD_RESULTS.relative_to(ROOT)}).",
        ]
    res = json.loads(LOAD_RESULTS.read_text())
    lines = ["", "## Server load", "", f"Measured by `{res['command']}` on {res['machine']} ({res['date']}).", ""]
    lines += ["| measurement | value |", "|---|---|"]
    for k, v in res["figures"].items():
        lines.append(f"| {_cell(k)} | {_cell(v)} |")
    return lines


def expected_cli_line(case: BadNifti, api_message: str) -> str:
    """The CLI's stderr line: the API message, naming the file instead of "uploaded file"."""
    return "meshsmooth: error: " + api_message.replace("uploaded file", case.filename, 1)


def expected_app_error(case: BadNifti, api_message: str) -> str:
    """The Load page's error box: the file's name, then the API message."""
    return f"Could not load {case.filename}: {api_message}"


def render() -> str:
    """The Markdown of ``docs/bad_inputs.md``."""
    nifti = nifti_outcomes()
    lines = [
        "# Bad inputs and what the user sees",
        "",
        "Generated by `python3 tools/make_bad_inputs_doc.py` from the cases in that file; "
        "`tests/test_reliability.py` checks every outcome and that this file is up to date. "
        "Messages are exact.",
        "",
        "## Label maps (NIfTI)",
        "",
        "API: `meshsmooth.io.nifti.load_labels(bytes)` raises the class shown (all subclass `MeshsmoothError` and "
        "`ValueError` or `MemoryError`). CLI: `meshsmooth run FILE --out DIR` prints `meshsmooth: error: "
        "<message>` as its only stderr line (naming the file where the table says 'uploaded file'), "
        "exits with status 2 and writes nothing into DIR. "
        "App: the Load page shows `Could not load <name>: <message>` in an error box.",
        "",
        "| input | error | message (API, CLI and app) |",
        "|---|---|---|",
    ]
    for case in NIFTI_CASES:
        cls, msg = nifti[case.key]["api"]
        lines.append(f"| {_cell(case.title)} (`{case.filename}`) | `{cls}` | {_cell(msg)} |")
    lines += [
        "",
        "Where the CLI or app text differs from `meshsmooth: error: <API message>` / "
        "`Could not load <file>: <API message>`, it is listed here:",
        "",
    ]
    diffs = []
    for case in NIFTI_CASES:
        o = nifti[case.key]
        msg = o["api"][1]
        if o["cli"]["stderr"] != [expected_cli_line(case, msg)] or o["cli"]["rc"] != 2 or o["cli"]["written"]:
            diffs.append(
                f"- {case.title}: CLI exit {o['cli']['rc']}, stderr {o['cli']['stderr']!r}, "
                f"wrote {o['cli']['written']!r}"
            )
        if o["app"] is not None and o["app"] != [expected_app_error(case, msg)]:
            diffs.append(f"- {case.title}: app shows {o['app']!r}")
    lines += diffs or ["- none: every CLI and app message is the API message."]
    lines += [
        "",
        "## Valid but unusual label maps",
        "",
        "Labels outside every BraTS convention (here 1, 5, 7) are meshed as generic labels; "
        "the run's notes (CLI `note:` line, `metrics.json` `notes`) and the app's schema caption say:",
        "",
        f"> {schema_fallback_note()}",
        "",
        "Header transforms that tools read differently (`meshsmooth.io.nifti_transforms`): nibabel's rule "
        "(meshsmooth's default) against ITK's (3D Slicer's). The warning is in `meta['warnings']`, the run's "
        "notes and on the Load page, which then offers the transform to use (`affine=`, `--affine`):",
        "",
        "| header | what the user is told |",
        "|---|---|",
    ]
    for title, outcome in transform_outcomes():
        lines.append(f"| {_cell(title)} | {_cell(outcome)} |")
    lines += [""]
    lines += [
        "## Uploaded meshes (`meshsmooth.io.mesh_readers.load_mesh`)",
        "",
        "| input | outcome | message or repair report |",
        "|---|---|---|",
    ]
    for _key, (title, status, text) in mesh_outcomes().items():
        lines.append(f"| {_cell(title)} | {status} | {_cell(text)} |")
    lines += [
        "",
        "## Smoothing parameters (`meshsmooth.smoothing.methods.smooth`)",
        "",
        "| parameters | error | message |",
        "|---|---|---|",
    ]
    for title, (cls, msg) in param_outcomes().items():
        lines.append(f"| {_cell(title)} | `{cls or '-'}` | {_cell(msg)} |")
    lines += [
        "",
        "## Upload names (`meshsmooth.core.naming`)",
        "",
        "| upload name | case name | exported mesh file (label `whole tumor/../x`) |",
        "|---|---|---|",
    ]
    for raw, case, fname in name_outcomes():
        lines.append(f"| `{_cell(ascii(raw)[1:-1])}` | `{case}` | `{fname}` |")
    lines += _load_section()
    return "\n".join(lines) + "\n"


def main() -> int:
    DOC_PATH.parent.mkdir(parents=True, exist_ok=True)
    DOC_PATH.write_text(render())
    print(f"wrote {DOC_PATH.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
