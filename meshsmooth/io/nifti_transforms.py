"""Which voxel-to-world transform a NIfTI header gives, in nibabel's and in ITK's rules.

A NIfTI-1/2 header can hold two transforms, the sform (a general affine, with a
code saying what it maps to) and the qform (a rotation stored as a quaternion,
the voxel sizes and an offset), or neither. Tools pick differently:

* nibabel (so meshsmooth by default) takes the sform if its code is > 0, else
  the qform if its code is > 0, else a centred grid of the voxel sizes with the
  first voxel axis reversed (``header.get_base_affine()``). FSL too prefers the
  sform.
* ITK 5.2 and later, so 3D Slicer, ITK-SNAP and SimpleITK
  (``itk::NiftiImageIO::SetImageIOOrientationFromNIfTI``), take the sform only
  where it has no shear and either there is no qform, or the sform's code is 1
  (scanner), or the two agree to 1e-4; otherwise the qform. They then keep only
  the chosen matrix's directions and read the voxel sizes from ``pixdim``
  (reversing an axis whose ``pixdim`` is negative), and with neither transform
  they put the first voxel at the origin with identity directions in LPS. Where neither rule gives
  a transform without shear, ITK refuses the file.

So one file can be placed in two places: an sform of code 2 (aligned, what SPM
and FSL registration write) that differs from a code-1 qform is used by
meshsmooth and ignored by 3D Slicer. :func:`transform_choices` gives every
transform the header defines and the warnings a user of both tools needs;
:func:`meshsmooth.io.nifti.load_labels` (``affine=``) lets them pick one.

All transforms here map voxel indices (i, j, k) to RAS+ world millimetres.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from meshsmooth.core.errors import AffineError, ParameterError

__all__ = [
    "AFFINE_CHOICES",
    "DISAGREE_MM",
    "TransformChoices",
    "check_affine_choice",
    "transform_choices",
    "itk_transform",
    "max_apart",
]

#: Values of ``load_labels(affine=...)`` and of the CLI's ``--affine``.
AFFINE_CHOICES = ("auto", "sform", "qform", "itk")

#: Transforms that place some voxel centre of the volume further apart than this
#: (mm) are reported as disagreeing: float32 storage of one transform as both
#: (dcm2niix, ITK's writer) differs by ~1e-4 mm, a voxel is ~1 mm.
DISAGREE_MM = 0.01

_CODES = {1: "scanner", 2: "aligned", 3: "Talairach", 4: "MNI 152", 5: "template"}


def check_affine_choice(choice: str) -> None:
    """Raise :class:`ParameterError` unless ``choice`` is one of :data:`AFFINE_CHOICES`."""
    if choice not in AFFINE_CHOICES:
        raise ParameterError(f"affine must be one of {', '.join(AFFINE_CHOICES)}; got {choice!r}")


def _code_name(code: int) -> str:
    return f"code {code}, {_CODES[code]}" if code in _CODES else f"code {code}"


def _orthonormal_without_skew(m: np.ndarray) -> bool:
    """ITK's test of the sform: an affine bottom row and orthonormal column directions (1e-4)."""
    if not np.allclose(m[3], [0.0, 0.0, 0.0, 1.0], atol=0.0, rtol=0.0):
        return False
    r = m[:3, :3]
    norms = np.linalg.norm(r, axis=0)
    if np.any(norms == 0) or not np.all(np.isfinite(norms)):
        return False
    u = r / norms
    return bool(np.all(np.abs(u @ u.T - np.eye(3)) <= 1e-4))


def _elementwise_similar(a: np.ndarray, b: np.ndarray) -> bool:
    """ITK's first test of "sform and qform agree": 1e-5 per element of the 3 x 3 part,
    1e-7 in all on the offsets and on the bottom rows."""
    return bool(
        np.all(np.abs(a[:3, :3] - b[:3, :3]) <= 1e-5)
        and np.abs(a[:3, 3] - b[:3, 3]).sum() <= 1e-7
        and np.abs(a[3] - b[3]).sum() <= 1e-7
    )


def _svd_similar(a: np.ndarray, b: np.ndarray) -> bool:
    """ITK's second test: the same rotation (left singular vectors), spacings, offsets
    and bottom rows to 1e-4."""
    ua, sa, _ = np.linalg.svd(a[:3, :3])
    ub, sb, _ = np.linalg.svd(b[:3, :3])
    rot = ua @ np.linalg.inv(ub)
    return bool(
        np.all(np.abs(rot - np.eye(3)) <= 1e-4)
        and np.all(np.abs(sa - sb) <= 1e-4)
        and np.all(np.abs(a[:3, 3] - b[:3, 3]) <= 1e-4)
        and np.all(np.abs(a[3] - b[3]) <= 1e-4)
    )


