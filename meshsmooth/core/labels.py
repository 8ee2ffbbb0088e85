"""Label schemas (BraTS 2015/2021/2023, generic), composite regions and label statistics.

A *schema* names the integer labels of a map and defines the composite regions
used in BraTS evaluation:

============  =====================================  ==========================
schema        labels                                 regions
============  =====================================  ==========================
brats2015     1 necrotic, 2 edema, 3 non-enhancing,  whole tumour {1,2,3,4},
              4 enhancing                            tumour core {1,3,4}, ET {4}
brats2021     1 necrotic, 2 edema, 4 enhancing       WT {1,2,4}, TC {1,4}, ET {4}
brats2023     1 necrotic, 2 edema, 3 enhancing       WT {1,2,3}, TC {1,3}, ET {3}
brats2024     1 non-enhancing core, 2 edema (SNFH),  WT {1,2,3}, TC {1,3}, ET {3}
              3 enhancing, 4 resection cavity        (the cavity is in no region)
generic       ``label_<k>``                          foreground (every label)
============  =====================================  ==========================

Detection: a 4 present means the older convention (2015 when a 3 is also present,
else 2021), unless the file is named as BraTS adult glioma data from 2023 on
(``BraTS-GLI-00001-000-seg.nii.gz``): then it is the 2024 post-treatment
convention, where 4 is the resection cavity. Labels within {1, 2, 3} mean 2023;
anything else falls back to generic labels. The detection says why, and the
schema can always be chosen instead.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from meshsmooth.core.errors import EmptyLabelError, ParameterError
from meshsmooth.core.kernels import call_or_fallback, numba_enabled
from meshsmooth.core.volume import LabelVolume, crop_to_labels, require_label_volume, select_labels

__all__ = [
    "Schema",
    "SCHEMAS",
    "SchemaDetection",
    "detect_schema",
    "resolve_selection",
    "label_table",
    "count_components",
]


@dataclass(frozen=True)
class Schema:
    """Names of labels and composite regions of one labelling convention."""

    key: str
    title: str
    labels: dict  # value -> name (file-name safe)
    regions: dict  # region name -> tuple of label values
    colors: dict  # name -> hex colour (labels and regions)

    def label_name(self, value: int) -> str:
        return self.labels.get(int(value), f"label_{int(value)}")


_COLORS = {
    "necrotic": "#d62728",
    "edema": "#2ca02c",
    "non_enhancing": "#9467bd",
    "enhancing": "#ffb000",
    "non_enhancing_core": "#8c564b",
    "resection_cavity": "#7f7f7f",
    "whole_tumor": "#1f77b4",
    "tumor_core": "#e377c2",
    "enhancing_tumor": "#ff7f0e",
    "foreground": "#1f77b4",
}

SCHEMAS = {
    "brats2015": Schema(
        "brats2015",
        "BraTS 2015 (1 necrotic, 2 edema, 3 non-enhancing, 4 enhancing)",
        {1: "necrotic", 2: "edema", 3: "non_enhancing", 4: "enhancing"},
        {"whole_tumor": (1, 2, 3, 4), "tumor_core": (1, 3, 4), "enhancing_tumor": (4,)},
        _COLORS,
    ),
    "brats2021": Schema(
        "brats2021",
        "BraTS 2017-2021 (1 necrotic/non-enhancing core, 2 edema, 4 enhancing)",
        {1: "necrotic", 2: "edema", 4: "enhancing"},
        {"whole_tumor": (1, 2, 4), "tumor_core": (1, 4), "enhancing_tumor": (4,)},
        _COLORS,
    ),
    "brats2023": Schema(
        "brats2023",
        "BraTS 2023 (1 necrotic, 2 edema, 3 enhancing)",
        {1: "necrotic", 2: "edema", 3: "enhancing"},
        {"whole_tumor": (1, 2, 3), "tumor_core": (1, 3), "enhancing_tumor": (3,)},
        _COLORS,
    ),
    "brats2024": Schema(
        "brats2024",
        "BraTS 2024 post-treatment (1 non-enhancing core, 2 edema, 3 enhancing, 4 resection cavity)",
        {1: "non_enhancing_core", 2: "edema", 3: "enhancing", 4: "resection_cavity"},
        {"whole_tumor": (1, 2, 3), "tumor_core": (1, 3), "enhancing_tumor": (3,)},
        _COLORS,
    ),
    "generic": Schema("generic", "Generic integer labels", {}, {}, _COLORS),
}

#: How BraTS names its adult glioma files from 2023 on (``BraTS-GLI-00001-000``). The
#: other BraTS-<cohort> collections (PED, MEN, MET...) have conventions of their own.
_BRATS_2023_ON_NAME = re.compile(r"BraTS-GLI-\d{5}-\d{3}")


def _named_like_brats_2023_on(volume: LabelVolume) -> bool:
    names = (volume.name, str(volume.meta.get("filename") or ""))
    return any(_BRATS_2023_ON_NAME.search(n) for n in names)


@dataclass(frozen=True)
class SchemaDetection:
    """The schema chosen for a volume and the reason, for display."""

    schema: Schema
    reason: str
    overridden: bool = False


def detect_schema(volume: LabelVolume, *, override: str | None = None) -> SchemaDetection:
    """Choose the labelling convention of ``volume``.

    Parameters
    ----------
    volume : LabelVolume
    override : {"brats2015", "brats2021", "brats2023", "brats2024", "generic"}, optional
        Use this schema whatever the labels are. Labels the schema does not name
        are still meshed, under the name ``label_<k>``.
    """
    volume = require_label_volume(volume)
    present = volume.present_labels
    if override is not None:
        if override not in SCHEMAS:
            raise ParameterError(f"unknown label schema {override!r}; expected one of {sorted(SCHEMAS)}")
        schema = SCHEMAS[override]
        extra = [v for v in present if schema.labels and v not in schema.labels]
        note = f"; labels {extra} are not named by it" if extra else ""
        return SchemaDetection(schema, f"chosen by the user{note}", True)
    pset = set(present)
    if 4 in pset and pset <= {1, 2, 3, 4}:
        if _named_like_brats_2023_on(volume):
            return SchemaDetection(
                SCHEMAS["brats2024"],
                f"labels {present} include 4 in a file named as BraTS "
                "glioma data from 2023 on (BraTS-GLI-...): the 2024 post-treatment convention, "
                "where 4 is the resection cavity",
            )
        key = "brats2015" if 3 in pset else "brats2021"
        return SchemaDetection(
            SCHEMAS[key],
            f"labels {present} include 4: the pre-2023 BraTS convention; "
            "BraTS 2024 post-treatment maps use the same values, with 4 the resection cavity: "
            "choose that schema for them",
        )
    if pset and pset <= {1, 2, 3} and len(pset) >= 2:
        return SchemaDetection(SCHEMAS["brats2023"], f"labels {present} lie within 1-3: the BraTS 2023 convention")
    why = (
        f"labels {present} are outside the BraTS conventions; using generic labels"
        if not pset <= {1, 2, 3, 4}
        else f"labels {present} are too few to tell a BraTS convention; using generic labels"
    )
    return SchemaDetection(SCHEMAS["generic"], why)


def _regions_for(schema: Schema, present: list) -> dict:
    if schema.key == "generic":
        return {"foreground": tuple(present)} if len(present) > 1 else {}
    out = {}
    for name, vals in schema.regions.items():
        have = tuple(v for v in vals if v in present)
        if have:
            out[name] = have
    return out


def resolve_selection(volume: LabelVolume, selection=None, *, schema: Schema | None = None) -> dict:
    """Turn a user's selection into ``{name: [label values]}``, in a stable order.

    Parameters
    ----------
    volume : LabelVolume
    selection : None, "all", "labels", "regions", or sequence of str/int
        ``None``/``"all"``: every label present and every composite region it has;
        ``"labels"``: labels only; ``"regions"``: regions only; otherwise items that are
        label values (``2`` or ``"2"``), label names (``"edema"``) or region names
        (``"whole_tumor"``).
    schema : Schema, optional
        Default: :func:`detect_schema`.

    Raises
    ------
    ParameterError
        An item names no label or region of the schema.
    EmptyLabelError
        A selected label is absent from the volume.
    """
    schema = schema or detect_schema(volume).schema
    present = volume.present_labels
    labels = {schema.label_name(v): [v] for v in present}
    regions = {k: list(v) for k, v in _regions_for(schema, present).items()}
    if selection is None or selection == "all":
        return {**labels, **regions}
    if selection == "labels":
        return labels
    if selection == "regions":
        return regions
    if isinstance(selection, (str, int, np.integer)):
        selection = [selection]
    by_name = {**labels, **regions}
    known_names = {
        **{schema.label_name(v): [v] for v in schema.labels},
        **{k: list(v) for k, v in schema.regions.items()},
    }
    out = {}
    for item in selection:
        key = str(item).strip()
        if key.lstrip("-").isdigit():
            v = int(key)
            if v not in present:
                raise EmptyLabelError(f"label {v} is not in the volume; labels present: {present}")
            out[schema.label_name(v)] = [v]
        elif key in by_name:
            out[key] = by_name[key]
        elif key in known_names:
            raise EmptyLabelError(
                f"{key!r} has no voxels in this volume (needs labels {known_names[key]}; present: {present})"
            )
        else:
            raise ParameterError(
                f"unknown label or region {key!r}; expected a label value, one of {sorted(by_name)}, or 'all'"
            )
    return out


def count_components(mask: np.ndarray, *, connectivity: int = 1) -> int:
    """Number of connected components of a boolean mask.

    ``connectivity`` 1 joins face neighbours (6-connectivity), 2 adds edges (18),
    3 adds corners (26).
    """
    from scipy import ndimage

    structure = ndimage.generate_binary_structure(3, connectivity)
    return int(ndimage.label(mask, structure=structure)[1])


def _component_counts(lab: np.ndarray, volume: LabelVolume, selection: dict, connectivity: int) -> dict:
    """Connected components of every item of ``selection`` (name -> label values) in
    ``lab``, the volume cropped to its foreground (margin 0).

    Compiled (numba in use, uint8/uint16 labels): one pass labels the components of
    every label and where components of two labels touch; an item's components are
    its labels' components joined at those contacts. Else each item is counted by
    :func:`count_components` on its own bounding box (the same count: a component
    never leaves the box of its mask).
    """
    if connectivity not in (1, 2, 3):
        raise ParameterError(f"connectivity must be 1, 2 or 3, got {connectivity!r}")
    if numba_enabled() and lab.dtype.kind == "u" and lab.dtype.itemsize <= 2:

        def run(_, lab):
            from meshsmooth.core._voxel_kernels import count_joined, label_components

            parent = np.empty(lab.size, np.int32 if lab.size < 2**31 - 2 else np.int64)
            comp_label, contacts = label_components(np.ascontiguousarray(lab), _back_offsets(connectivity), parent)
            out = {}
            for name, vals in selection.items():
                member = np.zeros(int(np.iinfo(lab.dtype).max) + 1, bool)
                member[[v for v in vals if 0 < v < len(member)]] = True
                out[name] = int(count_joined(comp_label, contacts, member))
            return out

        out = call_or_fallback("label_components", run, lambda _: None, lab)
        if out is not None:
            return out
    origin = [lo for lo, _ in volume.foreground_bounds]
    boxes = {v: [(a - o, b - o) for (a, b), o in zip(box, origin)] for v, box in volume.label_bounds.items()}
    out = {}
    for name, vals in selection.items():
        items = [boxes[v] for v in vals if v in boxes]
        box = tuple(slice(min(b[ax][0] for b in items), max(b[ax][1] for b in items)) for ax in range(3))
        out[name] = count_components(select_labels(lab[box], vals), connectivity=connectivity)
    return out


def _back_offsets(connectivity: int) -> np.ndarray:
    """The neighbours of a voxel that come before it in C order, (m, 3) int64, for
    face (1), edge (2) or corner (3) connectivity."""
    from scipy import ndimage

    near = np.argwhere(ndimage.generate_binary_structure(3, connectivity)) - 1
    return np.array([o for o in near if tuple(o) < (0, 0, 0)], np.int64)


def label_table(volume: LabelVolume, *, schema: Schema | None = None, connectivity: int = 1) -> list:
    """Voxel statistics of every label present and every composite region.

    Returns
    -------
    list of dict
        One row each: ``name``, ``kind`` ("label"/"region"), ``labels`` (values),
        ``voxels``, ``volume_mm3``, ``volume_ml``, ``components`` (6-connected by
        default), ``color``.
    """
    volume = require_label_volume(volume)
    if not volume.present_labels:
        raise EmptyLabelError("the volume has no foreground labels")
    schema = schema or detect_schema(volume).schema

    lab = crop_to_labels(volume, margin=0).labels
    vv = volume.voxel_volume
    rows = []
    sel = resolve_selection(volume, "all", schema=schema)
    n_labels = len(volume.present_labels)
    counts = volume.label_counts
    components = _component_counts(lab, volume, sel, connectivity)
    for i, (name, vals) in enumerate(sel.items()):
        nvox = int(sum(int(counts.get(v, 0)) for v in vals))
        rows.append(
            {
                "name": name,
                "kind": "label" if i < n_labels else "region",
                "labels": [int(v) for v in vals],
                "voxels": nvox,
                "volume_mm3": nvox * vv,
                "volume_ml": nvox * vv / 1000.0,
                "components": components[name],
                "color": schema.colors.get(name, "#888888"),
            }
        )
    return rows
