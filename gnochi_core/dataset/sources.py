"""Base-pair sources of a dataset build: procedural archetypes, BVH takes, Hi4D sequences.

A source turns its config section into **groups** (the unit of the train/test split: one
archetype seed group, one BVH take, one Hi4D sequence) and loads a slice of a group's base
pairs on demand, inside a worker. Both calls are deterministic.

    source.groups(options: dict, seed: int) -> list[dict]   # {"name", "archetype",
                                                            #  "base_pairs", "identity", "params"}
    source.load(group: dict, start: int, stop: int, body) -> list[tuple[Pose, Pose]]  # world

A loaded base pair may carry a third element, a dict of per-pair figures the build summary
averages (real-mode synth pairs: ``{"a_moved_deg"}``).

``name`` is unique in a dataset ("synth/hug/007", "bvh/take01", "hi4d/pair00/hug00");
``identity`` names what the group was made from (a synth seed, a take's files, a sequence
folder), so `gnochi dataset stats` can check that nothing made from the same material is
in both splits. ``params`` is JSON that `load` needs.

Configuration (see `gnochi_core.dataset.presets`):

- synth: ``{"archetypes": "all" | [names], "max_archetypes": k, "groups_per_archetype": g |
  "total_groups": G, "pairs_per_group": n, "real_fraction": f, "real_poses": folder}``.
  A share ``f`` of each archetype's groups (``round(f * count)`` over the cumulative counts, so
  ``round(f * G)`` in all) is made in real-pose mode (`synth.real_base`: person A is a captured
  frame of ``real_poses``, default the training set ``assets/poses_train/``; the benchmark set
  ``assets/poses_real/`` is refused). Such a group is "synth/<archetype>/real-NNN", with the
  archetype as its label and ``"real": true`` in its params.
- bvh: ``{"takes": [...] | None, "stride": s, "max_pairs_per_take": m}``. With ``takes: None``
  the environment variable ``GNOCHI_BVH_PAIRS`` is read: entries separated by ``os.pathsep``
  (``:`` on Linux and macOS), each ``A.bvh,B.bvh`` (the two people of one take, in one world
  frame), retargeted by `gnochi_core.dataset.bvh_pairs.import_bvh_pair`.
- hi4d: ``{"root": path | None, "stride": s, "max_frames_per_sequence": m}``. With
  ``root: None`` the environment variable ``GNOCHI_HI4D_ROOT`` is read. Every folder under the
  root that holds ``smpl/*.npz`` frames (Hi4D's ``pairNN/actionMM/smpl/``) is one sequence.
  Each frame file has ``global_orient (2, 3)``, ``body_pose (2, 69)`` and ``transl (2, 3)``
  (SMPL); betas are ignored, since both people use the build's body (docs/contracts.md, "Shape").
"""

from __future__ import annotations

import os
import re
import zlib
from pathlib import Path

import numpy as np

from gnochi_core.pose import Pose

__all__ = ["SynthSource", "BvhSource", "Hi4DSource", "SOURCES", "BVH_ENV", "HI4D_ENV", "group_seed"]

BVH_ENV = "GNOCHI_BVH_PAIRS"
HI4D_ENV = "GNOCHI_HI4D_ROOT"
#: SMPL's mean-shape pelvis at rest (m). Only a shift shared by both people of a Hi4D frame:
#: transl_ours = transl_smpl + SMPL_PELVIS - rest_pelvis_ours keeps each pelvis where it was.
SMPL_PELVIS = np.array([0.0, -0.24, 0.03])


def group_seed(seed: int, *parts) -> int:
    """A 63-bit seed for one group from the build seed and the group's identity."""
    words = [int(seed)] + [zlib.crc32(str(p).encode()) for p in parts]
    return int(np.random.SeedSequence(words).generate_state(1, np.uint64)[0]) & ((1 << 63) - 1)


# ------------------------------------------------------------------------------- synth
def _synth_module():
    try:
        from gnochi_core.synth import synthesizer as synth
    except ModuleNotFoundError as e:
        if e.name != "gnochi_core.synth.synthesizer":
            raise
        raise ValueError(
            "the synth source needs gnochi_core.synth.synthesizer, which is not "
            "installed in this checkout"
        ) from None
    return synth


