"""Two-person BVH takes as base pairs: retarget both performers onto our body, keep the
frames in close contact, subsample, and write a pairs folder.

The two files of one take must share one world frame (CMU subjects 18/19, 20/21 and 22/23
were captured together). Both performers go through the same scale and up axis; their root
trajectories share one ground scale (the mean of their leg-length ratios to our body), so their
relative placement is kept, while each one's height is scaled by their own leg ratio, so both
keep their feet on the floor.

Contact: a frame is kept when the two posed meshes come within ``contact_threshold`` metres.
With the exact check available (`gnochi_core.collision.metrics.check.check_pair`) it decides the
frames that the cheap bound cannot; otherwise the distance is the nearest vertex-to-vertex
distance (an upper bound on the surface distance, within about half an edge).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from gnochi_core.collision.metrics.check import CONTACT_M
from gnochi_core.io.bvh import HUMAN_HEIGHT_M, estimate_height
from gnochi_core.io.bvh_pose import as_body, bvh_rig, import_bvh, load_take, pose_body_name
from gnochi_core.io.pairs_folder import plan_pairs_dir, write_pairs_dir
from gnochi_core.pose import Pair, Pose
from gnochi_core.rig.retarget import Retargeter
from gnochi_core.util.outputs import same_file

__all__ = ["import_bvh", "import_bvh_pair", "import_bvh_pair_to_dir", "nearest_vertex_distance"]

log = logging.getLogger(__name__)

#: Takes whose differing frame counts were already logged in this process.
_NOTED: set = set()


def nearest_vertex_distance(
    va: np.ndarray, vb: np.ndarray, margin: float = 0.05, *, method: str = "auto", chunk: int = 2048
) -> float:
    """The smallest distance between a vertex of `va` (N, 3) and one of `vb` (M, 3), in metres.

    Exact when it is <= margin; np.inf when every pair is farther than `margin`. Only vertices
    inside the other set's bounding box grown by `margin` are compared. method: "kdtree"
    (scipy's cKDTree), "numpy" (brute force in chunks of `chunk` rows) or "auto" (the k-d tree
    when scipy is importable).
    """
    va, vb = np.asarray(va, dtype=np.float64), np.asarray(vb, dtype=np.float64)
    a = va[np.all((va >= vb.min(0) - margin) & (va <= vb.max(0) + margin), axis=1)]
    b = vb[np.all((vb >= va.min(0) - margin) & (vb <= va.max(0) + margin), axis=1)]
    if len(a) == 0 or len(b) == 0:
        return float("inf")
    if method not in ("auto", "kdtree", "numpy"):
        raise ValueError(f"method must be 'auto', 'kdtree' or 'numpy', got {method!r}")
    cKDTree = None
    if method != "numpy":
        try:
            from scipy.spatial import cKDTree
        except ImportError:
            if method == "kdtree":
                raise
    if cKDTree is None:
        best = np.inf
        bb = np.sum(b * b, axis=1)
        for i in range(0, len(a), chunk):
            x = a[i : i + chunk]
            d2 = np.sum(x * x, axis=1)[:, None] + bb[None, :] - 2.0 * x @ b.T
            best = min(best, float(d2.min()))
        d = float(np.sqrt(max(best, 0.0)))
    else:
        d = float(cKDTree(b).query(a, k=1, distance_upper_bound=margin)[0].min())
    return d if d <= margin else float("inf")


def _exact_check():
    try:
        from gnochi_core.collision.metrics.check import check_pair
    except ImportError:
        return None
    return check_pair


def check_two_files(path_a, path_b) -> None:
    """ValueError when the two performers' files are one file (or byte-identical copies)."""
    path_a, path_b = Path(path_a), Path(path_b)
    same = same_file(path_a, path_b)
    if not same and path_a.is_file() and path_b.is_file():
        sa, sb = path_a.stat().st_size, path_b.stat().st_size
        same = sa == sb and path_a.read_bytes() == path_b.read_bytes()
    if same:
        raise ValueError(
            f"{path_a} and {path_b} are the same take: a pair needs the two performers' "
            "files of one take (e.g. CMU 18_01.bvh and 19_01.bvh)"
        )


def _frames_note(path_a, path_b, bvh_a, bvh_b, fa, fb) -> str:
    """One line on frame counts that differ: which frames of each file the pairs use."""
    head = f"{path_a.name} has {bvh_a.num_frames} frames and {path_b.name} has {bvh_b.num_frames}"
    if len(fa) == 0:
        return f"{head}: no frame of {path_a.name} has a frame of {path_b.name} at its time"
    return (
        f"{head}: the pairs use {path_a.name} frames {fa[0]}-{fa[-1]} with "
        f"{path_b.name} frames {fb[0]}-{fb[-1]} (nearest in time); the rest of the longer "
        "take is not used"
    )


