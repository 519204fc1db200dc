"""SMPL loading through the restricted unpickler, and the body registry.

The fake SMPL .pkl is built the way the official one is: a dict of numpy arrays, chumpy
`Ch` objects (pickled as class + state dict holding 'x') and a scipy.sparse csc_matrix
J_regressor. chumpy is faked with stand-in modules that exist only while pickling.
"""

from __future__ import annotations

import builtins
import copy
import io
import os
import pickle
import struct
import subprocess
import sys
import textwrap
import types
from pathlib import Path

import numpy as np
import pytest

from gnochi_core.body import registry
from gnochi_core.body.data import BodyData
from gnochi_core.body.skeleton import PARENTS
from gnochi_core.body.smpl_loader import load_smpl

V, F, NB = 40, 30, 300


# ------------------------------------------------------------------------ fake chumpy
class _FakeCh:
    """Pickles like chumpy.ch.Ch: class + state dict (dterm 'x' plus bookkeeping)."""

    def __init__(self, x):
        self.x = np.asarray(x, dtype=np.float64)
        self._dirty_vars = {"x"}
        self._itr = None
        self._depends_on_deps = {}
        self._make_dense = False
        self._make_sparse = False

    def __getstate__(self):
        return copy.copy(self.__dict__)

    def __setstate__(self, d):
        self.__dict__.update(d)


class _FakeSelect(_FakeCh):
    """Like chumpy.reordering.Select: a Ch subclass whose value is computed, not stored."""

    def __init__(self, a, idxs):
        self.a = a
        self.idxs = np.asarray(idxs)
        self._dirty_vars = set()


@pytest.fixture
def fake_chumpy():
    """Install stand-in `chumpy`, `chumpy.ch`, `chumpy.reordering` for pickling only."""
    names = ("chumpy", "chumpy.ch", "chumpy.reordering")
    saved = {n: sys.modules.get(n) for n in names}
    saved_cls = {c: (c.__module__, c.__qualname__) for c in (_FakeCh, _FakeSelect)}
    mods = {n: types.ModuleType(n) for n in names}
    _FakeCh.__module__, _FakeCh.__qualname__ = "chumpy.ch", "Ch"
    _FakeSelect.__module__, _FakeSelect.__qualname__ = "chumpy.reordering", "Select"
    mods["chumpy.ch"].Ch = _FakeCh
    mods["chumpy.reordering"].Select = _FakeSelect
    mods["chumpy"].ch, mods["chumpy"].reordering = mods["chumpy.ch"], mods["chumpy.reordering"]
    sys.modules.update(mods)
    try:
        yield types.SimpleNamespace(Ch=_FakeCh, Select=_FakeSelect)
    finally:
        for n, m in saved.items():
            if m is None:
                sys.modules.pop(n, None)
            else:
                sys.modules[n] = m
        for c, (mod, qn) in saved_cls.items():
            c.__module__, c.__qualname__ = mod, qn


class _Py2Pickler(pickle._Pickler):
    """Writes str and bytes as Python 2 `str` (BINSTRING), like SMPL's cPickle files."""

    dispatch = dict(pickle._Pickler.dispatch)

    def _save_py2_str(self, obj):
        data = obj if isinstance(obj, bytes) else obj.encode("latin-1")
        if len(data) < 256:
            self.write(pickle.SHORT_BINSTRING + bytes([len(data)]) + data)
        else:
            self.write(pickle.BINSTRING + struct.pack("<i", len(data)) + data)
        self.memoize(obj)

    dispatch[bytes] = _save_py2_str
    dispatch[str] = _save_py2_str


def _dumps(obj, protocol) -> bytes:
    if protocol != "py2":
        return pickle.dumps(obj, protocol=protocol)
    f = io.BytesIO()
    _Py2Pickler(f, protocol=2).dump(obj)
    return f.getvalue()


