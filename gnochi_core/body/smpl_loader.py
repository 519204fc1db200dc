"""Load an official SMPL model file that the user downloaded themselves.

SMPL is non-commercial and registration-only: GNOCHI never ships or downloads it (see
assets_readme.md). Two layouts are read:

- ``.pkl`` as distributed: a Python 2 pickle (``encoding='latin1'``) of a dict whose arrays
  are numpy arrays, chumpy ``Ch`` objects and a ``scipy.sparse.csc_matrix`` J_regressor.
  It is parsed by a restricted unpickler: numpy's array reconstruction, stand-ins for chumpy
  and scipy.sparse that only capture state, and nothing else. Neither chumpy nor scipy is
  imported, and a pickle naming any other global (``os.system``, ``builtins.eval``, ...) is
  refused before anything runs.
- ``.npz`` as smplx uses it: keys ``v_template, shapedirs, posedirs, J_regressor, weights,
  kintree_table, f``, read with ``np.load(allow_pickle=False)``.

Shapes of the result (`BodyData`, kind ``"smpl"``): v_template (V, 3), faces (F, 3) int64,
weights (V, 24), J_regressor (24, V) dense, shapedirs (V, 3, K) with the first K betas,
posedirs (V, 3, 207), parents (24,) with -1 at the root.
"""

from __future__ import annotations

import codecs
import io
import pickle
from pathlib import Path

import numpy as np

from gnochi_core.body.data import BodyData
from gnochi_core.body.skeleton import NUM_JOINTS, PARENTS
from gnochi_core.util.files import check_input_file, read_npz

__all__ = ["load_smpl", "read_smpl_pickle", "SMPL_HELP"]

SMPL_HELP = (
    "SMPL is licensed for non-commercial use and is never shipped with GNOCHI: download it "
    "yourself from https://smpl.is.tue.mpg.de, then `export GNOCHI_SMPL_PATH="
    "/path/to/SMPL_NEUTRAL.pkl` and pass `--body smpl` (see assets_readme.md)"
)

_REDOWNLOAD = "re-download the model from https://smpl.is.tue.mpg.de"
_REQUIRED = ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table", "f")
_NUM_POSE_FEATURES = (NUM_JOINTS - 1) * 9  # 207


# --------------------------------------------------------------------------- stand-ins
class ChumpyStandIn:
    """Captures a chumpy object's pickled state; `to_array` yields its value (state['x'])."""

    chumpy_name = "chumpy.ch.Ch"

    def __init__(self, *args, **kwargs):  # a REDUCE on the class lands here: keep, don't run
        self._args = args
        self._state = {}

    def __setstate__(self, state):
        self._state = state if isinstance(state, dict) else {"_raw": state}

    def to_array(self) -> np.ndarray:
        x = getattr(self, "_state", {}).get("x")
        if isinstance(x, ChumpyStandIn):
            return x.to_array()
        if x is None:
            raise ValueError(
                f"chumpy object {self.chumpy_name} stores no value ('x'); convert the file to "
                "plain arrays (.npz with v_template, shapedirs, ...) with your own chumpy install"
            )
        return np.asarray(x)


class SparseStandIn:
    """Captures a scipy.sparse csc/csr/coo matrix's state; `to_array` densifies it with numpy."""

    sparse_format = "csc"

    def __init__(self, *args, **kwargs):
        self._state = {}

    def __setstate__(self, state):
        self._state = state if isinstance(state, dict) else {}

    def to_array(self) -> np.ndarray:
        s = getattr(self, "_state", {})
        shape = s.get("_shape", s.get("shape"))
        if shape is None or len(shape) != 2:
            raise ValueError(f"sparse {self.sparse_format} matrix without a 2-D shape")
        m, n = (int(d) for d in shape)
        data = np.asarray(s.get("data"), dtype=np.float64).ravel()
        out = np.zeros((m, n), dtype=np.float64)
        if self.sparse_format == "coo":
            # scipy >= 1.13 keeps coo indices as a tuple `coords`, older ones as row/col
            pair = s["coords"] if "coords" in s else (s.get("row"), s.get("col"))
            if len(pair) != 2 or any(c is None for c in pair):
                raise ValueError("sparse coo matrix without row/col indices")
            rows, cols = (np.asarray(c, dtype=np.int64).ravel() for c in pair)
        else:
            indices = np.asarray(s.get("indices"), dtype=np.int64).ravel()
            indptr = np.asarray(s.get("indptr"), dtype=np.int64).ravel()
            n_major = n if self.sparse_format == "csc" else m
            if indptr.shape != (n_major + 1,) or indptr[-1] != indices.size:
                raise ValueError(f"sparse {self.sparse_format} matrix has inconsistent indptr")
            major = np.repeat(np.arange(n_major), np.diff(indptr))
            rows, cols = (indices, major) if self.sparse_format == "csc" else (major, indices)
        if not (rows.size == cols.size == data.size):
            raise ValueError(f"sparse {self.sparse_format} matrix: index and data lengths differ")
        if rows.size and (rows.min() < 0 or rows.max() >= m or cols.min() < 0 or cols.max() >= n):
            raise ValueError(f"sparse {self.sparse_format} matrix indices out of range")
        np.add.at(out, (rows, cols), data)
        return out


