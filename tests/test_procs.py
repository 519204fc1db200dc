"""Pool workers end with their driver: a SIGKILLed dataset build leaves no process behind."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(d.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _wait_gone(pids, timeout: float) -> list[int]:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        left = [p for p in pids if _alive(p)]
        if not left:
            return []
        time.sleep(0.2)
    return [p for p in pids if _alive(p)]


pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")


def test_die_with_parent_ends_an_orphaned_worker():
    # parent: starts a child that calls die_with_parent(parent) and sleeps, prints its pid
    child_code = textwrap.dedent("""
        import os, sys, time
        from gnochi_core.util.procs import die_with_parent
        die_with_parent(int(sys.argv[1]), poll_s=0.1)
        time.sleep(60)
    """)
    parent_code = textwrap.dedent(f"""
        import os, subprocess, sys, time
        p = subprocess.Popen([sys.executable, "-c", {child_code!r}, str(os.getpid())])
        print(p.pid, flush=True)
        time.sleep(60)
    """)
    parent = subprocess.Popen(
        [sys.executable, "-c", parent_code], stdout=subprocess.PIPE, text=True
    )
    child = int(parent.stdout.readline())
    assert _alive(child)
    os.kill(parent.pid, signal.SIGKILL)
    parent.wait()
    assert _wait_gone([child], 10.0) == []


@pytest.mark.slow
def test_sigkilled_build_leaves_no_workers_and_resumes(tmp_path):
    out = tmp_path / "D"
    cmd = [
        sys.executable,
        "-m",
        "gnochi_core.cli.main",
        "dataset",
        "build",
        "--preset",
        "tiny",
        "--out",
        str(out),
        "--workers",
        "2",
    ]
    driver = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=REPO)
    workers: list[int] = []
    t0 = time.monotonic()
    while time.monotonic() - t0 < 120 and driver.poll() is None:
        # the spawn pool's workers (the resource tracker is a child too; it exits on its own)
        workers = [
            p
            for p in _children(driver.pid)
            if "spawn_main" in Path(f"/proc/{p}/cmdline").read_bytes().decode(errors="replace")
        ]
        if len(workers) >= 2:
            break
        time.sleep(0.2)
    assert driver.poll() is None and len(workers) >= 2, "the build ended before its workers started"
    time.sleep(1.0)  # let them take a shard
    os.kill(driver.pid, signal.SIGKILL)
    driver.wait()
    assert _wait_gone(workers, 15.0) == []
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert (out / "manifest.json").is_file()
