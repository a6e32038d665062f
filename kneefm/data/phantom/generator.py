"""Generate a phantom dataset laid out like a real one.

Layout of ``root``::

    images/<id>.nii.gz        uint8 label maps (FB=1, FC=2, TB=3, TCM=4, TCL=5), affine in mm
    autoseg/<id>.nii.gz       simulated automatic segmentation on the same grid (if enabled)
    ground_truth/<id>.npz     parameters of the subject's map to the canonical template
    split.json                {"train": [ids], "test": [ids]}
    phantom.json              generation config, version, per-subject pathology and split

Subject ``i`` depends only on ``(config.seed, i)`` and the generation settings, so the result
is identical for any ``n_jobs``. Every file is written atomically (temporary file +
``os.replace``) and ``phantom.json`` last; a second call with the same configuration finds all
files and does nothing.
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kneefm.cache import atomic_save_npz, atomic_write_text
from kneefm.data.io import write_label_map
from kneefm.errors import KneeFMError
from kneefm.linalg import random_rotation

from .autoseg import simulate_autoseg
from .autoseg_model import AUTOSEG_PRESETS
from .ground_truth import PHANTOM_MARKER, ground_truth_arrays
from .plates import PLATE_VARIATIONS, check_plate_variation
from .population import plan_population, sample_subject
from .rasterize import grid_shape, rasterize_subject

PHANTOM_VERSION = 1


@dataclass(frozen=True)
class PhantomConfig:
    """Settings of a phantom dataset (all lengths in mm).

    ``spacing`` is (x, y, z) voxel size; ``fov_mm`` a cube edge or (x, y, z) extents;
    ``image_center`` the world position of the volume centre (the canonical joint centre sits
    there up to the per-scan pose). ``coarse_step_mm`` is the rasteriser's coarse grid (the
    warp is interpolated from it; 1.8 mm flips < 0.3 % of boundary voxels against exact
    evaluation). ``n_jobs`` only changes speed, never the result.

    ``plate_variation`` (:mod:`.plates`): ``"narrow"`` (the phantom as before, bit for bit) or
    ``"realistic"`` (per-subject extent, centre, rim shape and thickness of the tibial cartilage
    plates, with literature-based spreads; the ground truth stays exact). It enters
    ``phantom.json`` (``config.plate_variation``) whenever it is not ``"narrow"``; a ``"narrow"``
    phantom's ``phantom.json`` is the same as before the option existed, so existing phantom folders
    stay valid, and a folder generated with the other setting is regenerated, never reused.

    ``autoseg_errors`` (:mod:`.autoseg_model`, ``docs/phantom_autoseg.md``): the error model of the
    simulated automatic segmentations, ``"under"`` (as before, bit for bit: mostly
    under-segmentation) or ``"realistic"`` (the same errors plus over-segmentation next to the tibial
    plates, cartilage islands, medial-lateral plate merges and lost edge slices, with rates from the
    automatic knee segmentation literature). Only ``autoseg/`` depends on it; it enters
    ``phantom.json`` (``config.autoseg_errors``) whenever it is not ``"under"``, as ``plate_variation``.

    ``grid_rotation_deg``: each subject's voxel grid turned about ``image_center`` by its own
    rotation, of an angle uniform in ``[0, grid_rotation_deg]`` about a uniformly random axis (stream
    ``(seed, index, 2)``), as real scans are planned obliquely, each differently (:meth:`subject_affine`).
    The anatomy stays where it is in the world, so the ground truth does not change; what changes is
    how it is voxelised (staircases and triangulations no longer shared with the template), and
    where the field of view cuts the shafts. ``0`` (the default) is the phantom as before, bit for
    bit, and enters ``phantom.json`` only when it is not 0.
    """

    n_subjects: int = 60
    seed: int = 0
    spacing: tuple[float, float, float] = (0.6, 0.6, 0.7)
    fov_mm: float | tuple[float, float, float] = 120.0
    pathology_fraction: float = 0.25
    test_fraction: float = 0.3
    n_jobs: int = 1
    rotation_deg: float = 10.0
    translation_mm: float = 10.0
    rbf_count: int = 8
    rbf_sigma_mm: float = 22.0
    rbf_amplitude_mm: float = 3.0
    image_center: tuple[float, float, float] = (15.0, -20.0, 35.0)
    autoseg: bool = True
    coarse_step_mm: float = 1.8
    plate_variation: str = "narrow"
    autoseg_errors: str = "under"
    grid_rotation_deg: float = 0.0

    def __post_init__(self):
        def bad(name, why):
            raise KneeFMError(f"PhantomConfig.{name}={getattr(self, name)!r}: {why}")
        if int(self.n_subjects) < 1:
            bad("n_subjects", "need at least one subject")
        spacing = np.asarray(self.spacing, float)
        if spacing.shape != (3,) or np.any(spacing <= 0):
            bad("spacing", "must be three positive voxel sizes in mm")
        fov = np.broadcast_to(np.asarray(self.fov_mm, float), (3,)) if np.ndim(self.fov_mm) in (0, 1) else None
        if fov is None or np.any(fov < 60) or np.any(fov > 400):
            bad("fov_mm", "must be one or three extents between 60 and 400 mm")
        if np.any(fov / spacing < 8):
            bad("spacing", "too coarse for the field of view (need >= 8 voxels per axis)")
        for name in ("pathology_fraction", "test_fraction"):
            if not 0.0 <= float(getattr(self, name)) < 1.0:
                bad(name, "must lie in [0, 1)")
        if self.rotation_deg < 0 or self.translation_mm < 0 or self.rbf_amplitude_mm < 0:
            bad("rotation_deg", "pose and warp magnitudes must be non-negative")
        if self.rbf_sigma_mm <= 0 or self.rbf_count < 0 or self.coarse_step_mm <= 0:
            bad("rbf_sigma_mm", "rbf_sigma_mm > 0, rbf_count >= 0 and coarse_step_mm > 0 required")
        if self.plate_variation not in PLATE_VARIATIONS:
            bad("plate_variation", f"must be one of {PLATE_VARIATIONS}")
        if self.autoseg_errors not in AUTOSEG_PRESETS:
            bad("autoseg_errors", f"must be one of {AUTOSEG_PRESETS}")
        if not 0.0 <= float(self.grid_rotation_deg) <= 45.0:
            bad("grid_rotation_deg", "must lie in [0, 45] degrees")
        object.__setattr__(self, "spacing", tuple(float(s) for s in spacing))
        if np.ndim(self.fov_mm):
            object.__setattr__(self, "fov_mm", tuple(float(f) for f in self.fov_mm))
        object.__setattr__(self, "image_center", tuple(float(c) for c in self.image_center))

    def generation_settings(self) -> dict:
        """The settings that determine the files (everything except ``n_jobs``), JSON-ready.

        ``plate_variation`` is left out when it is ``"narrow"`` and ``autoseg_errors`` when it is
        ``"under"`` (the phantom from before the options existed, whose ``phantom.json`` has no such
        keys), and each is recorded otherwise.
        """
        d = dataclasses.asdict(self)
        d.pop("n_jobs")
        for key, old in (("plate_variation", "narrow"), ("autoseg_errors", "under"), ("grid_rotation_deg", 0.0)):
            if d[key] == old:
                d.pop(key)
        return json.loads(json.dumps(d))

    @property
    def shape(self) -> tuple[int, int, int]:
        return grid_shape(self.fov_mm, self.spacing)

    @property
    def coarse_factor(self) -> int:
        """Voxels per coarse-grid step of the rasteriser (``~coarse_step_mm``)."""
        return max(1, int(round(self.coarse_step_mm / min(self.spacing))))

    @property
    def affine(self) -> np.ndarray:
        """Axis-aligned voxel -> world affine (4, 4) with the volume centred on ``image_center``."""
        spacing = np.asarray(self.spacing)
        aff = np.diag([*spacing, 1.0])
        aff[:3, 3] = np.asarray(self.image_center) - (np.asarray(self.shape) - 1) / 2.0 * spacing
        return aff

    def subject_affine(self, index: int) -> np.ndarray:
        """Subject ``index``'s voxel -> world affine (4, 4): :attr:`affine`, turned about
        ``image_center`` by the subject's own grid rotation when ``grid_rotation_deg > 0``."""
        if self.grid_rotation_deg == 0:
            return self.affine
        R = random_rotation(np.random.default_rng(np.random.SeedSequence([self.seed, index, 2])), self.grid_rotation_deg)
        turn = np.eye(4)
        centre = np.asarray(self.image_center)
        turn[:3, :3], turn[:3, 3] = R, centre - R @ centre
        return turn @ self.affine


