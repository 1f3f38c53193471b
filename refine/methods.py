"""Hook for ``uwdepth evaluate``: the learned methods, next to the physics priors.

:func:`evaluation_methods` returns ``{name: fn}``; ``fn(rgb)`` takes float32 HxWx3 RGB in [0, 1]
and returns ``(depth, kind)`` with depth float32 HxW and kind ``"relative"`` (larger = farther).

* ``fused``, ``rgb``, ``prior``: the shipped networks (``weights/<name>.pt``; a variant whose
  checkpoint is not shipped is left out).
* ``hard-fusion``, ``soft-fusion``: CD-Depth-style fusion (:mod:`uwdepth.refine.fusion`) of the
  shipped ``rgb`` network (the ``fused`` one if ``rgb`` is not shipped) with the UDCP transmission
  depth of :mod:`uwprior`.

Checkpoints are found relative to this package, never the working directory; each is loaded once,
on first use.
"""

from __future__ import annotations

from functools import lru_cache

from .model import WEIGHTS_DIR

#: the physics prior the fusion methods combine with the network (CD-Depth: UDCP transmission)
FUSION_PRIOR = "udcp"
SHIPPED = ("fused", "rgb", "prior")


@lru_cache(maxsize=None)
def _model(name: str):
    from .model import load_model

    return load_model(WEIGHTS_DIR / f"{name}.pt")[0]


def _network(name: str):
    def fn(rgb):
        return _model(name).infer(rgb)["depth"], "relative"
    fn.__doc__ = f"shipped {name!r} network, relative depth"
    return fn


def _fusion(kind: str, net_name: str):
    def fn(rgb):
        import uwprior

        from .fusion import hard_fusion, soft_fusion

        net = _model(net_name).infer(rgb)["depth"]
        res = uwprior.estimate(rgb, FUSION_PRIOR)
        f = hard_fusion if kind == "hard" else soft_fusion
        depth, _ = f(net, res.depth, transmission=res.transmission)
        return depth, "relative"
    fn.__doc__ = f"CD-Depth-style {kind} fusion of the {net_name!r} network with {FUSION_PRIOR}"
    return fn


def evaluation_methods() -> dict:
    """``{name: callable(rgb) -> (depth float32 HxW, "relative")}`` for every shipped method."""
    available = [n for n in SHIPPED if (WEIGHTS_DIR / f"{n}.pt").is_file()]
    methods = {n: _network(n) for n in available}
    net = "rgb" if "rgb" in available else ("fused" if "fused" in available else None)
    if net is not None:
        methods["hard-fusion"] = _fusion("hard", net)
        methods["soft-fusion"] = _fusion("soft", net)
    return methods
