"""The free-zone provider a method config names: geometric (``geometric.py``) or FZNet
(``provider.py``). Apart from both so that neither imports the other."""
from __future__ import annotations

from ..errors import ParameterError
from .geometric import FreeZoneProvider, GeometricFreeZone


def make_provider(cfg) -> FreeZoneProvider:
    """A provider from a ``FreeZoneConfig`` (the ``[freezone]`` table).

    ``provider = "geometric"``: ``GeometricFreeZone``. ``provider = "fznet"``: the trained
    network (``core.freezone.provider.FZNetFreeZone``) with the table's grid keys and its own.
    ``reuse_within`` and ``prefetch`` are the fitter's (``core/fit/zone_schedule.py``: when a
    zone is computed), not the provider's. ``cfg`` is a ``core.fit.config_schema.FreeZoneConfig``.
    """
    args = cfg.provider_args()
    if cfg.provider == "geometric":
        return GeometricFreeZone(**args)
    if cfg.provider == "fznet":
        from .provider import make_fznet_provider

        return make_fznet_provider(args)
    raise ParameterError(f"free-zone provider '{cfg.provider}' is not available (known: geometric, fznet)")