def _arrays(seed=0, kintree_root=4294967295, kintree_dtype=np.int64):
    rng = np.random.default_rng(seed)
    weights = rng.random((V, 24))
    weights /= weights.sum(1, keepdims=True)
    jreg = np.zeros((24, V))
    for j in range(24):
        cols = rng.choice(V, 3, replace=False)
        jreg[j, cols] = rng.random(3)
    jreg /= jreg.sum(1, keepdims=True)
    kintree = np.stack([PARENTS, np.arange(24)]).astype(np.int64)
    kintree[0, 0] = kintree_root
    return {
        "v_template": rng.normal(size=(V, 3)),
        "shapedirs": rng.normal(size=(V, 3, NB)),
        "posedirs": rng.normal(size=(V, 3, 207)),
        "weights": weights,
        "J_regressor": jreg,
        "kintree_table": kintree.astype(kintree_dtype),
        "f": rng.integers(0, V, size=(F, 3)).astype(np.uint32),
    }


def _smpl_pkl(path: Path, arrays: dict, chumpy, protocol="py2", **override) -> Path:
    """Pickle a dict laid out like basicModel_*_lbs_10_207_0_v1.0.0.pkl."""
    sp = pytest.importorskip("scipy.sparse")
    d = {
        "v_template": chumpy.Ch(arrays["v_template"]),
        "shapedirs": chumpy.Ch(arrays["shapedirs"]),
        "posedirs": arrays["posedirs"],
        "weights": chumpy.Ch(arrays["weights"]),
        "J_regressor": sp.csc_matrix(arrays["J_regressor"]),
        "J_regressor_prior": sp.csc_matrix(arrays["J_regressor"]),
        "weights_prior": arrays["weights"],
        "kintree_table": arrays["kintree_table"],
        "f": arrays["f"],
        "J": arrays["J_regressor"] @ arrays["v_template"],
        "vert_sym_idxs": np.arange(V),
        "bs_style": "lbs",
        "bs_type": "lrotmin",
    }
    d.update(override)
    path.write_bytes(_dumps(d, protocol))
    return path


def _check_body(body: BodyData, arrays: dict, num_betas=10):
    assert body.kind == "smpl"
    np.testing.assert_array_equal(body.v_template, arrays["v_template"])
    np.testing.assert_array_equal(body.shapedirs, arrays["shapedirs"][:, :, :num_betas])
    np.testing.assert_array_equal(body.posedirs, arrays["posedirs"])
    np.testing.assert_array_equal(body.weights, arrays["weights"])
    np.testing.assert_allclose(body.J_regressor, arrays["J_regressor"], rtol=0, atol=0)
    np.testing.assert_array_equal(body.faces, arrays["f"].astype(np.int64))
    np.testing.assert_array_equal(body.parents, PARENTS)
    assert body.faces.dtype == np.int64 and body.parents.dtype == np.int64
    assert body.J_regressor.dtype == np.float64 and body.J_regressor.shape == (24, V)
    assert body.shapedirs.shape == (V, 3, num_betas)
    assert body.posedirs.shape == (V, 3, 207)


# ------------------------------------------------------------------------------ loading
@pytest.mark.parametrize("protocol", [0, 2, "py2"])
@pytest.mark.parametrize(
    "root,dtype", [(4294967295, np.int64), (4294967295, np.uint32), (-1, np.int64)]
)
def test_load_smpl_pkl(tmp_path, fake_chumpy, protocol, root, dtype):
    arrays = _arrays(kintree_root=root, kintree_dtype=dtype)
    path = _smpl_pkl(tmp_path / "SMPL_NEUTRAL.pkl", arrays, fake_chumpy, protocol=protocol)
    sys.modules.pop("chumpy.ch")  # loading must not need chumpy
    sys.modules.pop("chumpy")
    body = load_smpl(path)
    _check_body(body, arrays)
    assert body.meta["source"] == "smpl-pkl"


