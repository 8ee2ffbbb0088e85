"""The conforming multi-label surface: one surface for all labels of a case.

Every label and every connected component keeps its voxel volume, adjacent labels
share their interfaces, and no two faces cross. Extraction (:mod:`.surface`),
junction-aware smoothing (:mod:`.smooth`), per-component volume constraints
(:mod:`.volume`), interface edge flips (:mod:`.flips`), fidelity measures
(:mod:`.measure`) and the per-label and per-region meshes (:mod:`.pipeline`).
"""

from meshsmooth.multilabel.pipeline import (
    _TAUBIN_METHODS,
    MultiLabelRegions,
    extract_multilabel_regions,
    multilabel_pipeline,
    smooth_multilabel_regions,
)
from meshsmooth.multilabel.smooth import smooth_multilabel
from meshsmooth.multilabel.surface import (
    MultiLabelSurface,
    compute_component_volumes,
    drop_small_components,
    extract_multilabel_surface,
)

__all__ = [
    "MultiLabelSurface",
    "extract_multilabel_surface",
    "smooth_multilabel",
    "multilabel_pipeline",
    "MultiLabelRegions",
    "extract_multilabel_regions",
    "smooth_multilabel_regions",
    "MULTILABEL_METHODS",
    "compute_component_volumes",
    "drop_small_components",
]

#: Smoothers the conforming multi-label surface supports (junction-aware Taubin).
MULTILABEL_METHODS = _TAUBIN_METHODS
