"""Resource oracles: what a network costs (MACs, weights, latency), behind one interface."""

from netadapt.oracles import latency, lut, macs  # noqa: F401  (registers latency, lut, macs, params)
from netadapt.oracles.registry import Oracle, create_oracle, list_oracles, register_oracle

__all__ = ["Oracle", "create_oracle", "list_oracles", "register_oracle"]
