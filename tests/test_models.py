"""Models: numpy inference vs the torch forward, shapes, weights files, no torch at runtime."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from gnochi_core.models import config as C  # noqa: E402
from gnochi_core.models.arch import expected_shapes  # noqa: E402
from gnochi_core.models.capfix import CapFix  # noqa: E402
from gnochi_core.models.cvae import Decoder, Encoder  # noqa: E402
from gnochi_core.models.nets_torch import (  # noqa: E402
    CapFixNet,
    CVAENet,
    VPoserPrior,
    from_weights,
    gram_schmidt_6d,
    save_module,
    to_arrays,
)
from gnochi_core.models.npnn import gram_schmidt_6d as np_gs  # noqa: E402
from gnochi_core.models.prior import PosePrior, load_prior, project_pose  # noqa: E402
from gnochi_core.models.weights_io import WEIGHTS_FORMAT, load_weights, save_weights  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _randomize(module: torch.nn.Module, seed: int) -> torch.nn.Module:
    """Random parameters and batch-norm statistics, so every term of the forward matters."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, t in module.state_dict().items():
            if name.endswith("num_batches_tracked"):
                t.fill_(7)
            elif name.endswith("running_var"):
                t.copy_(0.5 + torch.rand(t.shape, generator=g))
            elif name == "D_T":
                t.copy_(-0.05 * torch.rand(t.shape, generator=g))
            elif name.endswith("weight") and t.ndim == 2:
                t.copy_(torch.randn(t.shape, generator=g) / t.shape[1] ** 0.5)
            else:
                t.copy_(0.1 * torch.randn(t.shape, generator=g))
    return module.eval()


def _rand6d(rng, *shape):
    return rng.normal(size=shape + (6,))


@pytest.fixture(scope="module")
def npz_dir(tmp_path_factory):
    """Default-architecture prior, cVAE and CapFix with random weights, saved as .npz."""
    d = tmp_path_factory.mktemp("weights")
    save_module(d / "prior.npz", _randomize(VPoserPrior(C.PriorConfig()), 0), {"note": "random"})
    cvae = _randomize(CVAENet(C.CVAEConfig()), 1)
    save_module(d / "cvae.npz", cvae)
    save_module(
        d / "capfix.npz",
        _randomize(CapFixNet(C.CapFixConfig()), 2),
        {"cvae_digest": load_weights(d / "cvae.npz").digest()},
    )
    return d


# --------------------------------------------------------------------------- shapes
def test_paper_shapes():
    cfg = C.CVAEConfig()
    assert cfg.latent == 128 and cfg.dec_in == 266 and cfg.enc_in == 285
    assert C.CapFixConfig().net_in == 285
    net = CVAENet(cfg)
    assert net.dec_shared[0].in_features == 266
    assert net.enc_mu[0].out_features == 128 and net.enc_logvar[0].out_features == 128
    assert net.dec_shared[-2].out_features == cfg.shared_out == 128
    assert (
        net.dec_theta[-1].out_features,
        net.dec_rot[-1].out_features,
        net.dec_transl[-1].out_features,
    ) == (138, 6, 3)
    prior = C.PriorConfig()
    assert (prior.hidden, prior.latent, prior.num_joints) == (512, 32, 21)
    for kind, module in (
        ("prior", VPoserPrior(prior)),
        ("cvae", net),
        ("capfix", CapFixNet(C.CapFixConfig())),
    ):
        state = {k: tuple(v.shape) for k, v in module.state_dict().items()}
        assert state == expected_shapes(kind, module.config)


def test_config_json_round_trip():
    for stage in ("prior", "cvae", "capfix"):
        for name in ("tiny", "default"):
            cfg = C.preset(stage, name)
            assert C.config_from_json(type(cfg), C.config_to_json(cfg)) == cfg
    assert C.preset("cvae", "default", variant="c").col_weight == 30.0
    with pytest.raises(ValueError, match="unknown CVAEConfig fields"):
        C.config_from_dict(C.CVAEConfig, {"latent": 128, "bogus": 1})
    with pytest.raises(ValueError, match="variant"):
        C.preset("cvae", "tiny", variant="d")


