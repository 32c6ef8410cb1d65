"""keep_freed_memory: freed blocks are reused instead of being faulted in again; run_parts's
thread pool after a fork."""
from __future__ import annotations

import subprocess
import sys

import pytest

CHILD = r"""
import resource, sys
import numpy as np
from herdrl.util.memory import keep_freed_memory
if sys.argv[1] == "keep":
    assert keep_freed_memory()
def faults():
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
a = np.ones(48 << 18, np.float32); del a  # 48 MB, touched: the heap has grown once
before = faults()
for _ in range(20):
    a = np.ones(48 << 18, np.float32)  # allocate and touch 48 MB, then free it
    del a
print(faults() - before)
"""


def _faults(mode: str) -> int:
    out = subprocess.run([sys.executable, "-c", CHILD, mode], capture_output=True, text=True,
                         check=True)
    return int(out.stdout.split()[-1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc only")
def test_freed_blocks_are_reused_instead_of_faulted_in_again():
    from herdrl.util.memory import keep_freed_memory

    if not keep_freed_memory():
        pytest.skip("this C library's malloc takes no mallopt settings")
    default, kept = _faults("default"), _faults("keep")
    # glibc hands each 48 MB block back and faults it in anew: at least its 24 huge pages
    assert default >= 20 * 24, default
    assert kept * 10 < default, (default, kept)  # kept: the same pages again, no new faults


def test_it_is_called_where_the_compiled_steps_run(tmp_path, monkeypatch):
    calls = []
    import herdrl.learn.train as train

    monkeypatch.setattr(train, "keep_freed_memory", lambda: calls.append("train") or True)
    from herdrl.learn.config import TrainConfig

    train.Trainer(TrainConfig(method="her-drl", scenario="5H2O", episodes=1), tmp_path,
                  progress=False)
    assert calls == ["train"]


@pytest.mark.skipif(not hasattr(__import__("os"), "fork"), reason="needs fork")
def test_a_forked_child_shares_out_parts_on_its_own_threads():
    import os

    from herdrl.util.cores import run_parts

    out = [0] * 4
    run_parts(lambda k: out.__setitem__(k, k + 1), range(4), 2)  # the parent's pool exists now
    pid = os.fork()
    if pid == 0:  # the child: its parent's pool has no threads here
        done = [0] * 4
        run_parts(lambda k: done.__setitem__(k, 1), range(4), 2)
        os._exit(0 if done == [1] * 4 else 1)
    import signal
    import time

    deadline = time.monotonic() + 20
    while (done := os.waitpid(pid, os.WNOHANG))[0] == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    if done[0] == 0:
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        pytest.fail("the forked child hung: it waited on its parent's pool, which has no threads")
    assert out == [1, 2, 3, 4] and os.WEXITSTATUS(done[1]) == 0
