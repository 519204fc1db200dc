"""The paper's Table 1 (5): reconstruction, collision, plausibility and diversity per variant.

Rows are the variants found in a weights folder (`loader.VARIANT_FILES`): a, b, c (cVAE
alone), d (cVAE b + CapFix) and e (the label-conditioned cVAE + its CapFix; L_rec decodes
each test pair with its own label, the samples with labels drawn for "any" as the Copilot
draws them, `EvalConfig.any_mode`). Columns (the `eval` JSON keys of docs/contracts.md, "CLI
verbs"; their definitions are under "Metrics"):

- ``l_rec_e3``: L_rec x 10³, mean squared vertex error (m², mean over vertices and
  coordinates) of R's posed mesh in C-relative coordinates, decoded from the encoder posterior
  mean on ID test pairs (through CapFix for d)
- ``e_r_e3``, ``e_t_e3``: x 10³ MSE of R's relative global rotation (6D) and translation (m²)
- ``inter_cm3``, ``iou_e3``, ``contact_rate``: exact `check_pair` of each generated sample
  with its conditioning body: intersection volume (cm³), IoU x 10³, share in contact
- ``prior_energy``: the pose prior's energy of the generated R (21 body joints)
- ``diversity_m``: mean pairwise vertex distance among the N samples of one conditioning pose
- OOD rows also: ``inside_rate``, the share of samples with Inter > `INSIDE_CM3` (R standing
  inside C), and ``conditioning_prior_energy``, the prior energy of the conditioning poses
  themselves (the same in every row: the scale the reactions' energy compares with)

ID: `id_poses` conditioning poses (person A of the test split's base pairs first), `samples`
each, z ~ N(0, I); OOD: single-person poses not in training (`ood_conditioning`; default the
shipped real CMU poses), `samples` each. The same latents are used for every variant, and the
OOD latents do not depend on whether the ID rows are evaluated. OOD rows have no ground truth:
their L_rec, E_r and E_t are None. With a `refine` function, a row ``d_refine`` evaluates the
samples of d after that function (the Copilot's exact refine, injected by `gnochi eval`).

With ``progress``, `evaluate` reports the exact checks done over all rows (the bulk of the
time) on stderr through `util.progress.Progress`, with the rate and an ETA; the results do
not depend on it.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from gnochi_core.body.model import Body
from gnochi_core.body.rotations import matrix_to_axis_angle
from gnochi_core.models.features import pair_features, to_6d
from gnochi_core.models.npnn import rot6d_to_matrix
from gnochi_core.util.progress import Progress

log = logging.getLogger("gnochi.eval")

VARIANTS = ("a", "b", "c", "d", "e")
REFINED = "d_refine"  # the row of d's samples after the exact refine
ROWS = VARIANTS + (REFINED,)
VARIANT_LABELS = {
    "a": ("cVAE (L_rec, L_KL)", "No"),
    "b": ("cVAE (L_rec, L_KL)", "Yes"),
    "c": ("cVAE (L_rec, L_KL, L_col)", "Yes"),
    "d": ("cVAE (L_rec, L_KL) + CapFix", "Yes"),
    "e": ("cVAE (L_rec, L_KL) + labels + CapFix", "Yes"),
    REFINED: ("cVAE (L_rec, L_KL) + CapFix + exact refine", "Yes"),
}
ROW_NAMES = {REFINED: "(d) + refine:"}
METRIC_KEYS = ("l_rec_e3", "e_r_e3", "e_t_e3", "inter_cm3", "iou_e3", "prior_energy",
               "contact_rate", "diversity_m")  # fmt: skip
OOD_KEYS = METRIC_KEYS + ("inside_rate", "conditioning_prior_energy")
#: Inter (cm³) above which a sample counts as standing inside C (`inside_rate`)
INSIDE_CM3 = 100.0
#: OOD sets `ood_conditioning` knows by name; the first is the default
OOD_SETS = ("real", "examples", "prior")
#: poses of the named sets other than "real" when no count is given (repeats get noise)
OOD_REPEAT_POSES = 70


@dataclass(frozen=True)
class EvalConfig:
    id_poses: int = 100
    samples: int = 10
    ood_poses: int | None = None  # None: the whole real set, else OOD_REPEAT_POSES
    rec_pairs: int = 2000  # ID test pairs for L_rec / E_r / E_t (all when fewer)
    ood_noise: float = 0.1  # rad, per-joint noise that perturbs repeated OOD poses
    seed: int = 0
    any_mode: str = "classifier"  # variant e: "any" draws labels from p(label | θ_C), or "token"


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


def _worker_run(chunk, refine=None) -> list[dict]:
    """Check each (aa_c, t_c, aa_r, t_r); with `refine`, R is first replaced by
    refine(aa_c, t_c, aa_r, t_r) -> (aa_r, t_r), and the result carries R as "aa_r", "t_r"."""
    from gnochi_core.pose import Pose

    body, check = _WORKER["body"], _WORKER["check"]
    out = []
    for ac, tc, ar, tr in chunk:
        if refine is not None:
            ar, tr = refine(ac, tc, ar, tr)
        r = _keep(check(body, Pose(ac, tc), Pose(ar, tr)))
        if refine is not None:
            r.update(aa_r=np.asarray(ar), t_r=np.asarray(tr))
        out.append(r)
    return out


def _keep(r: dict) -> dict:
    return {
        "inter_cm3": float(r["inter_cm3"]),
        "iou": float(r["iou"]),
        "contact": bool(r["contact"]),
    }


class PairChecker:
    """Exact checks of many (C, R) pose pairs, in this process or in `workers` processes.

    PairChecker(body_spec="open", workers=0, check=None): `check` replaces the exact check
    (tests); `map(pairs, refine=None, progress=None)` takes (aa_c, t_c, aa_r, t_r) tuples and
    returns their dicts, in the order of `pairs`. `refine` (picklable when workers > 1) runs on
    each pair in the worker, before its check (`_worker_run`). `progress.update(n)`, when
    given, is called as the checks finish (per pair in this process, per chunk in workers).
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

    def map(self, pairs: list, refine=None, progress=None) -> list[dict]:
        if self._pool is None:
            if progress is None:
                return _worker_run(pairs, refine)
            out = []
            for q in pairs:
                out += _worker_run([q], refine)
                progress.update(1)
            return out
        size = max(1, len(pairs) // (4 * self.workers))
        chunks = [pairs[i : i + size] for i in range(0, len(pairs), size)]
        out = []
        for part in self._pool.map(_worker_run, chunks, [refine] * len(chunks)):  # in order
            out += part
            if progress is not None:
                progress.update(len(part))
        return out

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


def ood_latents(n: int, latent: int, cfg: EvalConfig, id_poses: int | None = None) -> np.ndarray:
    """(n, samples, latent) the OOD latents of `evaluate`: drawn from seed `cfg.seed` after the
    ID latents of `id_poses` poses (default `cfg.id_poses`; the ID rows' count when they ran),
    so a run without ID rows draws the same OOD latents as one with them."""
    rng = np.random.default_rng(cfg.seed)
    rng.standard_normal((cfg.id_poses if id_poses is None else id_poses, cfg.samples, latent))
    return rng.standard_normal((n, cfg.samples, latent))


def ood_conditioning(
    spec, n: int | None, seed: int, noise: float, prior=None, body: str | None = None
) -> tuple[np.ndarray, str, list[str]]:
    """(poses (n, 24, 3) axis-angle, a description, one name per pose): single-person OOD poses.

    spec: None / "real" (the shipped CMU poses, `io.real_poses`), "examples" (the shipped
    example poses), "prior" (prior samples), a pose file, a folder of pose files (*.json,
    *.npz), or a data set folder (its people). The real set is never perturbed: n = None takes
    all of it, a smaller n an evenly spaced subset (in name order), a larger n is refused. Other
    sets are taken in order (n = None: OOD_REPEAT_POSES); when there are fewer than n poses,
    repeats get per-joint noise N(0, noise²) and a "~k" suffix on their name. body: the
    command line's body spec for a data set folder (`io.dataset_folder.load_dataset`).
    """
    from gnochi_core.io.posefile import read_pose

    if n is not None and n < 1:
        raise ValueError(f"the number of OOD poses must be >= 1, got {n}")
    if spec is None or str(spec) == "real":
        from gnochi_core.io.real_poses import load_real_poses

        real = load_real_poses()
        if n is not None and n > len(real):
            raise ValueError(
                f"--ood real has {len(real)} poses (never perturbed); got --ood-poses {n}"
            )
        k = len(real) if n is None else n
        idx = np.unique(np.round(np.linspace(0, len(real) - 1, k)).astype(int))
        names = [real[i][0] for i in idx]
        poses = np.stack([real[i][1].axis_angle for i in idx]).astype(np.float64)
        return poses, f"shipped real poses (CMU), {len(idx)} of {len(real)}", names
    n = OOD_REPEAT_POSES if n is None else n
    rng = np.random.default_rng(seed + 7919)
    if str(spec) == "examples":
        from gnochi_core.io.examples import example_names, example_path

        names = list(example_names())
        poses = np.stack([read_pose(example_path(k)).axis_angle for k in names])
        desc = "shipped example poses, perturbed"
    elif str(spec) == "prior":
        if prior is None:
            raise ValueError("--ood prior needs a pose prior (prior.npz in the weights folder)")
        poses = np.zeros((n, 24, 3))
        poses[:, 1:22] = prior.sample(n, rng)
        names = [f"prior_{i}" for i in range(n)]
        desc = "pose-prior samples"
    else:
        p = Path(spec)
        if p.is_dir() and (p / "manifest.json").is_file():
            from gnochi_core.io.dataset_folder import load_dataset

            ds = load_dataset(p, body=body)
            poses = np.concatenate([ds["a_axis_angle"], ds["b_axis_angle"]])
            names = [f"a{i}" for i in range(len(ds))] + [f"b{i}" for i in range(len(ds))]
            desc = f"people of data set {p}"
        elif p.is_dir():
            files = sorted([*p.glob("*.json"), *p.glob("*.npz")])
            if not files:
                raise FileNotFoundError(f"--ood {p}: no pose files (*.json, *.npz) in the folder")
            poses = np.stack([read_pose(f).axis_angle for f in files])
            names = [f.stem for f in files]
            desc = f"pose files in {p}"
        elif p.is_file():
            poses = read_pose(p).axis_angle[None]
            names = [p.stem]
            desc = f"pose file {p}"
        else:
            raise FileNotFoundError(
                f"--ood {spec}: not a pose file, a folder, or one of {', '.join(OOD_SETS)}"
            )
    k = len(poses)
    out = np.asarray(poses, np.float64)[np.arange(n) % k].copy()
    rep = np.arange(n) >= k
    out[rep, 1:] += rng.normal(scale=noise, size=(int(rep.sum()), 23, 3))
    names = [names[i % k] + (f"~{i // k}" if i >= k else "") for i in range(n)]
    return out, desc, names


# ----------------------------------------------------------------------------- metrics
def reconstruction_metrics(models, test_ds, body: Body, cfg: EvalConfig) -> dict:
    """L_rec, E_r, E_t (x 10³) from the encoder posterior mean on ID test pairs."""
    p0 = body.rest_joints()[0]
    f = pair_features(test_ds, p0, labels=models.labels)
    if len(f) > cfg.rec_pairs:
        f = f.take(np.sort(np.random.default_rng(cfg.seed).permutation(len(f))[: cfg.rec_pairs]))
    rec, er, et = [], [], []
    for s in range(0, len(f), 100):
        sl = slice(s, s + 100)
        lab = models.label_input(f.label[sl])
        mu, _ = models.encoder(f.theta_c[sl], f.theta_r[sl], f.r_r[sl], f.t_r[sl], lab)
        th, rot, tr = models.react(f.theta_c[sl], mu, fix=True, label=lab)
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
    refine=None,
    progress=None,
    any_mode: str = "classifier",
    seed: int = 0,
) -> dict:
    """theta_c_6d (P, 23, 6), latents (P, N, latent): collision, plausibility and diversity.
    Labelled weights decode pose i's samples with labels drawn for "any" (`Models.draw_labels`,
    generator seeded by (seed, i)); the row's samples then also hold their ``label``.

    refine(aa_c, t_c, aa_r, t_r) -> (aa_r, t_r), when given, replaces each decoded R before
    it is measured. The row also holds ``inside_rate`` and ``samples``: per sample, in
    (pose, sample) order, its ``inter_cm3``, ``iou`` and ``contact``. `progress`: see
    `PairChecker.map`."""
    p0 = body.rest_joints()[0]
    pairs, drawn = [], []
    for i in range(len(theta_c_6d)):
        slots = models.draw_labels(
            theta_c_6d[i], len(latents[i]), np.random.default_rng([seed, 2, i]), any_mode
        )
        drawn += [(models.labels + ("any",))[k] for k in slots]
        th, rot, tr = models.react(
            theta_c_6d[i], latents[i], fix=True, label=models.label_input(slots)
        )
        aa_r, t_r = reaction_pose(th, rot, tr, p0)
        aa_c, t_c = conditioning_pose(theta_c_6d[i], p0)
        pairs += [(aa_c, t_c, aa_r[k], t_r[k]) for k in range(len(aa_r))]
    t0 = time.perf_counter()
    checks = checker.map(pairs, refine, progress)
    log.info(
        "eval %s: %d %sexact checks in %.1f s",
        label,
        len(pairs),
        "refines + " if refine is not None else "",
        time.perf_counter() - t0,
    )
    P, N = latents.shape[:2]
    if refine is not None:
        aa_all = np.stack([r.pop("aa_r") for r in checks]).reshape(P, N, 24, 3)
        t_all = np.stack([r.pop("t_r") for r in checks]).reshape(P, N, 3)
    else:
        aa_all = np.stack([q[2] for q in pairs]).reshape(P, N, 24, 3)
        t_all = np.stack([q[3] for q in pairs]).reshape(P, N, 3)
    energy = (
        None if energy_prior is None else energy_prior.energy(aa_all.reshape(-1, 24, 3)[:, 1:22])
    )
    div = []
    for i in range(P):
        if N > 1:
            vr = body.forward(aa_all[i], t_all[i]).vertices  # (N, V, 3)
            d = [
                np.linalg.norm(vr[a] - vr[b], axis=-1).mean()
                for a in range(N)
                for b in range(a + 1, N)
            ]
            div.append(float(np.mean(d)))
    inter = np.array([r["inter_cm3"] for r in checks], np.float64)
    return {
        "inter_cm3": float(inter.mean()),
        "iou_e3": 1e3 * float(np.mean([r["iou"] for r in checks])),
        "prior_energy": None if energy is None else float(np.mean(energy)),
        "contact_rate": float(np.mean([r["contact"] for r in checks])),
        "diversity_m": float(np.mean(div)) if div else None,
        "inside_rate": float(np.mean(inter > INSIDE_CM3)),
        "samples": {
            "inter_cm3": inter.tolist(),
            "iou": [r["iou"] for r in checks],
            "contact": [bool(r["contact"]) for r in checks],
            **({"label": drawn} if models.labels else {}),
        },
    }