def test_load_smpl_num_betas(tmp_path, fake_chumpy):
    arrays = _arrays(seed=1)
    path = _smpl_pkl(tmp_path / "m.pkl", arrays, fake_chumpy)
    _check_body(load_smpl(path, num_betas=16), arrays, num_betas=16)
    with pytest.raises(ValueError, match="num_betas=301"):
        load_smpl(path, num_betas=301)


def test_load_smpl_npz(tmp_path):
    arrays = _arrays(seed=2)
    path = tmp_path / "SMPL_NEUTRAL.npz"
    np.savez(path, **arrays)
    body = load_smpl(path)
    _check_body(body, arrays)
    assert body.meta["source"] == "smpl-npz"


def test_pickled_npz_is_refused(tmp_path):
    arrays = _arrays(seed=3)
    arrays["J_regressor"] = np.array({"not": "an array"}, dtype=object)
    path = tmp_path / "m.npz"
    np.savez(path, **arrays)
    with pytest.raises(ValueError, match="pickled objects"):
        load_smpl(path)


def test_chumpy_without_value_is_explained(tmp_path, fake_chumpy):
    arrays = _arrays(seed=4)
    sel = fake_chumpy.Select(fake_chumpy.Ch(arrays["weights"]), np.arange(V))
    path = _smpl_pkl(tmp_path / "m.pkl", arrays, fake_chumpy, weights=sel)
    with pytest.raises(ValueError, match="chumpy.reordering.Select stores no value"):
        load_smpl(path)


def test_wrong_skeleton_and_missing_keys(tmp_path):
    arrays = _arrays(seed=5)
    arrays["kintree_table"][0, 5] = 3
    np.savez(tmp_path / "bad_tree.npz", **arrays)
    with pytest.raises(ValueError, match="not SMPL's 24-joint tree"):
        load_smpl(tmp_path / "bad_tree.npz")
    arrays = _arrays(seed=5)
    del arrays["posedirs"]
    np.savez(tmp_path / "no_posedirs.npz", **arrays)
    with pytest.raises(ValueError, match=r"missing \['posedirs'\]"):
        load_smpl(tmp_path / "no_posedirs.npz")


def test_missing_file_points_to_readme(tmp_path):
    with pytest.raises(FileNotFoundError, match="assets_readme.md") as e:
        load_smpl(tmp_path / "nope.pkl")
    assert "GNOCHI_SMPL_PATH" in str(e.value)


