"""The label-conditioned cVAE (variant e): training on labelled pairs, the vocabulary in the
weights, decoding a chosen interaction, and "any" by the label classifier or the "any" slot.

The data is the toy set with two interactions of opposite placement (`make_toy_dataset(...,
labelled=True)`: B in front of A for "hug", behind A for "back_to_back"), so a label that the
decoder ignored would put both interactions' reactions in one place.
"""

from __future__ import annotations

import io
import json
from contextlib import redirect_stderr, redirect_stdout

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from gnochi_core.body.model import Body  # noqa: E402
from gnochi_core.body.registry import load_body_data  # noqa: E402
from gnochi_core.cli.main import main  # noqa: E402
from gnochi_core.copilot.copilot import Copilot  # noqa: E402
from gnochi_core.io.dataset_folder import load_dataset  # noqa: E402
from gnochi_core.models.cvae import label_index, label_onehot  # noqa: E402
from gnochi_core.models.features import label_vocabulary, pair_features  # noqa: E402
from gnochi_core.models.loader import load_models  # noqa: E402
from gnochi_core.models.toydata import make_toy_dataset  # noqa: E402
from gnochi_core.models.weights_io import load_weights  # noqa: E402
from gnochi_core.pose import Pose  # noqa: E402
from gnochi_core.synth.contacts import label_names  # noqa: E402


def gnochi(*argv) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        rc = main(list(argv))
    return rc, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def trained(labelled_weights):
    return labelled_weights


def _standing() -> Pose:
    from gnochi_core.io.examples import resolve_pose

    p = resolve_pose("standing")
    return Pose(p.axis_angle, p.transl, body=p.body)


def test_labels_of_groups_and_features(tmp_path):
    data = make_toy_dataset(tmp_path / "d", groups=6, variants=1, seed=0, labelled=True)
    ds = load_dataset(data, "train")
    vocab = label_vocabulary(ds)
    # archetypes.toml order: hug is listed before back_to_back
    assert vocab == ("hug", "back_to_back")
    rest = np.asarray(load_body_data("open").J_regressor) @ load_body_data("open").v_template
    f = pair_features(ds, rest[0], both_roles=True, labels=vocab)
    groups = np.array([ds.manifest["groups"][g]["archetype"] for g in ds.group_names])
    want = np.array([vocab.index(a) for a in groups[ds["group"]]])
    assert np.array_equal(f.label, np.tile(want, 2))
    # a vocabulary without a group's archetype reads that group as "any" (the last slot)
    f1 = pair_features(ds, rest[0], labels=("hug",))
    assert set(np.unique(f1.label)) == {0, 1}
    assert np.array_equal(f1.label == 1, groups[ds["group"]] == "back_to_back")


def test_unlabelled_data_refuses_variant_e(tmp_path):
    data = make_toy_dataset(tmp_path / "d", groups=4, variants=1, seed=0)
    rc, out, err = gnochi(
        "train", "cvae", "--data", str(data), "--out", str(tmp_path / "w"), "--preset", "tiny",
        "--variant", "e", "--max-steps", "2",
    )  # fmt: skip
    assert rc == 2
    assert "variant e needs labelled pairs" in err and "Traceback" not in err
    assert not (tmp_path / "w" / "cvae_e.npz").exists()


def test_weights_record_the_vocabulary(trained):
    w = load_weights(trained["w"] / "cvae_e.npz", "cvae")
    assert w.config.labels == ("hug", "back_to_back")
    assert w.meta["labels"] == ["hug", "back_to_back"]
    cf = load_weights(trained["w"] / "capfix_e.npz", "capfix")
    assert cf.meta["cvae_digest"] == w.digest()
    m = load_models(trained["w"], variant="e")
    assert m.labels == ("hug", "back_to_back") and m.capfix is not None


def test_label_moves_the_reaction(trained):
    """The decoder places R where the chosen interaction's training pairs put it: in front of
    C for hug, behind C for back_to_back (C faces +Z)."""
    cp = Copilot(Body(load_body_data("open")), load_models(trained["w"], variant="e"))
    assert cp.interactions() == ["any", "hug", "back_to_back"]
    pc = _standing()
    front = [r.pose.transl[2] for r in cp.generate(pc, n=16, seed=0, interaction="hug")]
    back = [r.pose.transl[2] for r in cp.generate(pc, n=16, seed=0, interaction="back_to_back")]
    assert np.median(front) > 0.2 and np.median(back) < -0.2
    rs = cp.generate(pc, n=3, seed=1, interaction="back_to_back")
    assert [r.interaction for r in rs] == ["back_to_back"] * 3
    assert rs[0].to_dict()["interaction"] == "back_to_back"
    # decode with the reaction's own label reproduces it
    again = cp.decode(pc, rs[1].z, interaction=rs[1].interaction)
    assert np.allclose(again.pose.axis_angle, rs[1].pose.axis_angle)


