"""The tiny pipeline end to end through the CLI: data set -> prior -> cVAE a/b/c -> CapFix -> eval.

It uses the synthetic toy data set (`gnochi_core.models.toydata`: two people facing each other)
so it does not depend on the data-set builder; step budgets are cut so the whole file runs
in well under a minute of CPU.
"""

from __future__ import annotations

import io
import json
import math
from contextlib import redirect_stdout

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from gnochi_core.cli.main import main  # noqa: E402
from gnochi_core.models.toydata import make_toy_dataset  # noqa: E402

STEPS = "25"


def gnochi(*argv) -> dict:
    buf = io.StringIO()
    with redirect_stdout(buf):
        rc = main(list(argv) + ["--json"])
    assert rc == 0, f"gnochi {' '.join(argv)} exited {rc}"
    return json.loads(buf.getvalue())


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny")
    data = make_toy_dataset(root / "data", groups=8, variants=4, seed=1)
    w = root / "w"
    out = {"data": data, "w": w}
    common = ["--data", str(data), "--out", str(w), "--preset", "tiny", "--max-steps", STEPS]
    out["prior"] = gnochi("train", "prior", *common)
    for v in ("a", "b", "c"):
        out[f"cvae_{v}"] = gnochi("train", "cvae", *common, "--variant", v)
    out["capfix"] = gnochi("train", "capfix", *common)
    return out


