"""What a run settles before any work: a run directory of its own, and that every file it reads
and every folder it writes can be read or written.

A mistake found here is one ``kneefm: error: <path>: <problem>`` line
(:func:`kneefm.runs.entry.run_reporting_user_errors`) seconds into a run, instead of a
traceback after the dataset was generated and the shapes prepared, or, for a checkpoint, inside
``trainer.fit`` after all preparation.

Run directories. ``hydra.run.dir`` and ``hydra.sweep.dir`` (``conf/hydra/default.yaml``,
``conf/eval.yaml``) end in ``${kneefm_run_id:}`` (:func:`run_id`): the start time to the
microsecond and a random suffix, so two runs started in the same second (a script, a job array)
get two directories. ``train.py`` and ``eval.py`` register the resolver
(:func:`register_resolvers`) when they are imported, before Hydra composes the config; Hydra
hands registered resolvers and their cached values to a launcher's worker processes, so every
job of a sweep sees the same sweep directory. A run still refuses an output directory that
already holds a run's outputs (:data:`RUN_OUTPUTS`, e.g. an explicit ``hydra.run.dir`` given
twice): one run never overwrites another's. Hydra's own ``.hydra/`` folder and ``<job>.log``,
written there before the job starts, do not count.

Checks (:func:`preflight`, first thing in :func:`kneefm.runs.train.run`):

- ``model.ckpt_path``, when set, is a readable file;
- the output directory holds no other run's outputs;
- the output directory, the cache directory and (for a phantom not generated yet) the folder
  the phantom goes to can be created and written to (a temporary file is created and removed);

and, as a Hydra callback (:class:`RunDirCheck`, ``hydra.callbacks``), the run or sweep
directory can be created and written before Hydra itself creates it (it would fail with an
``OSError`` traceback, before any of the run's code).
"""

from __future__ import annotations

import os
import secrets
import tempfile
from datetime import datetime
from pathlib import Path

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

from kneefm.errors import KneeFMError

#: files a run writes into its output directory; one of them there means another run's outputs
RUN_OUTPUTS = ("run.yaml", "metrics.json", "registered.npz", "ssm.json")
#: name of the OmegaConf resolver behind unique run directories
RUN_ID_RESOLVER = "kneefm_run_id"
TERMINAL_RESOLVER = "kneefm_on_terminal"
MIN_RESOLVER = "kneefm_min"


# ---------------------------------------------------------------------------------- run directories
def run_id() -> str:
    """``<YYYY-MM-DD>_<HH-MM-SS>-<microseconds>_<4 hex digits>``: sorts by start time, and two
    runs started in the same microsecond still differ (random suffix)."""
    now = datetime.now()
    return f"{now:%Y-%m-%d_%H-%M-%S}-{now:%f}_{secrets.token_hex(2)}"


def on_a_terminal() -> bool:
    """Whether standard error is an interactive terminal (Lightning's progress bar is only drawn
    there; in a log file kneefm's own progress lines say the same, :mod:`kneefm.progress`)."""
    import sys

    stream = sys.stderr
    return bool(getattr(stream, "isatty", None) and stream.isatty())


def smaller_integer(*values) -> int:
    """``${kneefm_min:a,b,...}``: the smallest of integer config values."""
    return min(int(v) for v in values)


def register_resolvers() -> None:
    """Register ``${kneefm_run_id:}`` (:func:`run_id`), cached so that every use in one config (and
    in the sweep configs Hydra derives from it) gives the same value, and ``${kneefm_on_terminal:}``
    (:func:`on_a_terminal`) and ``${kneefm_min:a,b}`` (the smaller integer: a method's basis size
    is ``${kneefm_min:35,${shape.k}}``, 35 or every stored eigenpair when there are fewer);
    idempotent."""
    if not OmegaConf.has_resolver(RUN_ID_RESOLVER):
        OmegaConf.register_new_resolver(RUN_ID_RESOLVER, run_id, use_cache=True)
    if not OmegaConf.has_resolver(TERMINAL_RESOLVER):
        OmegaConf.register_new_resolver(TERMINAL_RESOLVER, on_a_terminal, use_cache=True)
    if not OmegaConf.has_resolver(MIN_RESOLVER):
        OmegaConf.register_new_resolver(MIN_RESOLVER, smaller_integer)


