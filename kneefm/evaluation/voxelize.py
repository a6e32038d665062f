"""Surface meshes (world mm) -> masks and label maps on an image grid.

The paper turns fitted shapes back into a multi-label volume "based on ray intersection
methods" and resolves overlaps between structures by giving the contested voxels to the
smaller structure (the cartilages). This module does the same:

* a voxel belongs to a mesh when its centre ``affine @ [i, j, k, 1]`` lies inside the closed
  surface, decided by ray parity (an odd number of surface crossings between the point and
  the outside; Open3D ``RaycastingScene``), with a majority vote over three ray directions
  that guards against rays grazing an edge or a vertex;
* only voxel centres inside the mesh's bounding box (in voxel space, through the full inverse
  affine, so oblique and anisotropic grids are handled) are tested;
* several structures are voxelised box by box and painted into the box that holds them all
  (:func:`voxelize_structures_cropped`; :func:`voxelize_structures` puts that box into the
  full grid), so the cost follows the meshes' size, not the grid's.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping

import numpy as np

from kneefm.errors import KneeFMError
from kneefm.evaluation.grid import resolve_affine, voxel_to_world, world_to_voxel
from kneefm.geometry.mesh_ops import boundary_planes, close_boundary_loops

_CHUNK_POINTS = 2_000_000
_ROW_JITTER = (1.2345e-3, 0.7071e-3)


def _check_mesh(verts, faces, name: str) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(verts, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4:
        raise KneeFMError(f"{name}: verts must have shape (n>=4, 3), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise KneeFMError(f"{name}: verts contain NaN or inf")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) < 4 or not np.issubdtype(f.dtype, np.integer):
        raise KneeFMError(f"{name}: faces must be an integer array of shape (f>=4, 3), got "
                          f"{f.shape} {f.dtype}")
    if f.min() < 0 or f.max() >= len(v):
        raise KneeFMError(f"{name}: faces index vertices outside 0..{len(v) - 1}")
    return v, f.astype(np.int64)


def _warn_if_open(faces: np.ndarray, name: str) -> None:
    """Warn when some edge is used by an odd number of faces (the surface has a boundary)."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    keys = np.sort(e.min(1) * (int(faces.max()) + 1) + e.max(1))   # one int64 per undirected edge
    starts = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]])
    n_open = int(np.count_nonzero(np.diff(np.r_[starts, len(keys)]) % 2))
    if n_open:
        warnings.warn(f"{name}: mesh is not closed ({n_open} boundary edges); inside/outside by "
                      f"ray parity may be wrong near the holes", RuntimeWarning, stacklevel=3)


def _scene(verts: np.ndarray, faces: np.ndarray, centre: np.ndarray):
    import open3d as o3d  # heavy import, only where needed

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor((verts - centre).astype(np.float32)),
                        o3d.core.Tensor(faces.astype(np.uint32)))
    return scene


def _scanline_parity(scene, affine: np.ndarray, centre: np.ndarray, lo: np.ndarray,
                     hi: np.ndarray, start_index: int, axis: int) -> np.ndarray:
    """Inside/outside of the box ``lo..hi`` by one ray per grid row along ``axis``.

    Each row's ray starts at index ``start_index`` along ``axis`` (before the mesh's bounding
    box, so outside the mesh) and runs along the affine's column ``axis`` (one voxel per unit
    of ``t``); the voxel at index ``q`` sits at ``t = q - start_index`` and is inside iff an odd
    number of hits has ``t_hit < t``. Rays are moved off the row by ``_ROW_JITTER`` voxels
    (two incommensurate sub-voxel offsets across the row): a mesh made by marching cubes on
    this very grid has its vertices and edges exactly on grid rows and planes, which rays
    through the voxel centres would graze. The parity is thereby that of a point ~1e-3 voxel
    from the centre, which differs only for centres that practically lie on the surface.
    """
    import open3d as o3d

    others = [d for d in range(3) if d != axis]
    length = int(hi[axis] - lo[axis] + 1)
    r0 = np.arange(lo[others[0]], hi[others[0]] + 1)
    r1 = np.arange(lo[others[1]], hi[others[1]] + 1)
    g0, g1 = np.meshgrid(r0, r1, indexing="ij")
    start = np.zeros((g0.size, 3))
    start[:, axis] = start_index
    start[:, others[0]] = g0.ravel() + _ROW_JITTER[0]
    start[:, others[1]] = g1.ravel() + _ROW_JITTER[1]
    origin = voxel_to_world(start, affine) - centre
    direction = np.broadcast_to(affine[:3, axis], origin.shape)
    rays = np.concatenate([origin, direction], axis=1).astype(np.float32)
    hits = scene.list_intersections(o3d.core.Tensor(rays))
    ray_ids = hits["ray_ids"].numpy().astype(np.int64)
    # a hit at t flips the voxels m = 0.. of the box with m + off > t, off = lo - start_index
    off = int(lo[axis] - start_index)
    first = np.clip(np.floor(hits["t_hit"].numpy()).astype(np.int64) - off + 1, 0, length)
    # parity of the hits per (ray, first voxel flipped), then running parity along the row
    flips = np.bincount(ray_ids * (length + 1) + first, minlength=len(rays) * (length + 1)) % 2
    flips = flips.astype(np.uint8).reshape(len(rays), length + 1)[:, :length]
    inside = np.bitwise_xor.accumulate(flips, axis=1).view(bool)
    inside = inside.reshape(len(r0), len(r1), length)
    # axes of `inside` are (others[0], others[1], axis); put them back in grid order
    return np.moveaxis(inside, 2, axis)


