"""The correspondence run as a LightningModule: map the template to every subject in ``test``.

Every method (classical or learned) goes through this one module, so its outputs and its
TensorBoard tags are identical across methods:

- ``registered.npz`` (:class:`~kneefm.ssm.RegisteredSet`, exposed to callbacks as
  ``module.registered``) and ``metrics.json`` in the run directory (docs/architecture.md),
- scalars ``test/<S>/error_mean_mm``, ``error_median_mm``, ``error_p90_mm`` (euclidean error
  of every template vertex of every non-template subject, pooled), ``flip_rate`` (fraction of
  subjects whose map is flipped: more than 25 % of the template vertices over 10 mm from their
  true match, :mod:`kneefm.evaluation.flip_rate`), ``error_geodesic_mean``
  (geodesic error / sqrt(area)), ``pck_<t>mm`` (fraction of vertices within t mm),
  ``gt_fmap_floor_mean_mm`` (error of the map recovered from the ground-truth functional map
  at the run's k: what no functional-map method can beat), ``time_per_pair_s``, per
  structure ``S`` (errors only where ground truth exists, i.e. on the phantom); the means over
  the run's structures of :data:`SUMMARY_METRICS` as ``test/<name>`` (``metrics.json`` keeps
  every mean, and each subject's mean error under ``per_subject_error_mean_mm``, keyed by
  subject id); all at step 0, each tag once (:func:`scalar_metrics`),
- images ``correspondence/<S>`` (template and a subject as shaded surfaces, coloured by
  corresponding position), ``fmap/<S>`` (the functional map C of that pair, where the method
  has one) and, with ground truth, ``error/<S>`` (the template shaded and coloured by each
  vertex's error for the best, median and worst subject, :mod:`kneefm.runs.figures`) and the
  mesh ``error_mesh/<S>`` (the template coloured by the mean per-vertex error, TensorBoard's
  mesh view),
- log lines at the start and end of the mapping with its duration, and progress with rate and
  estimated time left (:mod:`kneefm.progress`).

With ``n_jobs != 1`` the template is matched to all subjects in parallel worker processes
before the test loop (one task per subject, every structure); ``time_per_pair_s`` is measured
inside the worker, one single-threaded match per core, so it stays comparable with a serial run.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np
import pytorch_lightning as pl

from kneefm.descriptors.store import resolve_descriptor
from kneefm.correspondence.surface_points import registration_quality
from kneefm.evaluation.correspondence_error import (correspondence_errors, gt_fmap_floor, pck_curve,
                                                    summarise_errors)
from kneefm.evaluation.flip_rate import flip_rate
from kneefm.plotting import matrix_image
from kneefm.progress import ProgressLog, StageTimer
from kneefm.runs.figures import correspondence_figure, error_figure, error_mesh
from kneefm.runs.outputs import write_metrics
from kneefm.ssm.registered import RegisteredSet

log = logging.getLogger(__name__)

PCK_THRESHOLDS_MM = (0.5, 1.0, 2.0, 5.0, 10.0)
#: means over a run's structures logged to TensorBoard as ``test/<name>`` (:func:`scalar_metrics`)
SUMMARY_METRICS = ("error_mean_mm", "error_p90_mm", "flip_rate", "time_per_pair_s")
#: template vertices per subject scored geodesically (one ~1 ms heat solve each; pooled over all
#: subjects the mean's standard error is a few % of the spread). Euclidean errors use every vertex.
GEODESIC_SAMPLES = 100


def match_subject(matcher, template: dict, subject: dict, ground_truth=None,
                  ids: tuple[str, str] | None = None) -> dict[str, tuple]:
    """Match the template to one subject for every structure and score it (a task for workers).

    ``template`` / ``subject``: ``{structure: (Shape, descriptor)}``, the descriptor an array, a
    :class:`~kneefm.descriptors.store.DescriptorRef` to its cache file (read here, in the worker) or
    None; with
    ``ground_truth`` (``map_points``) and ``ids = (template_id, subject_id)`` the maps are also
    scored by :func:`~kneefm.evaluation.correspondence_error.correspondence_errors` (outside the
    timed part). Returns ``{structure: (t2s (n_T,) int64, seconds, MatchResult, errors or None)}``.
    """
    import open3d  # noqa: F401  (a worker's first import must not count as matching time)

    out = {}
    for structure, (t_shape, t_desc) in template.items():
        s_shape, s_desc = subject[structure]
        t_desc, s_desc = resolve_descriptor(t_desc, t_shape), resolve_descriptor(s_desc, s_shape)
        start = time.perf_counter()
        result = matcher.match(t_shape, s_shape, t_desc, s_desc)
        seconds = time.perf_counter() - start
        t2s = np.asarray(result.t2s, dtype=np.int64)
        out[structure] = (t2s, seconds, result,
                          score_map(t2s, t_shape, s_shape, ground_truth, ids, result.registered_points(s_shape)))
    return out


def descriptor_source(descriptors, key: tuple[str, str]):
    """What a matching task is given for ``key``: a reference to the cached descriptor
    (:meth:`~kneefm.descriptors.store.DescriptorStore.source`), the array, or None (no descriptors)."""
    if key not in descriptors:
        return None
    source = getattr(descriptors, "source", None)
    return source(key) if source is not None else descriptors[key]


def score_map(t2s: np.ndarray, template, subject, ground_truth, ids, points=None) -> dict | None:
    """Errors of one template -> subject map (vertex map ``t2s``, registered ``points`` on the
    subject's surface) against the ground truth (``None`` without one)."""
    if ground_truth is None:
        return None
    true_points = ground_truth.map_points(template.verts, ids[0], ids[1])
    return correspondence_errors(t2s, template, subject, true_points, GEODESIC_SAMPLES, points=points)


class CorrespondenceModule(pl.LightningModule):
    """Map template -> subject for each test batch (one subject id), then write the outputs.

    ``matcher`` has ``match(template, subject, template_desc, subject_desc) -> MatchResult``
    (``t2s[i]`` = subject vertex matched to template vertex ``i``). ``ground_truth`` (or
    ``None``) has ``map_points(points, src_id, dst_id)``. The registration and the metrics are
    also written to ``cache_file`` / ``cache_file.with_suffix(".json")`` for later runs (a run
    that finds them does not build this module: see :mod:`kneefm.runs.train`).

    After the test stage, ``registered`` is the run's :class:`~kneefm.ssm.RegisteredSet` (the
    attribute that callbacks such as :class:`~kneefm.callbacks.SSMCallback` read).
    """

    registered: RegisteredSet | None

    def __init__(self, matcher, method_name: str, output_dir: str | Path, ground_truth=None,
                 figure_subject: str | None = None, cache_file: str | Path | None = None, n_jobs: int = 1):
        super().__init__()
        self.n_jobs = int(n_jobs)
        self._matched: dict[tuple[str, str], tuple] = {}   # (subject, structure) -> _match output
        self.matcher = matcher
        self.method_name = method_name
        self.output_dir = Path(output_dir)
        self.ground_truth = ground_truth
        self.cache_file = cache_file
        self.registered = None
        self.figure_subject = figure_subject
        self._points: dict[str, dict[str, np.ndarray]] = {}
        self._errors: dict[str, dict[str, dict]] = {}          # structure -> subject id -> errors
        self._times: dict[str, list[float]] = {}
        self._floors: dict[str, list[dict]] = {}
        self._quality: dict[str, list[dict]] = {}           # registration_quality per subject
        self.n_floor_subjects = 5                            # also those checked for self-intersections
        self.metrics: dict = {}
        self._stage: StageTimer | None = None                # the mapping stage's start / end lines
        self._progress: ProgressLog | None = None            # serial matching: progress lines

    # -- helpers ---------------------------------------------------------------------------
    @property
    def data(self):
        return self.trainer.datamodule

    def _match(self, structure: str, subject_id: str) -> tuple:
        """``t2s`` (n_T,), seconds taken, the MatchResult and the errors against the ground truth
        (``None`` without one) of one template -> subject map."""
        dm = self.data
        if subject_id == dm.template_id:
            return np.arange(dm.shapes[(subject_id, structure)].n_verts), 0.0, None, None
        if (subject_id, structure) in self._matched:
            return self._matched.pop((subject_id, structure))
        return match_subject(self.matcher, *self._task_inputs(subject_id, (structure,)), self.ground_truth,
                             (dm.template_id, subject_id))[structure]

    def _task_inputs(self, subject_id: str, structures) -> tuple[dict, dict]:
        dm = self.data

        def side(sid):
            return {s: (dm.shapes[(sid, s)], descriptor_source(dm.descriptors, (sid, s))) for s in structures}

        return side(dm.template_id), side(subject_id)

    # -- Lightning hooks -------------------------------------------------------------------
    def on_test_start(self) -> None:
        """The mapping stage's start line; parallel matching and scoring of every subject
        (``n_jobs != 1``) before the test loop, else progress lines from :meth:`test_step`."""
        dm = self.data
        subjects = [s for s in dm.subject_ids if s != dm.template_id]
        self._stage = StageTimer(f"mapping ({self.method_name}): template {dm.template_id} -> {len(subjects)} "
                                 f"subjects, {','.join(dm.structures)}")
        if self.n_jobs == 1 or len(subjects) < 2:
            self._progress = ProgressLog(f"{self.method_name}: template -> subjects", total=len(subjects))
            return
        from kneefm.parallel import parallel_map
        from kneefm.progress import progress

        tasks = ((self.matcher, *self._task_inputs(sid, dm.structures), self.ground_truth, (dm.template_id, sid))
                 for sid in subjects)
        results = parallel_map(match_subject, tasks, self.n_jobs)
        for sid, per_structure in zip(subjects, progress(results, f"{self.method_name}: template -> subjects",
                                                         total=len(subjects))):
            for structure, value in per_structure.items():
                self._matched[(sid, structure)] = value

    def test_step(self, subject_id: str, batch_idx: int = 0):
        dm = self.data
        for structure in dm.structures:
            t2s, elapsed, result, errors = self._match(structure, subject_id)
            template = dm.shapes[(dm.template_id, structure)]
            subject = dm.shapes[(subject_id, structure)]
            points = subject.verts[t2s] if result is None else result.registered_points(subject)
            self._points.setdefault(structure, {})[subject_id] = points
            if subject_id == dm.template_id:          # the template itself: its own vertices
                continue
            if np.isfinite(elapsed):
                self._times.setdefault(structure, []).append(elapsed)
            quality = self._quality.setdefault(structure, [])
            quality.append(registration_quality(points, template.faces,
                                                self_intersections=len(quality) < self.n_floor_subjects))
            if errors is not None:
                self._errors.setdefault(structure, {})[subject_id] = errors
                if len(self._floors.setdefault(structure, [])) < self.n_floor_subjects:
                    true_points = self.ground_truth.map_points(template.verts, dm.template_id, subject_id)
                    self._floors[structure].append(gt_fmap_floor(template, subject, true_points, template.k))
            if subject_id == (self.figure_subject or self._default_figure_subject()):
                self._log_figures(structure, subject_id, points, result)
        if self._progress is not None and subject_id != dm.template_id:
            self._progress.advance()

    def _default_figure_subject(self) -> str:
        dm = self.data
        return next(s for s in dm.subject_ids if s != dm.template_id)

    def _writer(self):
        """The TensorBoard ``SummaryWriter`` of the trainer's logger, or ``None``."""
        experiment = getattr(self.logger, "experiment", None) if self.logger is not None else None
        return experiment if hasattr(experiment, "add_image") else None

    def _log_figures(self, structure: str, subject_id: str, points: np.ndarray, result) -> None:
        """``correspondence/<S>`` and ``fmap/<S>`` of one subject (module docstring)."""
        writer = self._writer()
        if writer is None:
            return
        dm = self.data
        template = dm.shapes[(dm.template_id, structure)]
        subject = dm.shapes[(subject_id, structure)]
        img = correspondence_figure(template.verts, template.faces, subject.verts, subject.faces, points,
                                    title=f"{self.method_name} {structure}: {dm.template_id} -> {subject_id}")
        writer.add_image(f"correspondence/{structure}", img, 0, dataformats="HWC")
        C = getattr(result, "C", None) if result is not None else None
        if C is not None:
            writer.add_image(f"fmap/{structure}", matrix_image(C, f"C {structure}: {dm.template_id} -> {subject_id}",
                                                               xlabel="template basis index",
                                                               ylabel="subject basis index"),
                             0, dataformats="HWC")

    def _log_error_figures(self) -> None:
        """``error/<S>`` (best, median and worst subject) and the mesh ``error_mesh/<S>`` of every
        structure scored against the ground truth (module docstring)."""
        writer = self._writer()
        if writer is None:
            return
        dm = self.data
        for structure, scored in self._errors.items():
            template = dm.shapes[(dm.template_id, structure)]
            errors = {sid: e["euclidean"] for sid, e in scored.items()}
            title = f"{self.method_name} {structure}: error of each template vertex, template {dm.template_id}"
            img = error_figure(template.verts, template.faces, errors, title)
            writer.add_image(f"error/{structure}", img, 0, dataformats="HWC")
            writer.add_mesh(f"error_mesh/{structure}", **error_mesh(template.verts, template.faces, errors),
                            global_step=0)

    def on_test_epoch_end(self) -> None:
        dm = self.data
        ids = dm.subject_ids
        splits = [dm.dataset.subject(i).split for i in ids]
        faces = {s: dm.shapes[(dm.template_id, s)].faces for s in dm.structures}
        points = {s: np.stack([self._points[s][i] for i in ids]) for s in dm.structures}
        self.registered = RegisteredSet.from_stored_precision(ids, splits, dm.template_id, points, faces)
        self.registered.save(self.output_dir / "registered.npz")
        self.metrics = self._summarise()
        self.metrics["subjects"] = {"n": len(ids), "n_test_pairs": len(ids) - 1}
        write_metrics(self.output_dir / "metrics.json", self.metrics)
        if self.cache_file is not None:  # before any callback can fail
            self.registered.save(self.cache_file)
            write_metrics(Path(self.cache_file).with_suffix(".json"), self.metrics)
        if self._progress is not None:
            self._progress.close()
        logged = scalar_metrics(self.metrics)
        for key, value in logged.items():
            self.log(key, value, logger=False)   # trainer.callback_metrics (a sweeper's optimized_metric)
        for logger in self.loggers:              # once, at step 0, without Lightning's `epoch` scalar
            logger.log_metrics(logged, step=0)
        self._log_error_figures()
        if self._stage is not None:
            self._stage.done()

    def _summarise(self) -> dict:

        out: dict = {"method": self.method_name, "template_id": self.data.template_id, "test": {}}
        per_structure = {}
        for s in self.data.structures:
            entry = {}
            if self._errors.get(s):
                errors = self._errors[s]
                pooled = {k: np.concatenate([e[k] for e in errors.values()]) for k in ("euclidean", "geodesic")}
                entry.update({f"error_{k}": v for k, v in summarise_errors(pooled).items()})
                for t, frac in zip(PCK_THRESHOLDS_MM, pck_curve(pooled["euclidean"], PCK_THRESHOLDS_MM)):
                    entry[f"pck_{t:g}mm"] = float(frac)
                entry["per_subject_error_mean_mm"] = {sid: float(np.mean(e["euclidean"])) for sid, e in errors.items()}
                entry["flip_rate"] = flip_rate([e["euclidean"] for e in errors.values()])
            if self._floors.get(s):
                entry["gt_fmap_floor_mean_mm"] = float(np.mean([f["mean_mm"] for f in self._floors[s]]))
            if self._times.get(s):
                entry["time_per_pair_s"] = float(np.mean(self._times[s]))
            for key in ("duplicate_rate", "zero_area_face_rate", "self_intersection_rate"):
                rates = [q[key] for q in self._quality.get(s, []) if key in q]
                if rates:                  # of the registered meshes (template faces on the registered points)
                    entry[f"registered_{key}"] = float(np.mean(rates))
            per_structure[s] = entry
            out["test"][s] = entry
        keys = set().union(*[e.keys() for e in per_structure.values()]) if per_structure else set()
        for k in sorted(keys):
            vals = [e[k] for e in per_structure.values() if k in e and np.isscalar(e[k])]
            if vals:
                out["test"][k] = float(np.mean(vals))
        return out


def scalar_metrics(metrics: dict) -> dict[str, float]:
    """The TensorBoard scalars of a run's metrics dict (and its callback metrics), each tag once:
    every finite number of a structure, ``test/<S>/<name>``, and the means over the run's
    structures of :data:`SUMMARY_METRICS`, ``test/<name>`` (the HParams table's headline columns
    and a sweeper's ``optimized_metric``). Per-subject values, the other means and the run's
    counts (``subjects``) stay in ``metrics.json`` only."""
    def wanted(tag: str) -> bool:
        parts = tag.split("/")
        if parts[0] != "test" or "per_subject" in tag:
            return False
        return len(parts) == 3 or (len(parts) == 2 and parts[1] in SUMMARY_METRICS)

    return {k: float(v) for k, v in _flatten(metrics).items()
            if wanted(k) and isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v)}


def _flatten(d: dict, prefix: str = "") -> dict:
    flat = {}
    for k, v in d.items():
        key = f"{prefix}/{k}" if prefix else str(k)
        if isinstance(v, dict):
            flat.update(_flatten(v, key))
        else:
            flat[key] = v
    return flat
