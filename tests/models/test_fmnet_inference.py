"""Eval-time FMNet inference (kneefm issue 13): BatchNorm folded into the Linear layers, and the
per-process memo of the template's refined descriptors."""

import copy
import pickle

import numpy as np
import pytest
import torch

from kneefm.models.extractors import ResidualMLP, fold_linear_bn


def _random_statistics(net, seed=0):
    g = torch.Generator().manual_seed(seed)
    for m in net.modules():
        if isinstance(m, torch.nn.BatchNorm1d):
            m.running_mean.copy_(torch.randn(m.num_features, generator=g))
            m.running_var.copy_(torch.rand(m.num_features, generator=g) * 2 + 0.1)
            m.weight.data.copy_(torch.randn(m.num_features, generator=g))
            m.bias.data.copy_(torch.randn(m.num_features, generator=g))
    return net


def test_fold_linear_bn_is_the_eval_composition():
    torch.manual_seed(0)
    lin, bn = torch.nn.Linear(6, 4).double(), torch.nn.BatchNorm1d(4).double()
    _random_statistics(bn)
    bn.eval()
    x = torch.randn(50, 6, dtype=torch.float64)
    W, b = fold_linear_bn(lin, bn)
    torch.testing.assert_close(x @ W.T + b, bn(lin(x)), rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("in_dim", [16, 24])
def test_inference_equals_eval_forward(in_dim):
    """Folded inference = eval-mode forward up to float32 rounding; training mode is the plain
    forward (batch statistics), bit for bit."""
    torch.manual_seed(1)
    net = _random_statistics(ResidualMLP(in_dim=in_dim, width=24, n_blocks=3)).eval()
    x = torch.randn(300, in_dim)
    with torch.no_grad():
        ref = net(x)
    out = net.inference(x)
    assert not out.requires_grad
    torch.testing.assert_close(out, ref, rtol=1e-4, atol=1e-5 * float(ref.abs().max()))
    net64 = copy.deepcopy(net).double()                        # in float64 the two agree to ~1e-12
    torch.testing.assert_close(net64.inference(x.double()), net64(x.double()), rtol=1e-11, atol=1e-11)
    net.train()
    torch.testing.assert_close(net.inference(x), net(x).detach(), rtol=0, atol=0)


def test_matcher_memoises_the_template_forward_by_content(toy_problem):
    from kneefm.models import matcher as matcher_module
    from kneefm.models.fmnet import FMNet

    prepared, _, _ = toy_problem
    T, F_T = prepared[0].shape, prepared[0].descriptor
    torch.manual_seed(0)
    net = FMNet("resmlp", {"in_dim": F_T.shape[1], "width": 16, "n_blocks": 2})
    _random_statistics(net)
    m = matcher_module.FMNetMatcher(net, k=10)
    matcher_module._TEMPLATE_CACHE.clear()
    calls = []
    original = m.refined_descriptors
    m.refined_descriptors = lambda *a: calls.append(1) or original(*a)
    first = m.template_descriptors(T, F_T)
    assert len(calls) == 1
    np.testing.assert_array_equal(first, original(T, F_T))
    # a worker gets the matcher and the template as new (unpickled) objects: still one forward
    m2, T2 = pickle.loads(pickle.dumps(m.net)), pickle.loads(pickle.dumps(T))
    m2 = matcher_module.FMNetMatcher(m2, k=10)
    m2.refined_descriptors = lambda *a: calls.append(2) or original(*a)
    np.testing.assert_array_equal(m2.template_descriptors(T2, F_T.copy()), first)
    assert calls == [1]
    with pytest.raises(ValueError):
        first[0, 0] = 1.0                                       # the memo is read-only
    # other weights or another descriptor: recomputed
    with torch.no_grad():
        m2.net.extractor.blocks[0].body[0].weight.add_(0.1)
    m2.template_descriptors(T2, F_T)
    m.template_descriptors(T, F_T + 1.0)
    assert calls == [1, 2, 1]
