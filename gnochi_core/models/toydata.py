"""A tiny synthetic data set for tests and benchmarks (not for real training).

Two people face each other about 0.6 m apart; each pose is the shipped ``standing`` example
with random joint noise. Groups are split 80/20 into train/test; each group has one base pair
(variant 0) and `variants` noisier copies. ``inter_cm3`` and ``min_distance_m`` are
placeholders (0 and 5 cm): nothing here is checked against the meshes.

With ``labelled=True`` the groups alternate between two interactions, stored as synthesized
groups of archetypes "hug" (B 0.6 m in front of A, facing A) and "back_to_back" (B 0.6 m
behind A, facing away from A): in both, each person sees the other where the label says, for the label-conditioned cVAE's tests.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gnochi_core.io.dataset_folder import shard_name, write_manifest, write_shard
from gnochi_core.io.examples import example_path
from gnochi_core.io.posefile import read_pose


def _noisy(base: np.ndarray, rng, n: int, scale: float) -> np.ndarray:
    aa = np.broadcast_to(base, (n, 24, 3)).copy()
    aa[:, 1:] += rng.normal(scale=scale, size=(n, 23, 3))
    aa[:, [16, 17]] += rng.normal(scale=2 * scale, size=(n, 2, 3))  # shoulders move more
    return aa


def make_toy_dataset(
    folder: str | Path,
    groups: int = 10,
    variants: int = 9,
    seed: int = 0,
    noise: float = 0.12,
    labelled: bool = False,
) -> Path:
    """Write a `gnochi-dataset/1` folder with groups * (1 + variants) pairs; returns the folder."""
    folder = Path(folder)
    rng = np.random.default_rng(seed)
    base = read_pose(example_path("standing")).axis_angle
    per = 1 + variants
    n = groups * per
    gid = np.repeat(np.arange(groups), per)
    var = np.tile(np.arange(per), groups)
    # one base pose per group, then the variants as noise around it
    a_base = _noisy(base, rng, groups, noise)
    b_base = _noisy(base, rng, groups, noise)
    a_aa = np.where(
        (var == 0)[:, None, None],
        a_base[gid],
        _noisy(np.zeros((24, 3)), rng, n, noise / 2) + a_base[gid],
    )
    b_aa = np.where(
        (var == 0)[:, None, None],
        b_base[gid],
        _noisy(np.zeros((24, 3)), rng, n, noise / 2) + b_base[gid],
    )
    a_aa[:, 0] = rng.normal(scale=0.05, size=(n, 3))
    b_aa[:, 0] = np.array([0.0, np.pi, 0.0]) + rng.normal(scale=0.05, size=(n, 3))
    b_aa[:, 0, 1] += rng.normal(scale=0.3, size=n)
    behind = (gid % 2 == 1) if labelled else np.zeros(n, bool)  # back to back: B behind A
    a_t = rng.normal(scale=0.02, size=(n, 3))
    a_t[:, 1] = 0.0
    b_t = np.stack(
        [rng.normal(scale=0.1, size=n), np.zeros(n), 0.6 + rng.normal(scale=0.05, size=n)], 1
    )
    b_t[behind, 2] *= -1.0
    arrays = {
        "a_axis_angle": a_aa,
        "a_transl": a_t,
        "b_axis_angle": b_aa,
        "b_transl": b_t,
        "group": gid,
        "variant": var,
        "inter_cm3": np.zeros(n),
        "min_distance_m": np.full(n, 0.05),
    }
    half = n // 2
    shards = [
        write_shard(folder / shard_name(i), {k: v[s] for k, v in arrays.items()})
        for i, s in enumerate((slice(0, half), slice(half, n)))
    ]
    n_test = max(1, groups // 5)
    names = {
        f"toy/{g:03d}": {
            "split": "test" if g >= groups - n_test else "train",
            "source": "synth" if labelled else "toy",
            "archetype": ("back_to_back" if g % 2 else "hug") if labelled else "facing",
        }
        for g in range(groups)
    }
    write_manifest(
        folder,
        {
            "groups": names,
            "shards": shards,
            "body": "open",
            "preset": "toy",
            "seeds": [seed],
            "code_version": "toy",
            "counts": {"pairs": n},
        },
    )
    return folder
