"""A folder of surface meshes, one file per subject and structure, for users who already have surfaces.

**Layouts** (``.ply``, ``.stl``, ``.obj``, ``.vtk``: :mod:`kneefm.data.mesh_io`), one per dataset:

* by structure: ``<root>/<structure>/<id>.<ext>``, the folder named by a kneefm code (``FB``,
  ``TCM``, ...) or a name of :mod:`kneefm.data.label_names` (``femur``, ``femoral_cartilage``,
  ``medial tibial cartilage``, ...) -- as ShapeWorks projects and published shape collections
  group their meshes;
* flat: ``<root>/<id>_<code>.<ext>``, e.g. ``9001104_FB.ply``, ``9001104_TCM.vtk`` (the code is
  the part after the last ``_``, any case; the id may hold ``_`` itself).

Files that fit neither are listed in one warning; a subject may lack structures (a run needs
only its own). Split: ``<root>/split.json`` when present, else kneefm's seeded random split.
Coordinates: millimetres, every structure of a subject in one world frame, x the patient's
left-right axis (RAS or LPS, as 3D Slicer and ITK-based tools write them), which is what
mirroring a left knee reflects (:mod:`kneefm.data.sides`). A tibial-cartilage mesh holding both
plates cannot be split (one file each for TCM and TCL).

**What skips meshing.** :meth:`MeshFolder.surface` gives a structure's vertices and faces (mirrored
for a mirrored left knee); the shape pipeline builds the :class:`~kneefm.geometry.shape.Shape`
from them (clean-up, decimation to ``shape.target_faces``, Laplacian, eigenpairs, normals,
areas: :func:`kneefm.geometry.build.surface_to_shape_mesh`); ``shape.smooth_sigma_mm`` (a voxel
smoothing) does not apply.

**Label-map features from meshes.** Template choice (features of the label maps) and the Dice of
reconstructions need a label map: :meth:`MeshFolder.read` rasterises the subject's meshes onto an
axis-aligned grid of ``voxel_mm`` voxels around them (``voxelize``: the run layer passes
:func:`kneefm.evaluation.voxelize_structures`; overlaps go to the smaller structure, as for
reconstructions) with the default labels (FB=1, FC=2, TB=3, TCM=4, TCL=5). Both then work as on
label maps; on an open surface (boundary edges) the rasterisation is unreliable, which the
up-front check warns about. There are no automatic segmentations.

**Up-front check** (:meth:`MeshFolder.check_structures`): every requested structure of every
subject has a file that reads as triangles whose enclosed volume lies in the structure's
plausible range (:data:`kneefm.data.plausibility.VOLUME_BOUNDS_MM3`, or the dataset's
``plausibility``, ``data.plausibility.volume_mm3``: catches metres or centimetres for millimetres
and a mesh in the wrong folder); all problems in one error.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from kneefm.data.folder import LabelMapFolder
from kneefm.data.label_names import TIBIAL_CARTILAGE, structure_of_name
from kneefm.data.mesh_io import MESH_SUFFIXES, boundary_edge_count, read_mesh
from kneefm.data.plausibility import DEFAULT_PLAUSIBILITY, Plausibility, _mm3, volume_hint
from kneefm.data.sides import KneeLabelMap, mirror_mesh
from kneefm.errors import KneeFMError
from kneefm.parallel import parallel_map
from kneefm.progress import progress
from kneefm.structures import DEFAULT_LABELS, STRUCTURE_NAMES, STRUCTURES

log = logging.getLogger(__name__)


def _is_mesh(path: Path) -> bool:
    return path.is_file() and path.suffix.lower() in MESH_SUFFIXES


def _by_structure(root: Path) -> dict[tuple[str, str], Path]:
    """``{(id, structure): file}`` of the by-structure layout."""
    found = {}
    for folder in sorted(p for p in root.iterdir() if p.is_dir()):
        structure = structure_of_name(folder.name)
        if structure == TIBIAL_CARTILAGE:
            raise KneeFMError("one mesh of both tibial plates cannot be split into TCM and TCL; give one folder "
                              "each (TCM/, TCL/)", path=str(folder))
        if structure is None:
            continue
        for p in sorted(filter(_is_mesh, folder.iterdir())):
            if (p.stem, structure) in found:
                raise KneeFMError(f"two meshes of subject {p.stem!r}: {found[(p.stem, structure)].name}, {p.name}",
                                  path=str(folder), structure=structure)
            found[(p.stem, structure)] = p
    return found


def _flat(root: Path) -> tuple[dict[tuple[str, str], Path], list[str]]:
    """``{(id, structure): file}`` of the flat layout, and the mesh files that do not fit it."""
    found, stray = {}, []
    for p in sorted(filter(_is_mesh, root.iterdir())):
        sid, _, code = p.stem.rpartition("_")
        if not sid or code.upper() not in STRUCTURES:
            stray.append(p.name)
            continue
        if (sid, code.upper()) in found:
            raise KneeFMError(f"two meshes of subject {sid!r}: {found[(sid, code.upper())].name}, {p.name}",
                              path=str(root), structure=code.upper())
        found[(sid, code.upper())] = p
    return found, stray


def find_meshes(root: str | Path) -> dict[str, dict[str, Path]]:
    """``{id: {structure: file}}`` of a mesh folder (module docstring), ids sorted."""
    root = Path(root)
    if not root.is_dir():
        raise KneeFMError("mesh folder does not exist", path=str(root))
    by_structure = _by_structure(root)
    flat, stray = _flat(root)
    if by_structure and flat:
        raise KneeFMError("both layouts at once: structure folders (<structure>/<id>.ply) and flat files "
                          "(<id>_<structure>.ply); keep one", path=str(root))
    found = by_structure or flat
    if not found:
        raise KneeFMError(f"no meshes ({', '.join(MESH_SUFFIXES)}) as <root>/<structure>/<id>.<ext> or "
                          f"<root>/<id>_<structure>.<ext> (structures {', '.join(STRUCTURES)})", path=str(root))
    if stray and not by_structure:
        log.warning("%s: %d mesh file(s) not named <id>_<structure> (ignored): %s", root, len(stray), stray[:10])
    subjects: dict[str, dict[str, Path]] = {}
    for (sid, structure), p in sorted(found.items()):
        subjects.setdefault(sid, {})[structure] = p
    return {sid: {s: files[s] for s in STRUCTURES if s in files} for sid, files in sorted(subjects.items())}


def mesh_problem(path: str, structure: str,
                 plausibility: Plausibility = DEFAULT_PLAUSIBILITY) -> tuple[str | None, bool]:
    """Why a structure's mesh file is unusable (or ``None``), and whether it is open (a worker
    function: returns, never raises). The enclosed volume is checked against the structure's range
    of ``plausibility`` (default: the module's bounds; none where its volume check is off)."""
    try:
        verts, faces = read_mesh(path)
    except KneeFMError as exc:
        return str(exc), False
    if boundary_edge_count(faces):
        return None, True  # an open surface encloses no volume to check
    bounds = plausibility.volume_mm3[structure]
    if bounds is None:
        return None, False
    from kneefm.geometry.mesh_ops import signed_volume

    volume = abs(signed_volume(verts, faces))
    low, high = bounds
    if not low <= volume <= high:
        return (f"{path}, structure {structure}: the mesh encloses {volume:,.4g} mm^3, outside the plausible range "
                f"{_mm3(low)} - {_mm3(high)} mm^3 for the {STRUCTURE_NAMES[structure]}: are the coordinates in "
                "millimetres, and is the mesh in the right folder?" + volume_hint(structure)), False
    return None, False


@dataclass
class MeshFolder(LabelMapFolder):
    """Subjects of a mesh folder (module docstring): the :class:`LabelMapFolder` interface, with
    :meth:`surface` for the shape pipeline and rasterised label maps from :meth:`read`."""

    labels: dict[str, int] = field(default_factory=lambda: dict(DEFAULT_LABELS))
    voxel_mm: float = 0.5
    voxelize: Callable | None = field(default=None, repr=False, compare=False)

    def __post_init__(self):
        if not self.voxel_mm > 0:
            raise KneeFMError(f"voxel_mm must be positive, got {self.voxel_mm}", path=str(self.root))
        super().__post_init__()

    def _label_map_files(self) -> tuple[list[Path], list[str]]:
        self.meshes = find_meshes(self.root)
        ids = list(self.meshes)
        return [next(iter(self.meshes[i].values())) for i in ids], ids

    # -- surfaces ---------------------------------------------------------------------------
    def has_structure(self, subject_id: str, structure: str) -> bool:
        """Whether the subject has a mesh file of ``structure``."""
        return structure in self.meshes.get(subject_id, {})

    def mesh_path(self, subject_id: str, structure: str) -> str:
        """The subject's mesh file of ``structure``."""
        self.subject(subject_id)
        path = self.meshes[subject_id].get(structure)
        if path is None:
            raise KneeFMError(f"no {structure} mesh for this subject (meshes: {', '.join(self.meshes[subject_id])})",
                              path=self.root, subject=subject_id, structure=structure)
        return str(path)

    def surface(self, subject_id: str, structure: str) -> tuple[np.ndarray, np.ndarray]:
        """``verts (n, 3)`` mm and ``faces (f, 3)`` of a structure, mirrored for a mirrored left knee."""
        verts, faces = read_mesh(self.mesh_path(subject_id, structure))
        return mirror_mesh(verts, faces) if self.is_mirrored(subject_id) else (verts, faces)

    def source_key(self, subject_id: str, structure: str) -> list:
        """The structure's mesh file digest, the structure, whether mirrored: what its shape is built from."""
        from kneefm.cache import file_digest

        key = [file_digest(self.mesh_path(subject_id, structure)), structure, "surface mesh"]
        return (key + ["mirrored"]) if self.is_mirrored(subject_id) else key

    def subject_key(self, subject_id: str) -> list:
        """Every mesh file's digest, the rasterisation's voxel size, whether mirrored: what anything read
        from the subject (its shapes, its rasterised label map) depends on."""
        from kneefm.cache import file_digest

        self.subject(subject_id)
        key = [{s: file_digest(p) for s, p in self.meshes[subject_id].items()}, "surface meshes", self.voxel_mm]
        return (key + ["mirrored"]) if self.is_mirrored(subject_id) else key

    # -- label maps from surfaces -----------------------------------------------------------
    def read(self, subject_id: str, source: str = "images") -> KneeLabelMap:
        """The subject's meshes rasterised onto a ``voxel_mm`` grid around them (module docstring)."""
        if source != "images":
            raise KneeFMError(f"a mesh dataset has no {source} files", path=self.root, subject=subject_id)
        if self.voxelize is None:
            raise KneeFMError("this mesh dataset was built without a voxeliser, so it has no label maps (for the "
                              "template choice and Dice); build it with kneefm.runs.datasets.build_dataset",
                              path=self.root, subject=subject_id)
        meshes = {s: self.surface(subject_id, s) for s in self.meshes[subject_id]}
        points = np.concatenate([v for v, _ in meshes.values()])
        origin = points.min(axis=0) - 2 * self.voxel_mm
        shape = tuple(int(n) for n in np.ceil((points.max(axis=0) + 2 * self.voxel_mm - origin) / self.voxel_mm) + 1)
        affine = np.diag([self.voxel_mm] * 3 + [1.0])
        affine[:3, 3] = origin
        labels = self.voxelize(meshes, shape, affine, {s: self.labels[s] for s in meshes})
        mirrored = self.is_mirrored(subject_id)
        return KneeLabelMap(np.asarray(labels, dtype=np.int16), affine, self.subject(subject_id).path,
                            knee_side="right" if mirrored else self.side_of(subject_id), mirrored=mirrored)

    # -- the up-front check -----------------------------------------------------------------
    def check_structures(self, structures, n_jobs: int = 1) -> dict[str, tuple[int, ...]]:
        """Every requested structure of every subject: a mesh file, readable, of plausible volume
        (module docstring); one error for all problems, one warning for all open surfaces.
        Returns each subject's labels (default values) of the structures it has meshes of."""
        structures = list(structures)
        unknown = [s for s in structures if s not in STRUCTURES]
        if unknown:
            raise KneeFMError(f"unknown structure(s) {unknown}; structures: {STRUCTURES}", path=self.root)
        problems, jobs = [], []
        for sub in self.subjects:
            for s in structures:
                if s in self.meshes[sub.id]:
                    jobs.append((sub.id, s))
                else:
                    problems.append(str(KneeFMError(f"no {s} mesh (meshes: {', '.join(self.meshes[sub.id])})",
                                                    path=self.root, subject=sub.id, structure=s)))
        results = parallel_map(mesh_problem, ((str(self.meshes[i][s]), s, self.plausibility) for i, s in jobs),
                               n_jobs)
        open_files = []
        for (sid, s), (problem, is_open) in zip(jobs, progress(results, "checking meshes", total=len(jobs))):
            if problem is not None:
                problems.append(problem)
            if is_open:
                open_files.append(str(self.meshes[sid][s]))
        if open_files:
            log.warning("%d open surface(s) (boundary edges; no volume check; template features and Dice from an open "
                        "surface are unreliable): %s", len(open_files), open_files[:10])
        if problems:
            raise KneeFMError(f"{len(problems)} problem(s) in the meshes, found before any shape was built:\n  "
                              + "\n  ".join(problems), path=self.root)
        return {sid: tuple(sorted(self.labels[s] for s in files)) for sid, files in self.meshes.items()}
