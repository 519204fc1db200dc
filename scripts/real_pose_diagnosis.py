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
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SAMPLE_GROUPS = 12  # one group (000) per archetype of the default preset's 100
FACING_M = 0.25  # m per radian of facing difference in the placement distance
SECTORS = (("front", -45, 45), ("left", 45, 135), ("back", 135, 225), ("right", 225, 315))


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


def _yaw(R) -> np.ndarray:
    """R's facing in C's frame, degrees: 0 = C's facing (+Z), 90 = towards C's left (+X)."""
    f = R[..., :, 2]
    return np.degrees(np.arctan2(f[..., 0], f[..., 2]))


def _tilt(R) -> np.ndarray:
    """Degrees between the pelvis's up axis and world up."""
    return np.degrees(np.arccos(np.clip(R[..., 1, 1], -1, 1)))


def decode(models, c_aa: np.ndarray, z: np.ndarray, p0):
    """Reactions (C frame) to conditioning poses c_aa (P, 24, 3) for latents z (P, N, L):
    R's axis-angle (P, N, 24, 3) with aa[0] relative, transl (P, N, 3), root xz, yaw."""
    from gnochi_core.body.rotations import axis_angle_to_matrix
    from gnochi_core.models import evaluate as E
    from gnochi_core.models.features import to_6d

    aa, tr = [], []
    for i in range(len(c_aa)):
        th, rot, t = models.react(to_6d(axis_angle_to_matrix(c_aa[i, 1:])), z[i], fix=True)
        a, tt = E.reaction_pose(th, rot, t, p0)
        aa.append(a)
        tr.append(tt)
    aa, tr = np.stack(aa), np.stack(tr)
    pelvis = tr + p0
    return aa, tr, pelvis[..., [0, 2]], _yaw(axis_angle_to_matrix(aa[..., 0, :]))


# ----------------------------------------------------------------------------- measures
def nn_dist(q: np.ndarray, ref: np.ndarray, chunk: int = 2048) -> np.ndarray:
    out = []
    for s in range(0, len(q), chunk):
        d = np.linalg.norm(q[s : s + chunk, None, :] - ref[None], axis=-1)
        out.append(d.min(1))
    return np.concatenate(out) if out else np.zeros(0)


def placement_features(xz, yaw) -> np.ndarray:
    """(x, z, FACING_M cos yaw, FACING_M sin yaw): a 90° turn counts like 0.35 m."""
    y = np.radians(yaw)
    return np.c_[xz, FACING_M * np.cos(y), FACING_M * np.sin(y)]


