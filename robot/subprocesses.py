"""Stopping the helper processes (simulated NAO, shim) that tests and benchmarks start."""

from __future__ import annotations

import signal
import subprocess


def terminate(process: subprocess.Popen, timeout: float) -> int:
    """SIGTERM (the process's clean stop), wait up to ``timeout`` [s], then SIGKILL and
    wait up to ``timeout`` again. Returns the exit code (negative: the signal)."""
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(timeout)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout)
    return process.returncode
