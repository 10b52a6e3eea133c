from __future__ import annotations

import platform
import resource

import pytest
import torch

from capture2mesh.neural.device import retain_freed_memory

BLOCK_MB, BLOCKS = 12, 6  # below glibc's 32 MiB mmap ceiling, and well past its default trim threshold


def _touch_and_free() -> int:
    """Allocate and fill the blocks, free them; the page faults that took."""
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    blocks = [torch.ones(BLOCK_MB * 2 ** 20 // 4) for _ in range(BLOCKS)]
    del blocks
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before


def _resident_mb() -> float:
    with open("/proc/self/statm") as handle:
        return int(handle.read().split()[1]) * resource.getpagesize() / 2 ** 20


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc",
                    reason="retain_freed_memory tunes glibc's malloc; other C libraries are left as they are")
def test_freed_tensors_are_reused_without_new_page_faults_then_given_back():
    pages = BLOCKS * BLOCK_MB * 2 ** 20 / resource.getpagesize()
    with retain_freed_memory(torch.device("cpu")) as applied:
        assert applied
        faults = [_touch_and_free() for _ in range(5)]  # the first rounds fault the heap in
        # Without the tuning every round faults all its pages in. With it, a later round faults none, though under
        # the suite's memory use the kernel may reclaim part of one round's kept pages: so the least of the later
        # rounds.
        assert min(faults[2:]) < 0.1 * pages, f"{faults} page faults per round of {pages:.0f} pages freed and kept"
        kept = _resident_mb()
    given_back = _resident_mb()
    assert kept - given_back > 0.5 * BLOCKS * BLOCK_MB, (kept, given_back)  # malloc_trim on leaving


def test_nothing_is_tuned_for_cuda():
    with retain_freed_memory(torch.device("cuda")) as applied:
        assert not applied
