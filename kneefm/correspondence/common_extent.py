"""Every shape of a run cut to the part of the knee that every image of the cohort holds.

Why. A scan ends somewhere up the femoral shaft and down the tibial one, and where depends on the
scan (pose, size, planning). On the 60-subject phantom the femur is cut 49-70 mm above the joint
(canonical frame), the template's at 61 mm, so up to 14 % of the template's femur vertices have no
counterpart on the shortest subject. A full-to-full functional map then brings cut onto cut and
stretches the shaft (``deep_fmap``'s error in the top sixth of the femur: 4.70 mm, against 1.89 mm
on the condyles), and a shape model learns where each image ended as a mode of anatomy. SSM
pipelines crop bones to a common length for this reason; this module finds the common length
from the images themselves.

What (``shape.common_fov_margin_mm = m``; ``null``, the default, leaves shapes whole):

1. the knees' alignment ``T_s`` (4 x 4, template -> subject s, :func:`kneefm.correspondence.knee_frame.knee_alignment`)
   of every subject, the identity for the template;
2. the common region in the template's frame,
   ``Omega = FOV_template(m)  n  intersection_s T_s^-1 (FOV_s(m))``, where ``FOV(m)`` is an image's
   box of voxel cells shrunk by ``m`` mm (:func:`kneefm.geometry.field_of_view.field_of_view`):
   a point of Omega lies at least ``m`` mm inside every image once the knees are aligned, so every
   template vertex kept has a counterpart in every subject up to an alignment error below ``m``
   (the knees' alignment is 0.7-6.3° off on the phantom, ~3 mm 60 mm up a shaft);
3. the template's shape of every structure cut to Omega and subject s's cut to ``T_s(Omega)``:
   both are cut at the same planes of the knee, the template and every subject alike
   (:func:`kneefm.geometry.field_of_view.cut_surface`);
4. a shape that loses no vertex is kept as it is (the cartilage plates and the femoral cartilage
   lie well inside the images); a cut one gets its spectrum again (:func:`kneefm.geometry.build.make_shape`,
   orientation kept) and is cached as ``shapes/<shape file>_fov_<key>.npz``, key the region in
   its own frame.

What it changes. Template vertices beyond Omega are gone from every output: ``registered.npz``,
the errors (a mean over the template vertices kept, so FB and TB errors of a cut run are not
comparable with a whole one's), the SSM. The template's kept share of each structure is logged;
under :data:`WARN_KEPT_SHARE` a warning names the subjects whose images end lowest, since one
short scan cuts the whole cohort.

It needs label maps (a field of view) and both bones (the knees' alignment): a dataset of meshes,
or subjects without FB or TB, get an error that says so.

Shapes: fields of view ``{subject: Halfspaces}``, alignments ``{subject: (4, 4)}``.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from kneefm.cache import cached_npz, content_hash
from kneefm.correspondence.knee_frame import knee_alignment
from kneefm.errors import KneeFMError
from kneefm.geometry.field_of_view import Halfspaces, cut_surface, field_of_view
from kneefm.geometry.shape import Shape

log = logging.getLogger(__name__)

#: under this share of a template structure's vertices kept, the cut is logged as a warning
WARN_KEPT_SHARE = 0.7


def subject_field_of_view(dataset, subject_id: str,
                          cache_dir: str | Path | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The subject's label-map affine (4, 4) (as read: mirrored if the subject is) and image shape
    (3,), cached per subject as ``shapes/fov_<key>.npz`` (reading a label map costs ~0.1 s)."""
    if getattr(dataset, "surface", None) is not None or not hasattr(dataset, "read"):
        raise KneeFMError("shape.common_fov_margin_mm cuts shapes to the images' common field of view, and this "
                          "dataset has no images (a folder of meshes): set shape.common_fov_margin_mm=null",
                          subject=subject_id)
    key = content_hash(*dataset.subject_key(subject_id), "field of view")

    def compute() -> dict[str, np.ndarray]:
        label_map = dataset.read(subject_id)
        return {"affine": np.asarray(label_map.affine, np.float64),
                "image_shape": np.asarray(label_map.labels.shape[:3], np.int64)}

    arrays = cached_npz(Path(cache_dir) / "shapes" if cache_dir else None, f"fov_{key}", compute,
                        required=("affine", "image_shape"))
    return np.asarray(arrays["affine"], np.float64), np.asarray(arrays["image_shape"], np.int64)