def _point_occupancy(scene, affine, centre, lo, hi, nsamples: int) -> np.ndarray:
    """Inside/outside of every voxel centre of the box by Open3D's per-point ray parity."""
    import open3d as o3d

    ranges = [np.arange(lo[d], hi[d] + 1) for d in range(3)]
    out = np.zeros([len(r) for r in ranges], dtype=bool)
    slab = len(ranges[1]) * len(ranges[2])
    step = max(1, _CHUNK_POINTS // slab)
    jj, kk = np.meshgrid(ranges[1], ranges[2], indexing="ij")
    jk = np.stack([jj.ravel(), kk.ravel()], axis=1)
    for s0 in range(0, len(ranges[0]), step):
        ii = ranges[0][s0:s0 + step]
        grid = np.concatenate([np.repeat(ii, slab)[:, None], np.tile(jk, (len(ii), 1))], axis=1)
        pts = (voxel_to_world(grid, affine) - centre).astype(np.float32)
        occ = scene.compute_occupancy(o3d.core.Tensor(pts), nsamples=nsamples).numpy()
        out[s0:s0 + len(ii)] = occ.reshape(len(ii), len(ranges[1]), len(ranges[2])) > 0.5
    return out


def voxelize_mesh(verts, faces, shape, affine=None, *, spacing=None, method: str = "scanline",
                  nsamples: int = 3, name: str = "mesh") -> np.ndarray:
    """Voxels of a grid whose centres lie inside a closed triangle mesh.

    ``out[i, j, k]`` is ``True`` iff the world point ``affine @ [i, j, k, 1]`` is inside the
    surface by ray parity (an odd number of surface crossings between the point and the
    outside). The face orientation does not matter. Only centres within the mesh's bounding
    box in voxel space are tested. Points are re-centred on the mesh's centroid before the
    float32 ray queries, so large world offsets cost no precision. An open surface (a bone cut to
    the images' common field of view) has each boundary loop closed by a fan to its centroid first
    (:func:`kneefm.geometry.mesh_ops.close_boundary_loops`; a planar cut gets a flat cap); a
    boundary that does not form loops gives a ``RuntimeWarning``.

    Methods:
        ``"scanline"`` (default): one ray per grid row, along each of the three grid axes
        (through the full affine), all crossings listed (Open3D ``list_intersections``); a
        voxel is inside when at least two of the three axis-parities say so, which outvotes a
        row whose ray grazed an edge or a vertex. Cost ~ 3 x rows, not voxels.
        ``"points"``: Open3D ``compute_occupancy`` per voxel centre, majority over
        ``nsamples`` (odd) rays per point. Slower; kept as an independent check.

    Args:
        verts: vertex positions in world mm.
        faces: triangle vertex indices.
        shape: grid shape ``(X, Y, Z)``.
        affine: voxel-to-world affine; or ``spacing`` for ``diag(spacing, 1)``.
        name: used in error messages.

    Shapes:
        verts ``(n, 3)`` float, faces ``(f, 3)`` int, affine ``(4, 4)``; returns bool ``(X, Y, Z)``.
    """
    a, shape = _check_grid(shape, affine, spacing, method, nsamples, name)
    out = np.zeros(shape, dtype=bool)
    found = _inside_box(verts, faces, shape, a, method, nsamples, name)
    if found is not None:
        lo, box = found
        out[tuple(slice(l, l + n) for l, n in zip(lo, box.shape))] = box
    return out


def _check_grid(shape, affine, spacing, method: str, nsamples: int, name: str) -> tuple[np.ndarray, tuple]:
    """The resolved (4, 4) affine and the grid shape as 3 ints, after checking the options."""
    shape = tuple(int(s) for s in shape)
    if len(shape) != 3 or min(shape) < 1:
        raise KneeFMError(f"{name}: grid shape must be 3 positive ints, got {shape}")
    if method not in ("scanline", "points"):
        raise KneeFMError(f"unknown voxelisation method {method!r}; use 'scanline' or 'points'")
    if nsamples < 1 or nsamples % 2 == 0:
        raise KneeFMError(f"nsamples must be a positive odd number, got {nsamples}")
    return resolve_affine(affine, spacing), shape


def _inside_box(verts, faces, shape: tuple, a: np.ndarray, method: str, nsamples: int,
                name: str) -> tuple[np.ndarray, np.ndarray] | None:
    """Inside/outside of the voxels in the mesh's bounding box (clipped to the grid), as
    :func:`voxelize_mesh` decides it; ``None`` when the box misses the grid.

    Shapes: -> lo (3,) int64 first voxel of the box, box bool (bx, by, bz).
    """
    v, f = _check_mesh(verts, faces, name)
    v, f, _ = close_boundary_loops(v, f)      # a surface cut open (field of view): capped
    _warn_if_open(f, name)
    idx = world_to_voxel(v, a)
    lo_mesh = np.floor(idx.min(axis=0)).astype(np.int64)
    lo = np.maximum(lo_mesh, 0)
    hi = np.minimum(np.ceil(idx.max(axis=0)).astype(np.int64), np.array(shape) - 1)
    if np.any(hi < lo):
        return None  # mesh entirely outside the grid
    centre = v.mean(axis=0)
    scene = _scene(v, f, centre)
    if method == "scanline":
        votes = sum(_scanline_parity(scene, a, centre, lo, hi, int(lo_mesh[ax]) - 1,
                                     ax).astype(np.uint8) for ax in range(3))
        return lo, votes >= 2
    return lo, _point_occupancy(scene, a, centre, lo, hi, nsamples)


def combine_masks(masks: Mapping[str, np.ndarray], labels: Mapping[str, int]) -> np.ndarray:
    """Label map from per-structure masks; overlapping voxels go to the smaller structure.

    Structures are painted from the largest (most voxels) to the smallest, so in a contested
    voxel the structure with fewer voxels wins (the paper: cartilage wins over bone). Ties
    break by name. Voxels of no structure are 0.

    Shapes:
        each mask bool ``(X, Y, Z)`` (all equal); returns uint8 ``(X, Y, Z)``.
    """
    if not masks:
        raise KneeFMError("no masks to combine")
    values = _label_values(masks, labels)
    shapes = {np.shape(m) for m in masks.values()}
    if len(shapes) != 1:
        raise KneeFMError(f"masks have different shapes: {sorted(shapes)}")
    counts = {n: int(np.count_nonzero(m)) for n, m in masks.items()}
    out = np.zeros(shapes.pop(), dtype=np.uint8)
    for n in _paint_order(counts):
        out[np.asarray(masks[n], dtype=bool)] = values[n]
    return out


def _label_values(names, labels: Mapping[str, int]) -> dict[str, int]:
    """``{structure: label value}`` for ``names``, checked: given, distinct, in 1..255."""
    missing = [n for n in names if n not in labels]
    if missing:
        raise KneeFMError(f"no label value given for structure(s) {missing}")
    values = {n: int(labels[n]) for n in names}
    if any(not 1 <= val <= 255 for val in values.values()) or len(set(values.values())) != len(values):
        raise KneeFMError(f"label values must be distinct integers in 1..255, got "
                          f"{ {n: labels[n] for n in names} }")
    return values


def _paint_order(counts: Mapping[str, int]) -> list[str]:
    """Largest structure (most voxels) first, ties by name: the last painted (smallest) wins."""
    return sorted(counts, key=lambda n: (-counts[n], n))


def voxelize_structures(meshes: Mapping[str, tuple], shape, affine=None, labels=None, *,
                        spacing=None, method: str = "scanline") -> np.ndarray:
    """Multi-label map of several closed meshes on one grid (overlaps to the smaller structure).

    Args:
        meshes: ``{structure: (verts, faces)}``, verts in world mm.
        shape, affine / spacing: the grid, as in :func:`voxelize_mesh`.
        labels: ``{structure: label value}``; defaults to :data:`kneefm.structures.DEFAULT_LABELS`.

    Shapes:
        returns uint8 ``(X, Y, Z)``; 0 is background.
    """
    lo, sub = voxelize_structures_cropped(meshes, shape, affine, labels, spacing=spacing, method=method)
    out = np.zeros(tuple(int(s) for s in shape), dtype=np.uint8)
    out[tuple(slice(l, l + n) for l, n in zip(lo, sub.shape))] = sub
    return out


def voxelize_structures_cropped(meshes: Mapping[str, tuple], shape, affine=None, labels=None, *,
                                spacing=None, method: str = "scanline") -> tuple[np.ndarray, np.ndarray]:
    """:func:`voxelize_structures` restricted to the box holding every mesh's voxels.

    ``full[lo[0]:lo[0] + bx, ...] == box`` and ``full`` is 0 elsewhere, where ``full`` is what
    :func:`voxelize_structures` returns (the same numbers: each mesh is voxelised in its own
    bounding box, the boxes are painted as :func:`combine_masks` paints whole masks). No
    full-grid array is made. With every mesh outside the grid the box is empty, ``(0, 0, 0)``.

    Shapes: -> lo (3,) int64, box uint8 (bx, by, bz).
    """
    if labels is None:
        from kneefm.structures import DEFAULT_LABELS
        labels = DEFAULT_LABELS
    if not meshes:
        raise KneeFMError("no masks to combine")
    values = _label_values(meshes, labels)
    a, grid = _check_grid(shape, affine, spacing, method, 3, "grid")
    boxes = {}
    for n, (verts, faces) in meshes.items():
        found = _inside_box(verts, faces, grid, a, method, 3, n)
        if found is not None:
            boxes[n] = found
    if not boxes:
        return np.zeros(3, dtype=np.int64), np.zeros((0, 0, 0), dtype=np.uint8)
    lo = np.min([b[0] for b in boxes.values()], axis=0)
    hi = np.max([b[0] + b[1].shape for b in boxes.values()], axis=0)
    out = np.zeros(tuple(hi - lo), dtype=np.uint8)
    counts = {n: int(np.count_nonzero(box)) for n, (_, box) in boxes.items()}
    for n in _paint_order(counts):
        at, box = boxes[n]
        region = out[tuple(slice(s, s + m) for s, m in zip(at - lo, box.shape))]
        region[box] = values[n]
    return lo, out


def inside_cuts(verts: np.ndarray, faces: np.ndarray, affine: np.ndarray,
                box: tuple[slice, ...]) -> np.ndarray | None:
    """bool (box shape): the voxels of ``box`` (slices of the grid) whose centres lie on the inner
    side of every cut of an open surface, ``n . (x - c) <= 0`` for each boundary loop's
    least-squares plane (centre ``c``, normal ``n`` out of the cut:
    :func:`kneefm.geometry.mesh_ops.boundary_planes`); None for a closed surface. The centre
    ``x = A idx + t`` is linear in the indices, so each plane's value is a sum of one array per axis.
    """
    centres, normals = boundary_planes(verts, faces)
    if len(centres) == 0:
        return None
    A, t = np.asarray(affine, np.float64)[:3, :3], np.asarray(affine, np.float64)[:3, 3]
    axes = [np.arange(sl.start, sl.stop, dtype=np.float64) for sl in box]
    inside = np.ones(tuple(len(a) for a in axes), dtype=bool)
    for c, n in zip(centres, normals):
        g = A.T @ n
        value = (g[0] * axes[0])[:, None, None] + (g[1] * axes[1])[None, :, None] + (g[2] * axes[2])[None, None, :]
        inside &= value + float(n @ (t - c)) <= 0.0
    return inside


__all__ = ["voxelize_mesh", "voxelize_structures", "voxelize_structures_cropped", "combine_masks", "inside_cuts"]