def subject_id(index: int) -> str:
    """``phantom_000``, ``phantom_001``, ..."""
    return f"phantom_{index:03d}"


def generate_subject(index: int, config: PhantomConfig | None = None
                     ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, dict[str, np.ndarray]]:
    """Label map, simulated autoseg (``None`` if disabled), affine and ground-truth arrays of subject ``index``.

    Shapes: labels, autoseg (X, Y, Z) uint8; affine (4, 4).
    """
    config = config or PhantomConfig()
    if not 0 <= index < config.n_subjects:
        raise KneeFMError(f"subject index {index} outside [0, {config.n_subjects})")
    plan = plan_population(config.n_subjects, config.seed, config.pathology_fraction, config.test_fraction)
    kind = plan.pathology[index]
    half_fov = float(np.max(config.fov_mm)) / 2.0
    anatomy, deformation = sample_subject(
        index, config.seed, kind, np.asarray(config.image_center), rotation_deg=config.rotation_deg,
        translation_mm=config.translation_mm, rbf_count=config.rbf_count, rbf_sigma_mm=config.rbf_sigma_mm,
        rbf_amplitude_mm=config.rbf_amplitude_mm, half_fov=half_fov,
        plate_variation=check_plate_variation(config.plate_variation))
    affine, shape = config.subject_affine(index), config.shape
    labels = rasterize_subject(anatomy, deformation, affine, shape, coarse_factor=config.coarse_factor)
    autoseg = subject_autoseg(labels, index, config) if config.autoseg else None
    return labels, autoseg, affine, ground_truth_arrays(deformation, anatomy, affine, shape, kind)