# --------------------------------------------------------------------------- numpy == torch
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_prior_numpy_equals_torch(npz_dir, dtype):
    w = load_weights(npz_dir / "prior.npz", "prior")
    tdt = torch.float64 if dtype == np.float64 else torch.float32
    tm, nm = from_weights(w, tdt), PosePrior(w, dtype)
    rng = np.random.default_rng(3)
    aa = rng.normal(scale=0.4, size=(7, 21, 3))
    z = rng.normal(size=(7, 32))
    with torch.no_grad():
        mu_t, lv_t = tm.encode(torch.as_tensor(aa, dtype=tdt))
        dec_t = tm.decode_6d(torch.as_tensor(z, dtype=tdt))
        en_t = tm.energy(torch.as_tensor(aa, dtype=tdt))
    mu_n, lv_n = nm.encode(aa)
    np.testing.assert_allclose(mu_n, mu_t.numpy(), atol=1e-5)
    np.testing.assert_allclose(lv_n, lv_t.numpy(), atol=1e-5)
    np.testing.assert_allclose(nm.decode_6d(z), dec_t.numpy(), atol=1e-5)
    np.testing.assert_allclose(nm.energy(aa), en_t.numpy(), rtol=1e-5, atol=1e-5)
    assert nm.encode(aa.reshape(7, 1, 21, 3))[0].shape == (7, 1, 32)  # any leading batch shape


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_cvae_numpy_equals_torch(npz_dir, dtype):
    w = load_weights(npz_dir / "cvae.npz", "cvae")
    tdt = torch.float64 if dtype == np.float64 else torch.float32
    tm, dec, enc = from_weights(w, tdt), Decoder(w, dtype), Encoder(w, dtype)
    assert dec.input_dim == 266
    rng = np.random.default_rng(4)
    c, r, rr, t = _rand6d(rng, 5, 23), _rand6d(rng, 5, 23), _rand6d(rng, 5), rng.normal(size=(5, 3))
    z = rng.normal(size=(5, 128))
    T = lambda x: torch.as_tensor(x, dtype=tdt)  # noqa: E731
    with torch.no_grad():
        out_t = tm.decode(T(c), T(z))
        mu_t, lv_t = tm.encode(T(c), T(r), T(rr), T(t))
    for a, b in zip(dec(c, z), out_t, strict=True):
        np.testing.assert_allclose(a, b.numpy(), atol=1e-5)
    mu_n, lv_n = enc(c, r, rr, t)
    np.testing.assert_allclose(mu_n, mu_t.numpy(), atol=1e-5)
    np.testing.assert_allclose(lv_n, lv_t.numpy(), atol=1e-5)
    # one conditioning pose broadcast against many latents equals the explicit batch
    th1, r1, t1 = dec(c[0], z)
    th2, r2, t2 = dec(np.broadcast_to(c[0], (5, 23, 6)), z)
    np.testing.assert_allclose(th1, th2, atol=2e-5)
    np.testing.assert_allclose(t1, t2, atol=2e-5)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_capfix_numpy_equals_torch(npz_dir, dtype):
    w = load_weights(npz_dir / "capfix.npz", "capfix")
    tdt = torch.float64 if dtype == np.float64 else torch.float32
    tm, nm = from_weights(w, tdt), CapFix(w, dtype)
    rng = np.random.default_rng(5)
    c, r, rr, t = _rand6d(rng, 6, 23), _rand6d(rng, 6, 23), _rand6d(rng, 6), rng.normal(size=(6, 3))
    r = np_gs(r)
    T = lambda x: torch.as_tensor(x, dtype=tdt)  # noqa: E731
    with torch.no_grad():
        fixed_t, delta_t = tm(T(c), T(r), T(rr), T(t))
    np.testing.assert_allclose(nm.delta(c, r, rr, t), delta_t.numpy(), atol=1e-5)
    np.testing.assert_allclose(nm(c, r, rr, t), fixed_t.numpy(), atol=1e-5)
    np.testing.assert_allclose(nm.D_T, tm.D_T.double().numpy(), atol=1e-7)


