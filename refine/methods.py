"""Hook for ``uwdepth evaluate``: the learned methods, next to the physics priors.

:func:`evaluation_methods` returns ``{name: fn}``; ``fn(rgb)`` takes float32 HxWx3 RGB in [0, 1]
and returns a :class:`uwprior.result.DepthResult` (float32 HxW depth, kind ``"relative"``: larger
= farther), the contract of :func:`uwprior.evaluation.evaluate`.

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


class NetworkMethod:
    """A shipped network as an evaluation method: ``fn(rgb) -> DepthResult`` (relative depth).

    Picklable (it holds only the name), so ``uwdepth evaluate --workers N`` can send it to worker
    processes; the checkpoint is loaded once per process, on the first call.
    """

    source = "network"

    def __init__(self, name: str):
        self.name = name

    def __call__(self, rgb):
        return _model(self.name).infer(rgb)


class FusionMethod:
    """CD-Depth-style ``kind`` ("hard" or "soft") fusion of a shipped network with
    :data:`FUSION_PRIOR` -> ``DepthResult`` (relative depth in the network's scale). Picklable."""

    source = "network"

    def __init__(self, kind: str, net_name: str):
        self.kind, self.net_name = kind, net_name

    def __call__(self, rgb):
        import uwprior
        from uwprior.result import DepthResult

        from .fusion import hard_fusion, soft_fusion

        net = _model(self.net_name).infer(rgb).depth
        res = uwprior.estimate(rgb, FUSION_PRIOR)
        f = hard_fusion if self.kind == "hard" else soft_fusion
        depth, _ = f(net, res.depth, transmission=res.transmission)
        return DepthResult(depth, "relative", {"network": self.net_name, "prior": FUSION_PRIOR,
                                               "fusion": self.kind})


@lru_cache(maxsize=None)
def _predictor(sparse_method: str):
    from .infer import Predictor

    return Predictor(sparse_method=sparse_method)


class SparseNetworkMethod:
    """Sparse-to-metric completion that uses a network (``local``/``affine`` with the shipped
    ``fused`` relative depth, ``learned`` = the shipped completion network) as an evaluation method:
    ``fn(rgb, sparse) -> DepthResult`` (metric). Picklable; ``variant`` as
    :class:`uwprior.evaluation.CompletionMethod`."""

    source = "completion"
    uses_sparse = True

    def __init__(self, method: str, *, subset: int | None = None, noise: float = 0.0, seed: int = 0):
        self.method, self.subset, self.noise, self.seed = method, subset, noise, seed

    variant = None  # set below: the same copy-with-changes as CompletionMethod

    def __call__(self, rgb, sparse):
        from uwprior.evaluation import perturb_points

        pts = perturb_points(sparse, subset=self.subset, noise=self.noise, seed=self.seed)
        return _predictor(self.method)(rgb, sparse=pts)


def _set_variant():
    from uwprior.evaluation import CompletionMethod

    SparseNetworkMethod.variant = CompletionMethod.variant


_set_variant()


def sparse_methods() -> dict:
    """``{"sparse-<m>": fn(rgb, sparse) -> DepthResult}`` (metric depth from the image's sparse
    ranges) for every completion method of :data:`uwdepth.refine.infer.SPARSE_METHODS`;
    ``sparse-learned`` only when its checkpoint is shipped."""
    from uwprior.evaluation import CompletionMethod

    from .completion import WEIGHTS
    from .infer import SPARSE_METHODS

    out = {}
    for m in SPARSE_METHODS:
        if m in ("interp", "spline"):
            out[f"sparse-{m}"] = CompletionMethod(m)
        elif m != "learned" or WEIGHTS.is_file():
            out[f"sparse-{m}"] = SparseNetworkMethod(m)
    return out


def evaluation_methods() -> dict:
    """``{name: callable(rgb) -> DepthResult}`` (relative depth) for every shipped method."""
    available = [n for n in SHIPPED if (WEIGHTS_DIR / f"{n}.pt").is_file()]
    methods = {n: NetworkMethod(n) for n in available}
    net = "rgb" if "rgb" in available else ("fused" if "fused" in available else None)
    if net is not None:
        methods["hard-fusion"] = FusionMethod("hard", net)
        methods["soft-fusion"] = FusionMethod("soft", net)
    return {**methods, **sparse_methods()}
