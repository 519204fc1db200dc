"""The core value types: `Pose` (one body pose) and `Pair` (two poses on one body). No I/O:
files are `gnochi_core.io.posefile`.

axis_angle (24, 3) radians, parent-local, SMPL joint order (joint 0 = global orientation);
transl (3,) metres; both in the world frame (Y up, the body faces +Z).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gnochi_core.body.skeleton import NUM_JOINTS

__all__ = ["Pose", "Pair"]


def _frozen_array(name: str, x, shape: tuple[int, ...]) -> np.ndarray:
    a = np.array(x, dtype=np.float64)  # a private copy
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains NaN or inf")
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class Pose:
    """One body pose. axis_angle: (24, 3) radians, parent-local; transl: (3,) metres.

    The arrays are read-only copies; build a new Pose to change them.
    """

    axis_angle: np.ndarray
    transl: np.ndarray = field(default_factory=lambda: np.zeros(3))
    body: str = "open"

    def __post_init__(self):
        object.__setattr__(
            self, "axis_angle", _frozen_array("axis_angle", self.axis_angle, (NUM_JOINTS, 3))
        )
        object.__setattr__(self, "transl", _frozen_array("transl", self.transl, (3,)))
        if not isinstance(self.body, str) or not self.body:
            raise ValueError(f"body must be a non-empty string such as 'open', got {self.body!r}")

    @classmethod
    def rest(cls, body: str = "open", transl=(0.0, 0.0, 0.0)) -> "Pose":
        """The rest (T-) pose: all rotations zero."""
        return cls(np.zeros((NUM_JOINTS, 3)), np.asarray(transl, dtype=np.float64), body)

    def __eq__(self, other):
        if not isinstance(other, Pose):
            return NotImplemented
        return (
            self.body == other.body
            and np.array_equal(self.axis_angle, other.axis_angle)
            and np.array_equal(self.transl, other.transl)
        )

    __hash__ = None


@dataclass(frozen=True, eq=False)
class Pair:
    """Two poses on the same body, in world coordinates; meta is free JSON-able metadata."""

    a: Pose
    b: Pose
    body: str = "open"
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        for name in ("a", "b"):
            p = getattr(self, name)
            if not isinstance(p, Pose):
                raise ValueError(f"pair.{name} must be a Pose, got {type(p).__name__}")
            if p.body != self.body:
                raise ValueError(
                    f"pair.{name} uses body {p.body!r} but the pair uses {self.body!r}; both "
                    "people must share one body"
                )
        if not isinstance(self.meta, dict):
            raise ValueError(f"pair meta must be a dict, got {type(self.meta).__name__}")

    def __eq__(self, other):
        if not isinstance(other, Pair):
            return NotImplemented
        return (
            self.a == other.a
            and self.b == other.b
            and self.body == other.body
            and self.meta == other.meta
        )

    __hash__ = None
