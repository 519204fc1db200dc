"""BVH motion files: parse, and turn into a `Rig` plus per-frame bone frames (numpy only);
writing is `io.bvh_write`.

Conventions (those of the BVH format as MotionBuilder, cgspeed's CMU conversion and Blender
read it):

- Any hierarchy, several ROOTs allowed; ``End Site`` blocks give leaf tails.
- ``CHANNELS`` in any order and count on any joint, position channels included (6-channel
  joints). Angles are degrees. A joint's local transform is ``T(t) R`` where ``t`` is its OFFSET
  with each position channel *replacing* that axis of the offset (a root's OFFSET is usually 0),
  and ``R = R_c1(v1) R_c2(v2) R_c3(v3)`` multiplies the rotation channels in the listed order
  (column vectors; ``Zrotation Xrotation Yrotation`` means ``Rz Rx Ry``).
- A joint's world frame is ``W_parent T(t) R``; at rest (all channels zero, positions = offsets)
  every frame is world-aligned, so a BVH rig's rest orientations are the identity.
- The file's up axis is Y (the BVH convention); `bvh_to_rig(up="z")` reads Z-up files (with
  Blender's facing, -Y) into our frame. Units: `bvh_to_rig(scale=...)` takes metres per file
  unit, or "auto", which assumes a 1.7 m tall performer (cgspeed's CMU files come out near
  0.056 m per unit). Retargeting is unit-free, so the scale only sets `Rig.unit`'s meaning.

Malformed files raise ValueError naming the line and what was expected there. Limits: a
hierarchy nests at most `MAX_DEPTH` joints deep (the parser refuses deeper files instead of
recursing), and a take holds at most `MAX_FRAMES` frames; a ``Frames:`` header is checked
against both that cap and the motion lines the file holds before anything is allocated.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gnochi_core.rig.frames import BLENDER_TO_GNOCHI
from gnochi_core.rig.skeleton import Rig
from gnochi_core.util.arrays import check_array
from gnochi_core.util.files import check_input_file

__all__ = [
    "Bvh",
    "parse_bvh",
    "read_bvh",
    "bvh_to_rig",
    "euler_to_matrix",
    "matrix_to_euler",
    "estimate_height",
    "HUMAN_HEIGHT_M",
    "MAX_DEPTH",
    "MAX_FRAMES",
]

HUMAN_HEIGHT_M = 1.7
#: Deepest joint nesting the parser accepts (a human skeleton with fingers is ~20 deep).
MAX_DEPTH = 256
#: Most frames in one take: about 2.3 hours at 120 frames/s, over 9 hours at 30.
MAX_FRAMES = 1_000_000
_CHANNELS = {
    c.lower(): c
    for c in ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
}
_AXIS = {"X": 0, "Y": 1, "Z": 2}


# ----------------------------------------------------------------------------- rotations
def _axis_rot(axis: int, deg: np.ndarray) -> np.ndarray:
    t = np.deg2rad(deg)
    c, s = np.cos(t), np.sin(t)
    R = np.zeros(np.shape(t) + (3, 3))
    i, j = (axis + 1) % 3, (axis + 2) % 3
    R[..., axis, axis] = 1.0
    R[..., i, i] = c
    R[..., j, j] = c
    R[..., i, j] = -s
    R[..., j, i] = s
    return R


def euler_to_matrix(degrees, order: str) -> np.ndarray:
    """degrees: (..., k) angles for the axes of `order` (e.g. "ZXY", any length). Returns
    (..., 3, 3) = R_order[0] @ R_order[1] @ ... (intrinsic, BVH's channel order)."""
    d = np.asarray(degrees, dtype=np.float64)
    R = np.broadcast_to(np.eye(3), d.shape[:-1] + (3, 3)).copy()
    for k, ax in enumerate(order.upper()):
        R = R @ _axis_rot(_AXIS[ax], d[..., k])
    return R


def matrix_to_euler(matrix, order: str) -> np.ndarray:
    """Inverse of `euler_to_matrix` for the 6 Tait-Bryan orders: (..., 3, 3) -> (..., 3) degrees,
    middle angle in [-90, 90]. At gimbal lock the last angle is set to 0."""
    order = order.upper()
    if sorted(order) != ["X", "Y", "Z"]:
        raise ValueError(f"order must be a permutation of XYZ, got {order!r}")
    i, j, k = (_AXIS[a] for a in order)
    s = 1.0 if (j - i) % 3 == 1 else -1.0  # +1 for the cyclic orders XYZ, YZX, ZXY
    R = np.asarray(matrix, dtype=np.float64)
    cb = np.hypot(R[..., i, i], R[..., i, j])
    b = np.arctan2(s * R[..., i, k], cb)
    lock = cb < 1e-9
    a = np.where(
        lock,
        np.arctan2(s * R[..., k, j], R[..., j, j]),
        np.arctan2(-s * R[..., j, k], R[..., k, k]),
    )
    c = np.where(lock, 0.0, np.arctan2(-s * R[..., i, j], R[..., i, i]))
    return np.rad2deg(np.stack([a, b, c], axis=-1))


# --------------------------------------------------------------------------------- Bvh
@dataclass(frozen=True, eq=False)
class Bvh:
    """A parsed BVH file.

    names: (J,) joint names. parents: (J,) int, -1 for roots; parents come first (file order).
    offsets: (J, 3) file units. channels: per joint, a tuple of canonical channel names
    ("Xposition" ... "Zrotation"). end_sites: {joint index: (3,) End Site offset}. motion:
    (F, C) raw channel values, C = total channel count, columns in joint then channel order.
    frame_time: seconds per frame.
    """

    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    motion: np.ndarray
    frame_time: float = 1.0 / 30.0
    end_sites: dict = field(default_factory=dict)

    def __post_init__(self):
        nj = len(self.names)
        parents = np.asarray(self.parents, dtype=np.int64).reshape(-1)
        if parents.shape != (nj,) or any(not -1 <= p < i for i, p in enumerate(parents)):
            raise ValueError(
                "Bvh parents must be (J,) with each parent before its child, -1 for roots"
            )
        offsets = check_array("offsets", self.offsets, (3,)).reshape(nj, 3)
        chans = tuple(tuple(_canonical_channel(c) for c in cs) for cs in self.channels)
        if len(chans) != nj:
            raise ValueError(f"channels: {len(chans)} entries for {nj} joints")
        motion = check_array("motion", self.motion, (None,))
        if motion.ndim != 2 or motion.shape[1] != sum(map(len, chans)):
            raise ValueError(f"motion must be (frames, {sum(map(len, chans))}), got {motion.shape}")
        if not (self.frame_time > 0 and math.isfinite(self.frame_time)):
            raise ValueError(f"frame_time must be positive, got {self.frame_time}")
        object.__setattr__(self, "names", tuple(str(n) for n in self.names))
        object.__setattr__(self, "parents", parents)
        object.__setattr__(self, "offsets", offsets)
        object.__setattr__(self, "channels", chans)
        object.__setattr__(self, "motion", motion)
        object.__setattr__(self, "frame_time", float(self.frame_time))
        object.__setattr__(
            self,
            "end_sites",
            {int(k): np.asarray(v, dtype=np.float64).reshape(3) for k, v in self.end_sites.items()},
        )

    @property
    def num_frames(self) -> int:
        return int(self.motion.shape[0])

    @property
    def num_joints(self) -> int:
        return len(self.names)

    def rest_heads(self) -> np.ndarray:
        """(J, 3) rest joint positions (offsets accumulated; the root at its OFFSET)."""
        heads = np.zeros((self.num_joints, 3))
        for j, p in enumerate(self.parents):
            heads[j] = self.offsets[j] + (heads[p] if p >= 0 else 0.0)
        return heads

    def rest_tails(self) -> np.ndarray:
        """(J, 3) rest tails: the End Site, else the first child's head, else the head."""
        heads = self.rest_heads()
        tails = heads.copy()
        for j in range(self.num_joints - 1, -1, -1):
            kids = np.flatnonzero(self.parents == j)
            if j in self.end_sites:
                tails[j] = heads[j] + self.end_sites[j]
            elif len(kids):
                tails[j] = heads[kids[0]]
        return tails

    def local_transforms(self) -> np.ndarray:
        """(F, J, 4, 4) each joint's ``T(t) R`` relative to its parent."""
        F = self.num_frames
        L = np.tile(np.eye(4), (F, self.num_joints, 1, 1))
        col = 0
        for j, chans in enumerate(self.channels):
            t = np.tile(self.offsets[j], (F, 1))
            R = np.broadcast_to(np.eye(3), (F, 3, 3)).copy()
            for c in chans:
                v = self.motion[:, col]
                col += 1
                axis = _AXIS[c[0]]
                if c.endswith("position"):
                    t[:, axis] = v
                else:
                    R = R @ _axis_rot(axis, v)
            L[:, j, :3, :3] = R
            L[:, j, :3, 3] = t
        return L

    def world_transforms(self) -> np.ndarray:
        """(F, J, 4, 4) joint frames in the file's world (rotation = accumulated, translation =
        joint position), file units, file up axis."""
        L = self.local_transforms()
        W = np.empty_like(L)
        for j, p in enumerate(self.parents):
            W[:, j] = L[:, j] if p < 0 else W[:, p] @ L[:, j]
        return W


def _canonical_channel(c: str) -> str:
    try:
        return _CHANNELS[str(c).lower()]
    except KeyError:
        raise ValueError(
            f"unknown BVH channel {c!r}; expected one of {', '.join(_CHANNELS.values())}"
        ) from None


# ------------------------------------------------------------------------------ parsing
class _Tokens:
    def __init__(self, text: str, source: str):
        self.source = source
        self.toks: list[tuple[str, int]] = []
        self.lines = text.splitlines()
        self.motion_line = None
        for n, line in enumerate(self.lines, 1):
            words = line.split()
            if words and words[0].upper() == "MOTION":
                self.toks.append(("MOTION", n))
                self.motion_line = n
                break
            self.toks.extend((w, n) for w in re.findall(r"[{}]|[^\s{}]+", line))
        self.i = 0

    def fail(self, line: int | None, msg: str):
        where = f"line {line}" if line else "end of file"
        raise ValueError(f"{self.source}: {where}: {msg}")

    def peek(self) -> tuple[str | None, int | None]:
        if self.i < len(self.toks):
            return self.toks[self.i]
        last = self.toks[-1][1] if self.toks else None
        return None, last

    def next(self, expected: str) -> tuple[str, int]:
        tok, line = self.peek()
        if tok is None:
            self.fail(None, f"the file ends early; expected {expected}")
        self.i += 1
        return tok, line

    def keyword(self, word: str):
        tok, line = self.next(f"'{word}'")
        if tok.upper() != word.upper():
            self.fail(line, f"expected '{word}', found {tok!r}")
        return line

    def number(self, what: str) -> float:
        tok, line = self.next(what)
        try:
            v = float(tok)
        except ValueError:
            self.fail(line, f"expected {what} (a number), found {_short(tok)!r}")
        if not math.isfinite(v):
            self.fail(line, f"{what} is {_short(tok)}")
        return v

    def rest_of_line(self, line: int, what: str) -> str:
        words = []
        while (
            self.i < len(self.toks) and self.toks[self.i][1] == line and self.toks[self.i][0] != "{"
        ):
            words.append(self.toks[self.i][0])
            self.i += 1
        if not words:
            self.fail(line, f"expected {what}")
        return " ".join(words)


def parse_bvh(text: str, source: str = "<bvh>") -> Bvh:
    """Parse BVH text. ValueError names `source`, the line and what was expected."""
    tk = _Tokens(text, source)
    tok, line = tk.next("'HIERARCHY'")
    if tok.upper() != "HIERARCHY":
        tk.fail(line, f"expected 'HIERARCHY' to start a BVH file, found {tok!r}")
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[tuple[str, ...]] = []
    end_sites: dict[int, list[float]] = {}

    def joint_body(parent: int, kw_line: int, depth: int = 1):
        if depth > MAX_DEPTH:
            tk.fail(
                kw_line,
                f"the hierarchy nests joints more than {MAX_DEPTH} deep; a BVH skeleton is "
                "far shallower, so this file is damaged or not a motion capture take",
            )
        name = tk.rest_of_line(kw_line, "a joint name after ROOT/JOINT")
        if name in names:
            tk.fail(kw_line, f"joint name {name!r} is used twice")
        j = len(names)
        names.append(name)
        parents.append(parent)
        tk.keyword("{")
        tk.keyword("OFFSET")
        offsets.append([tk.number(f"OFFSET {a} of joint {name!r}") for a in "xyz"])
        tok, line = tk.next("'CHANNELS' or '}'")
        chans: tuple[str, ...] = ()
        if tok.upper() == "CHANNELS":
            n = tk.number(f"the channel count of joint {name!r}")
            if n != int(n) or not 0 <= n <= len(_CHANNELS):
                tk.fail(
                    line,
                    f"channel count must be a whole number from 0 to {len(_CHANNELS)}, "
                    f"got {_short(str(n))}",
                )
            cs = []
            for _ in range(int(n)):
                c, cl = tk.next("a channel name")
                if c.lower() not in _CHANNELS:
                    tk.fail(
                        cl,
                        f"expected a channel name ({', '.join(_CHANNELS.values())}) for "
                        f"joint {name!r}, found {c!r}",
                    )
                cs.append(_CHANNELS[c.lower()])
            chans = tuple(cs)
            tok, line = tk.next("'JOINT', 'End Site' or '}'")
        channels.append(chans)
        while True:
            up = tok.upper()
            if up == "}":
                return
            if up == "JOINT":
                joint_body(j, line, depth + 1)
            elif up == "END":
                tk.keyword("Site")
                tk.keyword("{")
                tk.keyword("OFFSET")
                end_sites[j] = [tk.number(f"End Site OFFSET {a} of joint {name!r}") for a in "xyz"]
                tk.keyword("}")
            else:
                tk.fail(
                    line,
                    f"expected 'JOINT', 'End Site' or '}}' inside joint {name!r}, found {tok!r}",
                )
            tok, line = tk.next(f"'JOINT', 'End Site' or '}}' closing joint {name!r}")

    while True:
        tok, line = tk.next("'ROOT' or 'MOTION'")
        if tok.upper() == "ROOT":
            joint_body(-1, line)
        elif tok == "MOTION":
            break
        else:
            tk.fail(line, f"expected 'ROOT' or 'MOTION', found {tok!r}")
    if not names:
        tk.fail(line, "the HIERARCHY has no ROOT joint")

    n_ch = sum(map(len, channels))
    lines = tk.lines
    k = tk.motion_line  # index of the line after MOTION (0-based)

    def header(prefix: str) -> tuple[str, int]:
        nonlocal k
        while k < len(lines) and not lines[k].strip():
            k += 1
        if k >= len(lines):
            tk.fail(None, f"the file ends early; expected '{prefix} ...' after MOTION")
        text_line = lines[k].strip()
        k += 1
        if not text_line.lower().startswith(prefix.lower()):
            tk.fail(k, f"expected '{prefix} <number>', found {text_line[:40]!r}")
        return text_line[len(prefix) :].strip(), k

    value, ln = header("Frames:")
    frames_ln = ln
    try:
        n_frames = int(value)
    except ValueError:
        tk.fail(ln, f"expected 'Frames: <whole number>', found {lines[ln - 1].strip()[:40]!r}")
    if n_frames < 0:
        tk.fail(ln, f"negative frame count {_short(str(n_frames))}")
    if n_frames > MAX_FRAMES:
        tk.fail(
            ln,
            f"'Frames: {_short(str(n_frames))}' is more than the {MAX_FRAMES:,} frames a take "
            "may hold; split the take into shorter ones",
        )
    value, ln = header("Frame Time:")
    try:
        frame_time = float(value)
    except ValueError:
        tk.fail(ln, f"expected 'Frame Time: <seconds>', found {lines[ln - 1].strip()[:40]!r}")
    if not (frame_time > 0 and math.isfinite(frame_time)):
        tk.fail(ln, f"Frame Time must be a positive number of seconds, got {value}")

    held = sum(1 for n in range(k, len(lines)) if lines[n].strip())
    if n_frames > held:
        tk.fail(
            frames_ln,
            f"'Frames: {n_frames}' declares {n_frames} frames, found {held} motion lines in "
            "the file",
        )
    motion = np.zeros((n_frames, n_ch))
    f = 0
    for n in range(k, len(lines)):
        words = lines[n].split()
        if not words:
            continue
        if f >= n_frames:
            tk.fail(n + 1, f"more motion lines than 'Frames: {n_frames}' declares")
        if len(words) != n_ch:
            tk.fail(
                n + 1, f"frame {f} has {len(words)} values; the hierarchy declares {n_ch} channels"
            )
        try:
            motion[f] = [float(w) for w in words]
        except ValueError:
            bad = next(w for w in words if not _is_float(w))
            tk.fail(n + 1, f"frame {f}: expected numbers, found {_short(bad)!r}")
        if not np.all(np.isfinite(motion[f])):
            tk.fail(n + 1, f"frame {f} contains NaN or inf")
        f += 1
    if f < n_frames:
        tk.fail(len(lines), f"'Frames: {n_frames}' declares {n_frames} frames, found {f}")
    return Bvh(
        tuple(names),
        np.array(parents),
        np.array(offsets),
        tuple(channels),
        motion,
        frame_time,
        {j: np.array(v) for j, v in end_sites.items()},
    )


def _short(text: str, n: int = 40) -> str:
    """`text` cut to n characters for a message (a 400-digit number stays readable)."""
    return text if len(text) <= n else text[: n - 3] + "..."


def _is_float(w: str) -> bool:
    try:
        float(w)
    except ValueError:
        return False
    return True


def read_bvh(path: str | Path) -> Bvh:
    """Read and parse a .bvh file (UTF-8 or Latin-1 text)."""
    path = check_input_file(path, "BVH file")
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")
    return parse_bvh(text, source=str(path))


# ------------------------------------------------------------------------ to a Rig
def estimate_height(bvh: Bvh, up: str = "y") -> float:
    """The rest skeleton's vertical extent (heads and End Sites), in file units."""
    pts = np.concatenate([bvh.rest_heads(), bvh.rest_tails()])
    axis = 1 if up == "y" else 2
    return float(pts[:, axis].max() - pts[:, axis].min())


def bvh_to_rig(bvh: Bvh, *, scale="auto", up: str = "y", name: str = "") -> tuple[Rig, np.ndarray]:
    """A `Rig` (our frame, metres) and pose_world (F, J, 4, 4) for every frame.

    scale: metres per file unit, or "auto" (`HUMAN_HEIGHT_M` / the rest skeleton's height).
    up: "y" (BVH convention: Y up, the performer facing +Z at rest) or "z" (Z up, facing -Y, as
    Blender). Rest frames are world-aligned (identity rotations, converted for up="z").
    """
    if up not in ("y", "z"):
        raise ValueError(f"up must be 'y' or 'z', got {up!r}")
    if isinstance(scale, str):
        if scale != "auto":
            raise ValueError(
                f"scale must be a number (metres per BVH unit) or 'auto', got {scale!r}"
            )
        h = estimate_height(bvh, up)
        if not h > 0:
            raise ValueError(
                "cannot estimate the BVH scale: the rest skeleton has no height; "
                "pass scale=<metres per unit>"
            )
        scale = HUMAN_HEIGHT_M / h
    scale = float(scale)
    if not (scale > 0 and math.isfinite(scale)):
        raise ValueError(f"scale must be a positive number, got {scale}")
    C = BLENDER_TO_GNOCHI if up == "z" else np.eye(3)
    W = bvh.world_transforms()
    W[..., :3, :] = C @ W[..., :3, :]
    W[..., :3, 3] *= scale
    rest = np.tile(np.eye(4), (bvh.num_joints, 1, 1))
    rest[:, :3, :3] = C
    rest[:, :3, 3] = bvh.rest_heads() @ C.T * scale
    tails = bvh.rest_tails() @ C.T * scale
    rig = Rig(
        bvh.names,
        bvh.parents,
        rest,
        tails=tails,
        unit=1.0,
        name=name,
        meta={"bvh_scale_m_per_unit": scale, "up": up, "frame_time": bvh.frame_time},
    )
    return rig, W