_CHUMPY_CLASSES: dict[str, type] = {}
_SPARSE_CLASSES: dict[str, type] = {}


def _chumpy_class(module: str, name: str) -> type:
    key = f"{module}.{name}"
    if key not in _CHUMPY_CLASSES:
        _CHUMPY_CLASSES[key] = type(f"Chumpy_{name}", (ChumpyStandIn,), {"chumpy_name": key})
    return _CHUMPY_CLASSES[key]


def _sparse_class(fmt: str) -> type:
    if fmt not in _SPARSE_CLASSES:
        _SPARSE_CLASSES[fmt] = type(f"Sparse_{fmt}", (SparseStandIn,), {"sparse_format": fmt})
    return _SPARSE_CLASSES[fmt]


# ------------------------------------------------------------------ safe callables
try:  # numpy >= 2 (and 1.26's forward-compat shim)
    from numpy._core.multiarray import _reconstruct as _np_reconstruct
    from numpy._core.multiarray import scalar as _np_scalar
except ImportError:  # pragma: no cover - older numpy
    from numpy.core.multiarray import _reconstruct as _np_reconstruct
    from numpy.core.multiarray import scalar as _np_scalar


def _safe_reconstruct(subtype, shape, dtype):
    if subtype is not np.ndarray:
        raise pickle.UnpicklingError(f"refused array subtype {subtype!r} (only numpy.ndarray)")
    return _np_reconstruct(subtype, shape, dtype)


def _safe_codecs_encode(obj, encoding="utf-8", errors="strict"):
    # Python 3 pickles bytes under protocol < 3 as _codecs.encode(text, 'latin1').
    if not isinstance(obj, str) or codecs.lookup(encoding).name not in ("latin-1", "iso8859-1"):
        raise pickle.UnpicklingError("refused _codecs.encode other than str -> latin-1 bytes")
    return obj.encode("latin-1", errors)


def _safe_reconstructor(cls, base, state):
    # copy_reg._reconstructor, used by protocol 0/1 pickles of new-style objects.
    if not (isinstance(cls, type) and issubclass(cls, (ChumpyStandIn, SparseStandIn))):
        raise pickle.UnpicklingError(f"refused copy_reg._reconstructor of {cls!r}")
    if base is not object or state is not None:
        raise pickle.UnpicklingError("refused copy_reg._reconstructor with a non-object base")
    return cls()


_ALLOWED: dict[tuple[str, str], object] = {
    ("numpy.core.multiarray", "_reconstruct"): _safe_reconstruct,
    ("numpy._core.multiarray", "_reconstruct"): _safe_reconstruct,
    ("numpy.core.multiarray", "scalar"): _np_scalar,
    ("numpy._core.multiarray", "scalar"): _np_scalar,
    ("numpy", "ndarray"): np.ndarray,
    ("numpy", "dtype"): np.dtype,
    ("_codecs", "encode"): _safe_codecs_encode,
    ("copy_reg", "_reconstructor"): _safe_reconstructor,
    ("copyreg", "_reconstructor"): _safe_reconstructor,
    ("__builtin__", "object"): object,
    ("builtins", "object"): object,
    # chumpy's Ch state holds `_dirty_vars`, a set (pickled as set([...]) before protocol 4)
    ("__builtin__", "set"): set,
    ("builtins", "set"): set,
    ("__builtin__", "frozenset"): frozenset,
    ("builtins", "frozenset"): frozenset,
}
_SPARSE_MODULES = {
    "scipy.sparse",
    "scipy.sparse.csc",
    "scipy.sparse._csc",
    "scipy.sparse.csr",
    "scipy.sparse._csr",
    "scipy.sparse.coo",
    "scipy.sparse._coo",
    "scipy.sparse.compressed",
    "scipy.sparse._compressed",
    "scipy.sparse.base",
    "scipy.sparse._base",
}
_SPARSE_NAMES = {
    "csc_matrix": "csc",
    "csc_array": "csc",
    "csr_matrix": "csr",
    "csr_array": "csr",
    "coo_matrix": "coo",
    "coo_array": "coo",
}


