"""Resource oracles: what a network costs (MACs, weights, measured or table-predicted latency), as thin
adapters over netadapt.complexity and netadapt.latency behind one interface (netadapt.plugins.oracles)."""

from netadapt.oracles import latency, lut, macs  # noqa: F401  (registers latency, lut, macs, params)
from netadapt.plugins.oracles import Oracle, create_oracle, list_oracles, oracle_target, register_oracle

__all__ = ["Oracle", "create_oracle", "list_oracles", "oracle_target", "register_oracle"]
