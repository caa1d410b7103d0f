"""A long run's memory: importing netadapt bounds oneDNN's kernel cache, unless the environment already does."""

import os
import platform
import subprocess
import sys

import pytest

from netadapt.runs.memory import ONEDNN_CACHE_VARIABLE, reuse_freed_blocks

# 300 input shapes of one convolution, two oneDNN primitives each (600 in all), then the first shape again:
# its primitives are rebuilt only if the cache held fewer than 600.
PROBE = """
import netadapt
import torch
conv = torch.nn.Conv2d(3, 4, 3)
with torch.no_grad():
    for width in range(8, 8 + 300):
        conv(torch.zeros(2, 3, 8, width))
    print("FIRST SHAPE AGAIN", flush=True)
    conv(torch.zeros(2, 3, 8, 8))
"""


def rebuilt_primitives(capacity: str | None) -> int:
    env = {k: v for k, v in os.environ.items() if not k.startswith("ONEDNN_")}
    env["ONEDNN_VERBOSE"] = "profile_create"
    if capacity is not None:
        env[ONEDNN_CACHE_VARIABLE] = capacity
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, check=True).stdout
    return out.split("FIRST SHAPE AGAIN", 1)[1].count("create:cache_miss")


@pytest.mark.parametrize("capacity,rebuilt", [(None, True), ("1024", False)])
def test_importing_netadapt_bounds_the_cache_unless_the_environment_sets_it(capacity, rebuilt):
    assert (rebuilt_primitives(capacity) > 0) is rebuilt


# 200 MB of heap blocks freed under a live one, which keeps glibc from shrinking the heap by itself.
HEAP = """
import os
from netadapt.runs.memory import release_freed_memory
def rss_mb():
    return int(open("/proc/self/statm").read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
blocks = [bytearray(2000) for _ in range(100_000)]
del blocks[:-1]
before = rss_mb()
release_freed_memory()
print(before - rss_mb())
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="malloc_trim is glibc's")
def test_release_freed_memory_hands_freed_heap_pages_back():
    out = subprocess.run([sys.executable, "-c", HEAP], capture_output=True, text=True, check=True).stdout
    assert float(out) > 150  # MB returned to the system


# A 64 MB block allocated, written and freed 50 times; the minor page faults it took.
REUSE = """
import resource
import netadapt
import torch
torch.ones(16 * 2**20)  # the first block maps its pages in either case
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(50):
    torch.ones(16 * 2**20)
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def page_faults(**env_vars: str) -> int:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("MALLOC_", "NETADAPT_REUSE"))}
    env.update(env_vars)
    return int(subprocess.run([sys.executable, "-c", REUSE], env=env, capture_output=True, text=True,
                              check=True).stdout)


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="mallopt is glibc's")
def test_importing_netadapt_has_glibc_reuse_freed_blocks_instead_of_mapping_fresh_pages():
    reused, default = page_faults(), page_faults(NETADAPT_REUSE_HEAP="0")
    assert default > 50 * 10_000  # every 64 MB block mapped afresh: 16,384 pages each
    assert reused < default / 5  # the heap grown a few times, then its pages reused


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="mallopt is glibc's")
@pytest.mark.parametrize("variable,value,reused", [
    (None, None, True), ("NETADAPT_REUSE_HEAP", "0", False), ("NETADAPT_REUSE_HEAP", "1", True),
    ("MALLOC_MMAP_THRESHOLD_", "131072", False), ("MALLOC_TRIM_THRESHOLD_", "131072", False),
    ("GLIBC_TUNABLES", "glibc.malloc.mmap_threshold=131072", False)])
def test_the_heap_is_left_to_glibc_where_the_environment_asks(monkeypatch, variable, value, reused):
    for name in ("NETADAPT_REUSE_HEAP", "MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "GLIBC_TUNABLES"):
        monkeypatch.delenv(name, raising=False)
    if variable is not None:
        monkeypatch.setenv(variable, value)
    assert reuse_freed_blocks() is reused
