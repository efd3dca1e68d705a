"""Studies: sets of independent training runs (variant x seed), executed in parallel, skipped when
already finished, and summarised as CSV, figures and Markdown.

A study script (``studies/*.py``) declares its variants and presets and calls :func:`run_study`; the
rest lives here, one job per module:

- :mod:`.design`: what a study is (``Variant``, ``Preset``, the reduced critic ``REDUCED``), where each
  run lives, its resolved configuration and the evaluation every run gets;
- :mod:`.execution`: training and evaluating the runs, in parallel, kill-safe (:func:`run_study`);
- :mod:`.reuse`: finished runs copied from another study with the same configuration;
- :mod:`.curves`: a run's curves and scores (smoothing, AUC, totals);
- :mod:`.records`: a finished run's record, small enough to commit, and summaries read from it;
- :mod:`.report`: the tables and figures (``runs.csv``, ``summary.csv``, Markdown, plots, comparisons);
- :mod:`.cli`: the study scripts' shared command line and ``--status``.

The names below are the package's API, for the study scripts.
"""

from . import records
from .cli import add_study_arguments, executor_options, study_main, study_status
from .curves import auc, mean_std, number, read_run, run_totals, smooth, summarise_run
from .design import REDUCED, Preset, Variant, record_path_for, run_dir_for, study_config, study_evaluation
from .execution import (
    EXECUTORS,
    evaluate_on_test_grid,
    execute,
    execute_run,
    exit_with_parent,
    map_in_processes,
    run_is_finished,
    run_study,
    saved_evaluation,
)
from .records import RecordError, load_record, write_run_record
from .report import (
    AGGREGATES,
    FIDELITY,
    StudyResult,
    collect,
    compare,
    divergence_text,
    fidelity_table,
    first_divergence,
    fmt,
    iqm_table,
    markdown_table,
    mean_ci,
    per_seed,
    plot_curves,
    plot_profiles,
    qpu_hours,
    robust_lines,
    stopped_runs,
    write_csv,
)
from .reuse import COPIED_FROM, copy_equal_run, find_equal_run, same_config

__all__ = [
    "AGGREGATES",
    "COPIED_FROM",
    "EXECUTORS",
    "FIDELITY",
    "Preset",
    "REDUCED",
    "RecordError",
    "StudyResult",
    "Variant",
    "add_study_arguments",
    "auc",
    "collect",
    "compare",
    "copy_equal_run",
    "divergence_text",
    "evaluate_on_test_grid",
    "execute",
    "execute_run",
    "executor_options",
    "exit_with_parent",
    "map_in_processes",
    "fidelity_table",
    "find_equal_run",
    "first_divergence",
    "fmt",
    "iqm_table",
    "load_record",
    "markdown_table",
    "mean_ci",
    "mean_std",
    "number",
    "per_seed",
    "plot_curves",
    "plot_profiles",
    "qpu_hours",
    "read_run",
    "record_path_for",
    "records",
    "robust_lines",
    "run_dir_for",
    "run_is_finished",
    "run_study",
    "run_totals",
    "same_config",
    "saved_evaluation",
    "smooth",
    "stopped_runs",
    "study_config",
    "study_evaluation",
    "study_main",
    "study_status",
    "summarise_run",
    "write_csv",
    "write_run_record",
]