class RestrictedUnpickler(pickle.Unpickler):
    """Admits numpy arrays, chumpy and scipy.sparse stand-ins; refuses every other global."""

    def find_class(self, module: str, name: str):
        if (module, name) in _ALLOWED:
            return _ALLOWED[(module, name)]
        if (module == "chumpy" or module.startswith("chumpy.")) and name.isidentifier():
            return _chumpy_class(module, name)
        if module in _SPARSE_MODULES and name in _SPARSE_NAMES:
            return _sparse_class(_SPARSE_NAMES[name])
        raise pickle.UnpicklingError(
            f"refused global {module}.{name}: an SMPL file holds only numpy arrays, chumpy "
            "arrays and a scipy.sparse matrix, so this pickle is not a genuine SMPL model "
            "(it may be malicious); re-download it from https://smpl.is.tue.mpg.de"
        )


def read_smpl_pickle(path: str | Path) -> dict:
    """Parse an SMPL .pkl with the restricted unpickler; values become numpy arrays.

    Every refusal is a pickle.UnpicklingError naming the file: a global outside the SMPL
    whitelist, a truncated pickle (EOFError), a self-referencing or absurdly deep one
    (RecursionError), or bytes that are no pickle at all."""
    data = Path(path).read_bytes()
    try:
        obj = RestrictedUnpickler(io.BytesIO(data), encoding="latin1").load()
    except pickle.UnpicklingError as e:
        raise pickle.UnpicklingError(f"{path}: {e}") from None
    except EOFError:
        raise pickle.UnpicklingError(
            f"{path}: the pickle ends early (the file is truncated); {_REDOWNLOAD}"
        ) from None
    except RecursionError:
        raise pickle.UnpicklingError(
            f"{path}: the pickle is nested too deeply (or refers to itself) to be an SMPL "
            f"model; {_REDOWNLOAD}"
        ) from None
    except (ValueError, TypeError, KeyError, IndexError, AttributeError, MemoryError) as e:
        raise pickle.UnpicklingError(
            f"{path}: not a readable SMPL pickle ({type(e).__name__}: {e}); {_REDOWNLOAD}"
        ) from None
    if not isinstance(obj, dict):
        raise ValueError(
            f"{path}: expected a pickled dict of SMPL arrays, got {type(obj).__name__}"
        )
    try:
        return {str(k): _to_plain(v) for k, v in obj.items()}
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
    except RecursionError:
        raise pickle.UnpicklingError(
            f"{path}: a chumpy value in the pickle refers to itself; {_REDOWNLOAD}"
        ) from None


def _to_plain(v):
    if isinstance(v, (ChumpyStandIn, SparseStandIn)):
        return v.to_array()
    return v


# --------------------------------------------------------------------------- public API
def load_smpl(path: str | Path, num_betas: int = 10) -> BodyData:
    """Load an SMPL model (.pkl as distributed, or the smplx-style .npz) as BodyData(kind="smpl").

    num_betas: keep the first K shape directions (SMPL files hold 10 or 300).
    Raises FileNotFoundError (pointing to assets_readme.md) for a missing file,
    pickle.UnpicklingError for a pickle that names a global outside the SMPL whitelist, and
    ValueError for a file with missing keys or wrong shapes.
    """
    path = check_input_file(Path(path).expanduser(), "SMPL model file", SMPL_HELP)
    if num_betas < 0:
        raise ValueError(f"num_betas must be >= 0, got {num_betas}")
    suffix = path.suffix.lower()
    if suffix == ".pkl":
        raw = read_smpl_pickle(path)
        source = "smpl-pkl"
    elif suffix == ".npz":
        raw = _read_smpl_npz(path)
        source = "smpl-npz"
    else:
        raise ValueError(f"{path}: an SMPL model must be a .pkl or .npz file, not {suffix!r}")
    try:
        return _body_from_raw(raw, num_betas, path, source)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None


