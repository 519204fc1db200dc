"""Dataset shards + manifest: round trip, split selection, validation, checksums."""

import numpy as np
import pytest

from gnochi_core.io.dataset_folder import (
    load_dataset,
    read_manifest,
    shard_name,
    write_manifest,
    write_shard,
)


def fake_arrays(n, groups, rng):
    return {
        "a_axis_angle": rng.normal(size=(n, 24, 3)),
        "a_transl": rng.normal(size=(n, 3)),
        "b_axis_angle": rng.normal(size=(n, 24, 3)),
        "b_transl": rng.normal(size=(n, 3)),
        "group": rng.integers(0, groups, n),
        "variant": rng.integers(0, 10, n),
        "inter_cm3": rng.uniform(0, 1, n),
        "min_distance_m": rng.uniform(0, 0.01, n),
    }


def test_round_trip_and_split(tmp_path):
    rng = np.random.default_rng(0)
    shards = [write_shard(tmp_path / shard_name(i), fake_arrays(7, 3, rng)) for i in range(2)]
    groups = {"hug/0": {"split": "train"}, "hug/1": {"split": "test"}, "bvh/x": {"split": "train"}}
    write_manifest(tmp_path, {"groups": groups, "shards": shards, "body": "open"})
    ds = load_dataset(tmp_path, verify=True)
    assert len(ds) == 14
    train, test = load_dataset(tmp_path, "train"), load_dataset(tmp_path, "test")
    assert len(train) + len(test) == 14
    assert set(ds.group_names[g] for g in test["group"]) <= {"hug/1"}
    p = ds.pair(0)
    np.testing.assert_array_equal(p.a.axis_angle, ds["a_axis_angle"][0])


def test_validation(tmp_path):
    rng = np.random.default_rng(1)
    arr = fake_arrays(3, 1, rng)
    arr["b_transl"] = arr["b_transl"][:, :2]
    with pytest.raises(ValueError, match="b_transl"):
        write_shard(tmp_path / "s.npz", arr)
    arr = fake_arrays(3, 1, rng)
    arr["a_axis_angle"][0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        write_shard(tmp_path / "s.npz", arr)
    with pytest.raises(FileNotFoundError, match="gnochi dataset build"):
        read_manifest(tmp_path / "nothing")
    entry = write_shard(tmp_path / shard_name(0), fake_arrays(3, 1, rng))
    write_manifest(tmp_path, {"groups": {"g": {"split": "train"}}, "shards": [entry]})
    (tmp_path / shard_name(0)).write_bytes(b"corrupt")
    with pytest.raises(ValueError, match="checksum"):
        load_dataset(tmp_path, verify=True)