def test_training_outputs(trained):
    w = trained["w"]
    for name in ("prior", "cvae", "cvae_a", "cvae_c", "capfix"):
        assert (w / f"{name}.npz").is_file()
        assert (w / f"{name}.ckpt.pt").is_file()
        assert (w / f"{name}_loss.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for key in ("prior", "cvae_a", "cvae_b", "cvae_c", "capfix"):
        r = trained[key]
        assert r["steps"] == int(STEPS)
        assert all(math.isfinite(v) for v in r["final"].values())
    assert trained["cvae_b"]["rec_method"] == "moments"
    assert "col" in trained["cvae_c"]["final"] and "col" not in trained["cvae_b"]["final"]
    # variant a trains on base pairs only, both roles: 6 train groups x 1 base pair x 2
    assert trained["cvae_a"]["pairs"] < trained["cvae_b"]["pairs"]
    # the checkpoint is a plain weights-only file
    ck = torch.load(w / "cvae.ckpt.pt", weights_only=True)
    assert ck["step"] == int(STEPS) and "net" in ck["modules"]


def test_capfix_records_its_decoder_and_D_T(trained):
    from gnochi_core.models.weights_io import load_weights

    cf = load_weights(trained["w"] / "capfix.npz", "capfix")
    assert cf.meta["cvae_digest"] == load_weights(trained["w"] / "cvae.npz").digest()
    D_T = cf.arrays["D_T"]
    assert D_T.shape == (24, 24) and np.all(D_T <= 0)
    assert cf.meta["D_T"]["source"] == "collision-free pairs"


def test_resume_continues_and_refuses_other_configs(trained, tmp_path):
    import shutil

    w = tmp_path / "w"
    shutil.copytree(trained["w"], w)
    common = ["--data", str(trained["data"]), "--out", str(w), "--preset", "tiny"]
    r = gnochi("train", "cvae", *common, "--variant", "b", "--max-steps", "35", "--resume")
    assert r["steps"] == 35  # 25 from the first run + 10
    buf = io.StringIO()
    with redirect_stdout(buf):  # another step budget = another config: refused, exit 2
        rc = main(
            [
                "train",
                "cvae",
                *common,
                "--variant",
                "b",
                "--max-steps",
                "99",
                "--seed",
                "3",
                "--resume",
            ]
        )
    assert rc == 2


def test_eval_table(trained, tmp_path):
    md = tmp_path / "results.md"
    r = gnochi(
        "eval",
        "--weights",
        str(trained["w"]),
        "--data",
        str(trained["data"]),
        "--id-poses",
        "2",
        "--samples",
        "2",
        "--ood-poses",
        "2",
        "--rec-pairs",
        "20",
        "--markdown",
        str(md),
    )
    assert set(r["id"]) == {"a", "b", "c", "d"} and set(r["ood"]) == {"a", "b", "c", "d"}
    for v, row in r["id"].items():
        assert set(row) == {
            "l_rec_e3",
            "e_r_e3",
            "e_t_e3",
            "inter_cm3",
            "iou_e3",
            "prior_energy",
            "contact_rate",
            "diversity_m",
        }
        assert all(math.isfinite(x) for x in row.values()), (v, row)
    for row in r["ood"].values():
        assert row["l_rec_e3"] is None and math.isfinite(row["inter_cm3"])
    # CapFix never changes the global rotation or translation: d's E_r, E_t equal b's
    assert r["id"]["d"]["e_r_e3"] == pytest.approx(r["id"]["b"]["e_r_e3"], rel=1e-9)
    assert r["id"]["d"]["e_t_e3"] == pytest.approx(r["id"]["b"]["e_t_e3"], rel=1e-9)
    text = md.read_text()
    assert "| (d) cVAE (L_rec, L_KL) + CapFix | Yes |" in text and "Out-of-distribution" in text


def test_cli_errors_are_clear(trained, tmp_path):
    for argv in (
        [
            "train",
            "capfix",
            "--data",
            str(trained["data"]),
            "--out",
            str(tmp_path),
            "--preset",
            "tiny",
        ],
        [
            "train",
            "prior",
            "--data",
            str(trained["data"]),
            "--out",
            str(tmp_path),
            "--variant",
            "a",
        ],
        ["eval", "--weights", str(tmp_path), "--data", str(trained["data"])],
    ):
        buf = io.StringIO()
        with redirect_stdout(buf):
            assert main(argv) == 2


def test_cvae_rec_reduction_sets_the_kl_balance(tmp_path):
    """`rec_reduction` decides how much the latent may carry: the sum over vertices weighs L_rec
    3V times the mean, so λ_KL = 1e-3 leaves a far more informative posterior (larger KL) than
    with the vertex mean (the default; on the tiny toy data it squeezes the posterior towards
    the prior). Same data, seed and steps; only the reduction differs."""
    import dataclasses

    from gnochi_core.models import config as C
    from gnochi_core.models.train.cvae import train_cvae

    data = make_toy_dataset(tmp_path / "data", groups=8, variants=4, seed=1)
    kl = {}
    for red in ("sum", "mean"):
        cfg = dataclasses.replace(C.preset("cvae", "tiny"), rec_reduction=red, max_steps=300)
        kl[red] = train_cvae(data, tmp_path / red, cfg)["final"]["kl"]
    assert kl["sum"] > 20.0 and kl["sum"] > 10 * kl["mean"], kl
    with pytest.raises(ValueError, match="rec_reduction"):
        train_cvae(
            data,
            tmp_path / "bad",
            dataclasses.replace(C.preset("cvae", "tiny"), rec_reduction="max"),
        )


def test_kl_weight_override_is_recorded_and_checked(trained, tmp_path):
    from gnochi_core.models.weights_io import load_weights

    common = [
        "--data",
        str(trained["data"]),
        "--out",
        str(tmp_path),
        "--preset",
        "tiny",
        "--max-steps",
        "5",
    ]
    gnochi("train", "cvae", *common, "--kl-weight", "0.25")
    meta = load_weights(tmp_path / "cvae.npz", "cvae").meta["train_config"]
    assert meta["kl_weight"] == 0.25 and meta["rec_reduction"] == "mean"
    for bad in (
        ["train", "cvae", *common, "--kl-weight", "-1"],
        ["train", "prior", *common, "--kl-weight", "1"],
    ):
        buf = io.StringIO()
        with redirect_stdout(buf):
            assert main(bad) == 2