def _read_smpl_npz(path: Path) -> dict:
    try:
        return read_npz(path, "SMPL model file", _REDOWNLOAD)
    except ValueError as e:
        if "pickled" in str(e):
            raise ValueError(
                f"{path}: this .npz holds pickled objects (probably a sparse J_regressor), "
                "which GNOCHI refuses to load; re-save it with dense numpy arrays, or use the "
                ".pkl as distributed"
            ) from None
        raise


def _body_from_raw(raw: dict, num_betas: int, path: Path, source: str) -> BodyData:
    missing = [k for k in _REQUIRED if k not in raw]
    if missing:
        raise ValueError(
            f"not an SMPL model: missing {missing} (found {sorted(raw)}); expected the "
            "SMPL .pkl as distributed or an smplx-style .npz"
        )
    v_template = _float("v_template", raw["v_template"])
    nv = v_template.shape[0] if v_template.ndim == 2 else -1
    if v_template.ndim != 2 or v_template.shape[1] != 3:
        raise ValueError(f"v_template must be (V, 3), got {v_template.shape}")

    shapedirs = _float("shapedirs", raw["shapedirs"])
    if shapedirs.ndim != 3 or shapedirs.shape[:2] != (nv, 3):
        raise ValueError(f"shapedirs must be (V, 3, K) with V={nv}, got {shapedirs.shape}")
    if num_betas > shapedirs.shape[2]:
        raise ValueError(f"num_betas={num_betas} but the file has {shapedirs.shape[2]} betas")
    shapedirs = np.ascontiguousarray(shapedirs[:, :, :num_betas])

    posedirs = _float("posedirs", raw["posedirs"])
    if posedirs.shape == (_NUM_POSE_FEATURES, nv * 3):  # some exports store smplx's (P, V*3)
        posedirs = posedirs.T.reshape(nv, 3, _NUM_POSE_FEATURES)
    elif posedirs.shape == (nv * 3, _NUM_POSE_FEATURES):
        posedirs = posedirs.reshape(nv, 3, _NUM_POSE_FEATURES)
    if posedirs.shape != (nv, 3, _NUM_POSE_FEATURES):
        raise ValueError(f"posedirs must be (V, 3, 207) with V={nv}, got {posedirs.shape}")

    weights = _float("weights", raw["weights"])
    J_regressor = _float("J_regressor", raw["J_regressor"])
    faces = np.asarray(raw["f"])
    if faces.dtype.kind not in "iu" or faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(
            f"f (faces) must be an integer (F, 3) array, got {faces.dtype} {faces.shape}"
        )
    parents = _parents_from_kintree(np.asarray(raw["kintree_table"]))
    if weights.shape != (nv, NUM_JOINTS) or J_regressor.shape != (NUM_JOINTS, nv):
        raise ValueError(
            f"weights {weights.shape} / J_regressor {J_regressor.shape} are not (V, 24) / "
            f"(24, V) with V={nv}; is this SMPL-H or SMPL-X rather than SMPL?"
        )
    for name, arr in (
        ("shapedirs", shapedirs),
        ("posedirs", posedirs),
        ("weights", weights),
        ("J_regressor", J_regressor),
    ):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} contains NaN or inf")
    return BodyData(
        v_template=v_template,
        faces=faces.astype(np.int64),
        weights=weights,
        J_regressor=J_regressor,
        parents=parents,
        shapedirs=shapedirs,
        posedirs=posedirs,
        kind="smpl",
        meta={"source": source, "file": path.name, "num_betas": int(num_betas)},
    )


def _float(name: str, x) -> np.ndarray:
    try:
        return np.array(x, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name} is not a numeric array ({e})") from None


def _parents_from_kintree(kt: np.ndarray) -> np.ndarray:
    if kt.ndim != 2 or kt.shape[0] != 2 or kt.dtype.kind not in "iuf":
        raise ValueError(f"kintree_table must be a (2, J) integer array, got {kt.dtype} {kt.shape}")
    row = kt[0].astype(np.int64)  # uint32 4294967295 -> 4294967295; int -1 stays -1
    row[(row == 4294967295) | (row == -1)] = -1
    if row.shape != PARENTS.shape or not np.array_equal(row, PARENTS):
        raise ValueError(
            f"kintree_table parents {row.tolist()} are not SMPL's 24-joint tree "
            f"{PARENTS.tolist()}; SMPL-H / SMPL-X files are not supported here"
        )
    return row