def _import(
    path_a,
    path_b,
    body,
    *,
    mapping_a,
    mapping_b,
    scale,
    up,
    contact_threshold,
    subsample,
    max_pairs,
    start,
    take,
    group,
    exact,
    body_name,
    batch,
):
    path_a, path_b = Path(path_a), Path(path_b)
    if int(subsample) < 1:
        raise ValueError(f"subsample must be a frame stride >= 1, got {subsample}")
    if max_pairs is not None and int(max_pairs) < 0:
        raise ValueError(f"max_pairs must be >= 0 (0 keeps no pairs), got {max_pairs}")
    check_two_files(path_a, path_b)
    body = as_body(body)
    bvh_a, bvh_b = load_take(path_a), load_take(path_b)
    if scale == "auto":  # one scale for the shared world frame
        scale = HUMAN_HEIGHT_M / (0.5 * (estimate_height(bvh_a, up) + estimate_height(bvh_b, up)))
    rig_a, W_a, preset_a, map_a = bvh_rig(
        bvh_a, source=path_a, mapping=mapping_a, scale=scale, up=up
    )
    rig_b, W_b, preset_b, map_b = bvh_rig(
        bvh_b, source=path_b, mapping=mapping_b, scale=scale, up=up
    )
    presets, maps = [preset_a, preset_b], [map_a, map_b]
    r_a = Retargeter(rig_a, maps[0], body)
    r_b = Retargeter(rig_b, maps[1], body)
    g = 0.5 * (r_a.scale + r_b.scale)
    r_a = Retargeter(rig_a, maps[0], body, ground_scale=g)
    r_b = Retargeter(rig_b, maps[1], body, ground_scale=g)

    # Frames of A, with B's frame nearest in time
    fa = np.arange(int(start), bvh_a.num_frames, int(subsample))
    fb = np.rint(fa * bvh_a.frame_time / bvh_b.frame_time).astype(np.int64)
    ok = fb < bvh_b.num_frames
    fa, fb = fa[ok], fb[ok]
    if bvh_a.num_frames != bvh_b.num_frames and (path_a, path_b) not in _NOTED:
        _NOTED.add((path_a, path_b))  # once per take and process, not once per shard
        log.warning("%s", _frames_note(path_a, path_b, bvh_a, bvh_b, fa, fb))
    if abs(bvh_a.frame_time - bvh_b.frame_time) > 1e-9:
        log.warning(
            "%s and %s have different frame times (%g s, %g s); matching frames by time",
            path_a.name,
            path_b.name,
            bvh_a.frame_time,
            bvh_b.frame_time,
        )
    take = take or f"{path_a.stem}+{path_b.stem}"
    group = group or take
    name = pose_body_name(body, body_name)
    if exact not in ("auto", True, False):
        raise ValueError(f"exact must be 'auto', True or False, got {exact!r}")
    check = _exact_check() if exact in ("auto", True) else None
    if exact is True and check is None:
        raise ValueError(
            "exact=True needs gnochi_core.collision.metrics.check.check_pair, which is "
            "not available; pass exact='auto' or False"
        )
    thr = None if contact_threshold is None else float(contact_threshold)
    pairs: list[Pair] = []
    limit = None if max_pairs is None else int(max_pairs)
    for i in range(0, len(fa) if limit != 0 else 0, int(batch)):
        sa, sb = fa[i : i + batch], fb[i : i + batch]
        aa_a, t_a = r_a.to_smpl(W_a[sa])
        aa_b, t_b = r_b.to_smpl(W_b[sb])
        if thr is not None:
            va = body.forward(aa_a, t_a).vertices
            vb = body.forward(aa_b, t_b).vertices
        for k in range(len(sa)):
            pa = Pose(aa_a[k], t_a[k], name)
            pb = Pose(aa_b[k], t_b[k], name)
            meta = {
                "source": "bvh",
                "take": take,
                "group": group,
                "frame": int(sa[k]),
                "frame_b": int(sb[k]),
                "time_s": float(sa[k] * bvh_a.frame_time),
                "files": [path_a.name, path_b.name],
            }
            if thr is not None:
                d = nearest_vertex_distance(va[k], vb[k], margin=thr + 0.05)
                if check is not None and d > thr and np.isfinite(d):
                    res = check(body, pa, pb)
                    d = float(res["min_distance_m"])
                    if res.get("inter_cm3", 0.0) > 0:
                        d = min(d, 0.0)
                if d > thr:
                    continue
                meta["min_distance_m"] = float(d)
            pairs.append(Pair(pa, pb, name, meta))
            if limit is not None and len(pairs) >= limit:
                break
        if limit is not None and len(pairs) >= limit:
            break
    stats = {
        "source": "bvh",
        "take": take,
        "group": group,
        "files": [str(path_a), str(path_b)],
        "presets": presets,
        "mappings": [r_a.mapping, r_b.mapping],
        "frames": [bvh_a.num_frames, bvh_b.num_frames],
        "frame_time": [bvh_a.frame_time, bvh_b.frame_time],
        "candidates": int(len(fa)),
        "frames_used": {
            "a": [int(fa[0]), int(fa[-1])] if len(fa) else [],
            "b": [int(fb[0]), int(fb[-1])] if len(fb) else [],
        },
        "subsample": int(subsample),
        "start": int(start),
        "contact_threshold_m": thr,
        "exact_check": check is not None,
        "bvh_scale_m_per_unit": float(scale),
        "ground_scale": g,
        "leg_ratios": [r_a.scale, r_b.scale],
        "body": name,
    }
    return pairs, stats


