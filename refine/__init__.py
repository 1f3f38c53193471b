"""uwdepth.refine: the learned part of uwdepth (PyTorch).

A small two-encoder network in the spirit of ULAD-Depth (Sec. III-B) that fuses RGB with
physics prior maps from :mod:`uwprior` (the AIS map by default), its losses (Sec. III-C), a
training loop, inference, and CD-Depth-style hard/soft fusion of network and prior depth.

Heavy modules are imported lazily; ``import uwdepth.refine`` itself only needs torch.

>>> from uwdepth.refine import create_model, ModelConfig        # doctest: +SKIP
>>> model, preprocess = create_model(ModelConfig())             # doctest: +SKIP
>>> out = model.infer(rgb)        # DepthResult; out.depth: float32 HxW relative depth, larger = farther
"""

from __future__ import annotations

import importlib

# public name -> submodule; imported on first use so that ``uwdepth.refine.blocks`` can be used alone
_LAZY = {
    "ModelConfig": "config", "config_for": "config", "VARIANTS": "config",
    "DepthNet": "model", "Preprocess": "model", "create_model": "model", "load_model": "model",
    "save_checkpoint": "model",
}


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["ModelConfig", "config_for", "VARIANTS", "DepthNet", "Preprocess", "create_model",
           "load_model", "save_checkpoint"]