class SynthSource:
    """Procedural base pairs of `gnochi_core.synth.synthesizer`, in (archetype, seed) groups."""

    name = "synth"

    def archetypes(self) -> list[str]:
        return list(_synth_module().archetype_names())

    def groups(self, options: dict, seed: int) -> list[dict]:
        names = options.get("archetypes", "all")
        known = self.archetypes()
        if names == "all":
            names = known
        unknown = sorted(set(names) - set(known))
        if unknown:
            raise ValueError(f"synth: unknown archetypes {unknown}; known: {', '.join(known)}")
        names = list(names)[: options.get("max_archetypes") or None]
        n = int(options.get("pairs_per_group", 0))
        if not names or n <= 0:
            return []
        if "total_groups" in options:
            total = int(options["total_groups"])
            per = [total // len(names) + (i < total % len(names)) for i in range(len(names))]
        else:
            per = [int(options.get("groups_per_archetype", 1))] * len(names)
        frac = float(options.get("real_fraction", 0.0))
        if not 0.0 <= frac <= 1.0:
            raise ValueError(f"synth: real_fraction must lie in [0, 1], got {frac!r}")
        cum = np.cumsum([0] + per)
        reals = [round(frac * cum[i + 1]) - round(frac * cum[i]) for i in range(len(per))]
        poses = _real_pose_params(options) if any(reals) else {}
        out = []
        for name, g_count, r_count in zip(names, per, reals, strict=True):
            for g in range(r_count):
                s = group_seed(seed, "synth", name, "real", g)
                out.append(
                    {
                        "name": f"synth/{name}/real-{g:03d}",
                        "archetype": name,
                        "base_pairs": n,
                        "identity": f"synth:{name}:{s}:real",
                        "params": {"archetype": name, "seed": s, "n": n, "real": True, **poses},
                    }
                )
            for g in range(g_count - r_count):
                s = group_seed(seed, "synth", name, g)
                out.append(
                    {
                        "name": f"synth/{name}/{g:03d}",
                        "archetype": name,
                        "base_pairs": n,
                        "identity": f"synth:{name}:{s}",
                        "params": {"archetype": name, "seed": s, "n": n},
                    }
                )
        return out

    def load(self, group: dict, start: int, stop: int, body) -> list[tuple[Pose, Pose]]:
        """The group's pairs [start:stop]; fewer when the synthesizer rejected too many."""
        p = group["params"]
        if p.get("real"):
            from gnochi_core.synth.real_base import synthesize_real

            pairs = synthesize_real(
                p["archetype"], n=p["n"], seed=p["seed"], body=body, poses=p.get("poses")
            )
            return [
                (pr.a, pr.b, {"a_moved_deg": pr.meta["a_moved_deg"]}) for pr in pairs[start:stop]
            ]
        pairs = _synth_module().synthesize(p["archetype"], n=p["n"], seed=p["seed"], body=body)
        return [(pr.a, pr.b) for pr in pairs[start:stop]]


def _real_pose_params(options: dict) -> dict:
    """{"poses": folder or None (the training set), "poses_sha": digest of its frames}: the
    real pose set of real-mode groups, refusing the benchmark set."""
    import hashlib

    from gnochi_core.io.real_poses import REAL_POSES_DIR, real_pose_names
    from gnochi_core.synth.real_base import TRAIN_POSES_DIR

    folder = options.get("real_poses")
    path = Path(folder).expanduser().resolve() if folder else TRAIN_POSES_DIR
    if path == REAL_POSES_DIR.resolve():
        raise ValueError(
            f"synth: real_poses {path} is the benchmark set (held out); use the training set"
        )
    names = real_pose_names(path) if path.is_dir() else []
    if not names:
        raise ValueError(
            f"synth: real_fraction needs real poses, but {path} holds none (SS_TT_fK.json); "
            "set synth.real_poses to a gnochi-real-poses/1 folder"
        )
    h = hashlib.sha256()
    for n in names:
        h.update(n.encode() + b"\0" + (path / f"{n}.json").read_bytes())
    return {"poses": str(path) if folder else None, "poses_sha": h.hexdigest()[:16]}


# --------------------------------------------------------------------------------- bvh
def _bvh_takes(options: dict) -> list[tuple[str, str]]:
    takes = options.get("takes")
    if takes is None:
        raw = os.environ.get(BVH_ENV, "").strip()
        takes = [t for t in raw.split(os.pathsep) if t.strip()] if raw else []
    out = []
    for t in takes:
        parts = [s.strip() for s in (t.split(",") if isinstance(t, str) else t)]
        if len(parts) != 2 or not all(parts):
            raise ValueError(
                f"bvh take {t!r}: give the two people's files as 'A.bvh,B.bvh' "
                f"(in ${BVH_ENV}, entries are separated by {os.pathsep!r})"
            )
        for f in parts:
            if not Path(f).expanduser().is_file():
                raise FileNotFoundError(f"bvh take: file not found: {f}")
        out.append(
            (str(Path(parts[0]).expanduser().resolve()), str(Path(parts[1]).expanduser().resolve()))
        )
    return out


def _unique_names(stems: list[str]) -> list[str]:
    seen: dict[str, int] = {}
    out = []
    for s in stems:
        k = seen.get(s, 0)
        seen[s] = k + 1
        out.append(s if k == 0 else f"{s}~{k}")
    return out


def _bvh_candidates(a: str, b: str, stride: int) -> int:
    """How many of A's frames (every `stride`-th) have a B frame at the same time."""
    from gnochi_core.io.bvh import read_bvh

    ba, bb = read_bvh(a), read_bvh(b)
    fa = np.arange(0, ba.num_frames, stride)
    fb = np.rint(fa * ba.frame_time / bb.frame_time).astype(np.int64)
    return int(np.count_nonzero(fb < bb.num_frames))


class BvhSource:
    """Two-person BVH takes (`gnochi_core.dataset.bvh_pairs`), one group per take.

    A take's base pairs are every ``stride``-th frame (at most ``max_pairs_per_take``), with no
    contact test here: the builder keeps only base pairs in contact (paper 3.1's selection)."""

    name = "bvh"

    def groups(self, options: dict, seed: int) -> list[dict]:
        del seed  # takes are data, not random
        takes = _bvh_takes(options)
        stride = max(int(options.get("stride", 1)), 1)
        cap = options.get("max_pairs_per_take")
        stems = _unique_names(
            [re.sub(r"[^A-Za-z0-9_.+-]+", "_", f"{Path(a).stem}+{Path(b).stem}") for a, b in takes]
        )
        out = []
        for (a, b), stem in zip(takes, stems, strict=True):
            n = _bvh_candidates(a, b, stride)
            n = min(n, int(cap)) if cap else n
            out.append(
                {
                    "name": f"bvh/{stem}",
                    "archetype": "bvh",
                    "base_pairs": n,
                    "identity": f"bvh:{a}|{b}",
                    "params": {"a": a, "b": b, "stride": stride},
                }
            )
        return out

    def load(self, group: dict, start: int, stop: int, body) -> list[tuple[Pose, Pose]]:
        from gnochi_core.dataset.bvh_pairs import import_bvh_pair

        p = group["params"]
        pairs = import_bvh_pair(
            p["a"],
            p["b"],
            body,
            contact_threshold=None,
            subsample=p["stride"],
            start=start * p["stride"],
            max_pairs=stop - start,
        )
        return [(pr.a, pr.b) for pr in pairs]


# -------------------------------------------------------------------------------- hi4d
def _hi4d_root(options: dict) -> Path | None:
    root = options.get("root")
    if root is None:
        root = os.environ.get(HI4D_ENV, "").strip()
    if not root:
        return None
    path = Path(root).expanduser()
    if not path.is_dir():
        raise FileNotFoundError(
            f"Hi4D root {path} is not a folder (set {HI4D_ENV} or hi4d.root "
            "to the folder that holds pairNN/actionMM/smpl/)"
        )
    return path.resolve()


def _hi4d_frames(seq: Path) -> list[Path]:
    return sorted((seq / "smpl").glob("*.npz"))


def hi4d_frame_poses(path: Path, rest_pelvis) -> tuple[Pose, Pose]:
    """One Hi4D SMPL frame file -> the two people's poses on our body (world)."""
    with np.load(path, allow_pickle=False) as z:
        try:
            go, bp, tr = z["global_orient"], z["body_pose"], z["transl"]
        except KeyError as e:
            raise ValueError(
                f"{path}: a Hi4D SMPL frame needs global_orient, body_pose and transl; missing {e}"
            ) from None
    go = np.asarray(go, dtype=np.float64).reshape(2, 3)
    bp = np.asarray(bp, dtype=np.float64).reshape(2, -1)
    if bp.shape[1] not in (63, 69):
        raise ValueError(f"{path}: body_pose must hold 21 or 23 joints x 3, got {bp.shape[1]}")
    aa = np.zeros((2, 24, 3))
    aa[:, 0] = go
    aa[:, 1 : 1 + bp.shape[1] // 3] = bp.reshape(2, -1, 3)
    shift = SMPL_PELVIS - np.asarray(rest_pelvis, dtype=np.float64)
    tr = np.asarray(tr, dtype=np.float64).reshape(2, 3) + shift
    return Pose(aa[0], tr[0]), Pose(aa[1], tr[1])


class Hi4DSource:
    """Hi4D sequences (licensed; user-supplied): one group per ``pairNN/actionMM``."""

    name = "hi4d"

    def groups(self, options: dict, seed: int) -> list[dict]:
        del seed
        root = _hi4d_root(options)
        if root is None:
            return []
        stride = max(int(options.get("stride", 1)), 1)
        cap = options.get("max_frames_per_sequence")
        out = []
        for smpl_dir in sorted(root.glob("**/smpl")):
            seq = smpl_dir.parent
            frames = _hi4d_frames(seq)[::stride][: cap or None]
            if not frames:
                continue
            rel = seq.relative_to(root).as_posix()
            action = re.sub(r"\d+$", "", seq.name) or seq.name
            out.append(
                {
                    "name": f"hi4d/{rel}",
                    "archetype": action,
                    "base_pairs": len(frames),
                    "identity": f"hi4d:{rel}",
                    "params": {
                        "root": str(root),
                        "frames": [f.name for f in frames],
                        "sequence": rel,
                    },
                }
            )
        return out

    def load(self, group: dict, start: int, stop: int, body) -> list[tuple[Pose, Pose]]:
        p = group["params"]
        seq = Path(p["root"]) / p["sequence"] / "smpl"
        rest_pelvis = body.rest_joints()[0]
        return [hi4d_frame_poses(seq / f, rest_pelvis) for f in p["frames"][start:stop]]


#: Built-in sources by config key.
SOURCES = {"synth": SynthSource(), "bvh": BvhSource(), "hi4d": Hi4DSource()}
