"""The shared training loop: a step and time budget, resumable checkpoints, progress, loss curve.

`BudgetedLoop.run(step_fn)` calls ``step_fn(step, progress) -> {name: float}`` until
``max_steps`` or ``max_minutes`` (training time, summed over resumed runs) is reached.
Every ``log_every_s`` it logs running means on stderr and appends them to the history;
every ``checkpoint_every_s`` and at the end it writes a checkpoint atomically:

    {"config": JSON str, "step": int, "elapsed": float, "history": JSON str,
     "modules": {name: state_dict}, "optimizer": state_dict, "torch_rng": ByteTensor}

which `torch.load(weights_only=True)` reads back. A checkpoint is resumed only when its
config equals the current one, budget fields (max_steps, max_minutes, ...) aside, so a
resumed run may be given a larger budget.
"""

from __future__ import annotations

import io
import json
import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

# Idle OpenMP workers sleep instead of spinning: on a shared 2-core machine spinning threads
# made 2-thread training 5-10x slower than 1 thread (measured); passive, 2 threads win.
# It only takes effect when torch is first imported here.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import torch  # noqa: E402

from gnochi_core.models.config import config_to_json
from gnochi_core.util.files import atomic_write_bytes

log = logging.getLogger("gnochi.train")


@dataclass
class History:
    """Logged points: step, elapsed seconds and the running mean of each loss term."""

    steps: list = field(default_factory=list)
    seconds: list = field(default_factory=list)
    values: dict = field(default_factory=dict)  # name -> list aligned with steps (None = absent)

    def add(self, step: int, seconds: float, values: dict) -> None:
        self.steps.append(int(step))
        self.seconds.append(float(seconds))
        for k in set(self.values) | set(values):
            col = self.values.setdefault(k, [None] * (len(self.steps) - 1))
            col.append(None if k not in values else float(values[k]))

    def to_json(self) -> str:
        return json.dumps({"steps": self.steps, "seconds": self.seconds, "values": self.values})

    @classmethod
    def from_json(cls, text: str) -> "History":
        d = json.loads(text)
        return cls(d["steps"], d["seconds"], d["values"])

    def last(self) -> dict:
        return {k: v[-1] for k, v in self.values.items() if v and v[-1] is not None}


class BudgetedLoop:
    def __init__(
        self,
        name: str,
        cfg,
        modules: dict,
        optimizer: torch.optim.Optimizer,
        ckpt_path: Path,
        resume: bool = False,
        val_fn=None,
    ):
        self.name = name
        self.cfg = cfg
        self.modules = modules
        self.optimizer = optimizer
        self.ckpt_path = Path(ckpt_path)
        self.val_fn = val_fn
        self.step = 0
        self.elapsed = 0.0
        self.history = History()
        self.max_steps = int(cfg.max_steps)
        self.max_seconds = float(cfg.max_minutes) * 60.0
        torch.manual_seed(cfg.seed)
        if resume:
            self._resume()

    # ------------------------------------------------------------------ checkpoints
    def _resume(self) -> None:
        if not self.ckpt_path.is_file():
            log.info("%s: no checkpoint at %s; starting fresh", self.name, self.ckpt_path)
            return
        ck = torch.load(self.ckpt_path, map_location="cpu", weights_only=True)
        if _resumable(ck.get("config")) != _resumable(config_to_json(self.cfg)):
            raise ValueError(
                f"{self.ckpt_path}: the checkpoint was made with another config; "
                "use the same preset/variant/options, or drop --resume to start over"
            )
        for k, m in self.modules.items():
            m.load_state_dict(ck["modules"][k], strict=True)
        self.optimizer.load_state_dict(ck["optimizer"])
        self.step, self.elapsed = int(ck["step"]), float(ck["elapsed"])
        self.history = History.from_json(ck["history"])
        torch.set_rng_state(ck["torch_rng"])
        log.info("%s: resumed at step %d (%.0f s trained)", self.name, self.step, self.elapsed)

    def save_checkpoint(self) -> None:
        buf = io.BytesIO()
        torch.save(
            {
                "config": config_to_json(self.cfg),
                "step": self.step,
                "elapsed": self.elapsed,
                "history": self.history.to_json(),
                "modules": {k: m.state_dict() for k, m in self.modules.items()},
                "optimizer": self.optimizer.state_dict(),
                "torch_rng": torch.get_rng_state(),
            },
            buf,
        )
        atomic_write_bytes(self.ckpt_path, buf.getvalue())

    # ------------------------------------------------------------------ loop
    @property
    def progress(self) -> float:
        return min(
            1.0, max(self.step / max(self.max_steps, 1), self.elapsed / max(self.max_seconds, 1e-9))
        )

    def done(self) -> bool:
        return self.step >= self.max_steps or self.elapsed >= self.max_seconds

    def run(self, step_fn) -> History:
        sums: dict = {}
        count = 0
        t_log = t_ck = time.perf_counter()
        steps_at_log = self.step
        for m in self.modules.values():
            m.train()
        while not self.done():
            t0 = time.perf_counter()
            losses = step_fn(self.step, self.progress)
            self.step += 1
            now = time.perf_counter()
            self.elapsed += now - t0
            for k, v in losses.items():
                sums[k] = sums.get(k, 0.0) + float(v)
            count += 1
            if now - t_log >= self.cfg.log_every_s or self.done():
                means = {k: v / count for k, v in sums.items()}
                if self.val_fn is not None:
                    means.update(self.val_fn())
                self.history.add(self.step, self.elapsed, means)
                rate = (self.step - steps_at_log) / max(now - t_log, 1e-9)
                log.info(
                    "%s step %d  %.1f steps/s  %.0f/%.0f s  %s",
                    self.name,
                    self.step,
                    rate,
                    self.elapsed,
                    self.max_seconds,
                    "  ".join(f"{k} {v:.4g}" for k, v in means.items()),
                )
                sums, count, t_log, steps_at_log = {}, 0, time.perf_counter(), self.step
            if time.perf_counter() - t_ck >= self.cfg.checkpoint_every_s:
                self.save_checkpoint()
                t_ck = time.perf_counter()
        self.save_checkpoint()
        for m in self.modules.values():
            m.eval()
        return self.history


_BUDGET_FIELDS = ("max_steps", "max_minutes", "log_every_s", "checkpoint_every_s", "threads")


def _resumable(config_json: str | None) -> dict | None:
    """The config without its budget fields: a resumed run may extend its budget."""
    if config_json is None:
        return None
    d = json.loads(config_json)
    return {k: v for k, v in d.items() if k not in _BUDGET_FIELDS}


def plot_history(history: History, path: Path, title: str) -> Path | None:
    """Write the loss curves (log scale) as a PNG next to the weights; None without matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        log.warning("matplotlib is not installed (the [train] extra): no loss curve written")
        return None
    fig, ax = plt.subplots(figsize=(7, 4), dpi=100)
    for k, col in history.values.items():
        pts = [(s, v) for s, v in zip(history.steps, col, strict=True) if v is not None and v > 0]
        if pts:
            xs, ys = zip(*pts, strict=True)
            ax.plot(xs, ys, "--" if k.startswith("val") else "-", marker=".", markersize=3, label=k)
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("loss (running mean)")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    if history.values:
        ax.legend(fontsize=8)
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
    return Path(path)


def set_threads(n: int) -> None:
    if n > 0:
        torch.set_num_threads(int(n))


def code_version() -> str:
    import gnochi_core

    return gnochi_core.__version__
