"""CD-Depth-style fusion of a network's depth with a physics-prior depth.

CD-Depth (CD-UDepth; cited by ULAD-Depth, Sec. III-A) combines the depth of an RGB network and a
physics-prior depth with a per-pixel 0/1 confidence map, keeping at each pixel the estimate with
the smaller expected error (only its test script is public). The rule implemented here, stated:

1. **Align.** The prior's relative depth is aligned to the network's by least squares (scale and
   shift over all pixels, or ``align="trimmed"``: refit on the better-fitting half, see
   :func:`align_to`). If the fitted scale is <= 0 the prior orders the scene against the network
   everywhere; it is then not used (confidence 0 everywhere).
2. **Expected error.** A *cue* (:data:`CUES`) turns what the project can measure into a score
   ``z(x)``: ``z > 0`` where the aligned prior is expected to be the better estimate.

   * ``"transmission"``: the prior is trusted where its transmission ``t < threshold`` (far
     pixels: the colour cue is strong only over a long water column, ULAD-Depth Sec. III-A,
     limitation 1). ``z = threshold - t``. This was the project's first rule (threshold 0.7).
   * ``"bins"``: the network's expected error is the spread (standard deviation) of its
     adaptive-bin distribution, ``s_net(x) = sqrt(sum_k p_k(x) (c_k - d(x))^2)`` (AdaBins,
     Sec. 3.2), in network depth units. The prior is taken where the network is unsure:
     ``z = log(s_net / median s_net) - log threshold``.
   * ``"agreement"``: the prior's expected error is the spread of the other priors around it,
     all aligned to the network: ``s_prior(x) = sqrt(mean_j (a_j(x) - a(x))^2)``. The prior is
     taken where the priors agree: ``z = log threshold - log(s_prior / median s_prior)``.
   * ``"ratio"``: both expected errors compared, the CD-Depth rule proper:
     ``z = log(s_net / s_prior) - log threshold``.

   The spreads are local means over a square window of :data:`WINDOW_FRACTION` of the shorter
   image side (a per-pixel difference is not an *expected* error).
3. **Hard**: c(x) = 1 (take the aligned prior) where z(x) > 0, else 0 (take the network).
4. **Soft**: w(x) = sigmoid(z(x) / tau), depth = w d_prior + (1 - w) d_net.

The defaults (:data:`DEFAULT_CUE`, :data:`THRESHOLDS`, :data:`DEFAULT_ALIGN`, and the prior
``uwdepth.refine.methods.FUSION_PRIOR``) were chosen on rendered validation scenes, never on real
data: ``python bench/fusion_select.py`` (commands and numbers in the README, "Hard fusion
(CD-Depth rule), measured"). Measured there: no cue separates the pixels where the prior is better
much above chance (ROC AUC 0.46-0.57), and no rule beats the network on held-out renders or on
FLSea. Both fusions return relative depth (larger = farther) in the network's scale.
"""

from __future__ import annotations

import numpy as np

from uwprior.metrics import lstsq_fit

#: Ways of estimating which estimate has the smaller expected error (module rule, step 2).
CUES = ("transmission", "bins", "agreement", "ratio")
#: The cue used when none is given: the best of :data:`CUES` on 48 rendered validation frames
#: (bench/fusion_select.py; README "Hard fusion").
DEFAULT_CUE = "bins"
#: Per-cue threshold (transmission units for "transmission", a ratio of spreads otherwise): the
#: best of each cue's grid in bench/fusion_select.py for the default prior (ULAP) on the same
#: rendered frames ("transmission": CD-Depth's 0.7, the project's first rule, kept for comparison).
THRESHOLDS = {"transmission": 0.7, "bins": 1.5, "agreement": 0.25, "ratio": 8.0}
#: Width of the soft transition in z units (transmission units, or natural-log units of a ratio).
TAUS = {"transmission": 0.05, "bins": 0.5, "agreement": 0.5, "ratio": 0.5}
#: Side of the window the spreads are averaged over, as a fraction of the shorter image side.
WINDOW_FRACTION = 1 / 24
#: How the prior is aligned to the network (rule step 1; :func:`align_to`).
ALIGNS = ("lstsq", "trimmed")
DEFAULT_ALIGN = "lstsq"
#: Most refits of the "trimmed" alignment (it stops earlier once the kept half settles).
TRIM_ITERATIONS = 10
#: compatibility names of the first rule (transmission cue)
DELTA = THRESHOLDS["transmission"]
TAU = TAUS["transmission"]