def test_any_draws_labels_from_the_classifier(trained):
    m = load_models(trained["w"], variant="e")
    body = Body(load_body_data("open"))
    cp = Copilot(body, m)
    pc = _standing()
    rs = cp.generate(pc, n=12, seed=5)
    names = [r.interaction for r in rs]
    assert set(names) <= {"hug", "back_to_back"}
    assert names == [r.interaction for r in cp.generate(pc, n=12, seed=5)]  # deterministic
    # the same latents as without labels: the label stream is a separate one
    assert np.array_equal(rs[0].z, cp.sample_latents(12, 5)[0])
    # each reaction is the decoder's answer for its own drawn label
    for r in rs[:3]:
        same = cp.decode(pc, r.z, interaction=r.interaction)
        assert np.allclose(same.pose.transl, r.pose.transl)
    tok = Copilot(body, m, any_mode="token")
    assert {r.interaction for r in tok.generate(pc, n=4, seed=5)} == {"any"}
    p = m.decoder.label_probs(np.zeros((2, 23, 6)))
    assert p.shape == (2, 2) and np.allclose(p.sum(-1), 1.0)


def test_a_touch_draws_the_labels_that_make_it(trained):
    """With "any", an explicit touch decodes each sample with an interaction whose declared
    contacts include it (backs together: back_to_back, never hug), in either any_mode; a
    chosen interaction, or a touch no interaction makes, is left as it was."""
    m = load_models(trained["w"], variant="e")
    body = Body(load_body_data("open"))
    cp = Copilot(body, m)
    pc = _standing()
    assert cp.touch_labels("upper_back:upper_back") == ["back_to_back"]
    assert cp.touch_labels("left_sole:left_sole") == []
    assert cp.touch_labels("hug") == []
    free = {r.interaction for r in cp.generate(pc, n=24, seed=2)}
    assert free == {"hug", "back_to_back"}  # without the touch both are drawn
    rs = cp.generate(pc, n=3, seed=2, refine=True, touch="upper_back:upper_back")
    assert [r.interaction for r in rs] == ["back_to_back"] * 3
    tok = Copilot(body, m, any_mode="token")
    rs = tok.generate(pc, n=2, seed=2, refine=True, touch="upper_back:upper_back")
    assert [r.interaction for r in rs] == ["back_to_back"] * 2
    rs = cp.generate(pc, n=2, seed=2, refine=True, touch="upper_back:upper_back", interaction="hug")
    assert [r.interaction for r in rs] == ["hug"] * 2
    rng = np.random.default_rng(0)
    drawn = cp.choose_labels(pc, 24, "any", rng, among=cp.touch_labels("left_sole:left_sole"))
    assert set(drawn) == {"hug", "back_to_back"}


def test_unknown_interaction_lists_the_valid_ones(trained):
    cp = Copilot(Body(load_body_data("open")), load_models(trained["w"], variant="e"))
    with pytest.raises(ValueError, match="valid: any, hug, back_to_back"):
        cp.generate(_standing(), n=1, seed=0, interaction="tango")
    with pytest.raises(ValueError, match="any_mode"):
        Copilot(cp.body, cp.models, any_mode="vote")


def test_unlabelled_weights_know_only_any():
    cp = Copilot.from_files(variant="d")  # the shipped (d): no labels
    assert cp.interactions() == ["any"]
    with pytest.raises(ValueError, match="not label-conditioned"):
        cp.generate(_standing(), n=1, seed=0, interaction="hug")
    assert Copilot.default().interactions()[1:] == label_names()  # the shipped default: e


