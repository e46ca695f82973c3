"""A deadline that does not depend on the pytest process: ``python -m tests.browser_watchdog TOKEN SECONDS CMD...``.

Runs CMD with ``UNISKILL_BROWSER_RUN=TOKEN`` in its environment (which every process it starts
inherits, chromium included) and, if it has not ended after SECONDS, SIGKILLs every process that
carries the marker; then exits with CMD's code (or 124 after a kill).

Why a process of its own: in a full-suite run the browser part hung (playwright's driver and the
viewer spinning at 95% CPU each) and the test process did not act on its own deadline for 17
minutes: all of them ran SCHED_FIFO (see ``normal_scheduling``). This watchdog runs SCHED_OTHER,
starts the run so, and only sleeps and kills, so the run ends on time whatever state the test
process is in."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

MARK = "UNISKILL_BROWSER_RUN"


def marked(token: str) -> list[int]:
    """The pids whose environment carries ``MARK=token``: everything the run started, even what
    left its process group (playwright puts chromium in one of its own) or was orphaned."""
    needle = f"{MARK}={token}".encode()
    pids = []
    for d in os.listdir("/proc"):
        if d.isdigit() and int(d) != os.getpid():
            try:
                with open(f"/proc/{d}/environ", "rb") as f:
                    if needle in f.read().split(b"\0"):
                        pids.append(int(d))
            except OSError:  # gone, or not ours to read
                pass
    return pids


def kill_marked(token: str, also: subprocess.Popen | None = None) -> list[int]:
    """SIGKILL every marked process (and ``also``) until none is left; returns those that were alive."""
    left: list[int] = []
    for _ in range(50):
        pids = marked(token)
        if also is not None and also.poll() is None:
            pids.append(also.pid)
        if not pids:
            break
        left += [p for p in pids if p not in left]
        for pid in pids:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        time.sleep(0.1)
        if also is not None:
            also.poll()  # reap it, so that it leaves /proc
    return left


def normal_scheduling() -> None:
    """Back to SCHED_OTHER (always allowed). libsvtav1, PyAV's AV1 encoder (lerobot's default),
    switches the calling thread to SCHED_FIFO when run as root, and every process started from
    it inherits that: the suite's AV1 tests left the pytest process FIFO, so the viewer and
    playwright's driver spun as real-time tasks on both cores and nothing else of the same
    priority (this watchdog, the browser, the test process) ever ran again. This was the hang."""
    if hasattr(os, "sched_setscheduler") and os.sched_getscheduler(0) != os.SCHED_OTHER:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def main(token: str, seconds: float, cmd: list[str]) -> int:
    normal_scheduling()  # before anything is started: the run inherits it
    env = dict(os.environ, **{MARK: token})
    proc = subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL, start_new_session=True)
    try:
        return proc.wait(seconds)
    except subprocess.TimeoutExpired:
        killed = kill_marked(token, proc)
        print(f"browser_watchdog: the run passed its {seconds:.0f} s deadline; killed {len(killed)} processes",
              file=sys.stderr, flush=True)
        return 124
    finally:
        kill_marked(token, proc)  # whatever it left behind (a viewer, a browser), also on success


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], float(sys.argv[2]), sys.argv[3:]))
