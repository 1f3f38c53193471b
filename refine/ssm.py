"""Selective state-space scan (Mamba) in pure PyTorch and FusionMamba-style cross fusion.

The recurrence (Gu & Dao 2023, "Mamba", Alg. 2; zero-order-hold discretisation of A, Euler for B):

    h_t = exp(delta_t A) * h_{t-1} + delta_t B_t u_t,      y_t = <C_t, h_t> + D u_t

with input-dependent delta, B, C. :func:`selective_scan` evaluates it either with a plain loop
over time (the reference) or chunk-wise (within a chunk of T steps, h_t = sum_s exp(S_t - S_s)
delta_s B_s u_s with S the running sum of delta A; all exponents <= 0, so it is stable). No CUDA
kernels; the same code runs on CPU and GPU.

FusionMamba (ULAD-Depth, Sec. III-B-2, Fig. 4, after Xie et al. "FusionMamba"): per
modality a self block, then two cross blocks in which one modality supplies x and z and the other
the input-dependent delta, B, C, averaged and projected. Two scan directions, the first and third
of VMamba's four: row-major and reversed row-major.
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch.nn.functional as F


def selective_scan(u: torch.Tensor, delta: torch.Tensor, A: torch.Tensor, B: torch.Tensor,
                   C: torch.Tensor, D: torch.Tensor | None = None, *, chunk: int = 0) -> torch.Tensor:
    """Selective scan y = SSM(A, B, C, delta)(u).

    Parameters
    ----------
    u, delta : Tensor (b, d, l)
        Input and (already positive) step sizes per channel and time step.
    A : Tensor (d, n)
        State matrix (diagonal, negative real part for stability).
    B, C : Tensor (b, g, n, l)
        Input-dependent input/output matrices shared by d / g consecutive channels (g groups).
    D : Tensor (d,), optional
        Skip connection.
    chunk : int
        0: plain loop over l (the reference; on CPU also the fastest here, 9 ms per FusionMamba
        layer at 8x10 tokens vs 44 ms with chunks of 8). > 0: chunked scan with chunks of that
        many steps (one batched matrix product per chunk; an option for accelerators). With
        gradients, the loop runs through :class:`_LoopScan` (a hand-written backward).

    Returns
    -------
    Tensor (b, d, l)
    """
    if u.ndim != 3 or delta.shape != u.shape:
        raise ValueError(f"u and delta must be (b, d, l) of equal shape, got {tuple(u.shape)}, "
                         f"{tuple(delta.shape)}")
    b, d, l = u.shape
    if A.ndim != 2 or A.shape[0] != d:
        raise ValueError(f"A must be (d={d}, n), got {tuple(A.shape)}")
    n = A.shape[1]
    if B.ndim != 4 or B.shape[0] != b or B.shape[2] != n or B.shape[3] != l or d % B.shape[1]:
        raise ValueError(f"B must be (b, g, n={n}, l={l}) with g dividing d={d}, got {tuple(B.shape)}")
    if C.shape != B.shape:
        raise ValueError(f"C must have B's shape {tuple(B.shape)}, got {tuple(C.shape)}")
    g = B.shape[1]
    # (b, d, l, n): broadcast each group's B, C to its channels
    Bx = B.permute(0, 1, 3, 2).repeat_interleave(d // g, dim=1)
    Cx = C.permute(0, 1, 3, 2).repeat_interleave(d // g, dim=1)
    dA = delta.unsqueeze(-1) * A[None, :, None, :]           # log of the decay, <= 0
    dBu = (delta * u).unsqueeze(-1) * Bx
    if chunk > 0:
        y = _scan_chunked(dA, dBu, Cx, chunk)
    elif torch.is_grad_enabled() and any(t.requires_grad for t in (dA, dBu, Cx)):
        y = _LoopScan.apply(torch.exp(dA), dBu, Cx)
    else:
        y = _scan_loop(dA, dBu, Cx)
    if D is not None:
        y = y + u * D[None, :, None]
    return y


def _scan_loop(dA, dBu, Cx):
    # unbind (not indexing) along time: the backward of x[t] would materialise a zero tensor of
    # the whole sequence per step (quadratic); unbind's backward is one stack. One addcmul per
    # step; the contraction with C is done once for all steps.
    decay = torch.exp(dA).unbind(2)                          # l x (b, d, n)
    inp = dBu.unbind(2)
    h = torch.zeros_like(inp[0])
    hs = []
    for t in range(len(inp)):
        h = torch.addcmul(inp[t], decay[t], h)
        hs.append(h)
    return (torch.stack(hs, dim=2) * Cx).sum(-1)


class _LoopScan(torch.autograd.Function):
    """:func:`_scan_loop` (given ``decay = exp(dA)``) with a hand-written backward.

    Forward: h_t = decay_t h_{t-1} + inp_t, y_t = <C_t, h_t>, the same operations as
    :func:`_scan_loop`. Backward, the adjoint recurrence run backwards in time:
    g_t = C_t dy_t + decay_{t+1} g_{t+1}; then d inp_t = g_t, d decay_t = g_t h_{t-1} (h_{-1} = 0),
    d C_t = dy_t h_t. One fused op per step instead of autograd's several per step (the training
    step's scans took about twice as long through autograd). Equal to autograd of
    :func:`_scan_loop` up to float rounding (tests/test_refine_ssm.py).
    """

    @staticmethod
    def forward(ctx, decay, inp, Cx):
        dec, src = decay.unbind(2), inp.unbind(2)
        h = torch.zeros_like(src[0])
        hs = []
        for t in range(len(src)):
            h = torch.addcmul(src[t], dec[t], h)
            hs.append(h)
        H = torch.stack(hs, dim=2)                                  # (b, d, l, n)
        ctx.save_for_backward(decay, H, Cx)
        return (H * Cx).sum(-1)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, gy):
        decay, H, Cx = ctx.saved_tensors
        gy = gy.unsqueeze(-1)
        direct = (gy * Cx).unbind(2)
        dec = decay.unbind(2)
        g = direct[-1]
        gs = [g]
        for t in range(len(direct) - 2, -1, -1):
            g = torch.addcmul(direct[t], dec[t + 1], g)
            gs.append(g)
        G = torch.stack(gs[::-1], dim=2)                            # d inp, (b, d, l, n)
        g_decay = torch.zeros_like(G)
        g_decay[:, :, 1:] = G[:, :, 1:] * H[:, :, :-1]
        g_C = gy * H if ctx.needs_input_grad[2] else None
        return g_decay, G, g_C


def _scan_chunked(dA, dBu, Cx, chunk):
    b, d, l, n = dA.shape
    h = dA.new_zeros(b, d, n)
    ys = []
    for s0 in range(0, l, chunk):
        a = dA[:, :, s0:s0 + chunk]                           # (b, d, T, n)
        T = a.shape[2]
        S = torch.cumsum(a, dim=2)
        # W[t, s] = exp(S_t - S_s) for s <= t, 0 otherwise; masked before exp so nothing overflows
        diff = S.unsqueeze(3) - S.unsqueeze(2)                # (b, d, T, T, n) [t, s]
        mask = torch.ones(T, T, dtype=torch.bool, device=a.device).tril()
        W = torch.exp(diff.masked_fill(~mask[None, None, :, :, None], float("-inf")))
        hs = torch.einsum("bdtsn,bdsn->bdtn", W, dBu[:, :, s0:s0 + chunk])
        hs = hs + torch.exp(S) * h.unsqueeze(2)
        ys.append((hs * Cx[:, :, s0:s0 + chunk]).sum(-1))
        h = hs[:, :, -1]
    return torch.cat(ys, dim=-1)


class SSM(nn.Module):
    """Bidirectional selective-scan mixer over a token sequence (Mamba block, two directions).

    ``forward(x)`` is a self block; ``forward(x, drive)`` a cross block: x and the gate z come
    from ``x``, while delta, B and C are computed from ``drive`` (another modality's tokens of the
    same length). Each direction has its own causal conv, projections, A and D.

    Parameters
    ----------
    dim : int
        Token width (both inputs).
    d_state, expand, d_conv : int
        Mamba's state size N, inner expansion and causal depthwise conv width.
    cross : bool
        Whether delta, B, C come from a second input.
    chunk : int
        Chunk length of :func:`selective_scan` in eval mode (training always uses the loop).
    """

    directions = 2

    def __init__(self, dim: int, *, d_state: int = 8, expand: int = 1, d_conv: int = 4,
                 cross: bool = False, chunk: int = 0):
        super().__init__()
        K, di = self.directions, dim * expand
        self.d_inner, self.d_state, self.cross, self.chunk = di, d_state, cross, chunk
        self.dt_rank = max(1, math.ceil(dim / 16))
        self.in_proj = nn.Linear(dim, 2 * di, bias=False)                # x, z
        self.conv = nn.Conv1d(K * di, K * di, d_conv, groups=K * di, padding=d_conv - 1)
        if cross:
            self.drive_proj = nn.Linear(dim, di, bias=False)
            self.drive_conv = nn.Conv1d(K * di, K * di, d_conv, groups=K * di, padding=d_conv - 1)
        self.x_proj = nn.Parameter(torch.randn(K, self.dt_rank + 2 * d_state, di) / math.sqrt(di))
        self.dt_proj = nn.Parameter(torch.randn(K, di, self.dt_rank) / math.sqrt(self.dt_rank))
        # Mamba's init: dt in [1e-3, 1e-1] log-uniform through the inverse softplus of the bias
        dt = torch.exp(torch.rand(K, di) * (math.log(0.1) - math.log(1e-3)) + math.log(1e-3))
        self.dt_bias = nn.Parameter(dt + torch.log(-torch.expm1(-dt)))
        self.A_log = nn.Parameter(torch.log(torch.arange(1, d_state + 1, dtype=torch.float32))
                                  .repeat(K * di, 1))
        self.D = nn.Parameter(torch.ones(K * di))
        self.norm = nn.LayerNorm(di)
        self.out_proj = nn.Linear(di, dim, bias=False)

    def _both_directions(self, x: torch.Tensor, conv: nn.Conv1d) -> torch.Tensor:
        # x (b, l, di) -> causal conv of [x, reversed x] along l -> (b, K*di, l)
        xs = torch.cat([x, x.flip(1)], dim=2).transpose(1, 2)
        return F.silu(conv(xs)[..., :x.shape[1]])

    def scan_inputs(self, x: torch.Tensor, drive: torch.Tensor | None = None) -> dict:
        """Everything :func:`selective_scan` needs for tokens x (and the drive), plus the gate z."""
        if x.ndim != 3:
            raise ValueError(f"SSM expects tokens (b, l, c), got shape {tuple(x.shape)}")
        if self.cross and (drive is None or drive.shape != x.shape):
            raise ValueError("a cross SSM needs a drive tensor of the same shape as x")
        b, l, _ = x.shape
        K, di, n, r = self.directions, self.d_inner, self.d_state, self.dt_rank
        xi, z = self.in_proj(x).chunk(2, dim=-1)
        u = self._both_directions(xi, self.conv)                              # (b, K*di, l)
        src = self._both_directions(self.drive_proj(drive), self.drive_conv) if self.cross else u
        src = src.view(b, K, di, l)
        dbc = torch.einsum("kcd,bkdl->bkcl", self.x_proj, src)               # (b, K, r+2n, l)
        dt, Bm, Cm = torch.split(dbc, [r, n, n], dim=2)
        delta = F.softplus(torch.einsum("kdr,bkrl->bkdl", self.dt_proj, dt)
                           + self.dt_bias[None, :, :, None]).reshape(b, K * di, l)
        return {"u": u, "delta": delta, "A": -torch.exp(self.A_log), "B": Bm.contiguous(),
                "C": Cm.contiguous(), "D": self.D, "z": z}

    def scan_output(self, y: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """Merge the two directions of the scan output y (b, K*di, l) and gate with z."""
        b, _, l = y.shape
        y = y.view(b, self.directions, self.d_inner, l)
        y = (y[:, 0] + y[:, 1].flip(-1)).transpose(1, 2)                     # (b, l, di)
        return self.out_proj(self.norm(y) * F.silu(z))

    def forward(self, x: torch.Tensor, drive: torch.Tensor | None = None) -> torch.Tensor:
        s = self.scan_inputs(x, drive)
        y = selective_scan(s["u"], s["delta"], s["A"], s["B"], s["C"], s["D"],
                           chunk=0 if self.training else self.chunk)
        return self.scan_output(y, s["z"])


def parallel_ssm(calls: list) -> list:
    """Run several independent :class:`SSM` blocks of equal inner width with **one** scan.

    ``calls`` is a list of ``(ssm, x, drive)``; the scans are stacked along the channel axis
    (each channel has its own A, and each block's B, C are separate groups), which halves the
    number of sequential steps for the two self blocks and the two cross blocks of FusionMamba.
    Returns the blocks' outputs in order; equal to calling each block.
    """
    ins = [m.scan_inputs(x, d) for m, x, d in calls]
    cat = lambda k, dim: torch.cat([s[k] for s in ins], dim=dim)  # noqa: E731
    first = calls[0][0]
    y = selective_scan(cat("u", 1), cat("delta", 1), cat("A", 0), cat("B", 1), cat("C", 1),
                       cat("D", 0), chunk=0 if first.training else first.chunk)
    sizes = [s["u"].shape[1] for s in ins]
    return [m.scan_output(yi, s["z"]) for (m, _, _), yi, s in zip(calls, y.split(sizes, dim=1), ins)]


def _tokens(x: torch.Tensor) -> torch.Tensor:
    return x.flatten(2).transpose(1, 2)                                      # row-major (b, hw, c)


def _image(t: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    b, c, h, w = like.shape
    return t.transpose(1, 2).reshape(b, -1, h, w)


class SelfMamba(nn.Module):
    """One modality only: x + SSM(LN(x)) on the map's tokens (the single-branch variants)."""

    def __init__(self, dim: int, **ssm):
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.ssm = SSM(dim, **ssm)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        t = _tokens(x)
        return _image(t + self.ssm(self.norm(t)), x)


class FusionMamba(nn.Module):
    """FusionMamba layer (ULAD-Depth, Fig. 4): fuse two feature maps of the same size.

    Per modality a bidirectional self block; then cross block a<-b (x, z from a; delta, B, C from
    b) and b<-a, averaged, linear projection, added to the mean of the two streams. The second
    input is first projected to the first's width.

    ``forward(fa, fb)`` with fa (B, ca, H, W), fb (B, cb, H, W) returns (B, ca, H, W).
    """

    def __init__(self, dim: int, dim_b: int | None = None, **ssm):
        super().__init__()
        dim_b = dim if dim_b is None else dim_b
        self.proj_b = nn.Linear(dim_b, dim) if dim_b != dim else nn.Identity()
        self.norm_a, self.norm_b = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.self_a, self.self_b = SSM(dim, **ssm), SSM(dim, **ssm)
        self.norm_ca, self.norm_cb = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.cross_ab = SSM(dim, cross=True, **ssm)
        self.cross_ba = SSM(dim, cross=True, **ssm)
        self.out = nn.Linear(dim, dim)

    def forward(self, fa: torch.Tensor, fb: torch.Tensor) -> torch.Tensor:
        if fa.shape[0] != fb.shape[0] or fa.shape[-2:] != fb.shape[-2:]:
            raise ValueError(f"FusionMamba inputs differ in batch or size: {tuple(fa.shape)}, "
                             f"{tuple(fb.shape)}")
        a, b = _tokens(fa), self.proj_b(_tokens(fb))
        sa, sb = parallel_ssm([(self.self_a, self.norm_a(a), None), (self.self_b, self.norm_b(b), None)])
        a, b = a + sa, b + sb
        na, nb = self.norm_ca(a), self.norm_cb(b)
        cab, cba = parallel_ssm([(self.cross_ab, na, nb), (self.cross_ba, nb, na)])
        fused = 0.5 * (cab + cba)
        return _image(0.5 * (a + b) + self.out(fused), fa)
