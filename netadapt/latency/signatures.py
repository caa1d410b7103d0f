"""Layer signatures: the unit a latency table times, and a model's list of them.

A signature is what ONNX Runtime executes as one kernel in the exported model:

- `conv` / `deconv`: a conv or transposed conv with its BatchNorm folded in (which leaves a bias, `fused="bias"`;
  tables written by earlier versions say `"bn"`, the same kernel) and a following ReLU/ReLU6 fused
  (`"bias+relu6"`); a transposed conv's output is `stride` times its input;
- `resize`: nearest x2 upsampling; `add`: an element-wise add of two tensors; `mul`: an element-wise product
  (`fused="bcast"` when the other factor has one channel, a mask or an attention map);
- `concat`: a channel concatenation of two tensors (`in_channels` and `out_channels` are the channels of the
  first and the second input, the output has their sum);
- `act`: a ReLU (`fused="relu"`) or ReLU6 (`"relu6"`) not fused into a conv; `maxpool`: max pooling.

Channels, kernel, stride, groups, input H x W and batch identify it. Any other op in a model is an error: a table
that silently skipped it would count it as 0 ms. A model's signatures are read from its exported graph
(netadapt.latency.onnx_graph.trace_signatures).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

__all__ = ["LayerSignature", "OPS", "LINE_OPS", "SIGNATURE_FIELDS"]

OPS = ("conv", "deconv", "resize", "add", "mul", "concat", "act", "maxpool")
LINE_OPS = ("resize", "add", "mul", "act", "maxpool")
SIGNATURE_FIELDS = ("op", "in_channels", "out_channels", "kernel", "stride", "groups", "height", "width", "batch",
                    "fused")


@dataclass(frozen=True)
class LayerSignature:
    """One runtime kernel: `op` is one of OPS; height/width are the input's spatial size."""

    op: str
    in_channels: int
    out_channels: int
    kernel: int = 1
    stride: int = 1
    groups: int = 1
    height: int = 1
    width: int = 1
    batch: int = 1
    fused: str = ""

    @property
    def depthwise(self) -> bool:
        return self.op == "conv" and self.groups > 1 and self.groups == self.in_channels == self.out_channels

    @property
    def is_line(self) -> bool:
        """A kernel whose input and output channels are one count (resize, add, mul, act, maxpool, depthwise)."""
        return self.op in LINE_OPS or self.depthwise

    def canonical(self) -> "LayerSignature":
        """The same kernel in today's spelling: a folded BatchNorm and a bias are one runtime kernel."""
        if "bn" not in self.fused.split("+"):
            return self
        parts = ["bias" if f == "bn" else f for f in self.fused.split("+")]
        return dataclasses.replace(self, fused="+".join(dict.fromkeys(parts)))

    def family(self) -> tuple:
        """What must match exactly for two signatures to share an interpolation grid (all but the channels)."""
        groups = "dw" if self.depthwise else self.groups
        return (self.op, self.kernel, self.stride, groups, self.height, self.width, self.batch,
                self.canonical().fused)

    def label(self) -> str:
        g = "dw" if self.depthwise else f"g{self.groups}"
        fused = f"+{self.fused}" if self.fused else ""
        if self.op == "concat":
            return f"concat {self.in_channels}+{self.out_channels} @{self.height}x{self.width} b{self.batch}"
        return (f"{self.op}{fused} {self.in_channels}->{self.out_channels} k{self.kernel} s{self.stride} {g} "
                f"@{self.height}x{self.width} b{self.batch}")

    def to_row(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_row(cls, row: dict[str, Any]) -> "LayerSignature":
        ints = {f: int(row[f]) for f in SIGNATURE_FIELDS if f not in ("op", "fused")}
        return cls(op=str(row["op"]), fused=str(row.get("fused") or ""), **ints)