def test_loader_imports_neither_scipy_nor_chumpy(tmp_path, fake_chumpy):
    path = _smpl_pkl(tmp_path / "m.pkl", _arrays(seed=6), fake_chumpy)
    code = textwrap.dedent(f"""
        import sys
        from gnochi_core.body.smpl_loader import load_smpl
        body = load_smpl({str(path)!r})
        bad = [m for m in sys.modules if m.split('.')[0] in ('scipy', 'chumpy', 'torch')]
        assert not bad, bad
        print(body.num_vertices)
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == str(V)


# ------------------------------------------------------------------------ malicious
class _Evil:
    def __init__(self, func, args):
        self.func, self.args = func, args

    def __reduce__(self):
        return (self.func, self.args)


def _evil_cases(marker: Path):
    cmd = f"touch {marker}"
    return {
        "os.system": (os.system, (cmd,)),
        "builtins.eval": (builtins.eval, (f"__import__('os').system({cmd!r})",)),
        "builtins.exec": (builtins.exec, (f"open({str(marker)!r}, 'w').close()",)),
        "subprocess.call": (subprocess.call, (["touch", str(marker)],)),
        "builtins.__import__": (builtins.__import__, ("os",)),
    }


@pytest.mark.parametrize(
    "case",
    ["os.system", "builtins.eval", "builtins.exec", "subprocess.call", "builtins.__import__"],
)
def test_malicious_pickle_is_refused(tmp_path, fake_chumpy, case):
    marker = tmp_path / "pwned"
    func, args = _evil_cases(marker)[case]
    arrays = _arrays(seed=7)
    # hidden among genuine-looking SMPL entries, after the arrays
    path = _smpl_pkl(tmp_path / "evil.pkl", arrays, fake_chumpy, bs_style=_Evil(func, args))
    with pytest.raises(pickle.UnpicklingError, match="refused global") as e:
        load_smpl(path)
    assert func.__name__ in str(e.value)
    assert not marker.exists()


def test_malicious_array_subtype_is_refused(tmp_path):
    # _reconstruct is allowed, but only for numpy.ndarray itself
    from numpy.core.multiarray import _reconstruct

    (tmp_path / "sub.pkl").write_bytes(pickle.dumps(_Evil(_reconstruct, (_Evil, (0,), b"b")), 2))
    with pytest.raises(pickle.UnpicklingError, match="refused global"):
        load_smpl(tmp_path / "sub.pkl")  # _Evil's own module is refused first
    (tmp_path / "sub2.pkl").write_bytes(
        pickle.dumps(_Evil(_reconstruct, (np.dtype, (0,), b"b")), 2)
    )
    with pytest.raises(pickle.UnpicklingError, match="only numpy.ndarray"):
        load_smpl(tmp_path / "sub2.pkl")


# ------------------------------------------------------------------------------ registry
def _tiny_body(path: Path) -> Path:
    a = _arrays(seed=8)
    BodyData(
        v_template=a["v_template"],
        faces=a["f"].astype(np.int64),
        weights=a["weights"],
        J_regressor=a["J_regressor"],
        meta={"name": "tiny"},
    ).to_npz(path)
    return path


def test_registry_gnochi_body_npz_cached_readonly(tmp_path):
    registry.clear_body_cache()
    path = _tiny_body(tmp_path / "tiny_body.npz")
    body = registry.load_body_data(str(path))
    assert body.kind == "open" and body.meta == {"name": "tiny"}
    assert registry.load_body_data(path) is body  # cached by resolved path
    assert registry.load_body_data(str(tmp_path / "." / "tiny_body.npz")) is body
    with pytest.raises(ValueError):
        body.v_template[0, 0] = 1.0  # shared cache entries are read-only


def test_registry_smpl_env(tmp_path, fake_chumpy, monkeypatch):
    registry.clear_body_cache()
    monkeypatch.delenv(registry.SMPL_ENV, raising=False)
    with pytest.raises(FileNotFoundError, match="GNOCHI_SMPL_PATH") as e:
        registry.load_body_data("smpl")
    assert "assets_readme.md" in str(e.value)
    monkeypatch.setenv(registry.SMPL_ENV, str(tmp_path / "missing.pkl"))
    with pytest.raises(FileNotFoundError, match="does not exist"):
        registry.load_body_data("smpl")
    arrays = _arrays(seed=9)
    path = _smpl_pkl(tmp_path / "SMPL_NEUTRAL.pkl", arrays, fake_chumpy)
    monkeypatch.setenv(registry.SMPL_ENV, str(path))
    body = registry.load_body_data("smpl")
    _check_body(body, arrays)
    assert registry.load_body_data(str(path)) is body


def test_registry_smpl_npz_and_bad_specs(tmp_path):
    registry.clear_body_cache()
    arrays = _arrays(seed=10)
    np.savez(tmp_path / "smpl.npz", **arrays)
    _check_body(registry.load_body_data(tmp_path / "smpl.npz"), arrays)
    with pytest.raises(ValueError, match="unknown body 'smplx'"):
        registry.load_body_data("smplx")
    with pytest.raises(FileNotFoundError, match="body file not found"):
        registry.load_body_data(str(tmp_path / "none.npz"))
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(ValueError, match="neither a gnochi-body/1"):
        registry.load_body_data(tmp_path / "other.npz")


def test_registry_open_body():
    path = registry.open_body_path()
    if not path.is_file():
        with pytest.raises(FileNotFoundError, match="bake"):
            registry.load_body_data()
        pytest.skip("open_body.npz is not baked yet")
    body = registry.load_body_data()
    assert body is registry.load_body_data("open")
    np.testing.assert_array_equal(body.parents, PARENTS)
