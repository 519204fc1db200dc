"""The paper's Table 1 (§5): reconstruction, collision, plausibility and diversity per variant.

Rows are the variants found in a weights folder (`loader.VARIANT_FILES`): a, b, c (cVAE
alone) and d (cVAE b + CapFix). Columns (the eval JSON keys of docs/contracts.md):

- ``l_rec_e3``: L_rec x 10³, mean squared vertex error (m², mean over vertices and
  coordinates) of R's posed mesh in C-relative coordinates, decoded from the encoder posterior
  mean on ID test pairs (through CapFix for d)
- ``e_r_e3``, ``e_t_e3``: x 10³ MSE of R's relative global rotation (6D) and translation (m²)
- ``inter_cm3``, ``iou_e3``, ``contact_rate``: exact `check_pair` of each generated sample
  with its conditioning body: intersection volume (cm³), IoU x 10³, share in contact
- ``prior_energy``: the pose prior's energy of the generated R (21 body joints)
- ``diversity_m``: mean pairwise vertex distance among the N samples of one conditioning pose

ID: `id_poses` conditioning poses (person A of the test split's base pairs first), `samples`
each, z ~ N(0, I); OOD: `ood_poses` single-person poses not in training, `samples` each. The
same latents are used for every variant. OOD rows have no ground truth: their L_rec, E_r and
E_t are None.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from gnochi_core.body.model import Body
from gnochi_core.body.rotations import matrix_to_axis_angle

from .features import pair_features, to_6d
from .npnn import rot6d_to_matrix

log = logging.getLogger("gnochi.eval")

VARIANTS = ("a", "b", "c", "d")
VARIANT_LABELS = {
    "a": ("cVAE (L_rec, L_KL)", "No"),
    "b": ("cVAE (L_rec, L_KL)", "Yes"),
    "c": ("cVAE (L_rec, L_KL, L_col)", "Yes"),
    "d": ("cVAE (L_rec, L_KL) + CapFix", "Yes"),
}
METRIC_KEYS = (
    "l_rec_e3",
    "e_r_e3",
    "e_t_e3",
    "inter_cm3",
    "iou_e3",
    "prior_energy",
    "contact_rate",
    "diversity_m",
)


@dataclass(frozen=True)
class EvalConfig:
    id_poses: int = 100
    samples: int = 10
    ood_poses: int = 70
    rec_pairs: int = 2000  # ID test pairs for L_rec / E_r / E_t (all when fewer)
    ood_noise: float = 0.1  # rad, per-joint noise that perturbs repeated OOD poses
    seed: int = 0


# ----------------------------------------------------------------------------- exact checks
def exact_check_fn():
    """check(body, pose_a, pose_b) -> {"inter_cm3", "iou", "contact", ...}: the exact
    `collision.metrics.check.check_pair`."""
    from gnochi_core.collision.metrics.check import check_pair

    return check_pair


_WORKER: dict = {}


def _worker_init(body_spec) -> None:
    from gnochi_core.body.registry import load_body_data

    _WORKER["body"] = Body(load_body_data(body_spec))
    _WORKER["check"] = exact_check_fn()


def _worker_run(chunk) -> list[dict]:
    from gnochi_core.pose import Pose

    body, check = _WORKER["body"], _WORKER["check"]
    return [_keep(check(body, Pose(ac, tc), Pose(ar, tr))) for ac, tc, ar, tr in chunk]


def _keep(r: dict) -> dict:
    return {
        "inter_cm3": float(r["inter_cm3"]),
        "iou": float(r["iou"]),
        "contact": bool(r["contact"]),
    }


class PairChecker:
    """Exact checks of many (C, R) pose pairs, in this process or in `workers` processes.

    PairChecker(body_spec="open", workers=0, check=None): `check` replaces the exact check
    (tests); `map(pairs)` takes (aa_c, t_c, aa_r, t_r) tuples and returns their dicts.
    """

    def __init__(self, body_spec="open", workers: int = 0, check=None):
        self.workers = int(workers) if check is None else 0
        self._pool = None
        if self.workers > 1:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            self._pool = ProcessPoolExecutor(
                self.workers,
                mp_context=mp.get_context("spawn"),
                initializer=_worker_init,
                initargs=(body_spec,),
            )
        else:
            _worker_init(body_spec)
            if check is not None:
                _WORKER["check"] = check

    def map(self, pairs: list) -> list[dict]:
        if self._pool is None:
            return _worker_run(pairs)
        size = max(1, len(pairs) // (4 * self.workers))
        chunks = [pairs[i : i + size] for i in range(0, len(pairs), size)]
        return [r for part in self._pool.map(_worker_run, chunks) for r in part]

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ----------------------------------------------------------------------------- helpers
def _aa(theta_6d: np.ndarray) -> np.ndarray:
    return matrix_to_axis_angle(rot6d_to_matrix(np.asarray(theta_6d, np.float64)))


def reaction_pose(theta_r_6d, r_r_6d, t_r, p0):
    """C-relative R: axis_angle (..., 24, 3), transl (..., 3) with the pelvis at t_r."""
    aa = np.concatenate([_aa(r_r_6d)[..., None, :], _aa(theta_r_6d)], -2)
    return aa, np.asarray(t_r, np.float64) - p0


def conditioning_pose(theta_c_6d, p0):
    aa = _aa(theta_c_6d)
    aa = np.concatenate([np.zeros(aa.shape[:-2] + (1, 3)), aa], -2)
    return aa, np.broadcast_to(-p0, aa.shape[:-2] + (3,))


def select_id(test_ds, n: int, seed: int) -> np.ndarray:
    """Indices of `n` test pairs for conditioning: base pairs (variant 0) first, then others."""
    rng = np.random.default_rng(seed)
    base = np.flatnonzero(test_ds["variant"] == 0)
    rest = np.flatnonzero(test_ds["variant"] != 0)
    order = np.concatenate([rng.permutation(base), rng.permutation(rest)])
    return np.sort(order[:n])


def id_inputs(test_ds, p0, latent: int, cfg: EvalConfig):
    """The ID rows' inputs: (indices, their PairFeatures, latents (P, samples, latent), and the
    generator, which `evaluate` goes on to draw the OOD latents from)."""
    rng = np.random.default_rng(cfg.seed)
    sel = select_id(test_ds, cfg.id_poses, cfg.seed)
    return (
        sel,
        pair_features(test_ds, p0).take(sel),
        rng.standard_normal((len(sel), cfg.samples, latent)),
        rng,
    )


def ood_conditioning(spec, n: int, seed: int, noise: float, prior=None) -> tuple[np.ndarray, str]:
    """(n, 24, 3) single-person OOD poses and a description.

    spec: None / "examples" (the shipped example poses), "prior" (prior samples), a pose file,
    a folder of pose files (*.json, *.npz), or a data set folder (its people). Poses are taken
    in order; when there are fewer than n, repeats get per-joint noise N(0, noise²).
    """
    from gnochi_core.io.posefile import read_pose

    rng = np.random.default_rng(seed + 7919)
    if spec is None or str(spec) == "examples":
        from gnochi_core.io.examples import example_names, example_path

        poses = np.stack([read_pose(example_path(k)).axis_angle for k in example_names()])
        desc = "shipped example poses, perturbed"
    elif str(spec) == "prior":
        if prior is None:
            raise ValueError("--ood prior needs a pose prior (prior.npz in the weights folder)")
        poses = np.zeros((n, 24, 3))
        poses[:, 1:22] = prior.sample(n, rng)
        desc = "pose-prior samples"
    else:
        p = Path(spec)
        if p.is_dir() and (p / "manifest.json").is_file():
            from gnochi_core.io.dataset_folder import load_dataset

            ds = load_dataset(p)
            poses = np.concatenate([ds["a_axis_angle"], ds["b_axis_angle"]])
            desc = f"people of data set {p}"
        elif p.is_dir():
            files = sorted([*p.glob("*.json"), *p.glob("*.npz")])
            if not files:
                raise FileNotFoundError(f"--ood {p}: no pose files (*.json, *.npz) in the folder")
            poses = np.stack([read_pose(f).axis_angle for f in files])
            desc = f"pose files in {p}"
        elif p.is_file():
            poses = read_pose(p).axis_angle[None]
            desc = f"pose file {p}"
        else:
            raise FileNotFoundError(
                f"--ood {spec}: not a pose file, a folder, 'examples' or 'prior'"
            )
    k = len(poses)
    out = np.asarray(poses, np.float64)[np.arange(n) % k].copy()
    rep = np.arange(n) >= k
    out[rep, 1:] += rng.normal(scale=noise, size=(int(rep.sum()), 23, 3))
    return out, desc


# ----------------------------------------------------------------------------- metrics
def reconstruction_metrics(models, test_ds, body: Body, cfg: EvalConfig) -> dict:
    """L_rec, E_r, E_t (x 10³) from the encoder posterior mean on ID test pairs."""
    p0 = body.rest_joints()[0]
    f = pair_features(test_ds, p0)
    if len(f) > cfg.rec_pairs:
        f = f.take(np.sort(np.random.default_rng(cfg.seed).permutation(len(f))[: cfg.rec_pairs]))
    rec, er, et = [], [], []
    for s in range(0, len(f), 100):
        sl = slice(s, s + 100)
        mu, _ = models.encoder(f.theta_c[sl], f.theta_r[sl], f.r_r[sl], f.t_r[sl])
        th, rot, tr = models.react(f.theta_c[sl], mu, fix=True)
        aa_hat, t_hat = reaction_pose(th, rot, tr, p0)
        aa_gt, t_gt = reaction_pose(f.theta_r[sl], f.r_r[sl], f.t_r[sl], p0)
        v_hat = body.forward(aa_hat, t_hat).vertices
        v_gt = body.forward(aa_gt, t_gt).vertices
        rec.append(((v_hat - v_gt) ** 2).mean((-2, -1)))
        er.append(((np.asarray(rot, np.float64) - f.r_r[sl]) ** 2).mean(-1))
        et.append(((np.asarray(tr, np.float64) - f.t_r[sl]) ** 2).mean(-1))
    return {
        "l_rec_e3": 1e3 * float(np.concatenate(rec).mean()),
        "e_r_e3": 1e3 * float(np.concatenate(er).mean()),
        "e_t_e3": 1e3 * float(np.concatenate(et).mean()),
    }


def generation_metrics(
    models,
    theta_c_6d: np.ndarray,
    latents: np.ndarray,
    body: Body,
    energy_prior,
    checker: PairChecker,
    label: str = "",
) -> dict:
    """theta_c_6d (P, 23, 6), latents (P, N, latent): collision, plausibility and diversity."""
    p0 = body.rest_joints()[0]
    pairs, energy, div = [], [], []
    for i in range(len(theta_c_6d)):
        th, rot, tr = models.react(theta_c_6d[i], latents[i], fix=True)
        aa_r, t_r = reaction_pose(th, rot, tr, p0)
        aa_c, t_c = conditioning_pose(theta_c_6d[i], p0)
        pairs += [(aa_c, t_c, aa_r[k], t_r[k]) for k in range(len(aa_r))]
        if energy_prior is not None:
            energy.append(energy_prior.energy(aa_r[:, 1:22]))
        vr = body.forward(aa_r, t_r).vertices  # (N, V, 3)
        n = len(vr)
        if n > 1:
            d = [
                np.linalg.norm(vr[a] - vr[b], axis=-1).mean()
                for a in range(n)
                for b in range(a + 1, n)
            ]
            div.append(float(np.mean(d)))
    t0 = time.perf_counter()
    checks = checker.map(pairs)
    log.info("eval %s: %d exact checks in %.1f s", label, len(pairs), time.perf_counter() - t0)
    return {
        "inter_cm3": float(np.mean([r["inter_cm3"] for r in checks])),
        "iou_e3": 1e3 * float(np.mean([r["iou"] for r in checks])),
        "prior_energy": float(np.mean(np.concatenate(energy))) if energy else None,
        "contact_rate": float(np.mean([r["contact"] for r in checks])),
        "diversity_m": float(np.mean(div)) if div else None,
    }


def evaluate(
    variants: dict,
    test_ds,
    ood_aa: np.ndarray | None,
    body: Body,
    energy_prior,
    cfg: EvalConfig = EvalConfig(),
    checker: PairChecker | None = None,
) -> dict:
    """Table 1 for `variants` ({name: loader.Models}). Returns the eval JSON layout.

    `checker` defaults to exact checks in this process on the data set's body."""
    if checker is None:
        with PairChecker(test_ds.manifest.get("body", "open")) as c:
            return evaluate(variants, test_ds, ood_aa, body, energy_prior, cfg, c)
    if not variants:
        raise ValueError("no variants to evaluate")
    latent = next(iter(variants.values())).latent
    p0 = body.rest_joints()[0]
    sel, f_id, z_id, rng = id_inputs(test_ds, p0, latent, cfg)
    out = {"id": {}, "ood": {}}
    if ood_aa is not None:
        th_ood = to_6d(_matrix(ood_aa[:, 1:]))
        z_ood = rng.standard_normal((len(ood_aa), cfg.samples, latent))
    for name in VARIANTS:
        if name not in variants:
            continue
        m = variants[name]
        t0 = time.perf_counter()
        row = reconstruction_metrics(m, test_ds, body, cfg)
        row.update(
            generation_metrics(m, f_id.theta_c, z_id, body, energy_prior, checker, f"{name}/id")
        )
        out["id"][name] = {k: row[k] for k in METRIC_KEYS}
        if ood_aa is not None:
            row = generation_metrics(m, th_ood, z_ood, body, energy_prior, checker, f"{name}/ood")
            out["ood"][name] = {k: row.get(k) for k in METRIC_KEYS}
        log.info("eval %s: %.1f s", name, time.perf_counter() - t0)
    out["config"] = asdict(cfg)
    out["counts"] = {
        "id_poses": int(len(sel)),
        "id_samples": int(len(sel) * cfg.samples),
        "ood_poses": 0 if ood_aa is None else int(len(ood_aa)),
        "ood_samples": 0 if ood_aa is None else int(len(ood_aa) * cfg.samples),
    }
    return out