def prior_transmission(prior_depth: np.ndarray, transmission: np.ndarray | None = None) -> np.ndarray:
    """Transmission-like map t in [0, 1], high = near: the prior's own transmission (mean over
    channels for per-channel maps), or ``1 - stretch(prior depth)`` where it has none."""
    if transmission is not None:
        t = np.asarray(transmission, dtype=np.float32)
        if t.ndim == 3:
            t = t.mean(axis=2)
        return np.clip(t, 0.0, 1.0)
    d = np.asarray(prior_depth, dtype=np.float32)
    lo, hi = float(d.min()), float(d.max())
    return (1.0 - (d - lo) / (hi - lo)) if hi > lo else np.ones_like(d)


def align_to(net_depth: np.ndarray, depth: np.ndarray, *, align: str = "lstsq") -> tuple[np.ndarray, float]:
    """``depth`` aligned to ``net_depth`` by scale and shift (rule step 1).

    ``align``: ``"lstsq"``, least squares over all pixels, or ``"trimmed"``, least squares refit
    on the half of the pixels with the smallest residuals until that half settles (at most
    :data:`TRIM_ITERATIONS` refits; a prior that fails in part of the image then does not bend the
    fit where it is right). Returns
    ``(aligned float32 HxW, scale)``; a scale <= 0 means ``depth`` is ordered against the network.
    """
    if align not in ALIGNS:
        raise ValueError(f"align must be one of {ALIGNS}, got {align!r}")
    x = np.asarray(depth, np.float64).ravel()
    y = np.asarray(net_depth, np.float64).ravel()
    s, t0 = lstsq_fit(x, y)
    if align == "trimmed":
        kept = None
        for _ in range(TRIM_ITERATIONS):
            r = np.abs(y - (s * x + t0))
            keep = r <= np.median(r)
            if keep.sum() < 2 or (kept is not None and np.array_equal(keep, kept)):
                break
            s, t0 = lstsq_fit(x[keep], y[keep])
            kept = keep
    return (s * np.asarray(depth, np.float32) + t0).astype(np.float32), float(s)


def _local_rms(sq: np.ndarray) -> np.ndarray:
    """sqrt of the local mean of a squared-error map (window: :data:`WINDOW_FRACTION`)."""
    from scipy.ndimage import uniform_filter

    k = max(3, int(round(min(sq.shape) * WINDOW_FRACTION)) | 1)
    return np.sqrt(np.maximum(uniform_filter(sq.astype(np.float64), size=k, mode="nearest"), 0.0))


def prior_spread(net_depth: np.ndarray, aligned_prior: np.ndarray, others, *,
                 align: str = DEFAULT_ALIGN) -> np.ndarray:
    """Expected error of the aligned prior from the priors' agreement (cue ``"agreement"``).

    ``others``: relative depths (larger = farther) of other priors, each aligned to the network
    here (``align``, :func:`align_to`); those ordered against the network (scale <= 0) are left out. Returns float32 HxW in
    network depth units (local rms of ``a_j - a`` over the others); inf everywhere when no other
    prior is ordered like the network (the cues then never take the prior).
    """
    diffs = []
    for o in others:
        a, s = align_to(net_depth, o, align=align)
        if s > 0:
            diffs.append((a.astype(np.float64) - aligned_prior) ** 2)
    if not diffs:  # nothing to agree with: the prior's expected error is unknown, never trust it
        return np.full(np.shape(aligned_prior), np.inf, np.float32)
    return _local_rms(np.mean(diffs, axis=0)).astype(np.float32)


def _positive(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, np.float64)
    floor = max(float(np.median(x)) * 1e-3, 1e-12)
    return np.maximum(x, floor)


