"""The Markdown tables of `real_pose_diagnosis.py` (docs/real_poses.md) from its result dict."""

from __future__ import annotations


def _pct(x) -> str:
    return f"{100 * x:.1f}%"


def tables_markdown(res: dict, sectors) -> str:
    L = []
    ts = res["training_sample"]
    L.append(
        f"Training sample: {ts['pairs']} pairs ({ts['base_pairs']} base pairs), "
        f"{ts['roots']} R roots with both roles.\n"
    )
    L.append(
        "| set | roots | median dist. to nearest training placement (xz) | off the placements (xz) "
        "| between two modes (xz) | off (xz + facing) | between (xz + facing) |"
    )
    L.append("|---|---:|---:|---:|---:|---:|---:|")
    p = res["placement"]
    for name in p["xz"]:
        if name == "threshold_m":
            continue
        a, b = p["xz"][name], p["xz_facing"][name]
        L.append(
            f"| {name} | {a['n']} | {100 * a['nn_median_m']:.1f} cm | {_pct(a['off_rate'])} | "
            f"{_pct(a['between_rate'])} | {_pct(b['off_rate'])} | {_pct(b['between_rate'])} |"
        )
    L.append(
        f"\nThresholds T: {100 * p['xz']['threshold_m']:.1f} cm (xz), "
        f"{100 * p['xz_facing']['threshold_m']:.1f} cm (xz + facing). Placement modes (x, z, facing): "
        + ", ".join(
            f"({m['x_m']:+.2f}, {m['z_m']:+.2f}, {m['facing_deg']:+.0f}°)" for m in p["modes"]
        )
        + ".\n"
    )
    L.append(
        "| set | where R's pelvis is | share of samples | inside (> 100 cm³) | mean Inter (cm³) "
        "| share of the set's total Inter | contact |"
    )
    L.append("|---|---|---:|---:|---:|---:|---:|")
    for name, rows in res["where"].items():
        for r in rows:
            L.append(
                f"| {name} | {r['where']} | {_pct(r['share'])} | "
                + ("-" if r["inside_rate"] is None else _pct(r["inside_rate"]))
                + " | "
                + ("-" if r["inter_cm3"] is None else f"{r['inter_cm3']:.0f}")
                + f" | {_pct(r['inter_share'])} | "
                + ("-" if r["contact_rate"] is None else _pct(r["contact_rate"]))
                + " |"
            )
    w = res["where_checked_control"]
    L.append(f"\n(The training-pose control: {w['poses']} C poses x 10 samples, exact check.)\n")
    L.append(
        "Shift of R's pelvis (median, cm) when the real C's joints are set to the training median: "
        + "; ".join(f"{k}: {v:.1f}" for k, v in res["sensitivity_cm"].items())
        + ".\n"
    )
    L.append(
        "| set | median pelvis distance | "
        + " | ".join(s[0] for s in sectors)
        + " | per-pose root spread |"
    )
    L.append("|---|---:|" + "---:|" * (len(sectors) + 1))
    for name, sec in res["sectors"].items():
        sp = res["per_pose_root_spread_m"].get(name)
        L.append(
            f"| {name} | {100 * res['root_distance_median_m'][name]:.1f} cm | "
            + " | ".join(_pct(sec[s[0]]) for s in sectors)
            + f" | {'-' if sp is None else f'{100 * sp:.1f} cm'} |"
        )
    L.append(
        "\n| joint | held-out training outside | real outside | real angle > training p99 | training p99 angle |"
    )
    L.append("|---|---:|---:|---:|---:|")
    for r in res["joints"]:
        L.append(
            f"| {r['joint']} {r['name']} | {_pct(r['held_out'])} | {_pct(r['real'])} | "
            f"{_pct(r['real_angle_above_p99'])} | {r['p99_angle_deg']:.0f}° |"
        )
    pn = res["pose_nn_m"]
    L.append(
        f"\nPose nearest-neighbour distance (mean joint distance to the nearest training C pose): "
        f"held-out training median {100 * pn['held-out training']['median']:.1f} cm "
        f"(p95 {100 * pn['held-out training']['p95']:.1f}); real median {100 * pn['real']['median']:.1f} cm "
        f"(p95 {100 * pn['real']['p95']:.1f}), {_pct(pn['real']['share_above_held_p95'])} of real poses "
        f"above the held-out p95. Spearman(pose NN distance, mean Inter) over real poses: "
        f"{res['spearman_pose_nn_vs_inter']:.2f}."
    )
    rt = res["root_tilt_deg"]
    L.append(
        f"\nPelvis tilt from vertical: training C median {rt['training C']['median']:.1f}° "
        f"(p99 {rt['training C']['p99']:.1f}°), real median {rt['real']['median']:.1f}° "
        f"(p99 {rt['real']['p99']:.1f}°); {_pct(rt['real']['share_above_train_p99'])} of real poses above "
        "the training p99.\n"
    )
    L.append(
        "| set | R pelvis tilt median | p95 | R's floor - C's floor, median abs | off by > 5 cm | below | above |"
    )
    L.append("|---|---:|---:|---:|---:|---:|---:|")
    for name, w in res["world"].items():
        L.append(
            f"| {name} | {w['r_tilt_median_deg']:.1f}° | {w['r_tilt_p95_deg']:.1f}° | "
            f"{w['floor_offset_median_abs_cm']:.1f} cm | {_pct(w['floor_offset_over_5cm'])} | "
            f"{_pct(w['below_floor_over_5cm'])} | {_pct(w['above_floor_over_5cm'])} |"
        )
    L.append("")
    L.append("| take | description | mean Inter (cm³) | inside | contact | pose NN (cm) |")
    L.append("|---|---|---:|---:|---:|---:|")
    for r in res["takes"]:
        L.append(
            f"| {r['take']} | {r['description']} | {r['inter_cm3']:.0f} | {_pct(r['inside_rate'])} | "
            f"{_pct(r['contact_rate'])} | {r['pose_nn_cm']:.1f} |"
        )
    return "\n".join(L) + "\n"
