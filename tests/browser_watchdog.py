"""A deadline that does not depend on the pytest process: ``python -m tests.browser_watchdog TOKEN SECONDS CMD...``.

Runs CMD with ``UNISKILL_BROWSER_RUN=TOKEN`` in its environment (which every process it starts
inherits, chromium included) and, if it has not ended after SECONDS, SIGKILLs every process that
carries the marker; then exits with CMD's code (or 124 after a kill).

Why a process of its own: in a loaded full-suite run the browser part hung (playwright's driver
and the viewer spinning at 95% CPU each, chromium never up) and the test process, starved or
stuck, did not act on its own deadline for 17 minutes. This watchdog only sleeps and kills, so
the run it guards ends on time whatever state the test process is in."""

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


def main(token: str, seconds: float, cmd: list[str]) -> int:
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
