"""The harness's local process pool: its workers end with the process that started it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from sim_harness.executors import SerialExecutor

ROOT = Path(__file__).resolve().parents[1]

# A harness process: a pool of 2 whose tasks write their pid and their parent's (the fork
# server) and block on a pipe nobody writes to (a mission that would run on for minutes).
HARNESS = textwrap.dedent("""
    import os, sys
    from sim_harness.executors import process_pool

    def task(path):
        with open(path, "w") as f:
            f.write(f"{os.getpid()} {os.getppid()}")
        r, _ = os.pipe()
        os.read(r, 1)

    if __name__ == "__main__":
        pool = process_pool(2)
        for i in range(2):
            pool.submit(task, os.path.join(sys.argv[1], f"worker{i}"))
        sys.stdin.read()  # until killed
""")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie awaiting its reaper is dead too
    stat = Path(f"/proc/{pid}/stat")
    return not (stat.exists() and stat.read_text().split(") ")[1].startswith("Z"))


@pytest.mark.skipif(not hasattr(os, "pidfd_open"), reason="pidfd is Linux's")
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_killing_the_harness_ends_its_workers(tmp_path, sig):
    """Killed, the harness process takes its pool's workers and their fork server with it
    (before, the workers flew their queued missions on into the run directory)."""
    script = tmp_path / "harness.py"
    script.write_text(HARNESS)
    proc = subprocess.Popen([sys.executable, str(script), str(tmp_path)], cwd=ROOT,
                            stdin=subprocess.PIPE, env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        pids = []
        deadline = time.monotonic() + 300  # the workers' start (imports): a wait, not a budget
        while len(pids) < 4 and time.monotonic() < deadline and proc.poll() is None:
            pids = [int(x) for p in tmp_path.glob("worker*") for x in p.read_text().split()]
            time.sleep(0.1)
        pids = sorted(set(pids))  # two workers, one fork server
        assert len(pids) == 3 and all(_alive(p) for p in pids), pids
        proc.send_signal(sig)
        proc.wait(timeout=60)
        deadline = time.monotonic() + 60
        while any(_alive(p) for p in pids) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(_alive(p) for p in pids), [p for p in pids if _alive(p)]
    finally:
        proc.kill()
        proc.wait()
        for p in tmp_path.glob("worker*"):
            for x in p.read_text().split():
                try:
                    os.kill(int(x), signal.SIGKILL)
                except (ProcessLookupError, ValueError):
                    pass


def test_serial_executor_keeps_the_error_in_the_future():
    f = SerialExecutor().submit(lambda: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        f.result()
