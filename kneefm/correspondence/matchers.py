"""Template -> subject matchers behind one interface, and their registry.

Every matcher answers ``match(template, subject, template_desc, subject_desc) -> MatchResult``
with ``t2s[i]`` = subject vertex matched to template vertex ``i`` and, for functional-map methods,
``C = C_{T->S}`` of shape ``(k_S, k_T)`` (``B ≈ C A``). Shapes may have different vertex counts.

* ``icp``: robust rigid ICP (:mod:`~kneefm.correspondence.icp`), nearest vertices.
* ``fm_procrustes``: Eq. (5) orthogonal Procrustes on descriptor coefficients, then refinement.
* ``fm_optimization``: Eq. (6) on the Stiefel manifold from the Procrustes start, then refinement.
  On the square orthogonal group the printed Dirichlet term is constant (see
  :mod:`~kneefm.correspondence.fmap_solvers`), so this matcher adds the Laplacian-commutativity
  term ``beta`` and can use a rectangular ``St(k + k_extra, k)`` where ``alpha`` acts.

Functional-map matchers use the extrinsic orientation prior of
:mod:`~kneefm.correspondence.orientation` by default (``orientation_prior="select"``):
rigid pre-alignment, then aligned coordinates / normals as extra descriptor channels and extra
point-map coordinates. ``"select"`` instead fits with and without the channels and keeps the map
of smaller extrinsic distortion; ``"none"`` is the purely intrinsic method of the paper.

The registry :data:`MATCHERS` is the one list of correspondence methods: ``conf/method/<name>.yaml``
holds a method's parameters, and the run layer, the experiments and the registration cache
read everything else from the class (``needs_descriptors``, ``trainable``, ``label``). New
matchers plug in with ``@register_matcher("name")`` on a :class:`Matcher` subclass whose
constructor takes keyword parameters; a trainable matcher (FMNet, :mod:`kneefm.models.matcher`)
is built by its training code with the trained network as an extra argument. Modules that
register matchers outside this file are listed in :data:`MATCHER_MODULES` and imported on the
first look-up.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from kneefm.correspondence.deformation_fit import check_deformation_params, fit_smooth_deformation
from kneefm.correspondence.fmap_solvers import descriptor_coefficients, procrustes_fmap, stiefel_fmap
from kneefm.correspondence.icp import icp_pointmap
from kneefm.correspondence.knee_frame import FRAMES
from kneefm.correspondence.orientation import (aligned_geometry, extrinsic_channels, extrinsic_distortion,
                                               rigid_prealign)
from kneefm.correspondence.pointmap import spectral_embeddings
from kneefm.correspondence.refine import REFINEMENTS, refine, sample_cell_areas, sample_vertices
from kneefm.correspondence.surface_points import (SurfacePoints, closest_points_on_surface, precise_pointmap,
                                                  relax_collapsed_faces)
from kneefm.correspondence.validation import check_descriptors, check_spectrum
from kneefm.errors import KneeFMError
from kneefm.geometry.shape import Shape


@dataclass
class MatchResult:
    """Template -> subject correspondence.

    Shapes:
        t2s: (n_T,) int64 indices of subject vertices; C: (k_S, k_T) functional map T -> S or None;
        timings: seconds per stage; extras: method-specific (e.g. ``transform`` (4, 4) T -> S);
        surface: the template vertices as points on the subject's triangles (n_T of them), or None.
    """

    t2s: np.ndarray
    C: np.ndarray | None = None
    timings: dict[str, float] = field(default_factory=dict)
    extras: dict = field(default_factory=dict)
    surface: SurfacePoints | None = None

    def registered_points(self, subject: Shape) -> np.ndarray:
        """Where each template vertex landed on the subject, (n_T, 3) world mm: on the subject's
        triangles (:attr:`surface`, :mod:`~kneefm.correspondence.surface_points`) where the matcher
        computed them, else the matched vertices ``subject.verts[t2s]``."""
        if self.surface is None:
            return subject.verts[self.t2s]
        return self.surface.positions(subject.verts, subject.faces)


class Matcher(ABC):
    """Base class: subclasses implement :meth:`_match`; :meth:`match` validates and times it."""

    name = "matcher"
    label = "matcher"              # display name in tables and figures
    needs_descriptors = False      # per-vertex descriptors (conf/descriptor) are computed for it
    trainable = False              # trained before matching (the run layer trains it)

    def match(self, template: Shape, subject: Shape, template_desc: np.ndarray | None = None,
              subject_desc: np.ndarray | None = None) -> MatchResult:
        """Match ``template`` -> ``subject``; descriptors are ``(n_T, q)`` and ``(n_S, q)``."""
        t0 = time.perf_counter()
        self.check_shapes(template, subject)
        if self.needs_descriptors:
            template_desc = check_descriptors(template_desc, template, "template descriptor")
            subject_desc = check_descriptors(subject_desc, subject, "subject descriptor")
            if template_desc.shape[1] != subject_desc.shape[1]:
                raise KneeFMError(f"template and subject descriptors have {template_desc.shape[1]} and "
                                  f"{subject_desc.shape[1]} channels; they must be the same descriptor")
        result = self._match(template, subject, template_desc, subject_desc)
        result.timings["total"] = time.perf_counter() - t0
        return result

    def check_shapes(self, template: Shape, subject: Shape) -> None:
        """Refuse unusable shapes before anything else (e.g. spectra of disconnected meshes)."""

    @abstractmethod
    def _match(self, template, subject, template_desc, subject_desc) -> MatchResult:
        """The method itself (inputs already validated)."""


MATCHERS: dict[str, type] = {}
#: modules outside this file that register matchers (imported on the first look-up)
MATCHER_MODULES = ("kneefm.models.matcher", "kneefm.models.deep_fmap")


def register_matcher(name: str, label: str | None = None) -> Callable[[type], type]:
    """Class decorator adding a :class:`Matcher` subclass to :data:`MATCHERS` under ``name``."""
    def deco(cls: type) -> type:
        if name in MATCHERS and MATCHERS[name] is not cls:
            raise KneeFMError(f"matcher {name!r} is already registered by {MATCHERS[name].__name__}")
        cls.name, cls.label = name, label or name
        MATCHERS[name] = cls
        return cls
    return deco


def matcher_class(name: str) -> type:
    """The registered :class:`Matcher` subclass of method ``name`` (``KneeFMError`` if unknown)."""
    registered_methods()
    if name not in MATCHERS:
        raise KneeFMError(f"unknown correspondence method {name!r}; available: {list(MATCHERS)}")
    return MATCHERS[name]


def registered_methods() -> tuple[str, ...]:
    """Names of every registered method: this module's (classical) first, then those of
    :data:`MATCHER_MODULES` in that order, each in registration order."""
    import importlib

    for module in MATCHER_MODULES:
        importlib.import_module(module)
    modules = (__name__, *MATCHER_MODULES)      # a stable order, whatever was imported first
    rank = {name: (modules.index(cls.__module__) if cls.__module__ in modules else len(modules), i)
            for i, (name, cls) in enumerate(MATCHERS.items())}
    return tuple(sorted(MATCHERS, key=rank.__getitem__))


def get_matcher(name: str, **params) -> Matcher:
    """Instantiate the registered matcher ``name`` with keyword ``params``."""
    cls = matcher_class(name)
    if cls.trainable:
        raise KneeFMError(f"method {name!r} is trained first: it is built by its training code, not get_matcher")
    try:
        return cls(**params)
    except TypeError as exc:
        raise KneeFMError(f"bad parameters for matcher {name!r}: {exc}") from None


class SmoothDeformationStage:
    """Mixin: the optional last stage of a matcher, its registration fitted to the subject by a
    smooth deformation of the template (:mod:`~kneefm.correspondence.deformation_fit`).

    Parameters (``method.params``): ``deform_basis`` eigenfunctions spanning the displacement (None:
    off); ``deform_normal_weight`` (mm), ``deform_iters``, ``deform_tol`` (mm),
    ``deform_map_weight``, ``deform_samples``, ``deform_data_term``: its normal term, iteration cap,
    stopping change, the weight of the map's points as a prior, the template vertices its
    iterations use, and its data term (``"plane"``: point-to-plane, ``"point"``: point-to-point)."""

    def init_deformation(self, deform_basis: int | None = None, deform_normal_weight: float = 1.0,
                         deform_iters: int = 30, deform_tol: float = 0.02, deform_map_weight: float = 0.03,
                         deform_samples: int | None = 1000, deform_data_term: str = "plane") -> None:
        if deform_basis is not None:
            check_deformation_params(deform_basis, deform_normal_weight, deform_iters, deform_tol, deform_map_weight,
                                     deform_data_term)
        self.deform_basis = None if deform_basis is None else int(deform_basis)
        self.deform = {"normal_weight_mm": float(deform_normal_weight), "max_iter": int(deform_iters),
                       "tol_mm": float(deform_tol), "map_weight": float(deform_map_weight),
                       "data_term": str(deform_data_term)}
        self.deform_samples = deform_samples

    def fit_rows(self, template: Shape) -> np.ndarray | None:
        """The template vertices whose matches the smooth-deformation fit uses: its farthest-point
        sample of ``deform_samples`` vertices (None: the fit is off, or uses every vertex). A
        refinement need not match the other vertices (``refine_map(final_src=...)``)."""
        return None if self.deform_basis is None else sample_vertices(template, self.deform_samples)

    def deform_onto(self, template: Shape, subject: Shape, start: np.ndarray, transform: np.ndarray,
                    timings: dict, rows: np.ndarray | None = None) -> tuple[SurfacePoints, np.ndarray, int]:
        """The fit from the map's points ``start`` ((n_T, 3), or (len(rows), 3) at ``rows`` =
        :meth:`fit_rows`) after the rigid ``transform`` (4, 4): ``(surface, t2s, iterations)``, the
        points on the subject's triangles (collapsed faces relaxed), each one's nearest corner, and
        the iteration count; adds the ``"deform"`` time to ``timings``."""
        t0 = time.perf_counter()
        samples = self.fit_rows(template) if rows is None else rows
        fit = fit_smooth_deformation(template, subject, start, transform, self.deform_basis, samples=samples,
                                     sample_weights=sample_cell_areas(template, samples), **self.deform)
        fitted = relax_collapsed_faces(fit.surface, template, subject.verts, subject.faces)
        timings["deform"] = time.perf_counter() - t0
        return fitted, fitted.nearest_corner(subject.faces), fit.iterations


@register_matcher("icp", "ICP")
class ICPMatcher(SmoothDeformationStage, Matcher):
    """Rigid ICP template -> subject; ``params`` go to :func:`~kneefm.correspondence.icp.rigid_icp`.

    ``surface_points``: each template vertex lands on the closest point of the subject's surface
    (:attr:`MatchResult.surface`); ``t2s`` stays the nearest vertex. With ``deform_basis``
    (:class:`SmoothDeformationStage`, off by default; the ``deform_*`` parameters go there, the
    others to the ICP) the rigid registration is then fitted by a smooth deformation started from
    the nearest vertices: non-rigid ICP."""

    def __init__(self, surface_points: bool = True, **params):
        deform = {key: params.pop(key) for key in list(params) if key.startswith("deform_")}
        self.surface_points, self.icp_params = bool(surface_points), params
        self.init_deformation(**deform)

    def _match(self, template, subject, template_desc, subject_desc) -> MatchResult:
        t0 = time.perf_counter()
        t2s, res = icp_pointmap(template, subject, **self.icp_params)
        timings = {"icp": time.perf_counter() - t0}
        surface, iterations = None, None
        if self.deform_basis is not None:
            surface, t2s, iterations = self.deform_onto(template, subject, subject.verts[t2s], res.transform,
                                                        timings)
        elif self.surface_points:          # the closest point of the subject's surface, not its nearest vertex
            t1 = time.perf_counter()
            moved = template.verts @ res.transform[:3, :3].T + res.transform[:3, 3]
            surface = relax_collapsed_faces(closest_points_on_surface(subject.verts, subject.faces, moved),
                                            template, subject.verts, subject.faces)
            timings["surface"] = time.perf_counter() - t1
        return MatchResult(t2s=t2s, C=None, timings=timings, surface=surface,
                           extras={"transform": res.transform, "icp_score": res.score,
                                   "icp_candidate": res.candidate, "deform_iterations": iterations})


class FunctionalMapMatcher(SmoothDeformationStage, Matcher):
    """Shared pipeline of the descriptor-based functional-map matchers.

    Parameters:
        k: spectral size of ``C`` (k × k before refinement).
        refine: ``"icp"`` | ``"zoomout"`` | ``"none"``; refine_iters: ICP cap / extra ZoomOut iterations;
        refine_samples: vertices used in the refinement iterations (None: all);
        standardise: centre / scale each descriptor channel (area-weighted) before projecting;
        zoomout_k_max, zoomout_step, zoomout_k_start: ZoomOut schedule (default k -> min eigenpairs).
        orientation_prior: ``"channels"`` (or True) | ``"select"`` | ``"none"`` (or False).
        prealign: ``"icp"`` | ``"centroid"`` | ``"none"`` rigid pre-alignment for the prior;
        align_frame: ``"knee"`` | ``"scanner"``, the rotation that pre-alignment starts from
        (:mod:`kneefm.correspondence.knee_frame`);
        icp_candidates: start candidates of that ICP (``"all"``, ``"identity"``, ``"pca"``).
        coord_weight, normal_weight: weights of the extrinsic descriptor channels (relative to the
        descriptor block); embed_coord_weight, embed_normal_weight: weights in the point-map steps
        (relative to the spectral embedding).
        surface_points: place each template vertex on the subject's triangles by the precise map
        (:func:`~kneefm.correspondence.surface_points.precise_pointmap`, :meth:`on_surface`).
        deform_params: ``deform_basis``, ``deform_*`` of :meth:`SmoothDeformationStage.init_deformation`:
        fit the registration to the subject by a smooth deformation of the template, started from
        the map (:class:`SmoothDeformationStage`; None: off;
        :meth:`place_on_subject`; its points are on the subject's triangles whatever
        ``surface_points`` says).
    """

    needs_descriptors = True

    def __init__(self, k: int = 35, refine: str = "icp", refine_iters: int = 10,
                 zoomout_k_max: int | None = None, zoomout_step: int = 1, zoomout_k_start: int | None = None,
                 orientation_prior: str | bool = "select", prealign: str = "icp",
                 icp_candidates: str = "all", coord_weight: float = 1.0, normal_weight: float = 0.5,
                 embed_coord_weight: float = 0.5, embed_normal_weight: float = 0.3,
                 refine_samples: int | None = 1000, standardise: bool = True, surface_points: bool = True,
                 align_frame: str = "knee", **deform_params):
        if refine not in REFINEMENTS:
            raise KneeFMError(f"unknown refinement {refine!r}; choose one of {REFINEMENTS}")
        prior = {True: "channels", False: "none"}.get(orientation_prior, orientation_prior)
        if prior not in ("channels", "select", "none"):
            raise KneeFMError(f"orientation_prior must be 'channels', 'select' or 'none', got {orientation_prior!r}")
        self.k, self.refine, self.refine_iters = int(k), refine, int(refine_iters)
        self.refine_samples, self.standardise = refine_samples, bool(standardise)
        self.zoomout = {"k_max": zoomout_k_max, "step": zoomout_step, "k_start": zoomout_k_start}
        self.prior, self.prealign, self.icp_candidates = prior, prealign, icp_candidates
        self.coord_weight, self.normal_weight = coord_weight, normal_weight
        self.embed_coord_weight, self.embed_normal_weight = embed_coord_weight, embed_normal_weight
        self.surface_points = bool(surface_points)
        if align_frame not in FRAMES:
            raise KneeFMError(f"align_frame must be one of {FRAMES}, got {align_frame!r}")
        self.align_frame = align_frame
        self.init_deformation(**deform_params)

    @abstractmethod
    def solve_fmap(self, A: np.ndarray, B: np.ndarray, template: Shape, subject: Shape) -> np.ndarray:
        """``C_{T->S}`` (k_S, k_T) from coefficients A (k_T, q), B (k_S, q)."""

    def k_subject(self) -> int:
        return self.k

    def check_shapes(self, template: Shape, subject: Shape) -> None:
        check_spectrum(template, self.k, "template")
        check_spectrum(subject, self.k_subject(), "subject")

    def rigid_transform(self, template: Shape, subject: Shape) -> np.ndarray:
        """Rigid template -> subject transform (4, 4) of the orientation prior (identity without one)."""
        if self.prior == "none":
            return np.eye(4)
        icp = {"candidates": self.icp_candidates, "n_coarse": 500, "n_fine": 1000} if self.prealign == "icp" else {}
        return rigid_prealign(template, subject, self.prealign, self.align_frame, **icp)

    def _match(self, template, subject, F_T, F_S) -> MatchResult:
        t0 = time.perf_counter()
        transform = self.rigid_transform(template, subject)
        return self.match_prealigned(template, subject, F_T, F_S, transform, {"prealign": time.perf_counter() - t0})

    def embedding_channels(self, template: Shape, subject: Shape, transform: np.ndarray):
        """Extrinsic point-map channels ``(n_T, e)``, ``(n_S, e)`` of the prior, or ``(None, None)``."""
        if self.prior == "none":
            return None, None
        emb_T, emb_S = extrinsic_channels(template, subject, transform, self.embed_coord_weight,
                                          self.embed_normal_weight, k=self.k)
        return (None, None) if emb_T.shape[1] == 0 else (emb_T, emb_S)

    def refine_map(self, C0: np.ndarray, template: Shape, subject: Shape, emb_T=None, emb_S=None,
                   final_src: np.ndarray | None = None):
        """The configured refinement of ``C0`` (k_S, k_T) -> ``(C, t2s)``; ``t2s`` of every template
        vertex, or of ``final_src`` only."""
        extra = dict(self.zoomout) if self.refine == "zoomout" else {}
        if self.refine != "none":
            extra["n_samples"] = self.refine_samples
        if final_src is not None:
            extra["final_src"] = final_src
        return refine(C0, template, subject, self.refine, self.refine_iters, emb_T, emb_S, **extra)

    def on_surface(self, C: np.ndarray, template: Shape, subject: Shape, emb_T, emb_S,
                   t2s: np.ndarray) -> SurfacePoints | None:
        """The precise map of the final ``C`` (k_S', k_T') and point-map channels: every template
        vertex on the subject triangle nearest in the embedding ``[Phi_T, e_T]`` vs
        ``[Phi_S C, e_S]`` (None when ``surface_points`` is off)."""
        if not self.surface_points:
            return None
        src, dst = spectral_embeddings(C, template, subject)
        if emb_T is not None:
            src, dst = np.concatenate([src, emb_T], axis=1), np.concatenate([dst, emb_S], axis=1)
        return relax_collapsed_faces(precise_pointmap(src, dst, subject.faces, t2s), template, subject.verts,
                                     subject.faces)

    def place_on_subject(self, C: np.ndarray, template: Shape, subject: Shape, emb_T, emb_S, t2s: np.ndarray,
                         transform: np.ndarray, timings: dict, rows: np.ndarray | None = None
                         ) -> tuple[SurfacePoints | None, np.ndarray, int | None]:
        """Where every template vertex lands on the subject: ``(surface, t2s, deform_iterations)``.

        Without ``deform_basis``: the precise map of :meth:`on_surface` (``t2s`` unchanged,
        iterations None). With it: the smooth-deformation fit
        (:func:`~kneefm.correspondence.deformation_fit.fit_smooth_deformation`) started from the
        matched vertices ``subject.verts[t2s]``, and ``t2s`` becomes each point's nearest corner. The
        fit starts from the vertices, not the precise map: on both phantoms the two starts ended
        within 0.003 mm of each other, and the precise map costs ~0.05 s per pair. ``t2s`` is the
        map of every template vertex, or of ``rows`` = :meth:`fit_rows` only (the fit uses no
        other). Adds the ``"surface"`` or ``"deform"`` time to ``timings``."""
        if self.deform_basis is not None:
            return self.deform_onto(template, subject, subject.verts[t2s], transform, timings, rows)
        t0 = time.perf_counter()
        surface = self.on_surface(C, template, subject, emb_T, emb_S, t2s)
        timings["surface"] = time.perf_counter() - t0
        return surface, t2s, None

    def match_prealigned(self, template: Shape, subject: Shape, F_T: np.ndarray, F_S: np.ndarray,
                         transform: np.ndarray, timings: dict[str, float] | None = None) -> MatchResult:
        """The functional-map pipeline with the prior's rigid ``transform`` (template -> subject)
        already computed (:meth:`rigid_transform`); descriptors ``(n_T, q)``, ``(n_S, q)``."""
        k, kS = self.k, self.k_subject()
        timings = dict(timings or {})
        t0 = time.perf_counter()
        A = descriptor_coefficients(template, F_T, k, standardise=self.standardise)
        B = descriptor_coefficients(subject, F_S, kS, standardise=self.standardise)
        scale = np.sqrt(0.5 * (np.sum(A ** 2) + np.sum(B ** 2))) or 1.0
        A, B = A / scale, B / scale                                        # descriptor block: unit size
        timings["coefficients"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        emb_T = emb_S = None
        if self.prior != "none":
            cT, cS, nT, nS = aligned_geometry(template, subject, transform)
            Ae, Be = [np.zeros((k, 0))], [np.zeros((kS, 0))]
            for w, ft, fs in ((self.coord_weight, cT, cS), (self.normal_weight, nT, nS)):
                if w:
                    at, bs = descriptor_coefficients(template, ft, k), descriptor_coefficients(subject, fs, kS)
                    s = np.sqrt(0.5 * (np.sum(at ** 2) + np.sum(bs ** 2))) or 1.0
                    Ae.append(w * at / s)                                  # block of size w vs descriptors' 1
                    Be.append(w * bs / s)
            Ae, Be = np.concatenate(Ae, 1), np.concatenate(Be, 1)
            emb_T, emb_S = self.embedding_channels(template, subject, transform)
        timings["extrinsic_channels"] = time.perf_counter() - t0

        candidates = []                  # with "select", the first is kept unless the second is clearly better
        if self.prior in ("channels", "select"):
            candidates.append(("extrinsic", np.concatenate([A, Ae], 1), np.concatenate([B, Be], 1)))
        if self.prior in ("none", "select"):
            candidates.append(("intrinsic", A, B))
        best = None
        t_fit = t_ref = 0.0
        # the fit's rows suffice unless "select" measures the distortion of the whole map
        rows = self.fit_rows(template) if self.prior != "select" else None
        for label, A_c, B_c in candidates:
            t1 = time.perf_counter()
            C0 = self.solve_fmap(A_c, B_c, template, subject)
            t2 = time.perf_counter()
            C, t2s = self.refine_map(C0, template, subject, emb_T, emb_S, final_src=rows)
            t3 = time.perf_counter()
            t_fit, t_ref = t_fit + t2 - t1, t_ref + t3 - t2
            dist = extrinsic_distortion(t2s, template, subject) if self.prior == "select" else np.nan
            if best is None or dist < (1.0 - SELECT_MARGIN) * best[0]:
                best = (dist, label, C, t2s, C0)
        timings["fmap"], timings["refine"] = t_fit, t_ref
        dist, label, C, t2s, C0 = best
        surface, t2s, deform_iters = self.place_on_subject(C, template, subject, emb_T, emb_S, t2s, transform,
                                                           timings, rows)
        return MatchResult(t2s=t2s, C=C, timings=timings, surface=surface,
                           extras={"C_initial": C0, "transform": transform, "candidate": label,
                                   "extrinsic_distortion": dist, "deform_iterations": deform_iters})


#: ``orientation_prior="select"`` keeps the map fitted with the extrinsic channels unless the
#: purely intrinsic one has an extrinsic distortion lower by more than this fraction: the two maps
#: often distort alike, and "the lower one" then flipped between them under 1e-12 perturbations
SELECT_MARGIN = 0.05


@register_matcher("fm_procrustes", "FM Procrustes")
class ProcrustesMatcher(FunctionalMapMatcher):
    """Eq. (5) orthogonal Procrustes functional map + refinement (see :class:`FunctionalMapMatcher`)."""

    def solve_fmap(self, A, B, template, subject):
        return procrustes_fmap(A, B)


@register_matcher("fm_optimization", "FM Optimization")
class OptimizationMatcher(FunctionalMapMatcher):
    """Eq. (6) on the Stiefel manifold ``St(k + k_extra, k)`` from the Procrustes start.

    Extra parameters: ``alpha`` (Dirichlet energy ``tr(Cᵀ Λ̃_S C)``, acts only when
    ``k_extra > 0``), ``beta`` (Laplacian commutativity ``||C Λ̃_T − Λ̃_S C||²``), ``max_iter``.
    """

    def __init__(self, alpha: float = 1e-2, beta: float = 1e-1, k_extra: int = 0, max_iter: int = 200, **kw):
        super().__init__(**kw)
        self.alpha, self.beta, self.k_extra, self.max_iter = float(alpha), float(beta), int(k_extra), int(max_iter)
        if self.k_extra < 0:
            raise KneeFMError(f"k_extra must be >= 0, got {k_extra}")

    def k_subject(self) -> int:
        return self.k + self.k_extra

    def solve_fmap(self, A, B, template, subject):
        # the descriptor coefficients of a relabelled subject differ by ~1e-16 (summation order);
        # 200 line-searched steps amplified that into another map (0.1-0.4 mm mean on phantom
        # bones): round it away, as rigid_prealign does for the ICP transform
        A, B = np.round(A, 10), np.round(B, 10)
        C0 = procrustes_fmap(A, B)
        return stiefel_fmap(A, B, template.evals, subject.evals, alpha=self.alpha, beta=self.beta, C0=C0,
                            max_iter=self.max_iter)
