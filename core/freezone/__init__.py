"""FZNet, the learned free zone (docs/method.md, section A).

* ``network``   -- ``FZNet`` (two ResNet-PointNet encoders + a DeepSDF-style decoder), ``FZNetConfig``,
  ``fz_loss``;
* ``dataset``   -- training samples from PROX-layout sets with ground truth (``build_cache``,
  ``FZNetData``, ``DataConfig``);
* ``train``     -- ``fz train`` (``train_fznet``, ``TrainOptions``);
* ``inference`` -- ``load_fznet`` / ``save_fznet``, ``FZNetPredictor`` (grid prediction), ``zone_field``;
* ``provider``  -- ``FZNetFreeZone``: the free-zone provider for ``core.fit`` (``compute(centre_world,
  frame, prep, current_vertices) -> FreeZone``), ``make_fznet_provider``;
* ``card``      -- held-out free-zone accuracy and ``MODEL_CARD.md``.

Shipped weights: ``assets/fznet/fznet.pt`` (+ ``fznet.json``, ``MODEL_CARD.md``). Importing this
package is cheap (torch is imported by the submodules).
"""
from __future__ import annotations

_EXPORTS = {
    "FZNet": "network", "FZNetConfig": "network", "fz_loss": "network",
    "DataConfig": "dataset", "FZNetData": "dataset", "build_cache": "dataset",
    "TrainOptions": "train", "train_fznet": "train",
    "load_fznet": "inference", "save_fznet": "inference", "FZNetPredictor": "inference", "zone_field": "inference",
    "FZNetFreeZone": "provider", "make_fznet_provider": "provider",
    "evaluate_free_zone": "card", "write_model_card": "card",
}


def __getattr__(name):
    if name in _EXPORTS:
        import importlib

        return getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = sorted(_EXPORTS)
