"""How far along a long loop is, with an ETA; the standard library only (it runs in Blender's
Python, where tqdm is usually not installed).

    with Progress(len(frames), "GNOCHI batch: decoded", unit="frames") as bar:
        for f in frames:
            ...
            bar.update()

On an interactive terminal with tqdm installed it draws a tqdm bar. Otherwise it writes one
plain line to stderr every `every_s` seconds (`EVERY_S`, 5), and a last one when the loop ends
(only when it wrote any, so a loop shorter than `every_s` stays quiet):

    GNOCHI batch: decoded 1200/100000 frames (1.2%), 12.0/s, 1m40s elapsed, ETA 2h17m
"""

from __future__ import annotations

import os
import sys
import time

__all__ = ["Progress", "format_duration", "default_every_s", "EVERY_S"]

#: Seconds between two plain progress lines; ``$GNOCHI_PROGRESS_S`` overrides it (0: a line
#: on every update).
EVERY_S = 5.0
EVERY_ENV = "GNOCHI_PROGRESS_S"


def default_every_s() -> float:
    """`EVERY_S`, or ``$GNOCHI_PROGRESS_S`` when it holds a number >= 0."""
    try:
        v = float(os.environ.get(EVERY_ENV, ""))
    except ValueError:
        return EVERY_S
    return v if v >= 0 else EVERY_S


def format_duration(seconds: float) -> str:
    """A short duration: "45s", "1m40s", "2h18m"; "?" when unknown."""
    if not (seconds >= 0 and seconds != float("inf")):
        return "?"
    s = int(round(seconds))
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s // 3600}h{(s % 3600) // 60:02d}m"


def _tqdm_class():
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm


class Progress:
    """Progress(total, label, unit="", every_s=default_every_s(), stream=sys.stderr,
    enabled=True, style="auto", initial=0, clock=time.monotonic).

    style: "auto" (tqdm on a terminal where tqdm is installed, else plain lines), "plain" or
    "tqdm". initial: work already done before this run (a resumed build); the rate and the ETA
    count only what this run does. clock: a seconds counter (tests pass a fake one)."""

    def __init__(
        self,
        total: int,
        label: str,
        unit: str = "",
        *,
        every_s: float | None = None,
        stream=None,
        enabled: bool = True,
        style: str = "auto",
        initial: int = 0,
        clock=time.monotonic,
    ):
        if style not in ("auto", "plain", "tqdm"):
            raise ValueError(f"style must be 'auto', 'plain' or 'tqdm', got {style!r}")
        self.total = max(int(total), 0)
        self.label = label
        self.unit = unit
        self.every_s = default_every_s() if every_s is None else float(every_s)
        self.stream = sys.stderr if stream is None else stream
        self.enabled = bool(enabled)
        self.initial = self.done = int(initial)
        self._clock = clock
        self._t0 = self._last = clock()
        self._lines = 0
        self._written = -1  # `done` when the last line was written
        self._closed = False
        self._bar = None
        if self.enabled and style != "plain":
            tqdm = _tqdm_class()
            tty = getattr(self.stream, "isatty", lambda: False)()
            if tqdm is not None and (style == "tqdm" or tty):
                self._bar = tqdm(
                    total=self.total,
                    initial=self.done,
                    desc=label,
                    unit=unit or "it",
                    file=self.stream,
                    dynamic_ncols=True,
                )
            elif style == "tqdm":
                raise ValueError("style='tqdm' needs tqdm (pip install tqdm)")

    # ------------------------------------------------------------------------------- state
    @property
    def elapsed(self) -> float:
        return self._clock() - self._t0

    def eta(self) -> float:
        """Seconds left at the rate of this run so far (inf before any progress)."""
        rate = self.rate()
        left = max(self.total - self.done, 0)
        return left / rate if rate > 0 else (0.0 if left == 0 else float("inf"))

    def rate(self) -> float:
        """Units per second in this run."""
        t = self.elapsed
        return (self.done - self.initial) / t if t > 0 else 0.0

    def line(self) -> str:
        """The plain progress line for the current state."""
        unit = f" {self.unit}" if self.unit else ""
        pct = f" ({100.0 * self.done / self.total:.1f}%)" if self.total else ""
        head = f"{self.label} {self.done}/{self.total}{unit}{pct}"
        tail = f"{self.rate():.1f}/s, {format_duration(self.elapsed)} elapsed"
        if self.done < self.total:
            tail += f", ETA {format_duration(self.eta())}"
        return f"{head}, {tail}"

    # ------------------------------------------------------------------------------ updates
    def update(self, n: int = 1) -> None:
        self.done += int(n)
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.update(n)
            return
        now = self._clock()
        if now - self._last >= self.every_s:
            self._last = now
            self._write(self.line())

    def close(self) -> None:
        """End the bar; a plain run that wrote lines writes the final state."""
        if self._closed:
            return
        self._closed = True
        if self._bar is not None:
            self._bar.close()
        elif self.enabled and self._lines and self._written != self.done:
            self._write(self.line())

    def _write(self, text: str) -> None:
        self._lines += 1
        self._written = self.done
        try:
            print(text, file=self.stream, flush=True)
        except (OSError, ValueError):  # a closed or broken stream must not stop the work
            self.enabled = False

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
