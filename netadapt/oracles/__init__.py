"""Resource oracles: what a network costs (MACs, weights, latency), behind one interface."""

from netadapt.oracles import macs  # noqa: F401  (registers "macs" and "params")
from netadapt.oracles.registry import Oracle, create_oracle, list_oracles, register_oracle

__all__ = ["Oracle", "create_oracle", "list_oracles", "register_oracle"]