def check_fresh_output_dir(output_dir: str | Path) -> Path:
    """Refuse an output directory that already holds a run's outputs (:data:`RUN_OUTPUTS`): the
    new run would overwrite them and leave a mix of two runs."""
    output_dir = Path(output_dir)
    found = [name for name in RUN_OUTPUTS if (output_dir / name).exists()]
    if found:
        raise KneeFMError(f"the output directory already holds another run's outputs ({', '.join(found)}); "
                          "a run never overwrites another: leave hydra.run.dir to its default (unique per run) "
                          "or give a new one", path=str(output_dir))
    return output_dir


def check_writable_dir(path: str | Path, what: str) -> Path:
    """Create ``path`` (and its parents) and a temporary file in it; an ``OSError`` (no
    permission, a file in the way, a read-only or full disk) becomes :class:`KneeFMError`
    naming ``what`` (e.g. ``cache directory (paths.cache_dir)``) and the path."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".kneefm-write-check-"):
            pass
    except OSError as exc:
        raise KneeFMError(f"cannot create or write the {what} ({exc.strerror or exc})", path=str(path)) from None
    return path


def is_spawned_rank() -> bool:
    """True in a process that Lightning's DDP launcher started for rank > 0: it re-runs ``train.py``
    with the run directory of rank 0, which holds rank 0's outputs by design."""
    return int(os.environ.get("LOCAL_RANK", "0") or 0) > 0 or int(os.environ.get("NODE_RANK", "0") or 0) > 0


def check_output_dir(output_dir: str | Path) -> Path:
    """The run's output directory holds no other run's outputs (except in a DDP rank that shares
    rank 0's, :func:`is_spawned_rank`) and can be written (created)."""
    if not is_spawned_rank():
        check_fresh_output_dir(output_dir)
    return check_writable_dir(output_dir, "output directory (paths.output_dir)")


# ---------------------------------------------------------------------------------- inputs
def check_checkpoint(model_cfg) -> None:
    """``model.ckpt_path``, when set, names a readable file (Lightning would find out only when
    ``trainer.fit`` starts, after the dataset, shapes and training pairs are prepared)."""
    ckpt = (model_cfg or {}).get("ckpt_path")
    if ckpt is None:
        return
    path = Path(str(ckpt))
    if not path.is_file():
        problem = "is a directory, not a checkpoint file" if path.is_dir() else "names no file (not found)"
        raise KneeFMError(f"model.ckpt_path {problem}", path=str(path))
    try:
        with path.open("rb") as f:
            f.read(1)
    except OSError as exc:
        raise KneeFMError(f"model.ckpt_path cannot be read ({exc.strerror or exc})", path=str(path)) from None


def phantom_folder(data_cfg) -> Path | None:
    """The folder a phantom not generated yet will be written into (``data.root``'s parent), or
    ``None`` (a folder dataset, or a phantom already there)."""
    if data_cfg.get("kind") != "phantom" or data_cfg.get("root") in (None, "???"):
        return None
    root = Path(str(data_cfg.get("root")))
    return None if root.exists() else root.parent


# ---------------------------------------------------------------------------------- all of it
def preflight(cfg: DictConfig) -> Path:
    """Every check of the module docstring, in order, for a ``train.py`` run; returns the output
    directory (created)."""
    check_checkpoint(cfg.get("model"))
    output_dir = check_output_dir(cfg.paths.output_dir)
    check_writable_dir(cfg.paths.cache_dir, "cache directory (paths.cache_dir)")
    folder = phantom_folder(cfg.data)
    if folder is not None:
        check_writable_dir(folder, "folder of the phantom (paths.data_dir)")
    return output_dir


class RunDirCheck(Callback):
    """Hydra callback: the run (or sweep) directory can be created and written, checked before
    Hydra creates it; a failure is one ``kneefm: error:`` line and exit status 2."""

    def on_run_start(self, config: DictConfig, **kwargs) -> None:
        self._check(config.hydra.run.dir, "run directory (hydra.run.dir, under paths.log_dir)")

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        self._check(config.hydra.sweep.dir, "sweep directory (hydra.sweep.dir, under paths.log_dir)")

    @staticmethod
    def _check(path, what: str) -> None:
        from kneefm.runs.entry import run_reporting_user_errors

        run_reporting_user_errors(check_writable_dir, Path(str(path)), what)