def subject_autoseg(labels: np.ndarray, index: int, config: PhantomConfig) -> np.ndarray:
    """Simulated automatic segmentation ``(X, Y, Z) uint8`` of subject ``index`` from its true label
    map, with ``config.autoseg_errors`` and the subject's own stream ``(seed, index, 1)``: what
    ``autoseg/<id>.nii.gz`` holds, also for another error preset than the folder's."""
    rng = np.random.default_rng(np.random.SeedSequence([config.seed, index, 1]))
    return simulate_autoseg(labels, config.spacing, rng, errors=config.autoseg_errors)


def _subject_files(root: Path, sid: str, with_autoseg: bool) -> list[Path]:
    files = [root / "images" / f"{sid}.nii.gz", root / "ground_truth" / f"{sid}.npz"]
    if with_autoseg:
        files.append(root / "autoseg" / f"{sid}.nii.gz")
    return files


def _write_subject(root: Path, index: int, config: PhantomConfig) -> None:
    labels, autoseg, affine, gt = generate_subject(index, config)
    sid = subject_id(index)
    atomic_save_npz(root / "ground_truth" / f"{sid}.npz", **gt)
    if autoseg is not None:
        write_label_map(root / "autoseg" / f"{sid}.nii.gz", autoseg, affine)
    write_label_map(root / "images" / f"{sid}.nii.gz", labels, affine)


