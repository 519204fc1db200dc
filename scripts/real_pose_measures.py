"""The measures and figures of scripts/real_pose_diagnosis.py (docs/real_poses.md): nearest
neighbours, placement modes, world-frame statistics, exact checks, the joint table, and the
contact sheets and root scatter."""

from __future__ import annotations

from pathlib import Path

import numpy as np

FACING_M = 0.25  # m per radian of facing difference in the placement distance
SECTORS = (("front", -45, 45), ("left", 45, 135), ("back", 135, 225), ("right", 225, 315))


# ----------------------------------------------------------------------------- helpers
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