def test_gram_schmidt_agrees_with_rotations():
    from gnochi_core.body.rotations import rot6d_to_matrix

    rng = np.random.default_rng(6)
    x = rng.normal(size=(10, 6))
    m = rot6d_to_matrix(x)
    np.testing.assert_allclose(np_gs(x), m[..., :, :2].reshape(10, 6), atol=1e-12)
    np.testing.assert_allclose(gram_schmidt_6d(torch.as_tensor(x)).numpy(), np_gs(x), atol=1e-12)


# --------------------------------------------------------------------------- weights files
def _rewrite(src: Path, dst: Path, **changes):
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    for k, v in changes.items():
        if v is None:
            arrays.pop(k)
        else:
            arrays[k] = v
    np.savez(dst, **arrays)
    return dst


def test_weights_refused_with_clear_errors(npz_dir, tmp_path):
    src = npz_dir / "cvae.npz"
    with pytest.raises(ValueError, match="format 'gnochi-weights/0'.*gnochi train"):
        load_weights(_rewrite(src, tmp_path / "v.npz", __format__=np.array("gnochi-weights/0")))
    with pytest.raises(ValueError, match=r"missing arrays \['dec_rot.0.bias'\]"):
        load_weights(_rewrite(src, tmp_path / "m.npz", **{"dec_rot.0.bias": None}))
    with pytest.raises(
        ValueError,
        match=r"mismatched shapes.*dec_transl.2.weight: file \(3, 32\), config \(3, 64\)",
    ):
        load_weights(
            _rewrite(
                src, tmp_path / "s.npz", **{"dec_transl.2.weight": np.zeros((3, 32), np.float32)}
            )
        )
    with pytest.raises(ValueError, match="unexpected arrays"):
        load_weights(_rewrite(src, tmp_path / "u.npz", extra=np.zeros(3)))
    with pytest.raises(ValueError, match="holds cvae weights, but capfix weights were expected"):
        load_weights(src, "capfix")
    bad_cfg = json.dumps(
        {
            "latent": 64,
            **{k: v for k, v in C.config_to_dict(C.CVAEConfig()).items() if k != "latent"},
        }
    )
    with pytest.raises(ValueError, match="mismatched shapes"):
        load_weights(_rewrite(src, tmp_path / "c.npz", __config__=np.array(bad_cfg)))
    with pytest.raises(ValueError, match="NaN"):
        arr = load_weights(src).arrays["dec_rot.0.bias"].copy()
        arr[0] = np.nan
        load_weights(_rewrite(src, tmp_path / "n.npz", **{"dec_rot.0.bias": arr}))
    with pytest.raises(FileNotFoundError, match="gnochi train"):
        load_weights(tmp_path / "nothing.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a readable"):
        load_weights(tmp_path / "junk.npz")
    # the numpy loaders refuse it too (they go through load_weights)
    from gnochi_core.models.loader import load_models

    bad = tmp_path / "dir"
    bad.mkdir()
    _rewrite(src, bad / "cvae.npz", **{"dec_rot.0.bias": None})
    with pytest.raises(ValueError, match="missing arrays"):
        load_models(bad, variant="b")


def test_save_refuses_wrong_arrays(tmp_path):
    arrays = to_arrays(CapFixNet(C.CapFixConfig(hidden=(8,))))
    arrays.pop("D_T")
    with pytest.raises(ValueError, match="missing arrays"):
        save_weights(tmp_path / "x.npz", "capfix", C.CapFixConfig(hidden=(8,)), arrays)
    with pytest.raises(ValueError, match="need a CVAEConfig"):
        save_weights(tmp_path / "x.npz", "cvae", C.CapFixConfig(), {})


def test_weights_file_layout(npz_dir):
    with np.load(npz_dir / "capfix.npz", allow_pickle=False) as z:
        assert str(z["__format__"]) == WEIGHTS_FORMAT
        assert str(z["__kind__"]) == "capfix"
        assert json.loads(str(z["__config__"]))["hidden"] == [512, 512]
        assert z["D_T"].shape == (24, 24) and z["net.0.weight"].dtype == np.float32


