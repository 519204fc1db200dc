"""One shard of a dataset build: its base pairs through `augment.augment_item`, with stats.

    arrays, stats = build_shard(spec, group, start, stop)

A worker loads the body once, loads its slice of base pairs from the source, and runs
`augment.augment_item` on each base pair (variant 0, if ``include_base``) and on each of its
``variants`` augmented copies. Each item draws from its own generator (seeded by the seed,
the group name's CRC32, the base index and the variant). Shard content therefore does not
depend on the backend, the number of workers or the order they run in. Workers run
single-threaded (`THREAD_ENV`: ``OMP_NUM_THREADS=1`` and friends), so their floating point
is the same everywhere.

`new_stats` is the shape of a shard's statistics; the build summary merges them.
"""

from __future__ import annotations

import math
import time
import zlib

import numpy as np

from gnochi_core.dataset.augment import REJECT_REASONS, augment_item, is_apart, item_rng
from gnochi_core.dataset.label_hold import contact_hold, label_realized
from gnochi_core.dataset.plan import WorkerSpec
from gnochi_core.io.dataset_folder import SHARD_KEYS

__all__ = ["THREAD_ENV", "build_shard", "new_stats", "worker_body"]

#: Workers compute single-threaded: no oversubscription, and the same floating point everywhere.
THREAD_ENV = {
    k: "1"
    for k in (
        "OMP_NUM_THREADS",
        "OPENBLAS_NUM_THREADS",
        "MKL_NUM_THREADS",
        "VECLIB_MAXIMUM_THREADS",
        "NUMEXPR_NUM_THREADS",
        "IGL_NUM_THREADS",
    )
}


_BODIES: dict = {}


def worker_body(spec: str):
    """The worker's body, loaded once per process."""
    if spec not in _BODIES:
        from gnochi_core.body.model import Body
        from gnochi_core.body.registry import load_body_data

        _BODIES[spec] = Body(load_body_data(spec))
    return _BODIES[spec]


def new_stats() -> dict:
    def acc():
        return {"n": 0, "sum": 0.0, "max": 0.0, "positive": 0}

    return {
        "base_pairs": 0,
        "base_missing": 0,
        "base_no_contact": 0,
        "attempted": 0,
        "kept": 0,
        "resolved": 0,
        "contact": 0,
        "rejected": dict.fromkeys(REJECT_REASONS, 0),
        "inter_before_cm3": acc(),
        "inter_after_cm3": acc(),
        "inter_kept_cm3": acc(),
        "a_moved_deg": acc(),  # real-mode synth base pairs: how far A moved from its frame
        # stored pairs of labelled groups, and those that make the label's declared contacts
        # (variant 0: base pairs)
        "label_checked": {"base": 0, "variants": 0},
        "label_realized": {"base": 0, "variants": 0},
        "seconds": {"load": 0.0, "perturb": 0.0, "check": 0.0, "resolve": 0.0},
    }


def _acc(a: dict, x: float) -> None:
    if math.isfinite(x):
        a["n"] += 1
        a["sum"] += x
        a["max"] = max(a["max"], x)
        a["positive"] += x > 0


def build_shard(spec: WorkerSpec, group: dict, start: int, stop: int, report=None):
    """Run one shard. Returns (arrays: dict of SHARD_KEYS, stats: dict). Deterministic."""
    body = worker_body(spec.body)
    stats = new_stats()
    t = time.process_time()
    base = spec.sources[group["source"]].load(group, start, stop, body)
    stats["seconds"]["load"] = time.process_time() - t
    if len(base) > stop - start:
        raise ValueError(
            f"source {group['source']!r} gave {len(base)} base pairs for "
            f"{group['name']}[{start}:{stop}]"
        )
    first = 0 if spec.include_base else 1
    stats["base_missing"] = (stop - start) - len(base)  # a synthesizer may give up on some
    if report is not None and stats["base_missing"]:
        report(stats["base_missing"] * (spec.variants + 1 - first))
    gkey = zlib.crc32(group["name"].encode())
    label = group.get("archetype") if group.get("source") == "synth" else None
    rows = {k: [] for k in SHARD_KEYS}
    for i, (a, b, *info) in enumerate(base):
        stats["base_pairs"] += 1
        if info and "a_moved_deg" in info[0]:
            _acc(stats["a_moved_deg"], float(info[0]["a_moved_deg"]))
        t = time.process_time()
        base_check = (spec.stages.screen or spec.stages.check)(body, a, b)
        stats["seconds"]["check"] += time.process_time() - t
        if spec.base_max_distance_m is not None and is_apart(base_check, spec.base_max_distance_m):
            stats["base_no_contact"] += 1
            if report is not None:
                report(spec.variants + 1 - first)
            continue
        hold = None
        if label is not None and spec.hold_contacts:
            hold = contact_hold(body, a, b, label)[0]
        for v in range(first, spec.variants + 1):
            rng = None if v == 0 else item_rng(spec.seed, gkey, start + i, v)
            res = augment_item(
                body,
                a,
                b,
                rng,
                spec.noise,
                spec.stages,
                spec.filter,
                before=base_check if v == 0 else None,
                hold=hold,
            )
            stats["attempted"] += 1
            for k, s in res.seconds.items():
                stats["seconds"][k] += s
            if res.reason in ("projection_failed", "resolve_failed"):
                stats["rejected"][res.reason] += 1
            else:
                _acc(stats["inter_before_cm3"], res.inter_before)
                _acc(stats["inter_after_cm3"], res.inter_after)
                stats["resolved"] += res.resolved
                stats["contact"] += res.contact
                if res.kept:
                    realized = True
                    if label is not None:
                        realized = bool(label_realized(body, res.a, res.b, label)["realized"])
                        which = "base" if v == 0 else "variants"
                        stats["label_checked"][which] += 1
                        stats["label_realized"][which] += realized
                    stats["kept"] += 1
                    _acc(stats["inter_kept_cm3"], res.inter_after)
                    for k, val in (
                        ("a_axis_angle", res.a.axis_angle),
                        ("a_transl", res.a.transl),
                        ("b_axis_angle", res.b.axis_angle),
                        ("b_transl", res.b.transl),
                        ("group", group["index"]),
                        ("variant", v),
                        ("inter_cm3", res.inter_after),
                        ("min_distance_m", res.min_distance_m),
                        ("label_realized", realized),
                    ):
                        rows[k].append(val)
                else:
                    stats["rejected"][res.reason] += 1
            if report is not None:
                report(1)
    shapes = {"a_axis_angle": (24, 3), "b_axis_angle": (24, 3), "a_transl": (3,), "b_transl": (3,)}
    arrays = {
        k: (np.asarray(v, dtype=np.float64) if v else np.zeros((0,) + shapes.get(k, ())))
        for k, v in rows.items()
    }
    for k in ("group", "variant"):
        arrays[k] = arrays[k].astype(np.int32)
    arrays["label_realized"] = arrays["label_realized"].astype(bool)
    return arrays, stats
