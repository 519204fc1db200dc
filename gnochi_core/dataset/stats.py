"""`gnochi dataset stats D`: counts, split hygiene and contact figures of a built dataset.

`dataset_stats(folder)` returns the keys that docs/contracts.md lists: ``pairs, groups,
train_pairs, test_pairs, train_groups, test_groups, shared_groups, contact_rate,
inter_cm3_mean, inter_cm3_max, per_source``. Group counts include only the groups that hold at least one stored pair.
``shared_groups`` counts the group *identities* that have pairs in both splits. An identity
is what the group was made from: a synth seed, a BVH take's files, a Hi4D sequence. It
is 0 for a build without leaks, even if two groups had been made from the same material
under different names. It comes from the stored arrays, not from a list of splits.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gnochi_core.collision.metrics.check import CONTACT_M
from gnochi_core.io.dataset_folder import load_dataset

__all__ = ["dataset_stats"]


def dataset_stats(folder: str | Path, verify: bool = False) -> dict:
    """Statistics of the dataset in `folder` (verify: check every shard's sha256)."""
    ds = load_dataset(folder, verify=verify)
    m = ds.manifest
    info = [m["groups"][n] for n in ds.group_names]
    split = np.array([g["split"] for g in info]) if info else np.zeros(0, dtype="<U5")
    source = np.array([g.get("source", "unknown") for g in info]) if info else np.zeros(0, "<U1")
    arche = np.array([g.get("archetype", "") for g in info]) if info else np.zeros(0, "<U1")
    ident = [g.get("identity", n) for g, n in zip(info, ds.group_names, strict=True)]
    gi = ds["group"].astype(np.int64)
    inter = ds["inter_cm3"]
    dist = ds["min_distance_m"]
    n = len(ds)
    psplit = split[gi] if n else np.zeros(0, dtype=split.dtype)
    present = np.unique(gi)
    train_g = {int(g) for g in present if split[g] == "train"}
    test_g = {int(g) for g in present if split[g] == "test"}
    id_train = {ident[g] for g in train_g}
    id_test = {ident[g] for g in test_g}
    per_source: dict = {}
    for s in sorted(set(source[present].tolist())) if n else []:
        sel = source[gi] == s
        gs = np.unique(gi[sel])
        per_arch = {}
        for a in sorted(set(arche[gs].tolist())):
            asel = sel & (arche[gi] == a)
            per_arch[a] = {"pairs": int(asel.sum()), "groups": int(len(np.unique(gi[asel])))}
        per_source[s] = {
            "pairs": int(sel.sum()),
            "groups": int(len(gs)),
            "train_pairs": int((sel & (psplit == "train")).sum()),
            "test_pairs": int((sel & (psplit == "test")).sum()),
            "base_pairs_stored": int((sel & (ds["variant"] == 0)).sum()),
            "per_archetype": per_arch,
        }
    contact = (dist <= CONTACT_M) | (inter > 0)
    return {
        "pairs": n,
        "groups": len(train_g) + len(test_g),
        "train_pairs": int((psplit == "train").sum()),
        "test_pairs": int((psplit == "test").sum()),
        "train_groups": len(train_g),
        "test_groups": len(test_g),
        "shared_groups": len(id_train & id_test),
        "contact_rate": float(contact.mean()) if n else 0.0,
        "inter_cm3_mean": float(inter.mean()) if n else 0.0,
        "inter_cm3_max": float(inter.max()) if n else 0.0,
        "min_distance_m_max": float(dist.max()) if n else 0.0,
        "variants": {
            "base": int((ds["variant"] == 0).sum()),
            "augmented": int((ds["variant"] > 0).sum()),
        },
        "per_source": per_source,
        "preset": m.get("preset"),
        "seed": m.get("seed"),
        "planned_groups": len(m["groups"]),
        "shards": len(m["shards"]),
        "build": {
            k: m.get("summary", {}).get(k)
            for k in ("attempted", "kept_rate", "rejected", "inter_before_cm3", "inter_after_cm3")
        },
    }