def itk_transform(sform, sform_code: int, qform, qform_code: int, pixdim) -> tuple:
    """The voxel-to-RAS transform ITK-based tools (3D Slicer) build from a NIfTI header.

    Parameters
    ----------
    sform, qform : (4, 4) float or None
        The header's transforms (nibabel ``header.get_sform()`` / ``get_qform()``), RAS mm.
    sform_code, qform_code : int
    pixdim : (3,) float
        Voxel sizes from the header (``pixdim[1:4]``, signed), mm.

    Returns
    -------
    affine : (4, 4) float or None
        None where ITK refuses the file (no transform without shear).
    source : str
        ``"sform"``, ``"qform"``, ``"none"`` (both codes 0) or the reason ITK refuses.
    """
    # ITK's voxel sizes are |pixdim| (0 read as 1), and a negative pixdim reverses that
    # axis's direction (measured with SimpleITK 2.5 / ITK 5.4): a signed scale per axis.
    spacing = np.asarray(pixdim, dtype=np.float64)
    spacing = np.where(spacing != 0, spacing, 1.0)
    if sform_code <= 0 and qform_code <= 0:
        return np.diag([-spacing[0], -spacing[1], spacing[2], 1.0]), "none"
    s = np.asarray(sform, dtype=np.float64) if sform is not None else None
    q = np.asarray(qform, dtype=np.float64) if qform is not None else None
    prefer_sform = s is not None and q is not None and _elementwise_similar(s, q)
    if sform_code > 0 and _orthonormal_without_skew(s):
        if qform_code <= 0 or sform_code == 1:
            prefer_sform = True
        else:
            prefer_sform = _svd_similar(s, q)
    if prefer_sform:
        chosen, source = s, "sform"
    elif qform_code > 0:
        chosen, source = q, "qform"
    else:
        return None, "its sform has shear (ITK reads only orthonormal directions) and it has no qform"
    r = chosen[:3, :3]
    out = np.eye(4)
    # A zero column (a zero voxel size in a broken header) gives nan here, quietly: such an
    # affine is refused by name where it is asked for (zero voxel sizes) and warns of nothing.
    with np.errstate(invalid="ignore", divide="ignore"):
        out[:3, :3] = r / np.linalg.norm(r, axis=0) * spacing
    out[:3, 3] = chosen[:3, 3]
    return out, source


def max_apart(a: np.ndarray, b: np.ndarray, shape) -> float:
    """Largest distance (mm) between where ``a`` and ``b`` put a voxel centre of the grid."""
    corners = np.array(
        [[i, j, k, 1.0] for i in (0, shape[0] - 1) for j in (0, shape[1] - 1) for k in (0, shape[2] - 1)]
    )
    with np.errstate(invalid="ignore", over="ignore"):  # a nan transform (above): nan, no warning
        return float(np.max(np.linalg.norm((corners @ (a - b).T)[:, :3], axis=1)))


@dataclass(frozen=True)
class TransformChoices:
    """The transforms a NIfTI header defines, and where tools disagree about them.

    Attributes
    ----------
    affines : dict
        ``{"auto", "sform", "qform", "itk"} -> (4, 4) float`` voxel-to-RAS mm; only
        the ones this header defines (``"itk"`` missing where ITK refuses it, ``"auto"``
        where nibabel does: a qform with negative voxel sizes).
    sources : dict
        ``"auto"`` and ``"itk"`` -> which header field each uses (``"sform"``,
        ``"qform"``, ``"none"``), or why ITK refuses it.
    warnings : list of str
        What a user placing the meshes over the image in another tool must know.
    """

    affines: dict
    sources: dict
    warnings: list = field(default_factory=list)

    def pick(self, choice: str, display: str) -> tuple:
        """``(affine, source)`` for ``choice`` in :data:`AFFINE_CHOICES`, or raise."""
        check_affine_choice(choice)
        if choice not in self.affines:
            why = {
                "auto": self.sources["auto"],
                "sform": "it has no sform (sform_code 0)",
                "qform": "it has no qform (qform_code 0)",
                "itk": f"ITK-based tools cannot read its transform: {self.sources['itk']}",
            }[choice]
            others = ", ".join(repr(c) for c in AFFINE_CHOICES if c in self.affines)
            raise AffineError(f"{display}: affine={choice!r} is not available, {why}; expected one of {others}")
        source = self.sources.get(choice, choice)
        return self.affines[choice], source

    def warnings_for(self, choice: str, shape, display: str) -> list:
        """What the user must know of the voxels placed by ``choice``: :attr:`warnings` for
        ``"auto"``; for another choice, where it places voxels away from nibabel's
        default and away from where 3D Slicer (ITK) puts them."""
        if choice == "auto":
            return list(self.warnings)
        chosen = self.affines[choice]
        placed = f"voxels placed by affine={choice!r} (its {self.sources.get(choice, choice)})"
        notes = []
        if "auto" not in self.affines:
            notes.append(f"{display}: {placed}; nibabel's default cannot place them: {self.sources['auto']}")
        elif (d := max_apart(chosen, self.affines["auto"], shape)) > DISAGREE_MM:
            notes.append(
                f"{display}: {placed}, up to {d:.3g} mm from where nibabel's default "
                f"(its {self.sources['auto']}) puts them"
            )
        if choice != "itk" and "itk" in self.affines:
            if (d := max_apart(chosen, self.affines["itk"], shape)) > DISAGREE_MM:
                notes.append(
                    f"{display}: 3D Slicer and other ITK-based tools place the voxels up to {d:.3g} mm "
                    f"from there (by its {self.sources['itk']}; choose affine 'itk' to match them)"
                )
        return notes