# --------------------------------------------------------------------------- runtime
def test_load_models_and_react(npz_dir):
    from gnochi_core.models.loader import load_models

    m = load_models(npz_dir)
    assert m.variant == "d" and m.capfix is not None and m.D_T.shape == (24, 24)
    assert set(m.configs) == {"prior", "cvae", "capfix"}
    rng = np.random.default_rng(7)
    c = np_gs(_rand6d(rng, 23))
    z = rng.normal(size=(10, 128))
    th, rot, tr = m.react(c, z)
    assert th.shape == (10, 23, 6) and rot.shape == (10, 6) and tr.shape == (10, 3)
    th_b, rot_b, tr_b = m.react(c, z, fix=False)
    np.testing.assert_array_equal(rot, rot_b)  # CapFix never changes the global rotation ...
    np.testing.assert_array_equal(tr, tr_b)  # ... or translation
    assert load_models(npz_dir, variant="b").capfix is None
    with pytest.raises(FileNotFoundError, match="variant a"):
        load_models(npz_dir, variant="a")


def test_project_pose_keeps_root_and_hands(npz_dir):
    prior = load_prior(npz_dir / "prior.npz", np.float64)
    rng = np.random.default_rng(8)
    aa = rng.normal(scale=0.3, size=(3, 24, 3))
    out = project_pose(aa, prior)
    assert out.shape == (3, 24, 3)
    np.testing.assert_array_equal(out[:, [0, 22, 23]], aa[:, [0, 22, 23]])
    np.testing.assert_allclose(
        out[:, 1:22], prior.decode(prior.encode_mean(aa[:, 1:22])), atol=1e-9
    )
    assert project_pose(aa[0, 1:22], prior).shape == (21, 3)
    with pytest.raises(ValueError, match="24, 3"):
        project_pose(np.zeros((5, 3)), prior)
    assert prior.sample(4, seed=0).shape == (4, 21, 3)


def test_inference_imports_no_torch(npz_dir):
    code = f"""
import sys, numpy as np
from gnochi_core.models.loader import load_models
from gnochi_core.models.prior import project_pose, load_prior
m = load_models({str(npz_dir)!r})
c = np.zeros((23, 6)); c[:, 0] = 1; c[:, 3] = 1
th, rot, tr = m.react(c, np.zeros((10, 128)))
project_pose(np.zeros((24, 3)), load_prior({str(npz_dir / "prior.npz")!r}))
m.prior.energy(np.zeros((21, 3)))
bad = [k for k in sys.modules if k.split('.')[0] in ('torch', 'trimesh', 'igl', 'bpy', 'scipy')]
print(bad)
sys.exit(1 if bad else 0)
"""
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


# --------------------------------------------------------------------------- VPoser loader
def test_vposer_checkpoint_loader(tmp_path, monkeypatch):
    from gnochi_core.models.vposer import load_vposer_checkpoint

    model = _randomize(VPoserPrior(C.PriorConfig()), 9)
    ckpt = {"epoch": 13, "state_dict": {f"vp_model.{k}": v for k, v in model.state_dict().items()}}
    path = tmp_path / "V02_05_epoch=13_val_loss=0.03.ckpt"
    torch.save(ckpt, path)
    w = load_vposer_checkpoint(path)
    assert w.config.source == "vposer-v2" and w.config.hidden == 512
    monkeypatch.setenv("GNOCHI_VPOSER_PATH", str(path))
    prior = load_prior(None, np.float64)
    aa = np.random.default_rng(10).normal(scale=0.3, size=(4, 21, 3))
    with torch.no_grad():
        ref = model.double().energy(torch.as_tensor(aa)).numpy()
    np.testing.assert_allclose(prior.energy(aa), ref, rtol=1e-6)
    # strict: a missing key is refused
    del ckpt["state_dict"]["vp_model.decoder_net.5.bias"]
    torch.save(ckpt, path)
    with pytest.raises(ValueError, match="does not match VPoser v2"):
        load_vposer_checkpoint(path)
    # weights_only: arbitrary pickled objects are refused with the fix
    torch.save({"state_dict": {}, "hparams": C.PriorConfig()}, tmp_path / "pickled.ckpt")
    with pytest.raises(ValueError, match="weights_only=True"):
        load_vposer_checkpoint(tmp_path / "pickled.ckpt")