def import_bvh_pair(
    path_a,
    path_b,
    body,
    *,
    mapping_a=None,
    mapping_b=None,
    scale="auto",
    up="y",
    contact_threshold=CONTACT_M,
    subsample=10,
    max_pairs=None,
    start=0,
    take=None,
    group=None,
    exact="auto",
    body_name=None,
    batch=64,
) -> list[Pair]:
    """The two BVH files of one take -> world-space Pairs (a = first file, b = second).

    body: a Body, BodyData or body spec ("open", a path). mapping_a / mapping_b: bone maps or
    None to detect. scale: metres per BVH unit or "auto" (one scale for both files). up: "y" or
    "z" (see `bvh_to_rig`). contact_threshold: metres, or None to keep every frame. subsample:
    frame stride over A's frames from `start` (B's frame is the one nearest in time).
    max_pairs: stop after this many kept pairs (0: none). exact: "auto" (use the exact check when
    importable), True (require it) or False (vertex distance only). Each pair's meta holds
    {source: "bvh", take, group, frame, frame_b, time_s, files, min_distance_m}; `group` (the
    take by default) keeps a take's frames on one side of the train/test split.
    """
    return _import(
        path_a,
        path_b,
        body,
        mapping_a=mapping_a,
        mapping_b=mapping_b,
        scale=scale,
        up=up,
        contact_threshold=contact_threshold,
        subsample=subsample,
        max_pairs=max_pairs,
        start=start,
        take=take,
        group=group,
        exact=exact,
        body_name=body_name,
        batch=batch,
    )[0]


def import_bvh_pair_to_dir(
    path_a, path_b, out_dir, body, *, overwrite: bool = False, **kwargs
) -> dict:
    """`import_bvh_pair`, then `write_pairs_dir`; returns the manifest (what the CLI's
    ``gnochi pairs import-bvh A B --out D`` prints with --json). Takes the same keywords.

    out_dir is checked first (`plan_pairs_dir`: new, empty, or an earlier pairs folder, replaced
    only with `overwrite`); a take that gives no pairs is a ValueError and writes nothing."""
    check_two_files(path_a, path_b)
    if kwargs.get("max_pairs") == 0:
        raise ValueError("max_pairs=0 keeps no pairs: nothing to write")
    plan = plan_pairs_dir(
        out_dir, overwrite=overwrite, inputs=(path_a, path_b), verb="pairs import-bvh"
    )
    pairs, stats = _import(path_a, path_b, body, **{**_DEFAULTS, **kwargs})
    if not pairs:
        thr = stats["contact_threshold_m"]
        why = (
            f"in none of the {stats['candidates']} frames compared (a stride of "
            f"{stats['subsample']}) are the two performers within {thr:g} m"
            if thr is not None and stats["candidates"]
            else f"it has no frames to compare ({stats['candidates']} candidates)"
        )
        raise ValueError(
            f"{Path(path_a).name} + {Path(path_b).name} gave no pairs: {why}; nothing was "
            f"written to {out_dir}"
        )
    stats["kept"] = len(pairs)
    stats["kept_frames"] = [p.meta["frame"] for p in pairs]
    return write_pairs_dir(out_dir, pairs, stats, plan=plan)


_DEFAULTS = dict(
    mapping_a=None,
    mapping_b=None,
    scale="auto",
    up="y",
    contact_threshold=CONTACT_M,
    subsample=10,
    max_pairs=None,
    start=0,
    take=None,
    group=None,
    exact="auto",
    body_name=None,
    batch=64,
)
