"""`gnochi eval` on the shipped real poses (CMU): the default OOD set, OOD-only runs, the
inside rate, the conditioning poses' own prior energy and the (d) + refine row.

The CLI run is the real-pose table of docs/results.md in miniature: the shipped weights,
2 real poses x 2 samples, exact checks, variants b and d plus the exact refine.
"""

from __future__ import annotations

import io
import json
import math
from contextlib import redirect_stdout

import numpy as np
import pytest

pytest.importorskip("igl")  # the exact check

from gnochi_core.cli.main import main  # noqa: E402
from gnochi_core.io.real_poses import load_real_poses  # noqa: E402
from gnochi_core.models import evaluate as E  # noqa: E402


def gnochi(*argv) -> dict:
    buf = io.StringIO()
    with redirect_stdout(buf):
        rc = main(list(argv) + ["--json"])
    assert rc == 0, f"gnochi {' '.join(argv)} exited {rc}"
    return json.loads(buf.getvalue())


def test_real_set_is_the_default_and_is_not_perturbed():
    real = load_real_poses()
    poses, desc, names = E.ood_conditioning(None, None, 0, 0.1)
    assert names == [n for n, _ in real] and len(names) == 168
    np.testing.assert_array_equal(poses, np.stack([p.axis_angle for _, p in real]))
    assert "real" in desc
    # a smaller count is an evenly spaced subset of distinct poses, still unperturbed
    sub, _, sub_names = E.ood_conditioning("real", 5, 0, 0.1)
    assert sub_names[0] == names[0] and sub_names[-1] == names[-1] and len(set(sub_names)) == 5
    by_name = dict(real)
    for n, aa in zip(sub_names, sub):
        np.testing.assert_array_equal(aa, by_name[n].axis_angle)
    with pytest.raises(ValueError, match="168"):
        E.ood_conditioning("real", 169, 0, 0.1)


def test_examples_set_keeps_its_perturbed_repeats():
    poses, desc, names = E.ood_conditioning("examples", None, 0, 0.1)
    assert len(poses) == E.OOD_REPEAT_POSES == len(names) and "example" in desc
    k = len({n.split("~")[0] for n in names})
    assert all("~" not in n for n in names[:k]) and all("~" in n for n in names[k:])
    d = np.abs(poses[k:, 1:] - poses[np.arange(k, len(poses)) % k, 1:])
    assert 0.03 < d.mean() < 0.15  # N(0, 0.1²) per component: mean |x| = 0.08
    np.testing.assert_array_equal(poses[k:, 0], poses[np.arange(k, len(poses)) % k, 0])


def test_eval_real_ood_only_with_refine(tmp_path):
    per = tmp_path / "samples.json"
    md = tmp_path / "table.md"
    r = gnochi(
        "eval",
        "--no-id",
        "--variants",
        "b,d",
        "--refine",
        "--ood-poses",
        "2",
        "--samples",
        "2",
        "--per-sample",
        str(per),
        "--markdown",
        str(md),
    )
    assert r["id"] == {} and set(r["ood"]) == {"b", "d", "d_refine"}
    assert r["meta"]["ood_set"] == "real" and r["meta"]["data"] is None
    names = r["meta"]["ood_names"]
    real = dict(load_real_poses())
    assert len(names) == 2 and all(n in real for n in names)
    assert r["counts"] == {"id_poses": 0, "id_samples": 0, "ood_poses": 2, "ood_samples": 4}

    saved = json.loads(per.read_text())
    assert saved["ood_names"] == names and saved["samples"]["id"] == {}
    from gnochi_core.models.loader import load_models

    prior = load_models(None, dtype=np.float64, variant="d").prior
    c_energy = float(np.mean(prior.energy(np.stack([real[n].axis_angle for n in names])[:, 1:22])))
    for row_name, row in r["ood"].items():
        assert set(row) == set(E.OOD_KEYS), row_name
        assert row["l_rec_e3"] is None and row["e_r_e3"] is None and row["e_t_e3"] is None
        s = saved["samples"]["ood"][row_name]
        inter = np.array(s["inter_cm3"])
        assert len(inter) == len(s["contact"]) == len(s["iou"]) == 4
        assert 0.0 <= row["inside_rate"] <= 1.0
        assert row["inside_rate"] == pytest.approx(np.mean(inter > E.INSIDE_CM3))
        assert row["inter_cm3"] == pytest.approx(inter.mean())
        assert row["contact_rate"] == pytest.approx(np.mean(s["contact"]))
        assert row["conditioning_prior_energy"] == pytest.approx(c_energy, rel=1e-9)
        assert all(math.isfinite(row[k]) for k in ("prior_energy", "diversity_m", "iou_e3"))
    # the refine's contract holds on every refined sample
    refined = np.array(saved["samples"]["ood"]["d_refine"]["inter_cm3"])
    assert refined.max() <= 1.0 and r["ood"]["d_refine"]["inside_rate"] == 0.0
    text = md.read_text()
    assert "| (d) + refine: cVAE (L_rec, L_KL) + CapFix + exact refine | Yes |" in text
    assert (
        "ID:" not in text
        and "OOD: 2 poses × 2 samples (shipped real poses (CMU), 2 of 168)." in text
    )
    assert "Inside (>100 cm³)" in text and "real poses" in text

    # the first sample of d is the shipped model's reaction to the first named real pose,
    # with the first OOD latent, checked exactly in C's frame
    from gnochi_core.body.model import Body
    from gnochi_core.body.registry import load_body_data
    from gnochi_core.collision.metrics.check import check_pair
    from gnochi_core.models.features import to_6d
    from gnochi_core.pose import Pose

    body = Body(load_body_data("open"))
    p0 = body.rest_joints()[0]
    models = load_models(None, dtype=np.float64, variant="d")
    z = E.ood_latents(2, models.latent, E.EvalConfig(samples=2))
    th_c = to_6d(E._matrix(real[names[0]].axis_angle[1:]))
    th, rot, tr = models.react(th_c, z[0], fix=True)
    aa_r, t_r = E.reaction_pose(th, rot, tr, p0)
    aa_c, t_c = E.conditioning_pose(th_c, p0)
    got = check_pair(body, Pose(aa_c, np.asarray(t_c)), Pose(aa_r[0], t_r[0]))["inter_cm3"]
    assert got == pytest.approx(saved["samples"]["ood"]["d"]["inter_cm3"][0], abs=1e-9)


@pytest.mark.parametrize(
    "argv",
    [
        ["eval"],
        ["eval", "--no-id", "--no-ood"],
        ["eval", "--no-id", "--variants", "b", "--refine"],
        ["eval", "--no-id", "--ood-poses", "169"],
    ],
)
def test_eval_refuses_what_it_cannot_do(argv):
    buf = io.StringIO()
    with redirect_stdout(buf):
        assert main(argv) == 2