def _is_complete(root: Path, config: PhantomConfig) -> bool:
    meta_path = root / "phantom.json"
    if not meta_path.is_file():
        return False
    try:
        meta = json.loads(meta_path.read_text())
    except ValueError:
        return False
    if meta.get("version") != PHANTOM_VERSION or meta.get("config") != config.generation_settings():
        return False
    return all(f.is_file() for i in range(config.n_subjects)
               for f in _subject_files(root, subject_id(i), config.autoseg))


def _remove_stale(root: Path, keep: set[str]) -> None:
    """Delete phantom files of subjects not in ``keep`` (left by an earlier, larger config)."""
    for folder, suffix in (("images", ".nii.gz"), ("autoseg", ".nii.gz"), ("ground_truth", ".npz")):
        for f in (root / folder).glob(f"phantom_*{suffix}"):
            if f.name[: -len(suffix)] not in keep:
                f.unlink()


def generate_phantom(root: str | os.PathLike, config: PhantomConfig | None = None, **overrides) -> Path:
    """Write (or complete) the phantom dataset at ``root``; returns ``root`` as a Path.

    ``overrides`` replace fields of ``config`` (e.g. ``n_subjects=3, spacing=(1, 1, 1)``).
    Idempotent: nothing is recomputed if ``phantom.json`` records the same settings and every
    file exists; with the same settings only missing subjects are generated; with different or
    unknown settings (no ``phantom.json``) every subject is regenerated and files of subjects
    beyond ``n_subjects`` are deleted.
    """
    config = dataclasses.replace(config or PhantomConfig(), **overrides)
    root = Path(root)
    if _is_complete(root, config):
        return root
    root.mkdir(parents=True, exist_ok=True)
    ids = [subject_id(i) for i in range(config.n_subjects)]
    meta_path = root / "phantom.json"
    same = False
    if meta_path.is_file():
        try:
            old = json.loads(meta_path.read_text())
            same = old.get("version") == PHANTOM_VERSION and old.get("config") == config.generation_settings()
        except ValueError:
            same = False
    if not same:  # unknown or different settings: no existing subject file can be trusted
        if meta_path.exists():
            meta_path.unlink()
        _remove_stale(root, set())
    _remove_stale(root, set(ids))
    todo = [i for i in range(config.n_subjects)
            if not all(f.is_file() for f in _subject_files(root, ids[i], config.autoseg))]
    _run(root, todo, config)

    plan = plan_population(config.n_subjects, config.seed, config.pathology_fraction, config.test_fraction)
    split = {"train": [s for s, t in zip(ids, plan.test) if not t], "test": [s for s, t in zip(ids, plan.test) if t]}
    atomic_write_text(root / "split.json", json.dumps(split, indent=1))
    subjects = {s: {"split": "test" if t else "train", "pathology": k is not None, "pathology_kind": k}
                for s, t, k in zip(ids, plan.test, plan.pathology)}
    meta = {PHANTOM_MARKER: True, "version": PHANTOM_VERSION, "config": config.generation_settings(),
            "shape": list(config.shape), "affine": config.affine.tolist(),
            "axes": "x medial-lateral (+lateral), y anterior (+), z superior (+), mm: a left knee in RAS",
            "subjects": subjects}
    atomic_write_text(meta_path, json.dumps(meta, indent=1))
    return root


def _run(root: Path, todo: list[int], config: PhantomConfig) -> None:
    """Write the subjects ``todo`` (in parallel), with progress: start, rate, ETA, end and duration."""
    if not todo:
        return
    from kneefm.parallel import parallel_map
    from kneefm.progress import progress

    results = parallel_map(_write_subject, ((root, i, config) for i in todo), config.n_jobs)
    for _ in progress(results, f"phantom {root.name}: subjects", total=len(todo)):
        pass