def evaluate(
    variants: dict,
    test_ds,
    ood_aa: np.ndarray | None,
    body: Body,
    energy_prior,
    cfg: EvalConfig = EvalConfig(),
    checker: PairChecker | None = None,
    refine=None,
    progress: bool = False,
) -> dict:
    """Table 1 for `variants` ({name: loader.Models}). Returns the eval JSON layout, plus
    ``samples``: {"id"|"ood": {row: per-sample inter_cm3, iou, contact}}.

    test_ds None: no ID rows (OOD only). refine: see `generation_metrics`; with variant d it
    adds the row `REFINED` on the same samples. `checker` defaults to exact checks in this
    process on the data set's body (the open body without a data set). progress: report the
    exact checks done over every row, with an ETA, on stderr (`util.progress.Progress`)."""
    if checker is None:
        spec = "open" if test_ds is None else test_ds.manifest.get("body", "open")
        with PairChecker(spec) as c:
            return evaluate(variants, test_ds, ood_aa, body, energy_prior, cfg, c, refine, progress)
    if not variants:
        raise ValueError("no variants to evaluate")
    if test_ds is None and ood_aa is None:
        raise ValueError("nothing to evaluate: no ID data and no OOD poses")
    latent = next(iter(variants.values())).latent
    p0 = body.rest_joints()[0]
    sel = np.zeros(0, int)
    if test_ds is not None:
        sel, f_id, z_id, _ = id_inputs(test_ds, p0, latent, cfg)
    out = {"id": {}, "ood": {}}
    samples = {"id": {}, "ood": {}}
    c_energy = None
    if ood_aa is not None:
        th_ood = to_6d(_matrix(ood_aa[:, 1:]))
        z_ood = ood_latents(len(ood_aa), latent, cfg, len(sel) if test_ds is not None else None)
        if energy_prior is not None:
            c_energy = float(np.mean(energy_prior.energy(np.asarray(ood_aa, np.float64)[:, 1:22])))
    rows = [(n, n, None) for n in VARIANTS if n in variants]
    if refine is not None and "d" in variants:
        rows.append((REFINED, "d", refine))
    per_row = cfg.samples * (len(sel) + (0 if ood_aa is None else len(ood_aa)))
    bar = Progress(
        len(rows) * per_row, "gnochi eval: checked", unit="samples", enabled=bool(progress)
    )
    with bar:
        for name, v, ref in rows:
            m = variants[v]
            t0 = time.perf_counter()
            if test_ds is not None:
                row = (
                    {k: None for k in METRIC_KEYS}
                    if ref is not None
                    else reconstruction_metrics(m, test_ds, body, cfg)
                )
                row.update(
                    generation_metrics(
                        m,
                        f_id.theta_c,
                        z_id,
                        body,
                        energy_prior,
                        checker,
                        f"{name}/id",
                        ref,
                        bar,
                        cfg.any_mode,
                        cfg.seed,
                    )
                )
                samples["id"][name] = row["samples"]
                out["id"][name] = {k: row[k] for k in METRIC_KEYS}
            if ood_aa is not None:
                row = generation_metrics(
                    m,
                    th_ood,
                    z_ood,
                    body,
                    energy_prior,
                    checker,
                    f"{name}/ood",
                    ref,
                    bar,
                    cfg.any_mode,
                    cfg.seed + 1,
                )
                row["conditioning_prior_energy"] = c_energy
                samples["ood"][name] = row["samples"]
                out["ood"][name] = {k: row.get(k) for k in OOD_KEYS}
            log.info("eval %s: %.1f s", name, time.perf_counter() - t0)
    out["config"] = asdict(cfg)
    out["counts"] = {
        "id_poses": int(len(sel)),
        "id_samples": int(len(sel) * cfg.samples),
        "ood_poses": 0 if ood_aa is None else int(len(ood_aa)),
        "ood_samples": 0 if ood_aa is None else int(len(ood_aa) * cfg.samples),
    }
    out["samples"] = samples
    return out


def _matrix(aa):
    from gnochi_core.body.rotations import axis_angle_to_matrix

    return axis_angle_to_matrix(np.asarray(aa, np.float64))