def common_region(fields: dict[str, Halfspaces], alignments: dict[str, np.ndarray]) -> Halfspaces:
    """Omega (module docstring, step 2) in the template's frame: every subject's field of view
    (its own frame, already shrunk) brought back by its alignment ``T_s`` (template -> subject)."""
    region = None
    for sid, fov in fields.items():
        part = fov.in_source_frame(alignments[sid])
        region = part if region is None else region & part
    if region is None:
        raise KneeFMError("no subject to take a common field of view of")
    return region


def _cut_shape(shape: Shape, region: Halfspaces, k: int, cache_dir: str | Path | None,
               stem: str | None) -> tuple[Shape, str | None]:
    """``shape`` cut to ``region`` (its own frame) with its spectrum again, and the cut shape's cache
    file stem (``<stem>_fov_<key>``; None without ``stem``); ``(shape, None)`` itself when every
    vertex is inside. ``stem``: the whole shape's cache file name."""
    from kneefm.geometry.build import make_shape

    if region.contains(shape.verts).all():
        return shape, None

    def compute() -> dict[str, np.ndarray]:
        try:
            verts, faces, _ = cut_surface(shape.verts, shape.faces, region)
            cut = make_shape(verts, faces, k=k, subject_id=shape.subject_id, structure=shape.structure,
                             reorient=False)
        except KneeFMError as exc:
            raise KneeFMError(f"cutting the shape to the images' common field of view left no usable surface "
                              f"({exc.problem}): a scan that ends too close to the joint cuts every subject; "
                              "leave it out or set shape.common_fov_margin_mm=null",
                              subject=shape.subject_id, structure=shape.structure) from None
        return cut.to_arrays()

    cut_stem = None
    if stem is not None:
        cut_stem = f"{stem}_fov_{content_hash(shape.verts, shape.faces, region.normals, region.offsets, int(k))}"
    arrays = cached_npz(Path(cache_dir) / "shapes" if (cache_dir and cut_stem) else None, cut_stem or "", compute)
    cut = Shape.from_arrays(arrays)
    cut.subject_id, cut.structure, cut.anchor = shape.subject_id, shape.structure, shape.anchor
    return cut, cut_stem


def _cut_subject_task(sources: list, subject_id: str, structures: tuple[str, ...], anchor: np.ndarray | None,
                      region: Halfspaces, alignment: np.ndarray, k: int, cache_dir: str | Path | None) -> list:
    """A worker's task for :func:`cut_to_common_extent`: one subject's shapes, given as ``Shape``
    objects or as their cache files, cut to ``T_s(Omega)``; returns shapes for shapes, cache files
    (the cut shape's, or the same file for a shape left whole) for files."""
    from kneefm.geometry.shape_store import read_shape_file

    own = region.in_target_frame(alignment)
    out = []
    for source, structure in zip(sources, structures):
        if isinstance(source, Shape):
            out.append(_cut_shape(source, own, k, None, None)[0])
            continue
        shape = read_shape_file(Path(source), subject_id, structure, anchor)
        cut_stem = _cut_shape(shape, own, k, cache_dir, Path(source).stem)[1]
        out.append(Path(source) if cut_stem is None else Path(cache_dir) / "shapes" / f"{cut_stem}.npz")
    return out


