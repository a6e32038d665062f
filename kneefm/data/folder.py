"""A folder of label maps laid out as a dataset: ``<root>/images/<id>.<ext>`` + ``split.json``.

Layout (docs/architecture.md): label maps in ``<root>/images/`` (``.nii.gz``, ``.nii``, ``.mhd``,
``.nrrd``), ids are file stems, optional ``<root>/split.json`` =
``{"train": [ids], "test": [ids]}`` (otherwise a seeded random split, logged), optional simulated
or automatic segmentations in ``<root>/autoseg/<id>.<ext>``. The phantom writes the same layout,
so phantom and real data go through this one reader.

Input checks here (the file-level ones are in :mod:`kneefm.data.io`): the split (an id in both
lists is an error, listed ids without a file are a warning); label values outside the label
mapping (``unknown_labels``); every structure mask kneefm meshes is checked for a plausible extent
and volume (:mod:`kneefm.data.plausibility`; the bounds: ``plausibility``, ``data.plausibility``);
:meth:`LabelMapFolder.check_structures` runs the label checks on every subject up front and reports
all problems at once.

Knee sides (:mod:`kneefm.data.sides`): every subject has one (``knee_sides``, else the dataset's
own record, else ``knee_side``); with ``mirror_left`` a left knee's label map is mirrored onto a
right knee when it is read, and every label map read says which knee it shows
(:class:`~kneefm.data.sides.KneeLabelMap`), so the tibial plates are split on the right side.

Other layouts (nnU-Net, the original OAI-ZIB and SKI10 releases, meshes: :mod:`kneefm.data.layouts`)
are subclasses that find the files and the split their own way (:meth:`LabelMapFolder._label_map_files`,
:meth:`LabelMapFolder._split`) and share everything else.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from kneefm.data.io import LABEL_MAP_SUFFIXES, LabelMap, list_preview, read_label_map, strip_suffix
from kneefm.data.plausibility import (Plausibility, check_structure_mask, label_statistics, structure_problem,
                                      voxel_volume_mm3)
from kneefm.data.sides import KneeLabelMap, mirror_affine, resolve_sides
from kneefm.errors import KneeFMError
from kneefm.parallel import parallel_map
from kneefm.progress import progress
from kneefm.structures import DEFAULT_LABELS, STRUCTURES

log = logging.getLogger(__name__)

UNKNOWN_LABEL_POLICIES = ("error", "warn", "ignore")
"""What a label value outside the label mapping does (``LabelMapFolder.unknown_labels``)."""

SPLITS = ("train", "test")


@dataclass(frozen=True)
class Subject:
    """One scan: its id, label-map file, split and (optionally) an automatic segmentation."""

    id: str
    path: str
    split: str
    autoseg_path: str | None = None


@dataclass(frozen=True)
class LabelScan:
    """What :meth:`LabelMapFolder.check_structures` needs of one label map: per non-zero label its
    voxel count and bounding-box extent (:func:`~kneefm.data.plausibility.label_statistics`), and
    the voxel volume (mm^3); or, for a file that cannot be read, the error text."""

    stats: dict[int, tuple[int, tuple[int, ...]]] = field(default_factory=dict)
    voxel_mm3: float = 0.0
    error: str | None = None


def scan_label_map(path: str) -> LabelScan:
    """Read one label map and summarise its labels (a worker function: returns, never raises)."""
    try:
        lm = read_label_map(path)
    except KneeFMError as exc:
        return LabelScan(error=str(exc))
    return LabelScan(label_statistics(lm.labels), voxel_volume_mm3(lm.affine))


def read_split_file(split_file: Path) -> dict[str, str]:
    """``{id: "train" | "test"}`` from a ``split.json`` of ``{"train": [ids], "test": [ids]}``.

    Ids are strings (JSON numbers are taken as their decimal text, as file stems are). An id in
    both lists is an error, not a warning: a subject that is trained on and tested on leaks into
    the model it is scored against (optimistic generalisation and correspondence errors), and
    which list was meant cannot be guessed (the test list used to win silently).
    """
    try:
        spec = json.loads(split_file.read_text())
        lists = {name: spec.get(name, []) for name in SPLITS}
        if not all(isinstance(v, list) and all(isinstance(i, (str, int)) and not isinstance(i, bool) for i in v)
                   for v in lists.values()):
            raise TypeError("each split must be a list of ids")
    except (json.JSONDecodeError, AttributeError, TypeError) as exc:
        raise KneeFMError(f"split.json is not {{'train': [...], 'test': [...]}} ({exc})",
                          path=str(split_file)) from None
    lists = {name: [str(i) for i in ids] for name, ids in lists.items()}
    both = sorted(set(lists["train"]) & set(lists["test"]))
    if both:
        raise KneeFMError(f"{len(both)} id(s) are listed in both train and test: {list_preview(both)}; a subject "
                          "belongs to one split only", path=str(split_file))
    return {i: name for name, ids in lists.items() for i in ids}


def _absent_label_problem(label: int, present) -> str:
    return f"label {label} is absent; labels present: {sorted(int(v) for v in present if v != 0)}"


@dataclass
class LabelMapFolder:
    """Subjects of a dataset folder, and the binary mask of each structure.

    ``labels`` maps structure names to label values (default OAIZIB-CM). ``split_tibial_cartilage``
    names a single tibial-cartilage label to be split into TCM / TCL by connected components
    (the original OAI-ZIB release); ``knee_side`` tells which side is medial then.

    ``knee_sides`` (``{id: side}``) overrides ``knee_side`` per subject; ``mirror_left`` mirrors
    every left knee onto a right one when its label map is read (:mod:`kneefm.data.sides`).

    ``unknown_labels`` (``error`` | ``warn`` | ``ignore``) is what a label value present in a map
    but in neither ``labels`` nor ``split_tibial_cartilage`` does. Such a value is often a structure
    kneefm does not model (patella, menisci) and harmless, but it can also mean that ``labels``
    does not match the dataset's protocol, so by default each file with one is logged once
    (``warn``); ``error`` refuses the file.

    ``plausibility``: the bounds of the extent and volume checks
    (:class:`~kneefm.data.plausibility.Plausibility`, or a ``data.plausibility`` mapping such as
    ``{"volume_mm3": {"TCM": [50, 20000]}}``; ``None``: the defaults). Read in ``__post_init__``,
    where a bad value is an error naming the setting; afterwards always a ``Plausibility``.
    """

    root: str
    labels: dict[str, int] = field(default_factory=lambda: dict(DEFAULT_LABELS))
    test_fraction: float = 0.3
    seed: int = 0
    split_tibial_cartilage: int | None = None
    knee_side: str = "right"
    max_subjects: int | None = None
    unknown_labels: str = "warn"
    knee_sides: dict[str, str] = field(default_factory=dict)
    mirror_left: bool = False
    plausibility: Plausibility | dict | None = None
    # files whose label values were checked against ``unknown_labels`` (and warned about, if so):
    # each is checked once, also in worker processes that receive a copy of the dataset
    _values_checked: set[str] = field(default_factory=set, init=False, repr=False, compare=False)

    def __post_init__(self):
        self.root = str(self.root)
        if self.unknown_labels not in UNKNOWN_LABEL_POLICIES:
            raise KneeFMError(f"unknown_labels must be one of {UNKNOWN_LABEL_POLICIES}, got {self.unknown_labels!r}",
                              path=self.root)
        self.plausibility = Plausibility.from_config(self.plausibility)
        unknown = [s for s in self.labels if s not in STRUCTURES]
        if unknown:
            raise KneeFMError(f"label mapping names unknown structures {unknown}; known: {STRUCTURES}",
                              path=self.root)
        files, ids = self._label_map_files()
        all_ids = list(ids)
        if self.max_subjects is not None:
            files, ids = files[: self.max_subjects], ids[: self.max_subjects]
        split = self._split(ids, all_ids)
        autoseg = Path(self.root) / "autoseg"
        auto_files = {strip_suffix(p): str(p) for p in autoseg.iterdir()} if autoseg.is_dir() else {}
        self.subjects = [Subject(i, str(p), split[i], auto_files.get(i)) for i, p in zip(ids, files)]
        self.sides = resolve_sides(ids, self.knee_side, self._sides_record(), self.knee_sides, where=self.root)
        self.plausibility.log_changes(self.root)
        if not self.mirror_left and len(set(self.sides.values())) > 1:
            log.warning("%s holds %d left and %d right knees and data.mirror_left=false: a correspondence between a "
                        "left and a right knee maps medial onto lateral; set data.mirror_left=true", self.root,
                        list(self.sides.values()).count("left"), list(self.sides.values()).count("right"))

    # -- subjects ---------------------------------------------------------------------------
    def _label_map_files(self) -> tuple[list[Path], list[str]]:
        """The label-map files of ``images/`` (sorted) and their ids; ids must be unique."""
        images = Path(self.root) / "images"
        if not images.is_dir():
            raise KneeFMError("dataset folder has no images/ sub-folder (expected <root>/images/<id>.nii.gz)",
                              path=self.root)
        files = sorted(p for p in images.iterdir() if p.name.lower().endswith(LABEL_MAP_SUFFIXES))
        if not files:
            raise KneeFMError(f"no label maps ({', '.join(LABEL_MAP_SUFFIXES)}) in images/", path=str(images))
        ids = [strip_suffix(p) for p in files]
        dupes = sorted({i for i in ids if ids.count(i) > 1})
        if dupes:
            raise KneeFMError(f"several files share the id(s) {dupes}", path=str(images))
        return files, ids

    def _sides_record(self):
        """The dataset's own record of knee sides (``None``: it has none; a layout may have one)."""
        return None

    def _split(self, ids: list[str], all_ids: list[str]) -> dict[str, str]:
        """Split of ``ids`` from ``split.json``, or a seeded random one without it.

        Every id must be listed. Listed ids with no file in ``images/`` (``all_ids``: before
        ``max_subjects``) are logged once and ignored: a split file shared by several copies of a
        dataset may list more subjects than one copy holds.
        """
        split_file = Path(self.root) / "split.json"
        if not split_file.exists():
            return self._random_split(ids)
        split = read_split_file(split_file)
        no_file = sorted(set(split) - set(all_ids))
        if no_file:
            log.warning("%s lists %d id(s) that have no label map in images/ (ignored): %s", split_file,
                        len(no_file), list_preview(no_file))
        missing = [i for i in ids if i not in split]
        if missing:
            raise KneeFMError(f"split.json does not list {len(missing)} subject(s), e.g. {missing[:3]}",
                              path=str(split_file))
        return {i: split[i] for i in ids}

    def _random_split(self, ids: list[str]) -> dict[str, str]:
        """A seeded random split (``seed``, ``test_fraction``), logged: the split decides which
        subjects a model is scored on, so a run says where it came from."""
        rng = np.random.default_rng(self.seed)
        order = rng.permutation(len(ids))
        n_test = int(round(self.test_fraction * len(ids)))
        test = {ids[k] for k in order[:n_test]}
        log.info("%s has no split.json: seeded random split (seed=%d, test_fraction=%g): %d train, %d test",
                 self.root, self.seed, self.test_fraction, len(ids) - n_test, n_test)
        return {i: ("test" if i in test else "train") for i in ids}

    @property
    def ids(self) -> list[str]:
        return [s.id for s in self.subjects]

    def subject(self, subject_id: str) -> Subject:
        for s in self.subjects:
            if s.id == subject_id:
                return s
        raise KneeFMError(f"no subject {subject_id!r} in the dataset", path=self.root)

    def split_ids(self, split: str) -> list[str]:
        return [s.id for s in self.subjects if s.split == split]

    # -- knee sides -------------------------------------------------------------------------
    def side_of(self, subject_id: str) -> str:
        """The subject's knee as scanned (``right`` | ``left``), before any mirroring."""
        self.subject(subject_id)
        return self.sides[subject_id]

    def is_mirrored(self, subject_id: str) -> bool:
        """Whether the subject is mirrored onto a right knee when read (a left knee, ``mirror_left``)."""
        return self.mirror_left and self.side_of(subject_id) == "left"

    def _as_knee(self, label_map: LabelMap, subject_id: str) -> KneeLabelMap:
        """The label map as the knee kneefm models: mirrored if the subject is, with its side."""
        if self.is_mirrored(subject_id):
            return KneeLabelMap(label_map.labels, mirror_affine(label_map.affine), label_map.path, knee_side="right",
                                mirrored=True)
        return KneeLabelMap(label_map.labels, label_map.affine, label_map.path, knee_side=self.side_of(subject_id))

    def subject_key(self, subject_id: str) -> list:
        """Everything read from a subject depends on, for keys of caches computed from the whole
        subject (template features, registrations): the file's digest, the label mapping, the split
        label, the side (and whether mirrored)."""
        from kneefm.cache import file_digest

        key = [file_digest(self.subject(subject_id).path), self.labels, self.split_tibial_cartilage,
               self.side_of(subject_id)]
        return (key + ["mirrored"]) if self.is_mirrored(subject_id) else key

    def source_key(self, subject_id: str, structure: str) -> list:
        """Everything a structure's shape of a subject is computed from, for the shape cache:
        :meth:`subject_key` with the structure after the digest (the key of shapes cached before
        sides existed, for an unmirrored subject)."""
        digest, *rest = self.subject_key(subject_id)
        return [digest, structure, *rest]

    # -- label values -----------------------------------------------------------------------
    def _is_split(self, structure: str) -> bool:
        """Whether the structure is a plate split from one tibial-cartilage label."""
        return self.split_tibial_cartilage is not None and structure in ("TCM", "TCL")

    def has_structure(self, subject_id: str, structure: str) -> bool:
        """Whether ``structure`` can be read for the subject: a label value is configured for it
        (whether the map holds that label is checked when it is read)."""
        return self._label_of(structure) is not None

    def _label_of(self, structure: str) -> int | None:
        """The label value a structure is read from (the tibial label for split plates)."""
        return self.split_tibial_cartilage if self._is_split(structure) else self.labels.get(structure)

    def _known_labels(self) -> set[int]:
        """Background and every label value of the mapping."""
        split = set() if self.split_tibial_cartilage is None else {int(self.split_tibial_cartilage)}
        return {0, *(int(v) for v in self.labels.values()), *split}

    def _values_to_check(self, path: str) -> bool:
        """Whether a file's label values still have to go through ``unknown_labels``."""
        return self.unknown_labels != "ignore" and path not in self._values_checked

    def _mapping_text(self) -> str:
        """The label mapping, for messages."""
        split = self.split_tibial_cartilage
        return f"labels: {self.labels}" + ("" if split is None else f", split_tibial_cartilage: {split}")

    def _unknown_label_problem(self, path: str, present) -> str | None:
        """Apply ``unknown_labels`` to the label values present in one file (call it once per file:
        :meth:`_values_to_check`).

        ``warn`` logs the file's unknown values (once, whichever structure is read first) and
        returns ``None``; ``error`` returns the problem, for the caller to raise or collect."""
        unknown = sorted(int(v) for v in present if int(v) not in self._known_labels())
        if unknown and self.unknown_labels == "error":
            return (f"label value(s) {list_preview(unknown)} are in no structure's label mapping "
                    f"({self._mapping_text()}); fix data.labels, or set data.unknown_labels=warn to ignore them")
        if unknown:
            log.warning("%s: label value(s) %s are in no structure's label mapping (%s); ignored "
                        "(data.unknown_labels=warn)", path, list_preview(unknown), self._mapping_text())
        self._values_checked.add(path)
        return None

    # -- masks ------------------------------------------------------------------------------
    def read(self, subject_id: str, source: str = "images") -> LabelMap:
        """The label map of a subject (``source="autoseg"`` for its automatic segmentation),
        its label values checked against ``unknown_labels`` on the first read of the file; mirrored
        onto a right knee if the subject is (:meth:`is_mirrored`)."""
        sub = self.subject(subject_id)
        path = sub.path if source == "images" else sub.autoseg_path
        if path is None:
            raise KneeFMError(f"subject has no {source} file", path=self.root, subject=subject_id)
        label_map = read_label_map(path)
        if self._values_to_check(path):
            problem = self._unknown_label_problem(path, np.unique(label_map.labels))
            if problem is not None:
                raise KneeFMError(problem, path=path, subject=subject_id)
        return self._as_knee(label_map, subject_id)

    def structure_mask(self, label_map: LabelMap, structure: str) -> np.ndarray:
        """Binary mask of one structure in a label map (splitting tibial cartilage if configured),
        checked for a plausible extent and volume (:mod:`kneefm.data.plausibility`, bounds: ``plausibility``)."""
        label = self._label_of(structure)
        if label is None:
            raise KneeFMError(f"no label value configured for this structure ({self._mapping_text()})",
                              path=label_map.path, structure=structure)
        if self._is_split(structure):
            side = getattr(label_map, "knee_side", self.knee_side)  # a KneeLabelMap knows its knee
            mask = split_tibial_cartilage(label_map, label, side)[structure]
        else:
            mask = label_map.labels == label
            if not mask.any():
                raise KneeFMError(_absent_label_problem(label, np.unique(label_map.labels)),
                                  path=label_map.path, structure=structure)
        check_structure_mask(mask, label_map.affine, structure, path=label_map.path, plausibility=self.plausibility)
        return mask

    # -- the up-front check -----------------------------------------------------------------
    def check_structures(self, structures, n_jobs: int = 1) -> dict[str, tuple[int, ...]]:
        """Check every subject's label map for ``structures`` before any meshing; one error for all.

        Each map is read once (``n_jobs`` worker processes, :func:`kneefm.parallel.parallel_map`)
        and every problem of every subject is collected: a file that cannot be read, a structure
        whose label is absent, a structure whose extent or volume is implausible
        (:func:`~kneefm.data.plausibility.structure_problem`; plates split from one tibial label
        are checked when they are split, in :meth:`structure_mask`), and label values outside the
        mapping under ``unknown_labels="error"`` (under ``"warn"`` each such file is logged once,
        here and never again on later reads). Raises one :class:`KneeFMError` listing them all, so
        a dataset is fixed in one pass instead of one failed run per file, and a run does not fail
        hours into meshing on its last subject.

        Returns each subject's non-zero label values.
        """
        structures = list(structures)
        unknown = [s for s in structures if s not in STRUCTURES]
        unmapped = [s for s in structures if s in STRUCTURES and self._label_of(s) is None]
        if unknown or unmapped:
            raise KneeFMError(f"structure(s) {unknown + unmapped} have no label value ({self._mapping_text()}; "
                              f"structures: {STRUCTURES})", path=self.root)
        scans = parallel_map(scan_label_map, ((s.path,) for s in self.subjects), n_jobs)
        problems, present = [], {}
        for sub, scan in zip(self.subjects, progress(scans, "checking label maps", total=len(self.subjects))):
            if scan.error is not None:
                problems.append(scan.error)
                continue
            present[sub.id] = tuple(sorted(scan.stats))
            problems.extend(self._scan_problems(sub, scan, structures))
        if problems:
            raise KneeFMError(f"{len(problems)} problem(s) in the label maps, found before meshing:\n  "
                              + "\n  ".join(problems), path=self.root)
        return present

    def _scan_problems(self, sub: Subject, scan: LabelScan, structures: list[str]) -> list[str]:
        """The problems of one scanned label map, each as ``<file>, subject <id>, structure <S>: ...``."""
        problems = []
        for structure in structures:
            label = self._label_of(structure)
            if label not in scan.stats:
                problem = _absent_label_problem(label, scan.stats)
            elif self._is_split(structure):
                problem = None
            else:
                problem = structure_problem(structure, *scan.stats[label], scan.voxel_mm3, self.plausibility)
            if problem is not None:
                problems.append(str(KneeFMError(problem, path=sub.path, subject=sub.id, structure=structure)))
        problem = self._unknown_label_problem(sub.path, scan.stats) if self._values_to_check(sub.path) else None
        if problem is not None:
            problems.append(str(KneeFMError(problem, path=sub.path, subject=sub.id)))
        return problems


