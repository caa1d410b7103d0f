"""The device fingerprint: which machine, processor features, runtime and threads a latency was measured on.

Every stored latency (a table's JSON, a run's env.json and summary.json, a fidelity report) carries one, because
a latency describes one device only. `platform.processor()` says `x86_64` on Linux, which tells nothing: ONNX
Runtime's blocked layout uses 16-channel blocks on CPUs with AVX-512 and 8 on AVX2-only ones, so which widths
are cheap changes with the processor, and so does every per-layer time.

`device_fingerprint(backend, device, threads)` reads the processor once per process (`/proc/cpuinfo` on Linux,
`sysctl` on macOS, `platform` elsewhere) and adds the runtime's name and version, the thread count and the
execution provider. Two fingerprints describe the same device when their `key` is equal; `differences` names
what differs, in words, for the one line a run prints when a table comes from another device.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import os
import platform
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from netadapt.latency.settings import DEFAULT_MEASUREMENT
from netadapt.plugins.runtimes import get_runtime

__all__ = ["DeviceFingerprint", "CpuInfo", "device_fingerprint", "cpu_info", "KERNEL_FEATURES", "channel_block",
           "fingerprint_from_json"]

# The instruction-set features whose presence changes which kernels a runtime picks (x86 and ARM names as the
# kernel's cpuinfo spells them; macOS's sysctl names are mapped onto them).
KERNEL_FEATURES = ("avx", "avx2", "fma", "f16c", "avx512f", "avx512bw", "avx512vl", "avx512_vnni", "avx_vnni",
                   "avx512_bf16", "amx_tile", "amx_bf16", "amx_int8", "asimd", "asimddp", "sve", "sve2", "bf16",
                   "i8mm")
# The fields that identify a device: equal on all of them means a table measured there describes this machine.
IDENTITY_FIELDS = ("cpu_vendor", "cpu_model", "cpu_id", "isa", "logical_cores", "runtime", "runtime_version",
                   "device", "threads", "provider", "gpu")


@dataclass(frozen=True)
class CpuInfo:
    """What the processor is: vendor, model name, family/model/stepping, kernel features, cores, last-level cache."""

    vendor: str
    model: str
    cpu_id: str  # "family/model/stepping" on x86, implementer/part on ARM, "" where unknown
    isa: tuple[str, ...]
    physical_cores: int
    logical_cores: int
    cache_kib: int  # last-level cache per socket, 0 where unknown


@dataclass(frozen=True)
class DeviceFingerprint:
    """The device one latency was measured on. `key` is equal for equal devices; `describe()` is one line."""

    cpu_vendor: str
    cpu_model: str
    cpu_id: str
    isa: tuple[str, ...]
    physical_cores: int
    logical_cores: int
    cache_kib: int
    runtime: str
    runtime_version: str
    device: str
    threads: int
    provider: str
    gpu: str = ""  # a GPU's name and driver, where the device is one
    schema_version: int = 1

    @property
    def key(self) -> str:
        """A short hash of the identity fields: a cache directory name, equal for equal devices."""
        identity = {f: _plain(getattr(self, f)) for f in IDENTITY_FIELDS}
        return hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:12]

    @property
    def channel_block(self) -> int:
        """The channel block of ONNX Runtime's CPU blocked layout on this processor (16 with AVX-512, else 8)."""
        return channel_block(self.isa)

    def describe(self) -> str:
        """One line: `AMD EPYC (23/1/2; avx2 fma), 2 cores, onnxruntime 1.32.0 on cpu, 2 threads`."""
        features = " ".join(f for f in self.isa if f in _SHOWN) or "no AVX"
        cores = f"{self.logical_cores} core{'s' if self.logical_cores != 1 else ''}"
        cpu = f"{self.cpu_model or self.cpu_vendor or 'unknown CPU'} ({self.cpu_id + '; ' if self.cpu_id else ''}" \
              f"{features}), {cores}"
        threads = f", {self.threads} thread{'s' if self.threads != 1 else ''}" if self.threads else ""
        gpu = f", {self.gpu}" if self.gpu else ""
        return f"{cpu}, {self.runtime} {self.runtime_version} on {self.device}{threads}{gpu}"

    def differences(self, other: "DeviceFingerprint | None") -> list[str]:
        """What differs from `other`, in words, this one "here" and `other` "there" (empty when they are the same
        device)."""
        if other is None:
            return ["no device recorded"]
        out = []
        for f in IDENTITY_FIELDS:
            mine, theirs = getattr(self, f), getattr(other, f)
            if mine != theirs:
                out.append(f"{f.replace('_', ' ')} {_show(mine)} here, {_show(theirs)} there")
        return out

    def to_json(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["isa"] = list(self.isa)
        out["key"] = self.key
        out["description"] = self.describe()
        return out


_SHOWN = ("avx2", "avx512f", "avx512_vnni", "avx_vnni", "avx512_bf16", "amx_tile", "asimd", "sve", "bf16")


def _plain(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


def _show(value: Any) -> str:
    if isinstance(value, tuple):
        return " ".join(value) or "none"
    return str(value) if value not in ("", None) else "none"


def channel_block(isa: tuple[str, ...] | list[str]) -> int:
    """ONNX Runtime's NCHWc block on a CPU with these features: 16 floats with AVX-512, 8 otherwise."""
    return 16 if "avx512f" in isa else 8


def fingerprint_from_json(raw: Any) -> DeviceFingerprint | None:
    """A stored fingerprint (a table's or a run's `device`), or None where none was recorded or it is unreadable."""
    if not isinstance(raw, dict):
        return None
    known = {f.name for f in dataclasses.fields(DeviceFingerprint)}
    values = {k: v for k, v in raw.items() if k in known}
    try:
        values["isa"] = tuple(values.get("isa", ()))
        return DeviceFingerprint(**values)
    except TypeError:
        return None


# ---- reading the processor ------------------------------------------------------------------------------------
def _cpuinfo_linux(text: str) -> dict[str, str]:
    """The first processor's fields of /proc/cpuinfo (x86: one block per logical CPU; ARM: the same keys)."""
    fields: dict[str, str] = {}
    for line in text.splitlines():
        if not line.strip():
            if fields:
                break
            continue
        key, _, value = line.partition(":")
        fields.setdefault(key.strip(), value.strip())
    return fields


def _physical_cores_linux(text: str) -> int:
    cores = set()
    physical, core = None, None
    for line in text.splitlines() + [""]:
        key, _, value = line.partition(":")
        key = key.strip()
        if key == "physical id":
            physical = value.strip()
        elif key == "core id":
            core = value.strip()
        elif not line.strip():
            if core is not None:
                cores.add((physical, core))
            physical, core = None, None
    return len(cores)


def _cache_kib_linux() -> int:
    base = Path("/sys/devices/system/cpu/cpu0/cache")
    best = 0
    for index in sorted(base.glob("index*")) if base.is_dir() else []:
        try:
            size = (index / "size").read_text().strip()
        except OSError:
            continue
        digits = "".join(c for c in size if c.isdigit())
        if digits:
            best = max(best, int(digits) * (1024 if size.endswith("M") else 1))
    return best


def parse_cpuinfo(text: str, cache_kib: int = 0) -> CpuInfo:
    """A CpuInfo from /proc/cpuinfo text (x86 or ARM)."""
    first = _cpuinfo_linux(text)
    flags = set((first.get("flags") or first.get("Features") or "").split())
    logical = sum(1 for line in text.splitlines() if line.split(":")[0].strip() == "processor") or 1
    if "vendor_id" in first:
        cpu_id = "/".join(first.get(k, "?") for k in ("cpu family", "model", "stepping"))
        vendor = first["vendor_id"]
    else:
        cpu_id = "/".join(first[k] for k in ("CPU implementer", "CPU part") if k in first)
        vendor = first.get("CPU implementer", "")
    model = first.get("model name") or first.get("Hardware") or platform.processor() or platform.machine()
    physical = _physical_cores_linux(text) or logical
    return CpuInfo(vendor, " ".join(model.split()), cpu_id, tuple(f for f in KERNEL_FEATURES if f in flags),
                   physical, logical, cache_kib)


_MAC_FEATURES = {"hw.optional.avx2_0": "avx2", "hw.optional.avx512f": "avx512f", "hw.optional.neon": "asimd",
                 "hw.optional.arm.FEAT_BF16": "bf16", "hw.optional.arm.FEAT_I8MM": "i8mm",
                 "hw.optional.arm.FEAT_DotProd": "asimddp", "hw.optional.fma": "fma"}


def _sysctl(name: str) -> str:
    try:
        return subprocess.run(["sysctl", "-n", name], capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def _cpu_info_macos() -> CpuInfo:
    features = tuple(f for key, f in _MAC_FEATURES.items() if _sysctl(key) == "1")
    logical = int(_sysctl("hw.logicalcpu") or os.cpu_count() or 1)
    physical = int(_sysctl("hw.physicalcpu") or logical)
    cache = int(_sysctl("hw.l2cachesize") or 0) // 1024
    model = _sysctl("machdep.cpu.brand_string") or platform.processor()
    return CpuInfo("Apple" if platform.machine() == "arm64" else "", model, "",
                   tuple(f for f in KERNEL_FEATURES if f in features), physical, logical, cache)


@functools.lru_cache(maxsize=1)
def cpu_info() -> CpuInfo:
    """This machine's processor, read once per process."""
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        try:
            return parse_cpuinfo(cpuinfo.read_text(encoding="utf-8", errors="replace"), _cache_kib_linux())
        except OSError:
            pass
    if platform.system() == "Darwin":
        return _cpu_info_macos()
    logical = os.cpu_count() or 1
    return CpuInfo("", platform.processor() or platform.machine(), "", (), logical, logical, 0)


# ---- the runtime ----------------------------------------------------------------------------------------------
_PROVIDERS = {("onnxruntime", "cpu"): "CPUExecutionProvider", ("onnxruntime", "cuda"): "CUDAExecutionProvider",
              ("openvino", "cpu"): "CPU", ("openvino", "gpu"): "GPU", ("torch", "cpu"): "eager",
              ("torch", "cuda"): "eager"}


@functools.lru_cache(maxsize=8)
def _gpu(device: str) -> str:
    if device != "cuda":
        return ""
    try:
        import torch

        if not torch.cuda.is_available():
            return ""
        name = torch.cuda.get_device_name(0)
        driver = getattr(torch.version, "cuda", None) or ""
        smi = subprocess.run(["nvidia-smi", "--query-gpu=driver_version", "--format=csv,noheader"],
                             capture_output=True, text=True, timeout=10).stdout.strip().splitlines()
        return f"{name}, driver {smi[0]}" if smi else f"{name}, CUDA {driver}"
    except (OSError, subprocess.SubprocessError, RuntimeError):
        return ""


@functools.lru_cache(maxsize=32)
def device_fingerprint(backend: str = DEFAULT_MEASUREMENT.backend, device: str = DEFAULT_MEASUREMENT.device,
                       threads: int = DEFAULT_MEASUREMENT.threads) -> DeviceFingerprint:
    """The fingerprint of this machine under `backend` on `device` with `threads` intra-op threads."""
    cpu = cpu_info()
    version = get_runtime(backend).version()
    return DeviceFingerprint(cpu.vendor, cpu.model, cpu.cpu_id, cpu.isa, cpu.physical_cores, cpu.logical_cores,
                             cpu.cache_kib, backend, version, device, int(threads),
                             _PROVIDERS.get((backend, device), device), _gpu(device))
