"""Markdown tables of a built dataset, as docs/dataset.md shows them: the summary row, and per
archetype the counts, rejections and CPU seconds per item of each stage (from the shards'
progress records). With two folders, the CPU of the second against the first, per stage.

    python scripts/dataset_table.py data/default
    python scripts/dataset_table.py data/default --against data/default_old
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

STAGES = ("load", "check", "resolve")


def per_archetype(folder: Path) -> dict:
    """{archetype: {groups, items, kept, resolved, no_contact, intersecting, <stage> CPU s,
    label_<base|variants>_<checked|realized>}} (label counts: stored pairs of labelled groups,
    and those that make the label's declared contacts)."""
    man = json.loads((folder / "manifest.json").read_text())
    rows: dict = defaultdict(lambda: defaultdict(float))
    for shard in man["shards"]:
        rec = json.loads((folder / "progress" / f"{Path(shard['file']).stem}.json").read_text())
        st, arch = rec["stats"], man["groups"][rec["group"]].get("archetype") or rec["group"]
        r = rows[arch]
        r["groups"] += 1
        r["items"] += st["attempted"]
        r["kept"] += st["kept"]
        r["resolved"] += st["resolved"]
        for why in ("no_contact", "intersecting"):
            r[why] += st["rejected"][why]
        for k in STAGES:
            r[k] += st["seconds"][k]
        for what in ("checked", "realized"):
            for which, n in st.get(f"label_{what}", {}).items():
                r[f"label_{which}_{what}"] += n
    return {k: dict(v) for k, v in sorted(rows.items())}


def summary_table(folder: Path) -> str:
    s = json.loads((folder / "manifest.json").read_text())["summary"]
    ib, ia = s["inter_before_cm3"], s["inter_after_cm3"]
    return "\n".join(
        [
            "| pairs | train / test pairs | groups train / test | wall time | kept | contact | "
            "Inter before → after resolve (mean) | CPU s (synth, check, resolve) |",
            "|---:|---:|---:|---:|---:|---:|---|---|",
            f"| **{s['pairs']:,}** | {s['train_pairs']:,} / {s['test_pairs']:,} | "
            f"{s['train_groups']} / {s['test_groups']} | **{s['wall_seconds'] / 60:.1f} min** "
            f"({s['wall_seconds']:,.0f} s) | {s['kept_rate']:.1%} of {s['attempted']:,} | "
            f"{s['contact_rate']:.0%} | {ib['mean']:.1f} → {ia['mean']:.2f} cm³ "
            f"({ib['positive_rate']:.0%} → {ia['positive_rate']:.1%} of items intersecting) | "
            + ", ".join(f"{s['stage_cpu_seconds'][k]:,.0f}" for k in STAGES)
            + " |",
        ]
    )


def _share(r: dict, which: str) -> str:
    n = r.get(f"label_{which}_checked", 0)
    return f"{r.get(f'label_{which}_realized', 0) / n:.0%}" if n else "-"


def archetype_table(rows: dict) -> str:
    out = [
        "| archetype | groups | items | kept | kept % | resolved | no contact | intersecting | "
        "label realized: base, variants | CPU s / item (synth, check, resolve) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---|---|",
    ]
    total: dict = defaultdict(float)
    for arch, r in list(rows.items()) + [("**all**", None)]:
        r = r or total
        if arch != "**all**":
            for k, v in r.items():
                total[k] += v
        n = r["items"]
        out.append(
            f"| {arch} | {r['groups']:.0f} | {n:.0f} | {r['kept']:.0f} | {r['kept'] / n:.0%} | "
            f"{r['resolved']:.0f} | {r['no_contact']:.0f} | {r['intersecting']:.0f} | "
            f"{_share(r, 'base')}, {_share(r, 'variants')} | "
            + ", ".join(f"{r[k] / n:.3f}" for k in STAGES)
            + " |"
        )
    return "\n".join(out)


def against_table(new: dict, old: dict) -> str:
    out = ["| stage | CPU s before | CPU s now | ratio |", "|---|---:|---:|---:|"]
    for k in STAGES + ("all",):
        ks = STAGES if k == "all" else (k,)
        a = sum(r[s] for r in old.values() for s in ks)
        b = sum(r[s] for r in new.values() for s in ks)
        out.append(f"| {k} | {a:,.0f} | {b:,.0f} | {b / a:.2f} |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("--against", type=Path, help="an earlier build of the same preset")
    a = ap.parse_args()
    rows = per_archetype(a.folder)
    print(summary_table(a.folder), "", archetype_table(rows), sep="\n")
    if a.against:
        print("", against_table(rows, per_archetype(a.against)), sep="\n")


if __name__ == "__main__":
    main()