def kmeans(x: np.ndarray, k: int, seed: int = 0, iters: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """Lloyd's k-means with k-means++ seeding: (centroids (k, D), labels)."""
    rng = np.random.default_rng(seed)
    c = [x[rng.integers(len(x))]]
    for _ in range(1, k):
        d = np.min([((x - ci) ** 2).sum(-1) for ci in c], axis=0)
        c.append(x[rng.choice(len(x), p=d / d.sum())])
    c = np.stack(c)
    for _ in range(iters):
        lab = np.argmin(((x[:, None] - c[None]) ** 2).sum(-1), 1)
        new = np.stack([x[lab == j].mean(0) if (lab == j).any() else c[j] for j in range(k)])
        if np.allclose(new, c):
            break
        c = new
    return c, lab


def placement_clusters(train, k: int) -> np.ndarray:
    """(k, 4) centroids of the training placements in (x, z, facing) (`placement_features`):
    the placement modes. Archetype labels are not used, because several archetypes are
    bimodal (a side hug stands at C's left or right) and their mean lies inside C."""
    return kmeans(placement_features(train["root_xz"], train["yaw"]), k)[0]


def placement_measures(train, sets: dict, centroids: np.ndarray) -> dict:
    """Per set of reaction roots: where they stand relative to the training placements.

    Reference = the even base pairs of the sample, held-out = the odd ones (other synth
    samples of the same archetypes, as ID test groups are). The threshold T is the 99th
    percentile of the held-out placements' distance to their nearest reference placement; a
    root farther than T from every reference placement is "off the training placements".
    "Between two modes": off the placements, and nearer the midpoint of its two nearest
    placement modes (`placement_clusters`) than to the nearest mode itself. Distances in
    (x, z) alone and in (x, z, facing) (`placement_features`)."""
    even = train["base"] % 2 == 0
    res = {}
    for space in ("xz", "xz_facing"):

        def feat(xz, yaw, space=space):
            return xz if space == "xz" else placement_features(xz, yaw)

        tf = feat(train["root_xz"], train["yaw"])
        ref = tf[even]
        T = float(np.percentile(nn_dist(tf[~even], ref), 99))
        cent = centroids[:, :2] if space == "xz" else centroids
        res[space] = {"threshold_m": T}
        for name, (xz, yaw) in {
            "held-out training": (train["root_xz"][~even], train["yaw"][~even]),
            **sets,
        }.items():
            q = feat(xz, yaw)
            d = nn_dist(q, ref)
            dc = np.linalg.norm(q[:, None] - cent[None], axis=-1)
            o = np.argsort(dc, 1)
            c1, c2 = cent[o[:, 0]], cent[o[:, 1]]
            d_mid = np.linalg.norm(q - (c1 + c2) / 2, axis=-1)
            off = d > T
            between = off & (d_mid < dc[np.arange(len(q)), o[:, 0]])
            res[space][name] = {
                "n": int(len(q)),
                "nn_median_m": float(np.median(d)),
                "off_rate": float(off.mean()),
                "between_rate": float(between.mean()),
            }
    return res


def world_stats(body, c_aa, c_t, r_aa, r_t) -> dict:
    """World poses (M, 24, 3) + (M, 3): R's pelvis tilt from vertical (degrees) and R's lowest
    vertex height minus C's (m; 0 = both stand on one floor)."""
    from gnochi_core.body.rotations import axis_angle_to_matrix

    tilt = _tilt(axis_angle_to_matrix(np.asarray(r_aa)[:, 0]))
    off = []
    for s in range(0, len(c_aa), 64):
        lc = body.forward(c_aa[s : s + 64], c_t[s : s + 64]).vertices[..., 1].min(-1)
        lr = body.forward(r_aa[s : s + 64], r_t[s : s + 64]).vertices[..., 1].min(-1)
        off.append(lr - lc)
    off = np.concatenate(off)
    return {
        "r_tilt_median_deg": float(np.median(tilt)),
        "r_tilt_p95_deg": float(np.percentile(tilt, 95)),
        "floor_offset_median_abs_cm": 100 * float(np.median(np.abs(off))),
        "floor_offset_over_5cm": float((np.abs(off) > 0.05).mean()),
        "below_floor_over_5cm": float((off < -0.05).mean()),
        "above_floor_over_5cm": float((off > 0.05).mean()),
    }


def to_world(c_aa, c_t, r_aa_rel, r_t_rel, p0):
    """R (C frame, (P, N, ...)) placed by each C's world pose: (aa (P*N, 24, 3), transl, C's
    repeated aa, C's repeated transl)."""
    from gnochi_core.body.relative import from_relative

    aa, tt = [], []
    for i in range(len(c_aa)):
        a, t = from_relative(r_aa_rel[i], r_t_rel[i] + p0, c_aa[i], c_t[i], p0)
        aa.append(a)
        tt.append(t)
    n = r_aa_rel.shape[1]
    return (np.concatenate(aa), np.concatenate(tt), np.repeat(c_aa, n, 0), np.repeat(c_t, n, 0))


def exact_checks(c_aa, r_aa, r_t, p0, workers: int):
    """Exact Inter (cm³) and contact of reactions (C frame, (P, N, ...)) to C poses (P, 24, 3)."""
    from gnochi_core.models.evaluate import PairChecker

    pairs = []
    for i in range(len(c_aa)):
        ac = np.array(c_aa[i], np.float64)
        ac[0] = 0
        pairs += [(ac, -p0, r_aa[i, k], r_t[i, k]) for k in range(r_aa.shape[1])]
    with PairChecker("open", workers) as ch:
        res = ch.map(pairs)
    return np.array([r["inter_cm3"] for r in res]), np.array([r["contact"] for r in res])


def breakdown(inter, contact, off, near) -> list[dict]:
    """Inside rate, mean Inter and share of the total Inter by where R's pelvis stands."""
    rows = []
    for name, m in (
        ("all", np.ones_like(off)),
        ("on the training placements", ~off),
        ("off the training placements", off),
        ("pelvis within 18 cm of C's", near),
    ):
        rows.append(
            {
                "where": name,
                "share": float(m.mean()),
                "inside_rate": float(np.mean(inter[m] > 100)) if m.any() else None,
                "inter_cm3": float(inter[m].mean()) if m.any() else None,
                "inter_share": float(inter[m].sum() / max(inter.sum(), 1e-12)),
                "contact_rate": float(contact[m].mean()) if m.any() else None,
            }
        )
    return rows


def sensitivity(models, real_aa, z, train_c_aa, r_xz, p0) -> dict:
    """Median shift (cm) of R's pelvis when joints of the real C are set to the training median
    (same latents), next to the shift from drawing other latents for the same C."""
    med = np.median(train_c_aa, axis=0)
    groups = {
        "ankles and feet (7, 8, 10, 11)": [7, 8, 10, 11],
        "legs and spine (1-11)": list(range(1, 12)),
        "arms (13-23)": list(range(13, 24)),
    }
    out = {}
    for name, js in groups.items():
        aa = real_aa.copy()
        aa[:, js] = med[js]
        xz = decode(models, aa, z, p0)[2]
        out[name] = 100 * float(np.median(np.linalg.norm(xz - r_xz, axis=-1)))
    z2 = np.random.default_rng(1).standard_normal(z.shape)
    out["other latents, same C"] = 100 * float(
        np.median(np.linalg.norm(decode(models, real_aa, z2, p0)[2] - r_xz, axis=-1))
    )
    return out


def default_test_groups(names) -> list[str]:
    """Which of these group names the `default` build puts in its test split."""
    from gnochi_core.dataset.plan import make_plan
    from gnochi_core.dataset.presets import get_preset

    split = {g["name"]: g["split"] for g in make_plan(get_preset("default")).groups}
    return [n for n in names if split.get(n) == "test"]


def sector_shares(xz) -> dict:
    ang = np.degrees(np.arctan2(xz[:, 0], xz[:, 1])) % 360  # 0 = in front (+Z), 90 = C's left
    out = {}
    for name, lo, hi in SECTORS:
        a = (ang - lo) % 360
        out[name] = float((a < hi - lo).mean())
    return out


def joint_table(train, real_aa: np.ndarray) -> list[dict]:
    """Per joint 1..23: ranges [p1, p99] of each axis-angle component over the reference
    training C poses; a frame is outside for that joint when any of the 3 components is."""
    from gnochi_core.body.skeleton import JOINT_NAMES

    even = train["base"] % 2 == 0
    ref, held = train["c_aa"][even], train["c_aa"][~even]
    rows = []
    for j in range(1, 24):
        lo, hi = np.percentile(ref[:, j], 1, axis=0), np.percentile(ref[:, j], 99, axis=0)
        a99 = np.percentile(np.linalg.norm(ref[:, j], axis=-1), 99)

        def outside(x, j=j, lo=lo, hi=hi):
            return ((x[:, j] < lo) | (x[:, j] > hi)).any(-1)

        rows.append(
            {
                "joint": j,
                "name": JOINT_NAMES[j],
                "held_out": float(outside(held).mean()),
                "real": float(outside(real_aa).mean()),
                "real_angle_above_p99": float(
                    (np.linalg.norm(real_aa[:, j], axis=-1) > a99).mean()
                ),
                "p99_angle_deg": float(np.degrees(a99)),
            }
        )
    return rows


def pose_nn(body, train_c_aa: np.ndarray, q_aa: np.ndarray) -> np.ndarray:
    """Mean joint distance (m) of each pose to its nearest reference pose, joints 1..23 posed
    in the pose's own root frame (root rotation and translation removed)."""

    def joints(aa):
        aa = np.array(aa, np.float64)
        aa[:, 0] = 0
        j = body.forward(aa).joints
        return (j - j[:, :1]).reshape(len(aa), -1)

    ref = joints(train_c_aa)
    q = joints(q_aa)
    out = []
    for s in range(0, len(q), 256):
        d = np.linalg.norm(
            (q[s : s + 256, None] - ref[None]).reshape(len(q[s : s + 256]), len(ref), 24, 3),
            axis=-1,
        )
        out.append(d.mean(-1).min(1))
    return np.concatenate(out)


# ----------------------------------------------------------------------------- figures
def world_scene(body, pose_c, aa_rel, t_rel, p0):
    """C (world) and R placed in C's world frame, as meshes (C purple, R green)."""
    from gnochi_core.body.relative import from_relative
    from gnochi_core.render import GREEN, PURPLE

    aa_r, t_r = from_relative(aa_rel, t_rel + p0, pose_c.axis_angle, pose_c.transl, p0)
    vc = body.forward(pose_c.axis_angle, pose_c.transl).vertices
    vr = body.forward(aa_r, t_r).vertices
    return [
        {"vertices": vc, "faces": body.faces, "color": PURPLE, "name": "conditioning"},
        {"vertices": vr, "faces": body.faces, "color": GREEN, "name": "reaction"},
    ]


def sheet(path: Path, scenes, labels) -> None:
    from gnochi_core.render.grid import render_grid
    from gnochi_core.render.png import write_png

    path.parent.mkdir(parents=True, exist_ok=True)
    write_png(path, render_grid(scenes, ncols=4, labels=labels))


def scatter(path: Path, train, id_xz, real_xz, real_inter, real_contact) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(13, 6.4), sharex=True, sharey=True)
    ax = axes[0]
    archs = sorted(set(train["arch"]))
    cmap = plt.get_cmap("tab20")
    for k, a in enumerate(archs):
        m = train["arch"] == a
        ax.scatter(
            train["root_xz"][m, 0],
            train["root_xz"][m, 1],
            s=3,
            color=cmap(k % 20),
            label=a,
            alpha=0.6,
            linewidths=0,
        )
    ax.set_title(f"training placements ({len(train['root_xz'])} R roots, both roles)")
    ax.legend(fontsize=7, markerscale=3, loc="lower left", ncol=2)
    ax = axes[1]
    ax.scatter(
        train["root_xz"][:, 0],
        train["root_xz"][:, 1],
        s=2,
        color="0.8",
        linewidths=0,
        label="training placements",
    )
    ax.scatter(
        id_xz[:, 0],
        id_xz[:, 1],
        s=3,
        color="tab:blue",
        alpha=0.5,
        linewidths=0,
        label=f"(d) on training C poses ({len(id_xz)})",
    )
    inside = real_inter > 100
    apart = ~real_contact
    ok = ~inside & ~apart
    for m, c, lab in (
        (ok, "tab:green", "in contact, Inter <= 100 cm³"),
        (apart, "tab:orange", "not in contact"),
        (inside, "tab:red", "Inter > 100 cm³"),
    ):
        ax.scatter(
            real_xz[m, 0],
            real_xz[m, 1],
            s=6,
            color=c,
            alpha=0.8,
            linewidths=0,
            label=f"(d) on real poses: {lab} ({int(m.sum())})",
        )
    ax.set_title("reactions of (d): training C poses vs real poses")
    ax.legend(fontsize=7, markerscale=3, loc="lower left")
    for ax in axes:
        ax.add_patch(plt.Circle((0, 0), 0.15, fill=False, color="purple", lw=1.5))
        ax.annotate(
            "", xy=(0, 0.35), xytext=(0, 0), arrowprops={"arrowstyle": "->", "color": "purple"}
        )
        ax.text(0.02, 0.36, "C faces +Z", color="purple", fontsize=8)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m): C's left")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("z (m): C's front")
    lim = 1.3
    axes[0].set_xlim(-lim, lim)
    axes[0].set_ylim(-lim, lim)
    fig.suptitle("R's pelvis in C's frame, top down (C's pelvis at the origin)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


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