def split_tibial_cartilage(label_map: LabelMap, label: int, knee_side: str = "right") -> dict[str, np.ndarray]:
    """Split one tibial-cartilage label into medial (TCM) and lateral (TCL) plates.

    The two largest 26-connected components are the plates; smaller fragments join the plate
    whose centroid is nearest. Medial is the plate nearer the body midline: in RAS world
    coordinates a right knee's medial side has the larger x (towards the patient's left), a
    left knee's the smaller x.
    """
    from scipy import ndimage
    from nibabel.affines import apply_affine

    if knee_side not in ("right", "left"):
        raise KneeFMError(f"knee_side must be 'right' or 'left', got {knee_side!r}", path=label_map.path)
    mask = label_map.labels == label
    comp, n = ndimage.label(mask, structure=np.ones((3, 3, 3)))
    if n < 2:
        raise KneeFMError(f"tibial cartilage label {label} has {n} connected component(s); cannot split it into "
                          "medial and lateral plates", path=label_map.path, structure="TCM/TCL")
    sizes = np.bincount(comp.ravel())[1:]
    order = np.argsort(sizes)[::-1] + 1
    centroids = {c: apply_affine(label_map.affine, np.mean(np.argwhere(comp == c), axis=0)) for c in order}
    a, b = order[0], order[1]
    plate = {a: comp == a, b: comp == b}
    for c in order[2:]:
        nearest = a if np.linalg.norm(centroids[c] - centroids[a]) <= np.linalg.norm(centroids[c] - centroids[b]) else b
        plate[nearest] |= comp == c
    a_is_medial = (centroids[a][0] > centroids[b][0]) == (knee_side == "right")
    medial, lateral = (a, b) if a_is_medial else (b, a)
    return {"TCM": plate[medial], "TCL": plate[lateral]}
