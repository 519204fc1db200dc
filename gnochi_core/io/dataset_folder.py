"""Dataset on disk: shards plus a manifest (format ``gnochi-dataset/1``).

Layout of a dataset folder::

    manifest.json          counts, seeds, preset, code version, sources, groups + their split
    shard-00000.npz        np.savez_compressed, allow_pickle=False; arrays below
    ...

Shard arrays (N pairs; world coordinates, both people on the manifest's body):

- ``a_axis_angle (N, 24, 3)``, ``a_transl (N, 3)``: person A (the conditioning C by default)
- ``b_axis_angle (N, 24, 3)``, ``b_transl (N, 3)``: person B (the reaction R)
- ``group (N,) int32``: index into ``manifest["groups"]`` (a name -> split, source, archetype)
- ``variant (N,) int32``: 0 for a base pair, k >= 1 for its k-th augmented variant
- ``inter_cm3 (N,)``, ``min_distance_m (N,)``: the exact check of the stored pair

Every file is written atomically; the manifest is written last, so a folder with a manifest
whose shards all exist and match their recorded sha256 is complete.

A manifest never chooses which other files get loaded: its ``body`` names a registered body
(`FILE_BODIES`: "open", "smpl"), never a path. A data set built on a body file is read with
that file given on the command line (``--body FILE``, the `body` argument of `read_manifest`
and `load_dataset`), which replaces the manifest's value.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gnochi_core.io.posefile import FILE_BODIES
from gnochi_core.util.files import atomic_write_json, atomic_write_npz, read_npz, read_versioned

DATASET_FORMAT = "gnochi-dataset/1"
SHARD_KEYS = (
    "a_axis_angle",
    "a_transl",
    "b_axis_angle",
    "b_transl",
    "group",
    "variant",
    "inter_cm3",
    "min_distance_m",
    "label_realized",
)
_DTYPES = {"group": np.int32, "variant": np.int32, "label_realized": bool}
#: Keys a shard may lack (older shards, hand-made ones): the value they read as.
#: label_realized: the pair makes its group label's declared contacts (True for "any" groups).
_DEFAULTS = {"label_realized": True}
_SHAPES = {
    "a_axis_angle": (24, 3),
    "a_transl": (3,),
    "b_axis_angle": (24, 3),
    "b_transl": (3,),
    "group": (),
    "variant": (),
    "inter_cm3": (),
    "min_distance_m": (),
    "label_realized": (),
}


def shard_name(index: int) -> str:
    return f"shard-{index:05d}.npz"


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def write_shard(path: str | Path, arrays: dict) -> dict:
    """Validate and atomically write one shard; returns its manifest entry."""
    path = Path(path)
    n = None
    clean = {}
    for k in SHARD_KEYS:
        if k not in arrays and k not in _DEFAULTS:
            raise ValueError(f"shard {path.name}: missing array {k!r}")
        if k in arrays:
            a = np.asarray(arrays[k])
        else:
            a = np.full(len(np.asarray(arrays[SHARD_KEYS[0]])), _DEFAULTS[k])
        if n is None:
            n = a.shape[0]
        if a.shape != (n,) + _SHAPES[k]:
            raise ValueError(f"shard {path.name}: {k} must be {(n,) + _SHAPES[k]}, got {a.shape}")
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            raise ValueError(f"shard {path.name}: {k} contains NaN or inf")
        want = _DTYPES.get(k, np.float64)
        if want is bool and a.dtype != bool:
            raise ValueError(f"shard {path.name}: {k} must be bool, got {a.dtype}")
        clean[k] = a.astype(want)
    atomic_write_npz(path, **clean)
    return {"file": path.name, "pairs": int(n), "sha256": file_sha256(path)}


#: How to re-create a damaged shard: the build rebuilds shards whose checksum does not match.
_SHARD_FIX = (
    "re-create it by rerunning the `gnochi dataset build` command that made this folder "
    "(it rebuilds damaged shards)"
)


def write_manifest(folder: str | Path, manifest: dict) -> Path:
    manifest = dict(manifest)
    manifest["format"] = DATASET_FORMAT
    return atomic_write_json(Path(folder) / "manifest.json", manifest)


def read_manifest(folder: str | Path, body: str | None = None) -> dict:
    """The manifest of a dataset folder. `body`, a body spec from the command line (a name or
    a body file), replaces the manifest's ``body``; without it, that field must name a
    registered body (`check_manifest_body`)."""
    folder = Path(folder)
    path = folder / "manifest.json"
    if not path.is_file():
        raise FileNotFoundError(
            f"{folder} is not a dataset (no manifest.json); build one with "
            "`gnochi dataset build --preset tiny --out DIR`"
        )
    m = read_versioned(path, DATASET_FORMAT, "dataset manifest")
    for key in ("groups", "shards"):
        if key not in m:
            raise ValueError(f"{path}: manifest lacks {key!r}")
    if body is not None:
        m["body"] = str(body)
    else:
        check_manifest_body(m, path)
    return m


def check_manifest_body(manifest: dict, path: str | Path) -> str:
    """The manifest's ``body`` (default "open") when it is a registered body name; ValueError
    naming the manifest file, the value and the fix otherwise (a path in a data file never
    loads)."""
    body = manifest.get("body", "open")
    if isinstance(body, str) and body in FILE_BODIES:
        return body
    names = ", ".join(map(repr, FILE_BODIES))
    if not isinstance(body, str) or not body:
        raise ValueError(f'{path}: "body" must be one of {names}, got {body!r}')
    raise ValueError(
        f"{path}: body {body!r} is not a registered body ({names}); a data set manifest names "
        "its body and never gives a path to one: pass the body file on the command line with "
        "--body FILE (for SMPL, set $GNOCHI_SMPL_PATH and name the body 'smpl')"
    )


@dataclass(frozen=True)
class Dataset:
    """All (or one split's) pairs of a dataset folder, concatenated. Arrays as in SHARD_KEYS."""

    arrays: dict
    manifest: dict
    group_names: tuple[str, ...]

    def __len__(self) -> int:
        return int(self.arrays["group"].shape[0])

    def __getitem__(self, key: str) -> np.ndarray:
        return self.arrays[key]

    def split_of_group(self) -> np.ndarray:
        """(G,) split name per group index."""
        return np.array([self.manifest["groups"][g]["split"] for g in self.group_names])

    def pair(self, i: int):
        from gnochi_core.pose import Pair, Pose

        a = Pose(
            self.arrays["a_axis_angle"][i],
            self.arrays["a_transl"][i],
            body=self.manifest.get("body", "open"),
        )
        b = Pose(
            self.arrays["b_axis_angle"][i],
            self.arrays["b_transl"][i],
            body=self.manifest.get("body", "open"),
        )
        g = self.group_names[int(self.arrays["group"][i])]
        return Pair(
            a,
            b,
            body=a.body,
            meta={
                "group": g,
                "variant": int(self.arrays["variant"][i]),
                **{k: v for k, v in self.manifest["groups"][g].items()},
            },
        )


def load_dataset(
    folder: str | Path, split: str | None = None, verify: bool = False, body: str | None = None
) -> Dataset:
    """Load a dataset folder; `split` = 'train' | 'test' | None (all). `verify` checks sha256.
    `body`: the command line's body spec, replacing the manifest's (`read_manifest`)."""
    folder = Path(folder)
    m = read_manifest(folder, body)
    if split not in (None, "train", "test"):
        raise ValueError(f"split must be 'train', 'test' or None, got {split!r}")
    names = tuple(m["groups"].keys())
    parts: dict[str, list] = {k: [] for k in SHARD_KEYS}
    for entry in m["shards"]:
        path = folder / entry["file"]
        if not path.is_file():
            raise FileNotFoundError(
                f"{folder}: shard {entry['file']} is missing; rebuild or resume the build"
            )
        if verify and file_sha256(path) != entry["sha256"]:
            raise ValueError(f"{path}: checksum mismatch; the shard is corrupt, rebuild it")
        z = read_npz(path, "dataset shard", _SHARD_FIX, keys=SHARD_KEYS)
        missing = [k for k in SHARD_KEYS if k not in z and k not in _DEFAULTS]
        if missing:
            raise ValueError(f"{path}: the shard lacks {missing}; {_SHARD_FIX}")
        n = len(z[SHARD_KEYS[0]])
        for k in SHARD_KEYS:
            parts[k].append(z[k] if k in z else np.full(n, _DEFAULTS[k]))
    arrays = {
        k: (np.concatenate(v) if v else np.zeros((0,) + _SHAPES[k], _DTYPES.get(k, np.float64)))
        for k, v in parts.items()
    }
    if split is not None:
        splits = np.array([m["groups"][g]["split"] for g in names])
        keep = splits[arrays["group"]] == split if len(names) else np.zeros(0, bool)
        arrays = {k: v[keep] for k, v in arrays.items()}
    return Dataset(arrays=arrays, manifest=m, group_names=names)