def cue_score(cue: str, *, threshold: float | None = None, transmission: np.ndarray | None = None,
              net_spread: np.ndarray | None = None, prior_spread: np.ndarray | None = None) -> np.ndarray:
    """Score z (float32 HxW, module rule step 2): z > 0 where the prior is expected to be better.

    Parameters
    ----------
    cue : str
        One of :data:`CUES`.
    threshold : float, optional
        Default :data:`THRESHOLDS` ``[cue]``.
    transmission : ndarray
        For ``"transmission"``: t in [0, 1], high = near (:func:`prior_transmission`).
    net_spread : ndarray
        For ``"bins"`` / ``"ratio"``: the network's bin spread (:func:`infer_with_spread`).
    prior_spread : ndarray
        For ``"agreement"`` / ``"ratio"``: :func:`prior_spread`.
    """
    if cue not in CUES:
        raise ValueError(f"unknown fusion cue {cue!r}; known: {', '.join(CUES)}")
    thr = THRESHOLDS[cue] if threshold is None else float(threshold)
    need = {"transmission": ("transmission",), "bins": ("net_spread",), "agreement": ("prior_spread",),
            "ratio": ("net_spread", "prior_spread")}[cue]
    given = {"transmission": transmission, "net_spread": net_spread, "prior_spread": prior_spread}
    missing = [n for n in need if given[n] is None]
    if missing:
        raise ValueError(f"fusion cue {cue!r} needs {', '.join(missing)}")
    if cue == "transmission":
        return (thr - np.asarray(transmission, np.float32)).astype(np.float32)
    if not thr > 0:
        raise ValueError(f"the {cue!r} threshold is a ratio and must be > 0, got {thr}")
    if cue == "bins":
        s = _positive(net_spread)
        return (np.log(s / np.median(s)) - np.log(thr)).astype(np.float32)
    known = np.isfinite(prior_spread)
    if not known.any():
        return np.full(np.shape(prior_spread), -np.inf, np.float32)
    ps = _positive(np.where(known, prior_spread, np.median(np.asarray(prior_spread)[known])))
    if cue == "agreement":
        z = np.log(thr) - np.log(ps / np.median(ps))
    else:
        z = np.log(_positive(net_spread) / ps) - np.log(thr)
    return np.where(known, z, -np.inf).astype(np.float32)


def _prepare(net_depth, prior_depth, maps: dict, align: str):
    net = np.asarray(net_depth, dtype=np.float32)
    prior = np.asarray(prior_depth, dtype=np.float32)
    if net.ndim != 2 or prior.shape != net.shape:
        raise ValueError(f"network depth {net.shape} and prior depth {prior.shape} must be equal HxW")
    for name, m in maps.items():
        if m is not None and np.asarray(m).shape[:2] != net.shape:
            raise ValueError(f"{name} shape {np.asarray(m).shape} != depth shape {net.shape}")
    aligned, s = align_to(net, prior, align=align)
    return net, aligned, s


def _score(net, prior, aligned, cue, threshold, transmission, net_spread, others, align):
    t = prior_transmission(prior, transmission) if cue == "transmission" else None
    ps = (prior_spread(net, aligned, others, align=align)
          if cue in ("agreement", "ratio") and others is not None else None)
    return cue_score(cue, threshold=threshold, transmission=t, net_spread=net_spread, prior_spread=ps)


