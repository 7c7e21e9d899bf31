"""Writing results to disk without losing anything a user already has: the names of
:mod:`smcarm.outputs.atomic` (atomic writes), :mod:`~smcarm.outputs.tables` (number formats, the
metrics CSV), :mod:`~smcarm.outputs.figure_settings` (figure formats and resolution,
``save_figure``), :mod:`~smcarm.outputs.manifest` (manifest, lock, ``output_folder``) and
:mod:`~smcarm.outputs.provenance` (``run.json``), under the one import path that studies, the
CLI and users' scripts have always used. Each name is defined once, in its own module.
"""

from smcarm.outputs.atomic import (  # noqa: F401
    is_tmp,
    record,
    tmp_name,
    write_bytes_atomic,
    write_text_atomic,
)
from smcarm.outputs.figure_settings import (  # noqa: F401
    DEFAULT_DPI,
    FIGURE_FORMATS,
    figure_files,
    figure_formats,
    figure_options,
    figure_settings,
    figure_suffix,
    parse_formats,
    rendered_figures,
    save_figure,
)
from smcarm.outputs.manifest import (  # noqa: F401
    LOCK,
    MANIFEST,
    MANIFEST_FORMAT,
    FolderLocked,
    Manifest,
    OutputExistsError,
    check_input_kept,
    folder_kind,
    lock_folder,
    output_folder,
    prepare_out_dir,
    read_manifest,
    remove_stale_tmp,
    writing,
)
from smcarm.outputs.provenance import git_commit, provenance, write_run_json  # noqa: F401
from smcarm.outputs.tables import format_number, write_metrics_csv  # noqa: F401
