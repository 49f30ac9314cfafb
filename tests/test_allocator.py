"""scenegen.allocator: with freed memory retained, a loop that allocates and frees large tensors (FCN-8s's
fc6 gradient is 411 MB) stops page-faulting once the heap holds its blocks; without it, every pass faults."""
import subprocess
import sys

import pytest

from conftest import ROOT

LOOP = """
import resource, sys
import torch
from scenegen.allocator import retain_freed_memory
if sys.argv[1] == "on" and not retain_freed_memory():
    print("unsupported"); sys.exit()
faults = []
for i in range(12):
    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    a, b = torch.ones(100 << 18), torch.ones(30 << 18)  # 100 and 30 MiB, written
    del a, b
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0)
print(*faults)
"""


def _faults(mode: str) -> list[int] | None:
    out = subprocess.run([sys.executable, "-c", LOOP, mode], cwd=ROOT, capture_output=True, text=True,
                         timeout=300, check=True).stdout.split()
    return None if out == ["unsupported"] else [int(x) for x in out]


def test_retained_memory_serves_large_blocks_without_page_faults():
    on = _faults("on")
    if on is None:
        pytest.skip("not glibc: retain_freed_memory is a no-op here")
    off = _faults("off")
    pages = (130 << 20) // 4096
    assert min(off[4:]) > pages // 2  # the control: mapped anew, faulted anew, every pass
    assert sum(on[-4:]) < pages // 100  # steady state: the heap's free blocks reused, nothing faulted


RELEASE = """
import sys
import torch
from scenegen.allocator import retain_freed_memory
if not retain_freed_memory(map_large=sys.argv[1] == "mapped"):
    print("unsupported"); sys.exit()
def rss():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096
torch.ones(1 << 18)  # torch's own start-up allocations made before the measurement
a = torch.ones(200 << 18)  # 200 MiB, written: over the 32 MiB threshold
before = rss()
del a
print((before - rss()) >> 20)
"""


def _release(mode: str) -> int | None:
    out = subprocess.run([sys.executable, "-c", RELEASE, mode], cwd=ROOT, capture_output=True, text=True,
                         timeout=300, check=True).stdout.split()
    return None if out == ["unsupported"] else int(out[0])


def test_map_large_gives_a_freed_large_block_back_and_the_heap_keeps_it_otherwise():
    """What fusion asks for (its map's storage grows by doubling; each old copy kept resident had raised a
    room's peak by 0.4-0.5 GiB): with map_large a freed 200 MiB block leaves the resident set; in the
    training's mode it stays, for reuse."""
    mapped, heap = _release("mapped"), _release("heap")
    if mapped is None:
        pytest.skip("not glibc: retain_freed_memory is a no-op here")
    assert mapped > 150 and heap < 20  # MiB given back
