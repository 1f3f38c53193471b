"""Tests for uwdepth.refine.ssm: the scan against a naive recurrence, chunked == loop, gradcheck,
and that a cross block is driven by the other modality."""

import torch

from uwdepth.refine.ssm import SSM, FusionMamba, SelfMamba, selective_scan


def _inputs(b=2, d=6, l=21, n=4, g=2, dtype=torch.float64, seed=0):
    gen = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.randn(*s, generator=gen, dtype=dtype)  # noqa: E731
    return (r(b, d, l), torch.rand(b, d, l, generator=gen, dtype=dtype) * 2,
            -torch.rand(d, n, generator=gen, dtype=dtype) * 5, r(b, g, n, l), r(b, g, n, l), r(d))


def _naive(u, delta, A, B, C, D):
    # h_t = exp(delta_t A) h_{t-1} + delta_t B_t u_t ; y_t = C_t . h_t + D u_t (Mamba Alg. 2)
    b, d, l = u.shape
    g = B.shape[1]
    h = torch.zeros(b, d, A.shape[1], dtype=u.dtype)
    ys = []
    for t in range(l):
        Bt = B[:, :, :, t].repeat_interleave(d // g, 1)
        Ct = C[:, :, :, t].repeat_interleave(d // g, 1)
        h = torch.exp(delta[:, :, t, None] * A) * h + delta[:, :, t, None] * Bt * u[:, :, t, None]
        ys.append((h * Ct).sum(-1) + D * u[:, :, t])
    return torch.stack(ys, -1)


def test_scan_matches_naive_and_chunked():
    args = _inputs()
    ref = _naive(*args)
    assert torch.allclose(selective_scan(*args), ref, atol=1e-10)
    for chunk in (1, 4, 8, 64):
        assert torch.allclose(selective_scan(*args, chunk=chunk), ref, atol=1e-10)


def test_scan_gradcheck():
    u, delta, A, B, C, D = _inputs(b=1, d=2, l=5, n=2, g=1)
    for t in (u, delta, B, C):
        t.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda uu, dd, bb, cc: selective_scan(uu, dd, A, bb, cc, D),
                                    (u, delta, B, C))


def test_ssm_cross_depends_on_drive_and_shapes():
    torch.manual_seed(0)
    m = SSM(16, d_state=4, cross=True).eval()
    x, z1, z2 = torch.randn(2, 12, 16), torch.randn(2, 12, 16), torch.randn(2, 12, 16)
    y1, y2 = m(x, z1), m(x, z2)
    assert y1.shape == x.shape
    assert not torch.allclose(y1, y2)


def test_ssm_bidirectional_sees_future_tokens():
    torch.manual_seed(0)
    m = SSM(8, d_state=4).eval()
    x = torch.randn(1, 10, 8)
    x2 = x.clone()
    x2[0, -1] += 5.0  # change the last token only
    assert not torch.allclose(m(x)[0, 0], m(x2)[0, 0])  # the first token's output changes


def test_fusion_and_self_layers_shapes():
    f = FusionMamba(16, 8, d_state=4)
    out = f(torch.randn(2, 16, 3, 5), torch.randn(2, 8, 3, 5))
    assert out.shape == (2, 16, 3, 5)
    assert SelfMamba(8, d_state=4)(torch.randn(1, 8, 2, 2)).shape == (1, 8, 2, 2)


def test_parallel_ssm_equals_separate_calls():
    from uwdepth.refine.ssm import parallel_ssm

    torch.manual_seed(0)
    m1, m2 = SSM(8, d_state=4).eval(), SSM(8, d_state=4, cross=True).eval()
    x, z = torch.randn(2, 7, 8), torch.randn(2, 7, 8)
    y1, y2 = parallel_ssm([(m1, x, None), (m2, z, x)])
    assert torch.allclose(y1, m1(x), atol=1e-5) and torch.allclose(y2, m2(z, x), atol=1e-5)


def test_scan_backward_equals_autograd_of_naive_recurrence():
    # the hand-written adjoint (ssm._LoopScan) against autograd through the plain recurrence,
    # every input including A and D, groups shared by channels
    args = _inputs(b=2, d=6, l=33, n=4, g=3, seed=1)
    w = torch.randn(2, 6, 33, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    grads = []
    for fn in (selective_scan, _naive):
        xs = [a.clone().requires_grad_(True) for a in args]
        (fn(*xs) * w).sum().backward()
        grads.append([x.grad for x in xs])
    for a, b in zip(*grads):
        assert torch.allclose(a, b, atol=1e-10, rtol=1e-9)
    # only some inputs needing gradients
    u, delta, A, B, C, D = (a.clone() for a in args)
    delta.requires_grad_(True)
    (selective_scan(u, delta, A, B, C, D) * w).sum().backward()
    assert torch.allclose(delta.grad, grads[1][1], atol=1e-10, rtol=1e-9)