def hard_fusion(net_depth: np.ndarray, prior_depth: np.ndarray, *, cue: str = DEFAULT_CUE,
                threshold: float | None = None, transmission: np.ndarray | None = None,
                net_spread: np.ndarray | None = None, others=None,
                align: str = DEFAULT_ALIGN) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel 0/1 choice between network and aligned prior depth (module rule, steps 1-3).

    Parameters
    ----------
    net_depth, prior_depth : ndarray
        float32 HxW relative depth (larger = farther) of the network and of the prior.
    cue, threshold : optional
        The expected-error cue (:data:`CUES`) and its threshold (default :data:`THRESHOLDS`).
    transmission : ndarray, optional
        The prior's transmission (HxW or HxWx3, high = near) for ``cue="transmission"``; without
        it ``1 - stretch(prior depth)``.
    net_spread : ndarray, optional
        The network's bin spread, HxW (``"bins"``, ``"ratio"``).
    others : sequence of ndarray, optional
        Other priors' relative depths (``"agreement"``, ``"ratio"``).
    align : str
        How the prior (and the others) are aligned to the network (:func:`align_to`).

    Returns
    -------
    (depth, confidence)
        float32 HxW relative depth in the network's scale, and the uint8 HxW map (1 = prior
        chosen, 0 = network).
    """
    net, aligned, s = _prepare(net_depth, prior_depth, {"transmission": transmission, "net_spread": net_spread},
                                 align)
    if not s > 0:
        return net.copy(), np.zeros(net.shape, np.uint8)
    z = _score(net, prior_depth, aligned, cue, threshold, transmission, net_spread, others, align)
    c = (z > 0).astype(np.uint8)
    return np.where(c == 1, aligned, net).astype(np.float32), c


def soft_fusion(net_depth: np.ndarray, prior_depth: np.ndarray, *, cue: str = DEFAULT_CUE,
                threshold: float | None = None, tau: float | None = None,
                transmission: np.ndarray | None = None, net_spread: np.ndarray | None = None,
                others=None, align: str = DEFAULT_ALIGN) -> tuple[np.ndarray, np.ndarray]:
    """Soft variant (step 4): weight w = sigmoid(z / tau) on the aligned prior; options as
    :func:`hard_fusion`, ``tau`` default :data:`TAUS` ``[cue]``.

    Returns ``(depth, weight)``, both float32 HxW.
    """
    net, aligned, s = _prepare(net_depth, prior_depth, {"transmission": transmission, "net_spread": net_spread},
                                 align)
    if not s > 0:
        return net.copy(), np.zeros(net.shape, np.float32)
    z = _score(net, prior_depth, aligned, cue, threshold, transmission, net_spread, others, align)
    tau = TAUS[cue] if tau is None else float(tau)
    if not tau > 0:
        raise ValueError(f"tau must be > 0, got {tau}")
    w = (0.5 * (1.0 + np.tanh(0.5 * z.astype(np.float64) / tau))).astype(np.float32)  # = sigmoid(z / tau)
    return (w * aligned + (1.0 - w) * net).astype(np.float32), w


def infer_with_spread(model, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The network's depth and the spread of its adaptive-bin distribution (cue ``"bins"``).

    ``model``: a :class:`uwdepth.refine.model.DepthNet`; ``rgb``: HxWx3 RGB in [0, 1]. Returns
    ``(depth, spread)``, float32 HxW each, in the network's relative depth units (larger =
    farther); ``depth`` equals ``model.infer(rgb).depth``; ``spread`` is
    ``sqrt(sum_k p_k (c_k - depth_low)^2)`` at the head's resolution, resized like the depth.
    """
    import torch
    import torch.nn.functional as F

    seen: dict = {}
    # infer() runs the model's inference copy (BatchNorm folded): the hooks go on that copy's head
    net = model.inference_net() if hasattr(model, "inference_net") else model
    hooks = [net.head.logits.register_forward_hook(lambda mod, inp, out: seen.__setitem__("logits", out)),
             net.head.register_forward_hook(lambda mod, inp, out: seen.__setitem__("centers", out[1]))]
    try:
        depth = model.infer(rgb).depth
    finally:
        for h in hooks:
            h.remove()
    with torch.inference_mode():
        prob = torch.softmax(seen["logits"].float(), dim=1)                  # (1, N, h, w)
        centers = seen["centers"].float()                                    # (1, N)
        mean = torch.einsum("bnhw,bn->bhw", prob, centers)
        var = torch.einsum("bnhw,bn->bhw", prob, centers ** 2) - mean ** 2
        spread = F.interpolate(var.clamp_min(0).sqrt()[:, None], size=depth.shape, mode="bilinear",
                               align_corners=False)
    return depth, spread[0, 0].cpu().numpy().astype(np.float32)


__all__ = ["hard_fusion", "soft_fusion", "cue_score", "prior_spread", "prior_transmission", "align_to",
           "infer_with_spread", "CUES", "DEFAULT_CUE", "THRESHOLDS", "TAUS"]
