"""Running `gnochi` on bad input the way a user does, and checking what a user must get back.

r = run_gnochi(["resolve", "--pair", p, "--out", p], inputs=[p])
r.assert_user_error(names=[p.name])      # exit 2, one line, no traceback, inputs unchanged
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def sha256_of(path: Path) -> str | None:
    """sha256 of a file, or of a folder's files (names and contents); None if absent."""
    path = Path(path)
    if path.is_file():
        return hashlib.sha256(path.read_bytes()).hexdigest()
    if path.is_dir():
        h = hashlib.sha256()
        for p in sorted(q for q in path.rglob("*") if q.is_file()):
            h.update(str(p.relative_to(path)).encode() + b"\0" + p.read_bytes() + b"\0")
        return h.hexdigest()
    return None


@dataclass
class CliResult:
    args: list
    returncode: int
    stdout: str
    stderr: str
    before: dict = field(default_factory=dict)
    after: dict = field(default_factory=dict)

    def assert_user_error(self, names=(), code: int = 2) -> None:
        """Exit `code`, no traceback, every string of `names` in the message (a file, a flag),
        and every input's sha256 unchanged."""
        where = f"gnochi {' '.join(map(str, self.args))}\nstderr: {self.stderr[-3000:]}"
        assert self.returncode == code, f"exit {self.returncode}, expected {code}: {where}"
        assert "Traceback" not in self.stderr, where
        for n in names:
            assert str(n) in self.stderr, f"{n!r} not named: {where}"
        self.assert_inputs_unchanged()

    def assert_inputs_unchanged(self) -> None:
        changed = [p for p in self.before if self.before[p] != self.after[p]]
        assert changed == [], f"inputs changed: {changed}"


def run_gnochi(
    args, inputs=(), env: dict | None = None, timeout: float = 300, cwd: Path | None = None
) -> CliResult:
    """Run `python -m gnochi_core.cli.main ARGS` in a subprocess (as the console script does),
    recording the sha256 of each input path before and after."""
    args = [str(a) for a in args]
    before = {str(p): sha256_of(p) for p in inputs}
    e = {**os.environ, **(env or {})}
    r = subprocess.run(
        [sys.executable, "-m", "gnochi_core.cli.main", *args],
        capture_output=True,
        text=True,
        env=e,
        timeout=timeout,
        cwd=cwd or REPO,
        stdin=subprocess.DEVNULL,
    )
    after = {str(p): sha256_of(p) for p in inputs}
    return CliResult(args, r.returncode, r.stdout, r.stderr, before, after)
