"""The app's only way into ``meshsmooth``: cached calls into its public API, and their formatting.

Pages are thin views (``import app_services as svc``); everything they show comes
from the names exported here, split by concern:

- :mod:`.cache`: every Streamlit cache, with its bounds (``max_entries``, ``ttl``);
- :mod:`.inputs`: the label map the user chose, its header transform, schema and labels;
- :mod:`.warmup`: the background compile of the numba kernels;
- :mod:`.smoothing`: methods and parameters, surfaces and their smoothed versions;
- :mod:`.figures`: the 3D view and the Metrics page's figures;
- :mod:`.downloads`: mesh files, the zip and its ``metrics.json``;
- :mod:`.tables`: table text (label rows, summaries, metrics);
- :mod:`.reports`: a batch run's results for the Batch report page.

This package imports only meshsmooth's public API (``tests/app/test_app_layers.py``
checks it, and that no page imports ``meshsmooth``). Uploads stay in memory;
nothing is written to disk (the warm-up child writes only numba's cache of
compiled code, from synthetic maps).
"""

from app_services.cache import (
    TTL_S,
    batch_rows,
    convergence,
    display_mesh,
    distributions,
    label_rows,
    load_sample,
    load_upload,
    metrics,
    multilabel_regions,
    multilabel_smoothed,
    selection_options,
    slice_image,
    smoothed_vertices,
    surfaces,
    vertex_scalars,
)
from app_services.downloads import MIME_TYPES, export_record, mesh_bytes, output_filename, zip_bytes
from app_services.figures import (
    COLOR_MODES,
    DEFAULT_LIGHT_POSITION,
    DEFAULT_LIGHTING,
    LIGHTING_RANGES,
    convergence_figure,
    distribution_figures,
    show_figure,
    view_figure,
)
from app_services.inputs import (
    AFFINE_CHOICES,
    affine_label,
    default_selection,
    detect,
    load_current,
    placement_caption,
    sample_path,
    schema_choice_label,
    schema_choices,
    schema_has_regions,
    slice_edges,
    upload_display_name,
    volume_digest,
)
from app_services.reports import (
    CRITERIA,
    REPORT_FILE,
    RESULTS_FILE,
    batch_results,
    build_figures,
    case_notes,
    criterion_cells,
    evaluate_cases,
    summarize_key_metrics,
    summarize_metrics,
)
from app_services.smoothing import (
    current_pairs,
    ensure_multilabel_default,
    mesh_key,
    method_help,
    method_specs,
    min_component_voxels,
    multilabel_available,
    multilabel_methods,
    multilabel_params,
    prepare_surfaces,
    smoothed_pairs,
    use_multilabel,
)
from app_services.tables import (
    ARROW,
    KEY_METRICS,
    format_value,
    key_metrics_table,
    label_table_columns,
    metrics_table,
    quick_summary,
)
from app_services.warmup import kernel_warm_up, kernels_warming
from meshsmooth import InputFileError, MeshsmoothError

__all__ = [
    # errors the pages catch
    "MeshsmoothError",
    "InputFileError",
    # cache
    "TTL_S",
    "load_sample",
    "load_upload",
    "label_rows",
    "selection_options",
    "slice_image",
    "surfaces",
    "smoothed_vertices",
    "multilabel_regions",
    "multilabel_smoothed",
    "display_mesh",
    "vertex_scalars",
    "metrics",
    "convergence",
    "distributions",
    "batch_rows",
    # inputs
    "AFFINE_CHOICES",
    "sample_path",
    "load_current",
    "upload_display_name",
    "affine_label",
    "placement_caption",
    "volume_digest",
    "schema_choices",
    "schema_choice_label",
    "detect",
    "schema_has_regions",
    "default_selection",
    "slice_edges",
    # warm-up
    "kernel_warm_up",
    "kernels_warming",
    # smoothing
    "method_specs",
    "method_help",
    "multilabel_available",
    "multilabel_methods",
    "ensure_multilabel_default",
    "use_multilabel",
    "min_component_voxels",
    "multilabel_params",
    "prepare_surfaces",
    "smoothed_pairs",
    "mesh_key",
    "current_pairs",
    # figures
    "COLOR_MODES",
    "DEFAULT_LIGHTING",
    "DEFAULT_LIGHT_POSITION",
    "LIGHTING_RANGES",
    "view_figure",
    "show_figure",
    "distribution_figures",
    "convergence_figure",
    # downloads
    "MIME_TYPES",
    "output_filename",
    "mesh_bytes",
    "export_record",
    "zip_bytes",
    # tables
    "KEY_METRICS",
    "ARROW",
    "format_value",
    "label_table_columns",
    "quick_summary",
    "metrics_table",
    "key_metrics_table",
    # batch report
    "CRITERIA",
    "REPORT_FILE",
    "RESULTS_FILE",
    "batch_results",
    "build_figures",
    "case_notes",
    "criterion_cells",
    "evaluate_cases",
    "summarize_key_metrics",
    "summarize_metrics",
]