def _matrix(aa):
    from gnochi_core.body.rotations import axis_angle_to_matrix

    return axis_angle_to_matrix(np.asarray(aa, np.float64))


# ----------------------------------------------------------------------------- tables
_COLS = [
    ("l_rec_e3", "L_rec×10³"),
    ("e_r_e3", "E_r×10³"),
    ("e_t_e3", "E_t×10³"),
    ("inter_cm3", "Inter (cm³)"),
    ("iou_e3", "IoU×10³"),
    ("prior_energy", "Prior energy"),
    ("contact_rate", "Contact"),
    ("diversity_m", "Diversity (m)"),
]
_OOD_COLS = [c for c in _COLS if c[0] not in ("l_rec_e3", "e_r_e3", "e_t_e3")]


def _fmt(v, key: str) -> str:
    if v is None:
        return "–"
    if key == "contact_rate":
        return f"{100 * v:.1f}%"
    return f"{v:.3f}"


def table_rows(result: dict, split: str) -> list[list[str]]:
    cols = _COLS if split == "id" else _OOD_COLS
    rows = []
    for name in VARIANTS:
        if name in result.get(split, {}):
            label, aug = VARIANT_LABELS[name]
            r = result[split][name]
            rows.append([f"({name}) {label}", aug] + [_fmt(r.get(k), k) for k, _ in cols])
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
        parts.append(
            f"ID: {c.get('id_poses')} conditioning poses × {result['config']['samples']} samples; "
            f"OOD: {c.get('ood_poses')} poses × {result['config']['samples']} samples."
        )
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
