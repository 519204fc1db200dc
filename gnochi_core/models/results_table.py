"""Table 1 as text and Markdown from the `evaluate` JSON (`gnochi eval`'s tables)."""

from __future__ import annotations

from gnochi_core.models.evaluate import INSIDE_CM3, ROW_NAMES, ROWS, VARIANT_LABELS

# ----------------------------------------------------------------------------- tables
_COLS = [("l_rec_e3", "L_rec×10³"), ("e_r_e3", "E_r×10³"), ("e_t_e3", "E_t×10³"),
         ("inter_cm3", "Inter (cm³)"), ("iou_e3", "IoU×10³"), ("prior_energy", "Prior energy"),
         ("contact_rate", "Contact"), ("diversity_m", "Diversity (m)")]  # fmt: skip
_OOD_COLS = [c for c in _COLS if c[0] not in ("l_rec_e3", "e_r_e3", "e_t_e3")] + [
    ("inside_rate", f"Inside (>{INSIDE_CM3:.0f} cm³)"),
    ("conditioning_prior_energy", "C prior energy"),
]


def _fmt(v, key: str) -> str:
    if v is None:
        return "–"
    if key in ("contact_rate", "inside_rate"):
        return f"{100 * v:.1f}%"
    return f"{v:.3f}"


def table_rows(result: dict, split: str) -> list[list[str]]:
    cols = _COLS if split == "id" else _OOD_COLS
    rows = []
    for name in ROWS:
        if name in result.get(split, {}):
            label, aug = VARIANT_LABELS[name]
            r = result[split][name]
            rows.append(
                [f"{ROW_NAMES.get(name, f'({name})')} {label}", aug]
                + [_fmt(r.get(k), k) for k, _ in cols]
            )
    return rows


def table_markdown(result: dict) -> str:
    """Table 1 as Markdown: one table for ID, one for OOD (when present)."""
    parts = []
    for split, title, cols in (
        ("id", "In-distribution (ID)", _COLS),
        ("ood", "Out-of-distribution (OOD)", _OOD_COLS),
    ):
        rows = table_rows(result, split)
        if not rows:
            continue
        head = ["Method", "Data aug."] + [c for _, c in cols]
        lines = [
            f"**{title}**",
            "",
            "| " + " | ".join(head) + " |",
            "|" + "|".join(["---"] * 2 + ["---:"] * len(cols)) + "|",
        ]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        parts.append("\n".join(lines))
    c = result.get("counts", {})
    if c:
        n, ood = result["config"]["samples"], result.get("meta", {}).get("ood")
        said = (
            [f"ID: {c['id_poses']} conditioning poses × {n} samples"] if c.get("id_poses") else []
        )
        if c.get("ood_poses"):
            said.append(f"OOD: {c['ood_poses']} poses × {n} samples" + (f" ({ood})" if ood else ""))
        parts.append("; ".join(said) + ".")
    return "\n\n".join(parts) + "\n"


def _fixed(row: list[str], widths: list[int]) -> str:
    return "  ".join(x.ljust(widths[i]) if i < 2 else x.rjust(widths[i]) for i, x in enumerate(row))


def table_text(result: dict) -> str:
    """Table 1 as fixed-width text for the terminal."""
    parts = []
    for split, title, cols in (
        ("id", "In-distribution (ID)", _COLS),
        ("ood", "Out-of-distribution (OOD)", _OOD_COLS),
    ):
        rows = table_rows(result, split)
        if not rows:
            continue
        head = ["Method", "Aug"] + [c for _, c in cols]
        w = [max(len(head[i]), *(len(r[i]) for r in rows)) for i in range(len(head))]
        lines = [_fixed(head, w), "  ".join("-" * x for x in w)] + [_fixed(r, w) for r in rows]
        parts.append("\n".join([title] + lines))
    return "\n\n".join(parts)
