"""A long run's memory: importing netadapt bounds oneDNN's kernel cache, unless the environment already does."""

import os
import subprocess
import sys

import pytest

from netadapt.runs.memory import ONEDNN_CACHE_VARIABLE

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


# A 64 MB block allocated, written and freed 20 times; the minor page faults it took.
REUSE = """
import resource
import netadapt
import torch
from netadapt.runs.memory import reuse_freed_blocks
torch.ones(16 * 2**20)  # the first block maps its pages in either case
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(20):
    torch.ones(16 * 2**20)
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before, reuse_freed_blocks())
"""


def faults_and_reuse(**env_vars: str) -> tuple[int, bool]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("MALLOC_", "NETADAPT_REUSE"))}
    env.update(env_vars)
    out = subprocess.run([sys.executable, "-c", REUSE], env=env, capture_output=True, text=True, check=True).stdout
    faults, reused = out.split()
    return int(faults), reused == "True"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="mallopt is glibc's")
def test_importing_netadapt_has_glibc_reuse_freed_blocks_unless_told_not_to():
    reused_faults, reused = faults_and_reuse()
    default_faults, default = faults_and_reuse(NETADAPT_REUSE_HEAP="0")
    own_faults, own = faults_and_reuse(MALLOC_MMAP_THRESHOLD_="131072")
    assert (reused, default, own) == (True, False, False)
    assert default_faults > 20 * 10_000  # every 64 MB block mapped afresh: 16,384 pages each
    assert own_faults > 20 * 10_000
    assert reused_faults < 3 * 16_384  # the heap grown once or twice, then its pages reused
