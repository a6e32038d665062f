"""FMNet as a correspondence matcher: learned descriptors through the classical pipeline.

At test time the paper solves Eq. (5) (orthogonal Procrustes) on the network's refined
descriptors and post-processes with the same refinement as the classical methods. So the
FMNet matcher is :class:`~kneefm.correspondence.matchers.ProcrustesMatcher` fed with
``f_theta(F)`` instead of ``F``: same spectral projection, same orientation prior, same
refinement, same outputs — only the descriptors differ, which is exactly what the
comparison between methods should isolate.
"""

from __future__ import annotations

import collections
import hashlib

import numpy as np
import torch

from kneefm.correspondence.matchers import MatchResult, ProcrustesMatcher, register_matcher
from kneefm.models.pairs import shape_tensors, writable_tensor
from kneefm.geometry.shape import Shape
from kneefm.models.fmnet import FMNet


@register_matcher("fmnet", "FMNet")
class FMNetMatcher(ProcrustesMatcher):
    """Template -> subject map from a trained :class:`FMNet` (``t2s``, ``C = C_{T->S}`` (k_S, k_T)).

    ``fm_params`` are those of :class:`~kneefm.correspondence.matchers.FunctionalMapMatcher`.
    The template's refined descriptors are computed once per process and reused for every subject
    (:meth:`template_descriptors`; in eval mode the extractor acts on each shape alone). Trainable: the run layer
    (``kneefm.runs.fmnet``) trains the network and builds this matcher with it.
    """

    trainable = True

    def __init__(self, net: FMNet, **fm_params):
        super().__init__(**fm_params)
        self.net = net.eval()

    def refined_descriptors(self, shape: Shape, descriptor: np.ndarray) -> np.ndarray:
        """``f_theta(F)``: (n, d_out) float64, in eval mode, without autograd.

        Extractors with an ``inference`` method (the residual MLP: BatchNorm folded into the
        Linear layers, equal to the forward up to float rounding) use it; mesh extractors also get
        the mesh edges. Runs on torch's current thread count (``torch_threads`` in a run).
        """
        extractor = self.net.extractor
        with torch.inference_mode():
            if getattr(extractor, "needs_edges", False):
                t = shape_tensors(shape, descriptor, min(self.k, shape.k))
                return extractor(t["feat"], t["edge_index"]).double().numpy()
            feat = writable_tensor(descriptor, dtype=torch.float32)
            run = getattr(extractor, "inference", extractor)
            return run(feat, None).double().numpy()

    def template_descriptors(self, template: Shape, descriptor: np.ndarray) -> np.ndarray:
        """:meth:`refined_descriptors` of the template, memoised per process on the content of the
        network's parameters and buffers, the template's vertices and the descriptor: the matcher
        and the template reach a run's worker processes as new objects with every task, and the
        template's forward (as costly as the subject's) then served one pair only.

        Shapes:
            descriptor: (n_T, q) -> (n_T, d_out) float64.
        """
        h = hashlib.blake2b(digest_size=16)
        h.update(type(self.net.extractor).__qualname__.encode())
        for name, tensor in (*self.net.state_dict().items(), ):
            h.update(name.encode())
            h.update(tensor.detach().cpu().contiguous().numpy().tobytes())
        for part in (template.verts, descriptor, np.array([min(self.k, template.k)])):
            part = np.ascontiguousarray(part)
            h.update(str((part.dtype.str, part.shape)).encode())
            h.update(part.tobytes())
        key = h.digest()
        if key not in _TEMPLATE_CACHE:
            _TEMPLATE_CACHE[key] = self.refined_descriptors(template, descriptor)
            _TEMPLATE_CACHE[key].flags.writeable = False
            while len(_TEMPLATE_CACHE) > 8:
                _TEMPLATE_CACHE.popitem(last=False)
        else:
            _TEMPLATE_CACHE.move_to_end(key)
        return _TEMPLATE_CACHE[key]

    def _match(self, template, subject, F_T, F_S) -> MatchResult:
        return super()._match(template, subject, self.template_descriptors(template, F_T),
                              self.refined_descriptors(subject, F_S))


#: :meth:`FMNetMatcher.template_descriptors` memo: content digest -> (n_T, d_out) float64 (read-only)
_TEMPLATE_CACHE: "collections.OrderedDict[bytes, np.ndarray]" = collections.OrderedDict()
