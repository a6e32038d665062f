"""Deep functional maps with DiffusionNet features, trained without labels (``method=deep_fmap``).

The network (:class:`DeepFMapNet`) is a DiffusionNet (Sharp et al. 2022,
:mod:`kneefm.models.diffusionnet`) followed by the functional-map layer of ULRSSM (Cao et al.
2023): for a pair (X, Y) with learned per-vertex features ``F_X (n_X, c)``, ``F_Y (n_Y, c)``,

    A = Phi_X^T M_X F_X,  B = Phi_Y^T M_Y F_Y,
    C_XY = argmin ||C A - B||^2 + lam sum_ij R_ij C_ij^2      (resolvent mask R, Ren et al. 2019)

and ``C_YX`` likewise. The spectral quantities are those of each shape rescaled to unit area
(``Phi sqrt(a)``, ``M / a``, ``Lambda a``, :func:`unit_area_spectrum`), so the ideal map between
near-isometric shapes is orthogonal whatever their size in mm, and ``lam`` is scale-free.

Inputs (:func:`shape_inputs`), chosen by name: ``xyz`` and ``normals`` of the shape after a rigid
pre-alignment onto the template (centred on the template's centroid, divided by its RMS radius:
so the network can tell medial from lateral and top from bottom, which intrinsic inputs cannot),
``wks`` (wave kernel signature) and ``shot`` (SHOT-352; computed by the caller).

Training losses (see :mod:`kneefm.runs.deep_fmap`): the unsupervised loss of ULRSSM
(:class:`~kneefm.models.unsupervised_losses.UnsupervisedFMapLoss`: bijectivity, orthogonality,
coupling of ``C`` with the soft point map of feature similarity) and/or the paper's soft error
against ICP pseudo-ground-truth (:func:`~kneefm.models.losses.soft_error_loss`).

Test time (:class:`DeepFMapMatcher`): the subject is pre-aligned like the classical methods, its
features computed, optionally adapted for a few steps of the unsupervised loss on the
template-subject pair (test-time adaptation, on a copy of the network), and the map is the
functional-map pipeline of :class:`~kneefm.correspondence.matchers.FunctionalMapMatcher` on the
learned features (regularised solve, then ICP / ZoomOut refinement in the spectral embedding
with the extrinsic channels), as FMNet's matcher does with its features; by default (run config)
the registration is then fitted to the subject by a smooth deformation of the template
(:mod:`kneefm.correspondence.deformation_fit`, ``method.params.deform_basis``).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from kneefm.correspondence.fmap_solvers import procrustes_fmap
from kneefm.correspondence.matchers import FunctionalMapMatcher, MatchResult, register_matcher
from kneefm.errors import KneeFMError
from kneefm.geometry.diffusion_operators import compute_diffusion_operators
from kneefm.geometry.shape import Shape
from kneefm.models.diffusionnet import DiffusionNet, operators_to_torch
from kneefm.models.unsupervised_losses import UnsupervisedFMapLoss, regularised_fmap

INPUTS = ("xyz", "normals", "wks", "shot")
#: widths of the hand-made inputs (SHOT's is the descriptor's own, 352)
INPUT_WIDTHS = {"xyz": 3, "normals": 3, "wks": 32, "shot": 352}


@dataclass(frozen=True)
class TemplateFrame:
    """The common frame of the network's extrinsic inputs: the template's centroid and RMS radius.

    Shapes: centre (3,) mm; scale mm.
    """

    centre: np.ndarray
    scale: float

    @classmethod
    def of(cls, template: Shape) -> "TemplateFrame":
        w = template.vertex_areas / template.vertex_areas.sum()
        centre = w @ template.verts
        return cls(centre, float(np.sqrt(w @ np.sum((template.verts - centre) ** 2, axis=1))))


def invert_rigid(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform ``x -> R x + t``: ``x -> R^T (x - t)``."""
    inv = np.eye(4)
    inv[:3, :3] = T[:3, :3].T
    inv[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return inv


def check_inputs(inputs) -> tuple[str, ...]:
    """Validated input names (``model.inputs``), in the given order."""
    names = tuple(str(i) for i in inputs)
    bad = [i for i in names if i not in INPUTS]
    if bad or not names or len(set(names)) != len(names):
        raise KneeFMError(f"model.inputs must be distinct names from {INPUTS}, got {list(names)}")
    return names


def input_width(inputs) -> int:
    """Number of input channels of :func:`shape_inputs`."""
    return sum(INPUT_WIDTHS[i] for i in check_inputs(inputs))


def shape_inputs(shape: Shape, to_template: np.ndarray, frame: TemplateFrame, inputs,
                 shot: np.ndarray | None = None) -> np.ndarray:
    """Per-vertex network inputs of ``shape`` (module docstring), concatenated in ``inputs`` order.

    ``to_template`` (4, 4) moves the shape into the template's frame (the inverse of the
    template -> shape pre-alignment); ``shot`` (n, 352) is required when ``"shot"`` is an input.

    Shapes: -> (n, input_width(inputs)) float32.
    """
    from kneefm.descriptors.spectral_signatures import wks

    R, t = to_template[:3, :3], to_template[:3, 3]
    parts = []
    for name in check_inputs(inputs):
        if name == "xyz":
            parts.append(((shape.verts @ R.T + t) - frame.centre) / frame.scale)
        elif name == "normals":
            parts.append(shape.normals @ R.T)
        elif name == "wks":
            w = wks(shape, n_energies=INPUT_WIDTHS["wks"])
            parts.append(w / (np.abs(w).max(axis=0, keepdims=True) + 1e-12))   # each energy in [0, 1]
        else:
            if shot is None or shot.shape != (shape.n_verts, INPUT_WIDTHS["shot"]):
                raise KneeFMError(f"input 'shot' needs the SHOT-352 descriptor (n={shape.n_verts}, 352)",
                                  subject=shape.subject_id or None, structure=shape.structure or None)
            parts.append(shot)
    return np.concatenate(parts, axis=1).astype(np.float32)


def unit_area_spectrum(shape: Shape, k: int) -> dict[str, torch.Tensor]:
    """The first ``k`` eigenpairs of ``shape`` rescaled to unit area, as float32 tensors.

    With total area ``a``: ``evecs = Phi sqrt(a)``, ``mass = m / a``, ``evals = lambda a``, so
    that ``evecs^T diag(mass) evecs = I`` still holds and the eigenvalues are dimensionless.

    Shapes: -> evecs (n, k), mass (n,), evals (k,)
    """
    if shape.k < k:
        raise KneeFMError(f"the functional map needs k={k} eigenpairs, the shape has {shape.k}",
                          subject=shape.subject_id or None, structure=shape.structure or None)
    a = shape.area
    return {"evecs": torch.as_tensor(shape.evecs[:, :k] * np.sqrt(a), dtype=torch.float32),
            "mass": torch.as_tensor(shape.vertex_areas / a, dtype=torch.float32),
            "evals": torch.as_tensor(shape.evals[:k] * a, dtype=torch.float32)}


def diffusion_operators_of(shape: Shape, k_eig: int):
    """DiffusionNet operators of ``shape`` on its own first ``min(k_eig, shape.k)`` eigenpairs
    (no second eigensolve)."""
    k = min(int(k_eig), shape.k)
    return compute_diffusion_operators(shape.verts, shape.faces, shape.normals, k=k,
                                       spectrum=(shape.evals[:k], shape.evecs[:, :k]))


@dataclass
class DeepShape:
    """One shape ready for the network: inputs, DiffusionNet operators, unit-area spectrum.

    Shapes: inputs (n, d) float32; ops, spectrum: dicts of tensors (see :func:`unit_area_spectrum`,
    :func:`kneefm.models.diffusionnet.operators_to_torch`).
    """

    shape: Shape
    inputs: torch.Tensor
    ops: dict
    spectrum: dict

    @classmethod
    def from_parts(cls, shape: Shape, inputs: np.ndarray, ops, k_fmap: int) -> "DeepShape":
        """From numpy inputs and :class:`~kneefm.geometry.diffusion_operators.DiffusionOperators`."""
        return cls(shape, torch.as_tensor(inputs), operators_to_torch(ops), unit_area_spectrum(shape, k_fmap))

    @classmethod
    def build(cls, shape: Shape, inputs: np.ndarray, k_fmap: int, k_eig: int) -> "DeepShape":
        return cls.from_parts(shape, inputs, diffusion_operators_of(shape, k_eig), k_fmap)


class DeepFMapNet(nn.Module):
    """DiffusionNet features + regularised functional-map layer (module docstring).

    Args:
        in_dim: input channels; width, out_dim, n_blocks, dropout: DiffusionNet's;
        lam, gamma: weight and exponent of the resolvent-mask regulariser.

    Shapes: features: inputs (n, in_dim) -> (n, out_dim); fmaps: -> C_xy (1, k, k), C_yx (1, k, k)
    """

    def __init__(self, in_dim: int, width: int = 64, out_dim: int = 64, n_blocks: int = 4, dropout: bool = False,
                 lam: float = 100.0, gamma: float = 0.5):
        super().__init__()
        self.config = {"in_dim": int(in_dim), "width": int(width), "out_dim": int(out_dim),
                       "n_blocks": int(n_blocks), "dropout": bool(dropout), "lam": float(lam), "gamma": float(gamma)}
        self.extractor = DiffusionNet(in_dim, width=width, out_dim=out_dim, n_blocks=n_blocks, dropout=dropout)
        self.lam, self.gamma = float(lam), float(gamma)

    def features(self, shape: DeepShape) -> torch.Tensor:
        return self.extractor(shape.inputs, shape.ops)

    def fmaps(self, F_x: torch.Tensor, F_y: torch.Tensor, x: DeepShape, y: DeepShape) -> tuple[torch.Tensor, torch.Tensor]:
        """``C_xy`` and ``C_yx`` of the regularised solve on the projected features (unit-area bases)."""
        return self.fmaps_in(F_x, F_y, x.spectrum, y.spectrum)

    def fmaps_in(self, F_x: torch.Tensor, F_y: torch.Tensor, sx: dict, sy: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`fmaps` in the given spectra (``evecs``, ``mass``, ``evals``)."""
        A = (sx["evecs"].T @ (sx["mass"][:, None] * F_x))[None]
        B = (sy["evecs"].T @ (sy["mass"][:, None] * F_y))[None]
        C_xy = regularised_fmap(A, B, sx["evals"], sy["evals"], lam=self.lam, gamma=self.gamma)
        C_yx = regularised_fmap(B, A, sy["evals"], sx["evals"], lam=self.lam, gamma=self.gamma)
        return C_xy, C_yx


def rescaled_spectrum(spectrum: dict, area: float, reference_area: float) -> dict:
    """A unit-area spectrum (:func:`unit_area_spectrum`) of a shape of ``area`` re-expressed at the
    scale where ``reference_area`` is one: ``evecs * sqrt(r)``, ``mass / r``, ``evals * r`` with
    ``r = reference_area / area``. Two shapes at one common scale keep their area ratio, which the
    partial-map loss needs (a part of a shape has fewer eigenvalues below a given frequency)."""
    r = float(reference_area) / float(area)
    return {"evecs": spectrum["evecs"] * np.sqrt(r), "mass": spectrum["mass"] / r, "evals": spectrum["evals"] * r}


def sampled_spectrum(spectrum: dict, features: torch.Tensor, index: np.ndarray | None) -> tuple[dict, torch.Tensor]:
    """The spectrum and features at a vertex subset, for the loss's soft point maps.

    The mass of the subset is renormalised to one (the shapes' unit area): a self-normalised
    Monte-Carlo estimate of the integrals ``Phi^T M (.)`` over the whole surface.
    """
    if index is None:
        return spectrum, features
    mass = spectrum["mass"][index]
    return {"evecs": spectrum["evecs"][index], "mass": mass / mass.sum(), "evals": spectrum["evals"]}, features[index]


def unsupervised_pair_loss(net: DeepFMapNet, loss: UnsupervisedFMapLoss, x: DeepShape, y: DeepShape,
                           partial_area_ratio: float | None = None, n_samples: int | None = None,
                           rng: np.random.Generator | None = None
                           ) -> tuple[dict[str, torch.Tensor], torch.Tensor, torch.Tensor]:
    """ULRSSM's loss terms of one pair, and the pair's maps. Returns ``(terms, C_xy, C_yx)``.

    The maps come from every vertex; the soft point maps of the coupling term, whose cost is the
    product of the two vertex counts, from ``n_samples`` random vertices per shape (all with
    ``None``; :func:`sampled_spectrum`).

    With ``partial_area_ratio`` and a pair whose smaller surface has less than that fraction of
    the larger one's area (tibial plates of different extents), the smaller shape is treated as a
    part of the larger (Rodolà et al. 2017): both spectra at the larger shape's unit-area scale,
    and the partial orthogonality / bijectivity terms of
    :class:`~kneefm.models.unsupervised_losses.UnsupervisedFMapLoss` (``partial_x``).
    """
    F_x, F_y = net.features(x), net.features(y)
    sx, sy = x.spectrum, y.spectrum
    ax, ay = x.shape.area, y.shape.area
    partial = partial_area_ratio is not None and min(ax, ay) < float(partial_area_ratio) * max(ax, ay)
    swap = partial and ax > ay                      # the partial shape plays X
    if swap:
        x, y, F_x, F_y, sx, sy, ax, ay = y, x, F_y, F_x, sy, sx, ay, ax
    if partial:
        sx = rescaled_spectrum(sx, ax, ay)
    C_xy, C_yx = net.fmaps_in(F_x, F_y, sx, sy)
    pick = None
    if n_samples is not None:
        rng = rng if rng is not None else np.random.default_rng(0)
        pick = [rng.choice(len(F), int(n_samples), replace=False) if len(F) > n_samples else None for F in (F_x, F_y)]
    (qx, G_x), (qy, G_y) = (sampled_spectrum(sx, F_x, None if pick is None else pick[0]),
                            sampled_spectrum(sy, F_y, None if pick is None else pick[1]))
    if partial and pick is not None and pick[0] is not None:
        qx["mass"] = qx["mass"] * sx["mass"].sum()  # keep the partial shape's share of the common area
    terms = loss(C_xy, C_yx, evals_x=sx["evals"][None], evals_y=sy["evals"][None], evecs_x=qx["evecs"][None],
                 evecs_y=qy["evecs"][None], mass_x=qx["mass"][None], mass_y=qy["mass"][None],
                 feat_x=G_x[None], feat_y=G_y[None], partial_x=partial)
    if partial:   # back to unit-area bases of each shape, in the caller's order
        scale = np.sqrt(ax / ay)                    # C in common scale -> C in unit-area bases
        C_xy, C_yx = C_xy * scale, C_yx / scale
    return (terms, C_yx, C_xy) if swap else (terms, C_xy, C_yx)


def adapt_to_pair(net: DeepFMapNet, loss: UnsupervisedFMapLoss, template: DeepShape, subject: DeepShape,
                  steps: int, lr: float, partial_area_ratio: float | None = None,
                  n_samples: int | None = None, seed: int = 0) -> DeepFMapNet:
    """A copy of ``net`` after ``steps`` Adam steps of the unsupervised loss on this pair only."""
    adapted = copy.deepcopy(net).train()
    optimiser = torch.optim.Adam(adapted.parameters(), lr=lr)
    rng = np.random.default_rng(seed)
    with torch.enable_grad():
        for _ in range(int(steps)):
            optimiser.zero_grad()
            terms, _, _ = unsupervised_pair_loss(adapted, loss, template, subject, partial_area_ratio, n_samples, rng)
            terms["total"].backward()
            optimiser.step()
    return adapted.eval()


POINTMAPS = ("features", "fmap")
#: the orientation prior of deep_fmap's pre-alignment unless the method's parameters say otherwise
DEFAULT_PRIOR = "channels"


def unit_rows(F: torch.Tensor) -> np.ndarray:
    """Rows of ``F`` (n, c) scaled to unit length, as float64 numpy: cosine similarity becomes a
    nearest-neighbour search."""
    return (F / F.norm(dim=1, keepdim=True).clamp_min(1e-12)).double().cpu().numpy()


def pair_feature_channels(F_T: torch.Tensor, F_S: torch.Tensor, template: Shape, subject: Shape, k: int,
                          weight: float, dims: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Learned features of both shapes of a pair as point-map channels.

    Each shape's unit rows (:func:`unit_rows`; squared distances ``2 − 2 cos``) scaled by
    ``weight · sqrt(k / area)`` of its own shape, the convention of
    :func:`~kneefm.correspondence.orientation.extrinsic_channels` (weight 1: about the RMS spread
    of the spectral embedding ``Phi[:, :k]``). With ``dims``, these rows are then put on their
    ``dims`` joint principal axes: with ``X = [x_T; x_S]`` the stacked channels, ``mu`` its mean
    and ``X − mu = W S Vᵀ`` its thin SVD, ``x -> (x − mu) V[:, :dims]`` (``V`` from the
    eigenvectors of the c × c scatter ``(X − mu)ᵀ (X − mu) = V S² Vᵀ``: the same axes without the
    (n_T + n_S) × c factor ``W``, ~8x cheaper here). Subtracting one vector and
    rotating leave every distance between rows (of one shape or across the two) unchanged, so
    ``dims`` >= the rank of ``X − mu`` (or None) gives the distances of the full channels; fewer
    drop only the squared distance along the discarded axes, the smallest-variance directions of
    both shapes' features. The point-map searches and the precise map cost in proportion to the
    embedding's width (spectral ``k`` + 6 extrinsic + these channels).

    Shapes:
        F_T: (n_T, c), F_S: (n_S, c) -> (n_T, c'), (n_S, c') with ``c' = min(dims, c)``.
    """
    x_T = float(weight) * np.sqrt(k / template.area) * unit_rows(F_T)
    x_S = float(weight) * np.sqrt(k / subject.area) * unit_rows(F_S)
    if dims is None or int(dims) >= x_T.shape[1]:
        return x_T, x_S
    if int(dims) < 1:
        raise KneeFMError(f"deep_fmap feature_dims must be >= 1 or null, got {dims}")
    stacked = np.concatenate([x_T, x_S])
    mu = stacked.mean(axis=0)
    centred = stacked - mu
    _, vectors = np.linalg.eigh(centred.T @ centred)                          # ascending eigenvalues
    axes = vectors[:, ::-1][:, :int(dims)]                                    # (c, dims), largest first
    return (x_T - mu) @ axes, (x_S - mu) @ axes


def feature_pointmap(F_template: torch.Tensor, F_subject: torch.Tensor) -> np.ndarray:
    """``t2s`` (n_T,): the subject vertex whose feature is most cosine-similar to each template vertex's."""
    from kneefm.correspondence.pointmap import nearest_neighbours

    return nearest_neighbours(unit_rows(F_subject), unit_rows(F_template))


@register_matcher("deep_fmap", "Deep FM (DiffusionNet)")
class DeepFMapMatcher(FunctionalMapMatcher):
    """Template -> subject map from a trained :class:`DeepFMapNet` (module docstring).

    The initial map is either the nearest neighbour of each template vertex's feature among the
    subject's (``pointmap="features"``, the arg-max of the soft point map the loss couples with
    ``C``; cosine similarity) or the network's own functional map (``"fmap"``); it becomes a
    functional map in the shapes' first ``k`` eigenpairs and goes through the configured
    refinement with the extrinsic point-map channels (``refine``, ``orientation_prior``, ...:
    the parameters of :class:`~kneefm.correspondence.matchers.FunctionalMapMatcher`).
    ``feature_weight`` > 0 appends the learned features (:func:`pair_feature_channels`) to the
    point-map embedding of the refinement and of the precise map, so that the final point map is
    not limited to what the first ``k`` eigenfunctions can tell apart.

    Args:
        net: the trained network; inputs: its input names; frame: the template frame;
        k_eig: eigenpairs of the DiffusionNet operators; shot_fn: ``Shape -> (n, 352)`` when
        ``"shot"`` is an input; tta_steps, tta_lr: test-time adaptation (0 = none);
        feature_weight: the learned features' weight in the point-map embedding (0 = not used);
        feature_dims: the features' joint principal axes kept there (None: all;
        :func:`pair_feature_channels`);
        loss, partial_area_ratio, coupling_samples: the unsupervised loss used for adaptation, its
        partial mode and vertex samples (:func:`unsupervised_pair_loss`).
    """

    trainable = True
    needs_descriptors = False     # SHOT, when an input, is computed here (shot_fn), not by the run

    def __init__(self, net: DeepFMapNet, inputs, frame: TemplateFrame, k_eig: int = 35, shot_fn=None,
                 pointmap: str = "features", tta_steps: int = 0, tta_lr: float = 1e-3,
                 loss: UnsupervisedFMapLoss | None = None, partial_area_ratio: float | None = None,
                 coupling_samples: int | None = 1000, feature_weight: float = 0.0,
                 feature_dims: int | None = None, **fm_params):
        fm_params.setdefault("orientation_prior", DEFAULT_PRIOR)
        super().__init__(**fm_params)
        if pointmap not in POINTMAPS:
            raise KneeFMError(f"deep_fmap pointmap must be one of {POINTMAPS}, got {pointmap!r}")
        self.net = net.eval()
        self.inputs, self.frame, self.k_eig, self.shot_fn = check_inputs(inputs), frame, int(k_eig), shot_fn
        self.pointmap, self.tta_steps, self.tta_lr = pointmap, int(tta_steps), float(tta_lr)
        self.loss, self.partial_area_ratio = loss or UnsupervisedFMapLoss(), partial_area_ratio
        self.coupling_samples = coupling_samples
        if not np.isfinite(feature_weight) or feature_weight < 0:
            raise KneeFMError(f"deep_fmap feature_weight must be >= 0, got {feature_weight}")
        self.feature_weight = float(feature_weight)
        if feature_dims is not None and int(feature_dims) < 1:
            raise KneeFMError(f"deep_fmap feature_dims must be >= 1 or null, got {feature_dims}")
        self.feature_dims = None if feature_dims is None else int(feature_dims)
        self._template: tuple[int, DeepShape, torch.Tensor] | None = None

    def solve_fmap(self, A, B, template, subject):
        """Orthogonal Procrustes on feature coefficients, for :meth:`match_prealigned` with learned
        features as descriptors (FMNet's test-time solve); :meth:`_match` starts from
        :meth:`initial_fmap` instead."""
        return procrustes_fmap(A, B)

    def prepare(self, shape: Shape, to_template: np.ndarray) -> DeepShape:
        """:class:`DeepShape` of ``shape`` moved into the template frame by ``to_template``."""
        shot = self.shot_fn(shape) if "shot" in self.inputs else None
        return DeepShape.build(shape, shape_inputs(shape, to_template, self.frame, self.inputs, shot),
                               self.k, self.k_eig)

    @torch.no_grad()
    def initial_fmap(self, net: DeepFMapNet, F_T: torch.Tensor, F_S: torch.Tensor, deep_t: DeepShape,
                     deep_s: DeepShape) -> np.ndarray:
        """``C_{T->S}`` (k, k) in the shapes' mass-orthonormal bases, from features or the network's map.

        From features, the map's integral ``C = Phi_Sᵀ Πᵀ M_T Phi_T`` is estimated on the
        refinement's farthest-point sample of template vertices with their surface cells (the
        quadrature of the refinement's own iterations): 1000 feature searches instead of n_T."""
        from kneefm.correspondence.pointmap import fmap_from_pointmap
        from kneefm.correspondence.refine import sample_cell_areas, sample_vertices

        template, subject = deep_t.shape, deep_s.shape
        if self.pointmap == "features":
            rows = sample_vertices(template, self.refine_samples)          # None: every vertex
            t2s = feature_pointmap(F_T if rows is None else F_T[torch.as_tensor(rows)], F_S)
            return fmap_from_pointmap(t2s, template, subject, self.k, rows, sample_cell_areas(template, rows))
        C_unit = net.fmaps(F_T, F_S, deep_t, deep_s)[0][0].double().numpy()
        return C_unit * np.sqrt(template.area / subject.area)      # unit-area bases -> bases in mm

    def _match(self, template, subject, template_desc, subject_desc) -> MatchResult:
        # a Lightning test loop runs in inference mode, whose tensors cannot enter the autograd
        # graph of test-time adaptation: build everything as normal tensors
        with torch.inference_mode(False):
            return self._match_pair(template, subject)

    def _match_pair(self, template: Shape, subject: Shape) -> MatchResult:
        import time

        t0 = time.perf_counter()
        transform = self.rigid_transform(template, subject)            # template -> subject
        if self._template is None or self._template[0] != id(template):
            deep_t = self.prepare(template, np.eye(4))
            with torch.no_grad():
                self._template = (id(template), deep_t, self.net.features(deep_t))
        _, deep_t, F_T = self._template
        deep_s = self.prepare(subject, invert_rigid(transform))
        t1 = time.perf_counter()
        net = self.net
        if self.tta_steps > 0:
            net = adapt_to_pair(self.net, self.loss, deep_t, deep_s, self.tta_steps, self.tta_lr,
                                self.partial_area_ratio, self.coupling_samples)
            with torch.no_grad():
                F_T = net.features(deep_t)
        with torch.no_grad():
            F_S = net.features(deep_s)
        C0 = self.initial_fmap(net, F_T, F_S, deep_t, deep_s)
        t2 = time.perf_counter()
        emb_T, emb_S = self.embedding_channels(template, subject, transform)
        if self.feature_weight > 0:
            f_T, f_S = pair_feature_channels(F_T, F_S, template, subject, self.k, self.feature_weight,
                                             self.feature_dims)
            emb_T = f_T if emb_T is None else np.concatenate([emb_T, f_T], axis=1)
            emb_S = f_S if emb_S is None else np.concatenate([emb_S, f_S], axis=1)
        rows = self.fit_rows(template)            # the fit uses the matches of these vertices only
        C, t2s = self.refine_map(C0, template, subject, emb_T, emb_S, final_src=rows)
        t3 = time.perf_counter()
        timings = {"prealign": t1 - t0, "features": t2 - t1, "refine": t3 - t2}
        surface, t2s, deform_iters = self.place_on_subject(C, template, subject, emb_T, emb_S, t2s, transform,
                                                           timings, rows)
        return MatchResult(t2s=t2s, C=C, timings=timings, surface=surface,
                           extras={"C_initial": C0, "transform": transform, "deform_iterations": deform_iters})
