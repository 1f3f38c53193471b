"""Hook for ``uwdepth evaluate``: the learned methods, next to the physics priors.

:func:`evaluation_methods` returns ``{name: fn}``; ``fn(rgb)`` takes float32 HxWx3 RGB in [0, 1]
and returns a :class:`uwprior.result.DepthResult` (float32 HxW depth, kind ``"relative"``: larger
= farther), the contract of :func:`uwprior.evaluation.evaluate`.

* ``fused``, ``rgb``, ``prior``: the shipped networks (``weights/<name>.pt``; a variant whose
  checkpoint is not shipped is left out).
* ``hard-fusion``, ``soft-fusion``: CD-Depth-style fusion (:mod:`uwdepth.refine.fusion`) of the
  shipped ``rgb`` network (the ``fused`` one if ``rgb`` is not shipped) with one prior of
  :mod:`uwprior` (``fuse_prior``; default :data:`FUSION_PRIOR`), with the rule and threshold of
  :mod:`uwdepth.refine.fusion` (the network's bin spread and the other priors are computed here).

Checkpoints are found relative to this package, never the working directory; each is loaded once,
on first use.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from uwprior.evaluation import CompletionMethod

from .model import WEIGHTS_DIR

#: the physics prior the fusion methods combine with the network by default: the best one measured
#: in fusion on rendered validation scenes (``bench/fusion_select.py``; README "Hard fusion")
FUSION_PRIOR = "ulap"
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
    """CD-Depth-style ``kind`` ("hard" or "soft") fusion of a shipped network with the prior
    ``prior`` -> ``DepthResult`` (relative depth in the network's scale). Picklable.

    ``cue``/``threshold``/``align``: the rule of :func:`uwdepth.refine.fusion.hard_fusion`
    (default the module's chosen one). The other priors (for the agreement cue) are every prior of
    :data:`uwprior.METHODS` but ``ais`` and ``prior``, at their defaults.
    """

    source = "fusion"

    def __init__(self, kind: str, net_name: str, prior: str = FUSION_PRIOR, *, cue: str | None = None,
                 threshold: float | None = None, align: str | None = None):
        self.kind, self.net_name, self.prior = kind, net_name, prior
        self.cue, self.threshold, self.align = cue, threshold, align

    def __call__(self, rgb):
        import uwprior
        from uwprior.result import DepthResult

        from .fusion import DEFAULT_ALIGN, DEFAULT_CUE, hard_fusion, infer_with_spread, soft_fusion

        cue = self.cue or DEFAULT_CUE
        net, spread = infer_with_spread(_model(self.net_name), rgb)
        res = uwprior.estimate(rgb, self.prior)
        others = None
        if cue in ("agreement", "ratio"):
            others = [uwprior.estimate(rgb, m).depth for m in uwprior.METHODS if m not in ("ais", self.prior)]
        f = hard_fusion if self.kind == "hard" else soft_fusion
        depth, conf = f(net, res.depth, cue=cue, threshold=self.threshold, transmission=res.transmission,
                        net_spread=spread, others=others, align=self.align or DEFAULT_ALIGN)
        return DepthResult(depth, "relative", {"network": self.net_name, "prior": self.prior,
                                               "fusion": self.kind, "cue": cue,
                                               "prior_fraction": float(np.mean(conf))})


@lru_cache(maxsize=None)
def _predictor(sparse_method: str):
    from .infer import Predictor

    return Predictor(sparse_method=sparse_method)


class SparseNetworkMethod(CompletionMethod):
    """Sparse-to-metric completion that uses a network (``local``/``affine`` with the shipped
    ``fused`` relative depth, ``learned`` = the shipped completion network) as an evaluation method:
    ``fn(rgb, sparse) -> DepthResult`` (metric). Picklable; subsets, noise and ``variant`` as
    :class:`uwprior.evaluation.CompletionMethod`."""

    def __call__(self, rgb, sparse):
        return _predictor(self.method)(rgb, sparse=self.points(sparse))


def sparse_methods() -> dict:
    """``{"sparse-<m>": fn(rgb, sparse) -> DepthResult}`` (metric depth from the image's sparse
    ranges) for every completion method of :data:`uwdepth.refine.infer.SPARSE_METHODS`;
    ``sparse-learned`` only when its checkpoint is shipped."""
    from .completion import WEIGHTS
    from .infer import SPARSE_METHODS

    out = {}
    for m in SPARSE_METHODS:
        if m in ("interp", "spline"):
            out[f"sparse-{m}"] = CompletionMethod(m)
        elif m != "learned" or WEIGHTS.is_file():
            out[f"sparse-{m}"] = SparseNetworkMethod(m)
    return out


def evaluation_methods(*, fuse_prior: str | None = None, fuse_cue: str | None = None) -> dict:
    """``{name: callable(rgb) -> DepthResult}`` (relative depth) for every shipped method.

    ``fuse_prior``: the prior of :data:`uwprior.METHODS` the fusion methods use (default
    :data:`FUSION_PRIOR`) and ``fuse_cue`` their expected-error cue
    (:data:`uwdepth.refine.fusion.CUES`, default its ``DEFAULT_CUE``, at that cue's default
    threshold); an unknown name raises :class:`uwprior.errors.InputError`.
    """
    import uwprior
    from uwprior.errors import InputError

    fuse_prior = fuse_prior or FUSION_PRIOR
    if fuse_prior not in uwprior.METHODS or fuse_prior == "ais":
        raise InputError(f"unknown prior to fuse {fuse_prior!r}; known: "
                         f"{', '.join(m for m in uwprior.METHODS if m != 'ais')}")
    from .fusion import CUES

    if fuse_cue is not None and fuse_cue not in CUES:
        raise InputError(f"unknown fusion cue {fuse_cue!r}; known: {', '.join(CUES)}")
    available = [n for n in SHIPPED if (WEIGHTS_DIR / f"{n}.pt").is_file()]
    methods = {n: NetworkMethod(n) for n in available}
    net = "rgb" if "rgb" in available else ("fused" if "fused" in available else None)
    if net is not None:
        methods["hard-fusion"] = FusionMethod("hard", net, fuse_prior, cue=fuse_cue)
        methods["soft-fusion"] = FusionMethod("soft", net, fuse_prior, cue=fuse_cue)
    return {**methods, **sparse_methods()}
