"""Deprecated: the old home of qcm_jax's file helpers, kept only while callers move.

Split by concept (issue #16.12); import from the modules instead:

- :mod:`qcm_jax.files`: ``atomic_write``, ``atomic_write_bytes``, ``atomic_write_text``,
  ``check_out_dir``, ``prepare_out_dir``, ``safe_join``, ``save_figure``, ``OutputError``,
  ``OutputExistsError``;
- :mod:`qcm_jax.csv_writer`: ``write_csv``;
- :mod:`qcm_jax.serialize`: ``to_jsonable``, ``write_json``, ``write_npz``, ``load_npz_safe``;
- :mod:`qcm_jax.metadata`: ``run_meta`` (now told the kernel that ran: ``kernel=``),
  ``project_version`` (was ``_project_version``), ``git_state`` (was ``_git_state``);
- :mod:`qcm_jax.checkpoints`: ``save_checkpoint``, ``load_checkpoint``, ``CheckpointError``.

Nothing here imports :mod:`qcm_jax.native`.
"""

from qcm_jax.checkpoints import CheckpointError, load_checkpoint, save_checkpoint
from qcm_jax.csv_writer import write_csv
from qcm_jax.files import (
    OutputError,
    OutputExistsError,
    atomic_write,
    atomic_write_bytes,
    atomic_write_text,
    check_out_dir,
    prepare_out_dir,
    safe_join,
    save_figure,
)
from qcm_jax.metadata import git_state as _git_state
from qcm_jax.metadata import project_version as _project_version
from qcm_jax.metadata import run_meta
from qcm_jax.serialize import load_npz_safe, to_jsonable, write_json, write_npz

__all__ = [
    "CheckpointError",
    "OutputError",
    "OutputExistsError",
    "atomic_write",
    "atomic_write_bytes",
    "atomic_write_text",
    "check_out_dir",
    "load_checkpoint",
    "load_npz_safe",
    "prepare_out_dir",
    "run_meta",
    "safe_join",
    "save_checkpoint",
    "save_figure",
    "to_jsonable",
    "write_csv",
    "write_json",
    "write_npz",
]