def transform_choices(header, shape, display: str = "the file") -> TransformChoices:
    """Every voxel-to-world transform ``header`` defines, and the warnings about them.

    Parameters
    ----------
    header : nibabel.Nifti1Header or Nifti2Header
    shape : (3,) int
        The volume's voxel grid (the warnings give distances over it).
    display : str
        How the warnings name the file.

    Returns
    -------
    TransformChoices
        ``"auto"`` is nibabel's choice (``header.get_best_affine()``).
    """
    s_code = int(header["sform_code"])
    q_code = int(header["qform_code"])
    sform = header.get_sform() if s_code > 0 else None
    qform, broken_qform = None, None
    if q_code > 0:
        try:
            qform = header.get_qform()
        except Exception as exc:  # nibabel refuses b^2 + c^2 + d^2 > 1, and negative voxel sizes
            broken_qform = f"{exc}".strip() or type(exc).__name__
            q_code = 0
        if qform is None and np.any(np.asarray(header["pixdim"][1:4]) < 0):
            # The NIfTI library (so ITK) reads a qform with the sizes' absolute values.
            positive = header.copy()
            positive["pixdim"][1:4] = np.abs(positive["pixdim"][1:4])
            try:
                qform, broken_qform, q_code = positive.get_qform(), None, int(header["qform_code"])
            except Exception:
                pass
    pixdim = np.asarray(header["pixdim"][1:4], dtype=np.float64)
    affines = {}
    auto_source = "sform" if s_code > 0 else "qform" if q_code > 0 else "none"
    try:
        affines["auto"] = np.asarray(header.get_best_affine(), dtype=np.float64)
    except Exception as exc:  # a qform with negative voxel sizes: nibabel refuses it
        auto_source = f"nibabel cannot build it ({exc})"
    if sform is not None:
        affines["sform"] = np.asarray(sform, dtype=np.float64)
    if qform is not None:
        affines["qform"] = np.asarray(qform, dtype=np.float64)
    try:
        itk, itk_source = itk_transform(sform, s_code, qform, q_code, pixdim)
    except (np.linalg.LinAlgError, ValueError) as exc:  # a broken matrix: ITK would refuse it too
        itk, itk_source = None, f"its transform cannot be decomposed ({exc})"
    if itk is not None:
        affines["itk"] = itk
    sources = {"auto": auto_source, "itk": itk_source}
    warnings = []
    if auto_source == "none":
        axes = "with the j axis reversed" if np.all(pixdim > 0) else "with other axis directions"
        warnings.append(
            f"{display} has no voxel-to-world transform (sform and qform codes 0): meshsmooth places its "
            "voxels by their sizes, centred, as nibabel does; 3D Slicer and other ITK-based tools put the "
            f"first voxel at the origin {axes}, so meshes will not overlay the image "
            "there (choose affine 'itk' to match them). Which side is the patient's left is not known."
        )
    elif sform is not None and qform is not None and (d := max_apart(sform, qform, shape)) > DISAGREE_MM:
        users = (
            "3D Slicer and other ITK-based tools use the sform too; tools that read the qform "
            "(ITK before 5.2, for one) place the image elsewhere"
            if itk_source == "sform"
            else "3D Slicer and other ITK-based tools use the qform for this file, so meshes will not "
            "overlay the image there (choose affine 'qform' to match them)"
        )
        warnings.append(
            f"{display}: its sform ({_code_name(s_code)}) and qform ({_code_name(q_code)}) place voxels up "
            f"to {d:.3g} mm apart. meshsmooth uses the sform, as nibabel and FSL do; {users}."
        )
    if broken_qform is not None:
        warnings.append(
            f"{display}: its qform cannot be read ({broken_qform}), so it is ignored; tools that "
            "read it may place the image elsewhere."
        )
    if itk is None:
        warnings.append(f"{display}: 3D Slicer and other ITK-based tools cannot read this file: {itk_source}.")
    elif "auto" in affines and auto_source != "none" and not (warnings and itk_source != auto_source):
        d = max_apart(affines["auto"], itk, shape)
        if d > DISAGREE_MM:
            sizes = " x ".join(f"{x:g}" for x in np.linalg.norm(affines["auto"][:3, :3], axis=0))
            flips = " and reverse the axes whose size is negative" if np.any(pixdim < 0) else ""
            warnings.append(
                f"{display}: its {auto_source} gives voxels of {sizes} mm, but ITK-based tools such as 3D "
                f"Slicer take its directions only, read the voxel sizes "
                f"{' x '.join(f'{x:g}' for x in pixdim)} mm from pixdim{flips}, placing voxels up to "
                f"{d:.3g} mm from where meshsmooth does (choose affine 'itk' to match them)."
            )
    if "auto" not in affines:
        warnings.append(f"{display}: {auto_source}; affine 'itk' reads it as 3D Slicer does.")
    return TransformChoices(affines=affines, sources=sources, warnings=warnings)
