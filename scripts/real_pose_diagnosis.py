"""Why the shipped model (d) fails on real poses: the figures and tables of docs/real_poses.md.

Inputs:

- the real-pose eval's per-sample file (`gnochi eval --no-id --variants b,d --refine
  --per-sample out/eval_real_samples.json ...`, docs/results.md, "Real poses (CMU)"): the exact
  Inter and contact of every (d) sample, in (pose, sample) order;
- a sample of the `default` training data: 12 of its 100 synth groups (one per archetype,
  group 000, 32 base pairs each, 10 variants each), built here with the `default` preset's
  own settings into data/default_sample (resumable; 28.5 min on 2 busy cores here). The
  groups, seeds and variant streams are those of `gnochi dataset build --preset default`, so
  these pairs are the `default` build's pairs of those groups.

The (d) reactions are re-decoded from the eval's own latents (`evaluate.ood_latents`), so
they are the samples the eval measured. Outputs: docs/img/real_worst16.png (the 16 worst
by Inter after CapFix), docs/img/real_random16.png (one sample each of 16 evenly spaced
poses), docs/img/real_root_scatter.png (R's pelvis in C's frame, top down), and the tables
(stdout and out/real_diagnosis.md, numbers in out/real_diagnosis.json).

    python scripts/real_pose_diagnosis.py --samples out/eval_real_samples.json

Needs matplotlib (the [dev] extra).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from real_pose_measures import (  # noqa: E402
    SECTORS,
    _tilt,
    _yaw,
    breakdown,
    decode,
    default_test_groups,
    exact_checks,
    joint_table,
    nn_dist,
    placement_clusters,
    placement_measures,
    pose_nn,
    scatter,
    sector_shares,
    sensitivity,
    sheet,
    to_world,
    world_scene,
    world_stats,
)

ROOT = Path(__file__).resolve().parents[1]
SAMPLE_GROUPS = 12  # one group (000) per archetype of the default preset's 100


# ----------------------------------------------------------------------------- inputs
def build_sample(out: Path) -> Path:
    """The `default` preset restricted to its first group of every archetype (resumable)."""
    from gnochi_core.dataset.build import build_dataset
    from gnochi_core.dataset.presets import get_preset

    cfg = get_preset("default")
    cfg = cfg.replace(preset="default_sample", synth={**cfg.synth, "total_groups": SAMPLE_GROUPS})
    if not (out / "manifest.json").is_file():
        build_dataset(out, cfg, workers=2, progress=True)
    return out


def training_sample(data: Path, p0):
    """C and R of every stored pair, both roles (as the cVAE trains): C's joints 1..23 and
    world root, R's pelvis (x, z) and facing in C's frame, archetype, role, base pair id."""
    from gnochi_core.body.relative import to_relative
    from gnochi_core.body.rotations import axis_angle_to_matrix
    from gnochi_core.io.dataset_folder import load_dataset

    ds = load_dataset(data)
    arch = np.array([ds.manifest["groups"][g]["archetype"] for g in ds.group_names])[ds["group"]]
    v = ds["variant"]
    # a new base pair starts where the variant number does not increase (shards keep order)
    new = np.r_[True, (v[1:] <= v[:-1]) | (ds["group"][1:] != ds["group"][:-1])]
    base = np.cumsum(new) - 1
    out = {
        "c_aa": [],
        "c_t": [],
        "r_aa": [],
        "r_t": [],
        "root_xz": [],
        "yaw": [],
        "arch": [],
        "role": [],
        "base": [],
    }
    for role, (c, r) in enumerate((("a", "b"), ("b", "a"))):
        rel = to_relative(
            ds[f"{c}_axis_angle"], ds[f"{c}_transl"], ds[f"{r}_axis_angle"], ds[f"{r}_transl"], p0
        )
        out["c_aa"].append(ds[f"{c}_axis_angle"])
        out["c_t"].append(ds[f"{c}_transl"])
        out["r_aa"].append(ds[f"{r}_axis_angle"])
        out["r_t"].append(ds[f"{r}_transl"])
        out["root_xz"].append(rel.t_r[:, [0, 2]])
        out["yaw"].append(_yaw(rel.r_r))
        out["arch"].append(arch)
        out["role"].append(np.full(len(ds), role))
        out["base"].append(base)
    out = {k: np.concatenate(x) for k, x in out.items()}
    out["c_tilt"] = _tilt(axis_angle_to_matrix(out["c_aa"][:, 0]))
    out["pairs"] = len(ds)
    out["groups"] = list(ds.group_names)
    out["base_pairs"] = int(base.max() + 1)
    out["per_arch"] = {a: int((arch == a).sum()) for a in sorted(set(arch))}
    return out


# ----------------------------------------------------------------------------- main
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--samples",
        type=Path,
        default=ROOT / "out/eval_real_samples.json",
        help="the real-pose eval's --per-sample file",
    )
    ap.add_argument(
        "--data",
        type=Path,
        default=ROOT / "data/default_sample",
        help="the training sample (built there when missing)",
    )
    ap.add_argument("--img", type=Path, default=ROOT / "docs/img")
    ap.add_argument("--out", type=Path, default=ROOT / "out")
    ap.add_argument(
        "--id-poses", type=int, default=400, help="training C poses for the (d) control"
    )
    ap.add_argument("--modes", type=int, default=12, help="placement modes (k-means clusters)")
    ap.add_argument(
        "--id-checks",
        type=int,
        default=100,
        help="control poses whose 10 samples get the exact check",
    )
    ap.add_argument("--workers", type=int, default=2, help="processes for those exact checks")
    a = ap.parse_args()

    from gnochi_core.body.model import Body
    from gnochi_core.body.registry import load_body_data
    from gnochi_core.body.rotations import axis_angle_to_matrix
    from gnochi_core.io.real_poses import load_real_poses, real_pose_manifest
    from gnochi_core.models import evaluate as E
    from gnochi_core.models.loader import load_models

    if not a.samples.is_file():
        raise SystemExit(
            f"{a.samples}: run the real-pose eval first (docs/results.md, 'Real poses (CMU)')"
        )
    saved = json.loads(a.samples.read_text())
    cfg = E.EvalConfig(
        **{
            k: saved["config"][k]
            for k in ("id_poses", "samples", "ood_poses", "rec_pairs", "ood_noise", "seed")
        }
    )
    names = saved["ood_names"]
    inter = np.array(saved["samples"]["ood"]["d"]["inter_cm3"]).reshape(len(names), cfg.samples)
    contact = np.array(saved["samples"]["ood"]["d"]["contact"]).reshape(len(names), cfg.samples)
    real = dict(load_real_poses())
    desc = {p["name"]: p["description"] for p in real_pose_manifest()["poses"]}
    body = Body(load_body_data("open"))
    p0 = body.rest_joints()[0]
    models = load_models(None, dtype=np.float64, variant="d")
    real_aa = np.stack([real[n].axis_angle for n in names])
    z = E.ood_latents(len(names), models.latent, cfg)
    r_aa, r_t, r_xz, r_yaw = decode(models, real_aa, z, p0)

    train = training_sample(build_sample(a.data), p0)
    rng = np.random.default_rng(0)
    pick = rng.choice(len(train["c_aa"]), size=min(a.id_poses, len(train["c_aa"])), replace=False)
    z_id = rng.standard_normal((len(pick), cfg.samples, models.latent))
    id_aa, id_t, id_xz, id_yaw = decode(models, train["c_aa"][pick], z_id, p0)

    # --- pictures
    order = np.argsort(-inter.ravel())[:16]
    scenes, labels = [], []
    for k in order:
        i, s = divmod(int(k), cfg.samples)
        scenes.append(world_scene(body, real[names[i]], r_aa[i, s], r_t[i, s], p0))
        labels.append(f"{names[i]} #{s} {inter[i, s]:.0f}cm3")
    sheet(a.img / "real_worst16.png", scenes, labels)
    scenes, labels = [], []
    for i in np.round(np.linspace(0, len(names) - 1, 16)).astype(int):
        s = int(i) % cfg.samples
        scenes.append(world_scene(body, real[names[i]], r_aa[i, s], r_t[i, s], p0))
        labels.append(f"{names[i]} #{s} {inter[i, s]:.0f}cm3")
    sheet(a.img / "real_random16.png", scenes, labels)
    scatter(
        a.img / "real_root_scatter.png",
        train,
        id_xz.reshape(-1, 2),
        r_xz.reshape(-1, 2),
        inter.ravel(),
        contact.ravel(),
    )

    # --- numbers
    sets = {
        "(d) on training C poses": (id_xz.reshape(-1, 2), id_yaw.ravel()),
        "(d) on real poses": (r_xz.reshape(-1, 2), r_yaw.ravel()),
    }
    centroids = placement_clusters(train, a.modes)
    place = placement_measures(train, sets, centroids)
    place["modes"] = [
        {
            "x_m": float(c[0]),
            "z_m": float(c[1]),
            "facing_deg": float(np.degrees(np.arctan2(c[3], c[2]))),
        }
        for c in centroids
    ]
    dist = {
        "training placements": np.linalg.norm(train["root_xz"], axis=-1),
        **{k: np.linalg.norm(v[0], axis=-1) for k, v in sets.items()},
    }
    sectors = {
        "training placements": sector_shares(train["root_xz"]),
        **{k: sector_shares(v[0]) for k, v in sets.items()},
    }
    spread = {
        "(d) on training C poses": float(
            np.linalg.norm(id_xz - id_xz.mean(1, keepdims=True), axis=-1).mean()
        ),
        "(d) on real poses": float(
            np.linalg.norm(r_xz - r_xz.mean(1, keepdims=True), axis=-1).mean()
        ),
    }
    joints = joint_table(train, real_aa)
    even = train["base"] % 2 == 0
    T = place["xz"]["threshold_m"]
    ref_xz = train["root_xz"][even]
    nc = min(a.id_checks, len(pick))
    id_inter, id_contact = exact_checks(
        train["c_aa"][pick[:nc]], id_aa[:nc], id_t[:nc], p0, a.workers
    )
    id_sub = id_xz[:nc].reshape(-1, 2)
    rx = r_xz.reshape(-1, 2)
    where = {
        "(d) on training C poses": breakdown(
            id_inter,
            id_contact,
            nn_dist(id_sub, ref_xz) > T,
            np.linalg.norm(id_sub, axis=-1) < 0.18,
        ),
        "(d) on real poses": breakdown(
            inter.ravel(),
            contact.ravel(),
            nn_dist(rx, ref_xz) > T,
            np.linalg.norm(rx, axis=-1) < 0.18,
        ),
    }
    sens = sensitivity(models, real_aa, z, train["c_aa"], r_xz, p0)
    sub = rng.choice(len(train["c_aa"]), size=min(1000, len(train["c_aa"])), replace=False)
    real_t = np.stack([real[n].transl for n in names])
    wr_aa, wr_t, wc_aa, wc_t = to_world(real_aa, real_t, r_aa, r_t, p0)
    wi_aa, wi_t, wci_aa, wci_t = to_world(train["c_aa"][pick], train["c_t"][pick], id_aa, id_t, p0)
    world = {
        "training pairs": world_stats(
            body, train["c_aa"][sub], train["c_t"][sub], train["r_aa"][sub], train["r_t"][sub]
        ),
        "(d) on training C poses": world_stats(body, wci_aa, wci_t, wi_aa, wi_t),
        "(d) on real poses": world_stats(body, wc_aa, wc_t, wr_aa, wr_t),
    }
    ref_c = train["c_aa"][even]
    ref_c = ref_c[rng.choice(len(ref_c), size=min(4000, len(ref_c)), replace=False)]
    held = train["c_aa"][~even]
    held = held[rng.choice(len(held), size=min(400, len(held)), replace=False)]
    nn_held, nn_real = pose_nn(body, ref_c, held), pose_nn(body, ref_c, real_aa)
    per_pose_inter = inter.mean(1)
    rank = np.argsort(np.argsort(nn_real)), np.argsort(np.argsort(per_pose_inter))
    spearman = float(np.corrcoef(*rank)[0, 1])
    tilt_real = _tilt(axis_angle_to_matrix(real_aa[:, 0]))
    takes = {}
    for i, n in enumerate(names):
        t = takes.setdefault(n.rsplit("_f", 1)[0], {"desc": desc.get(n, ""), "i": []})
        t["i"].append(i)
    take_rows = sorted(
        (
            {
                "take": k,
                "description": v["desc"],
                "inter_cm3": float(inter[v["i"]].mean()),
                "inside_rate": float((inter[v["i"]] > E.INSIDE_CM3).mean()),
                "contact_rate": float(contact[v["i"]].mean()),
                "pose_nn_cm": 100 * float(nn_real[v["i"]].mean()),
            }
            for k, v in takes.items()
        ),
        key=lambda r: -r["inter_cm3"],
    )
    res = {
        "training_sample": {
            "pairs": train["pairs"],
            "base_pairs": train["base_pairs"],
            "roots": int(len(train["root_xz"])),
            "per_archetype_roots": train["per_arch"],
            "min_root_distance_m": float(dist["training placements"].min()),
            "groups_in_default_test": default_test_groups(train["groups"]),
        },
        "where": where,
        "where_checked_control": {"poses": int(nc), "samples": int(id_inter.size)},
        "sensitivity_cm": sens,
        "placement": place,
        "root_distance_median_m": {k: float(np.median(v)) for k, v in dist.items()},
        "sectors": sectors,
        "per_pose_root_spread_m": spread,
        "joints": joints,
        "world": world,
        "pose_nn_m": {
            "held-out training": {
                "median": float(np.median(nn_held)),
                "p95": float(np.percentile(nn_held, 95)),
            },
            "real": {
                "median": float(np.median(nn_real)),
                "p95": float(np.percentile(nn_real, 95)),
                "share_above_held_p95": float((nn_real > np.percentile(nn_held, 95)).mean()),
            },
        },
        "spearman_pose_nn_vs_inter": spearman,
        "root_tilt_deg": {
            "training C": {
                "median": float(np.median(train["c_tilt"])),
                "p99": float(np.percentile(train["c_tilt"], 99)),
            },
            "real": {
                "median": float(np.median(tilt_real)),
                "p99": float(np.percentile(tilt_real, 99)),
                "share_above_train_p99": float(
                    (tilt_real > np.percentile(train["c_tilt"], 99)).mean()
                ),
            },
        },
        "takes": take_rows,
        "worst16": [
            {
                "name": names[int(k) // cfg.samples],
                "sample": int(k) % cfg.samples,
                "inter_cm3": float(inter.ravel()[k]),
            }
            for k in order
        ],
    }
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "real_diagnosis.json").write_text(json.dumps(res, indent=1))
    from real_pose_tables import tables_markdown

    md = tables_markdown(res, SECTORS)
    (a.out / "real_diagnosis.md").write_text(md)
    print(md)


if __name__ == "__main__":
    main()