def test_numpy_decoder_matches_torch(trained):
    from gnochi_core.models.nets_torch import from_weights

    w = load_weights(trained["w"] / "cvae_e.npz", "cvae")
    net = from_weights(w).eval()
    m = load_models(trained["w"], variant="e", dtype=np.float64)
    rng = np.random.default_rng(0)
    c = rng.normal(size=(5, 23, 6))
    z = rng.normal(size=(5, w.config.latent))
    slots = [0, 1, 2, 1, 0]
    lab = label_onehot(w.config.labels, slots, np.float64)
    th, rot, tr = m.decoder(c, z, lab)
    with torch.no_grad():
        th_t, rot_t, tr_t = net.double().decode(
            torch.from_numpy(c), torch.from_numpy(z), torch.from_numpy(lab)
        )
        logits = net.classify(torch.from_numpy(c)).numpy()
    assert np.allclose(th, th_t.numpy(), atol=1e-8) and np.allclose(tr, tr_t.numpy(), atol=1e-8)
    p = np.exp(logits - logits.max(-1, keepdims=True))
    assert np.allclose(m.decoder.label_probs(c), p / p.sum(-1, keepdims=True), atol=1e-8)
    # None is the "any" slot
    assert np.allclose(
        m.decoder(c, z)[2], m.decoder(c, z, label_onehot(w.config.labels, [2] * 5))[2]
    )
    assert label_index(w.config.labels, "any") == 2
    with pytest.raises(ValueError, match="these weights know: any, hug, back_to_back"):
        label_index(w.config.labels, "waltz")


def test_json_of_train_names_the_variant(trained, tmp_path):
    rc, out, err = gnochi(
        "train", "capfix", "--data", str(trained["data"]), "--out", str(trained["w"]),
        "--preset", "tiny", "--variant", "e", "--max-steps", "2", "--json",
    )  # fmt: skip
    assert rc == 2 and "capfix_e.npz" in err  # refuses to replace it without --overwrite
    assert json.loads(gnochi("train", "capfix", "--data", str(trained["data"]), "--out",
                             str(tmp_path / "w2"), "--preset", "tiny", "--variant", "e",
                             "--cvae", str(trained["w"] / "cvae_e.npz"), "--prior",
                             str(trained["w"] / "prior.npz"), "--max-steps", "2",
                             "--json")[1])["variant"] == "e"  # fmt: skip


def test_eval_has_a_row_for_e_and_label_realization(trained, tmp_path):
    md = tmp_path / "table.md"
    rc, out, err = gnochi(
        "eval", "--weights", str(trained["w"]), "--no-id", "--ood", "examples",
        "--ood-poses", "2", "--samples", "2", "--variants", "e", "--labels",
        "--label-poses", "2", "--label-samples", "1", "--markdown", str(md), "--quiet", "--json",
    )  # fmt: skip
    assert rc == 0, err
    r = json.loads(out)
    assert set(r["ood"]) == {"e"} and r["ood"]["e"]["inter_cm3"] >= 0
    rows = r["labels"]["e"]
    assert set(rows) == {"hug", "back_to_back", "mean"}
    assert rows["hug"]["n"] == 2 and 0.0 <= rows["hug"]["rate"] <= 1.0
    assert rows["mean"] == pytest.approx((rows["hug"]["rate"] + rows["back_to_back"]["rate"]) / 2)
    text = md.read_text()
    assert "(e) cVAE (L_rec, L_KL) + labels + CapFix" in text and "| hug |" in text


def test_eval_labels_needs_labelled_weights(tmp_path):
    rc, out, err = gnochi("eval", "--no-id", "--variants", "d", "--labels", "--ood-poses", "1")
    assert rc == 2 and "--labels" in err and "variant e" in err and "Traceback" not in err


def test_generate_interaction_flag(trained, tmp_path):
    out = tmp_path / "g"
    rc, text, err = gnochi(
        "generate", "--pose", "standing", "--samples", "2", "--weights", str(trained["w"]),
        "--interaction", "back_to_back", "--no-refine", "--no-png", "--out", str(out), "--json",
    )  # fmt: skip
    assert rc == 0, err
    r = json.loads(text)
    assert r["interaction"] == "back_to_back"
    assert [s["interaction"] for s in r["samples"]] == ["back_to_back"] * 2
    bad = tmp_path / "bad"
    rc, _, err = gnochi(
        "generate", "--pose", "standing", "--samples", "1", "--weights", str(trained["w"]),
        "--interaction", "tango", "--no-refine", "--out", str(bad),
    )  # fmt: skip
    assert rc == 2 and "valid: any, hug, back_to_back" in err and "Traceback" not in err
    assert not bad.exists() or not any(bad.iterdir())
