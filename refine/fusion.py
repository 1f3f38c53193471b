"""CD-Depth-style fusion of a network's depth with a physics-prior depth.

CD-Depth (CD-UDepth; cited by ULAD-Depth, Sec. III-A) combines the depth of an RGB
network and a depth from the UDCP transmission with a per-pixel 0/1 confidence map, keeping at
each pixel the estimate with the smaller expected error (delta = 0.7, PEERS.md; only its test
script is public). The rule implemented here, stated:

1. The prior's relative depth is aligned to the network's by least squares (scale and shift over
   all pixels). If the fitted scale is <= 0 the prior orders the scene against the network
   everywhere; it is then not used (confidence 0 everywhere).
2. Prior transmission ``t`` in [0, 1] (high = near): the method's own transmission map (mean over
   channels for per-channel maps), or ``1 - stretch(prior depth)`` where it has none.
3. **Hard**: c(x) = 1 (take the prior) where t(x) < delta, else 0 (take the network). The colour
   cue of the prior is strong only where the water column is long; at near range the colour shift
   is negligible and the prior fails (ULAD-Depth, Sec. III-A, limitation 1), so near pixels keep the
   network's estimate.
4. **Soft**: w(x) = sigmoid((delta - t(x)) / tau), depth = w d_prior + (1 - w) d_net.

Both return relative depth (larger = farther) in the network's scale.
"""

from __future__ import annotations

import numpy as np

from uwprior.metrics import lstsq_fit

#: CD-Depth's confidence threshold on the prior transmission (PEERS.md)
DELTA = 0.7
#: width of the soft transition, in transmission units
TAU = 0.05


def prior_transmission(prior_depth: np.ndarray, transmission: np.ndarray | None = None) -> np.ndarray:
    """Transmission-like confidence source t in [0, 1], high = near (rule step 2)."""
    if transmission is not None:
        t = np.asarray(transmission, dtype=np.float32)
        if t.ndim == 3:
            t = t.mean(axis=2)
        return np.clip(t, 0.0, 1.0)
    d = np.asarray(prior_depth, dtype=np.float32)
    lo, hi = float(d.min()), float(d.max())
    return (1.0 - (d - lo) / (hi - lo)) if hi > lo else np.ones_like(d)


def _prepare(net_depth, prior_depth, transmission):
    net = np.asarray(net_depth, dtype=np.float32)
    prior = np.asarray(prior_depth, dtype=np.float32)
    if net.ndim != 2 or prior.shape != net.shape:
        raise ValueError(f"network depth {net.shape} and prior depth {prior.shape} must be equal HxW")
    if transmission is not None and np.asarray(transmission).shape[:2] != net.shape:
        raise ValueError(f"transmission shape {np.asarray(transmission).shape} != depth shape {net.shape}")
    s, t0 = lstsq_fit(prior.astype(np.float64).ravel(), net.astype(np.float64).ravel())
    aligned = (s * prior + t0).astype(np.float32)
    return net, aligned, s, prior_transmission(prior, transmission)


def hard_fusion(net_depth: np.ndarray, prior_depth: np.ndarray, *,
                transmission: np.ndarray | None = None, delta: float = DELTA) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel 0/1 choice between network and aligned prior depth (module rule, steps 1-3).

    Returns ``(depth, confidence)``: float32 HxW relative depth in the network's scale, and the
    uint8 HxW map (1 = prior chosen, 0 = network).
    """
    net, aligned, s, t = _prepare(net_depth, prior_depth, transmission)
    if not s > 0:
        return net.copy(), np.zeros(net.shape, np.uint8)
    c = (t < delta).astype(np.uint8)
    return np.where(c == 1, aligned, net).astype(np.float32), c


def soft_fusion(net_depth: np.ndarray, prior_depth: np.ndarray, *,
                transmission: np.ndarray | None = None, delta: float = DELTA,
                tau: float = TAU) -> tuple[np.ndarray, np.ndarray]:
    """Soft variant: weight w = sigmoid((delta - t) / tau) on the aligned prior (step 4).

    Returns ``(depth, weight)``, both float32 HxW.
    """
    net, aligned, s, t = _prepare(net_depth, prior_depth, transmission)
    if not s > 0:
        return net.copy(), np.zeros(net.shape, np.float32)
    w = (1.0 / (1.0 + np.exp(-(delta - t) / tau))).astype(np.float32)
    return (w * aligned + (1.0 - w) * net).astype(np.float32), w