def knee_alignments(anchors: dict[str, np.ndarray | None], template_id: str, n_jobs: int = 1) -> dict[str, np.ndarray]:
    """``T_s`` (4, 4) template -> subject for every subject of ``anchors`` (the identity for the
    template), in parallel; every subject needs its anchor (both bones)."""
    from kneefm.parallel import parallel_map

    subject_ids = list(anchors)
    missing = [sid for sid in subject_ids if anchors[sid] is None]
    if missing:
        raise KneeFMError(f"shape.common_fov_margin_mm aligns the knees by their femur and tibia, and "
                          f"{len(missing)} subject(s) have none: {', '.join(missing[:10])}; set "
                          "shape.common_fov_margin_mm=null", subject=missing[0])
    others = [sid for sid in subject_ids if sid != template_id]
    results = parallel_map(knee_alignment, ((anchors[template_id], anchors[sid]) for sid in others), n_jobs)
    return {template_id: np.eye(4), **dict(zip(others, results))}


def cut_to_common_extent(dataset, store, template_id: str, margin_mm: float, k: int,
                         cache_dir: str | Path | None = None, n_jobs: int = 1):
    """The run's :class:`~kneefm.geometry.shape_store.ShapeStore` with every shape cut to the
    images' common field of view (module docstring): a new store of the same keys and anchors."""
    from kneefm.geometry.shape_store import ShapeStore
    from kneefm.parallel import parallel_map
    from kneefm.progress import progress

    subject_ids = sorted({sid for sid, _ in store}, key=list(dataset.ids).index)
    structures = tuple(dict.fromkeys(s for _, s in store))
    fields = {sid: field_of_view(*subject_field_of_view(dataset, sid, cache_dir), margin_mm) for sid in subject_ids}
    held = store.held is not None
    entries = store.held if held else store.files
    anchors = {sid: entries[(sid, structures[0])].anchor if held else store.anchors.get(sid) for sid in subject_ids}
    alignments = knee_alignments(anchors, template_id, n_jobs)
    region = common_region(fields, alignments)

    def tasks():
        for sid in subject_ids:
            yield ([entries[(sid, s)] for s in structures], sid, structures, anchors[sid], region,
                   alignments[sid], int(k), cache_dir)

    results = parallel_map(_cut_subject_task, tasks(), n_jobs)
    out = {}
    for sid, items in zip(subject_ids, progress(results, f"common field of view {','.join(structures)}",
                                                total=len(subject_ids))):
        out.update({(sid, s): item for s, item in zip(structures, items)})
    cut = ShapeStore(shapes=out, anchors=store.anchors, keep=store.keep) if held else \
        ShapeStore(files=out, anchors=store.anchors, keep=store.keep)
    _log_kept(store, cut, template_id, structures, fields, alignments)
    return cut


def _log_kept(whole, cut, template_id: str, structures, fields: dict[str, Halfspaces],
              alignments: dict[str, np.ndarray]) -> None:
    """Log the template's kept share per structure; warn, naming the images that end nearest the
    template's joint, when a share is under :data:`WARN_KEPT_SHARE`."""
    for s in structures:
        n_whole, n_cut = whole[(template_id, s)].n_verts, cut[(template_id, s)].n_verts
        share = n_cut / n_whole
        if share >= WARN_KEPT_SHARE:
            log.info("common field of view: the template's %s keeps %d of %d vertices (%.0f %%)", s, n_cut, n_whole,
                     100 * share)
            continue
        verts = whole[(template_id, s)].verts
        inside = {sid: float(fov.in_source_frame(alignments[sid]).contains(verts).mean())
                  for sid, fov in fields.items()}
        lowest = sorted(inside, key=inside.get)[:5]
        log.warning("common field of view: the template's %s keeps only %d of %d vertices (%.0f %%); the images that "
                    "hold least of it: %s", s, n_cut, n_whole, 100 * share,
                    ", ".join(f"{sid} ({100 * inside[sid]:.0f} %)" for sid in lowest))
