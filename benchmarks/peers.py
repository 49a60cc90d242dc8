"""What the pglab-vs-peer benchmarks share: the peer venv, worker subprocesses, machine facts.

Each benchmark script is both the driver and, with ``--worker KIND``, the worker: the driver
runs every measurement as a fresh subprocess (its own threads, its own peak memory) of the
same script under pglab's or the peer's python, and reads back one line ``PREFIX{json}``.
This module imports nothing of pglab or torch, so both venvs can load it.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_PEER = ROOT / ".venv-bench" / "bin" / "python"
PEER_HOWTO = ("create the peer venv (torch and Stable-Baselines3, kept out of pglab's "
              "venv):\n    python3.11 -m venv .venv-bench\n"
              "    .venv-bench/bin/pip install -r benchmarks/requirements-peers.txt\n"
              "or pass --peer-python PATH, or --skip-peer to measure pglab alone")


def peak_rss_mib() -> float:
    """This process's peak resident set size (VmHWM), in MiB."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    import resource
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # kB on Linux


def run_worker(script: str, prefix: str, python: str, kind: str, options: list[str],
               **extra) -> dict:
    """Run ``script --worker kind *options --extra...`` under ``python`` and return its
    result line, with the subprocess's wall time as ``process_s``."""
    name = Path(script).stem
    cmd = [python, str(Path(script).resolve()), "--worker", kind, *options]
    for k, v in extra.items():
        cmd += [f"--{k.replace('_', '-')}", str(v)]
    # A scratch cwd: MuJoCo appends its warnings to ./MUJOCO_LOG.TXT.
    with tempfile.TemporaryDirectory(prefix=f"{name}_cwd_") as cwd:
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, check=False, capture_output=True, text=True, cwd=cwd)
        wall = time.perf_counter() - t0
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith(prefix)]
    if proc.returncode != 0 or not lines:
        sys.stderr.write(proc.stdout[-4000:] + proc.stderr[-4000:])
        raise SystemExit(f"{name}: the {kind} worker failed (exit {proc.returncode}): "
                         f"{' '.join(cmd)}")
    res = json.loads(lines[-1][len(prefix):])
    res["process_s"] = wall
    return res


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def int_list(text: str) -> list[int]:
    """argparse type: distinct non-negative integers separated by commas."""
    try:
        out = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        out = []
    if not out or any(t < 0 for t in out) or len(set(out)) != len(out):
        raise argparse.ArgumentTypeError(
            f"expected distinct non-negative integers separated by commas, got {text!r}")
    return out
