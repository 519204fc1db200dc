"""Training inputs shared by the three stages: data sets, body, capsule tolerance D_T, metadata."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from gnochi_core.body.data import BodyData
from gnochi_core.body.registry import load_body_data
from gnochi_core.collision.capsules import capsule_tolerance, fit_capsules
from gnochi_core.io.dataset_folder import Dataset, load_dataset
from gnochi_core.models.features import capsule_distances_world
from gnochi_core.models.train.common import code_version

log = logging.getLogger("gnochi.train")


def load_split(
    data: str | Path, split: str, required: bool = True, body: str | None = None
) -> Dataset | None:
    """One split of a data set; `body` (a body spec from the command line) replaces the
    manifest's body name."""
    ds = load_dataset(data, split, body=body)
    if len(ds) == 0:
        if required:
            raise ValueError(
                f"{data}: the {split} split is empty; build a data set with "
                "`gnochi dataset build --preset tiny --out DIR`"
            )
        return None
    return ds


def body_for(ds: Dataset, body: str | None = None) -> BodyData:
    """The body the data set was built on (manifest 'body'), or `body` when given."""
    return load_body_data(body or ds.manifest.get("body", "open"))


def rest_joints(data: BodyData) -> np.ndarray:
    return np.asarray(data.J_regressor, np.float64) @ np.asarray(data.v_template, np.float64)


def body_capsules(data: BodyData) -> np.ndarray:
    return np.asarray(
        data.capsules if data.capsules is not None else fit_capsules(data), np.float64
    )


def tolerance_from_data(
    ds: Dataset, data: BodyData, quantile: float, max_pairs: int = 20000, seed: int = 0
) -> tuple[np.ndarray, dict]:
    """D_T (24, 24) from the collision-free pairs of `ds` (inter_cm3 == 0), both orientations.

    Falls back to every pair (with a warning) when fewer than 20 are collision-free.
    """
    free = np.flatnonzero(np.asarray(ds["inter_cm3"]) <= 0.0)
    source = "collision-free pairs"
    if len(free) < 20:
        log.warning(
            "only %d collision-free pairs: D_T uses all %d training pairs", len(free), len(ds)
        )
        free, source = np.arange(len(ds)), "all pairs (too few collision-free)"
    if len(free) > max_pairs:
        free = np.sort(np.random.default_rng(seed).choice(free, max_pairs, replace=False))
    D = capsule_distances_world(
        ds["a_axis_angle"][free],
        ds["a_transl"][free],
        ds["b_axis_angle"][free],
        ds["b_transl"][free],
        rest_joints(data),
        data.parents,
        body_capsules(data),
    )
    D_T = capsule_tolerance(np.concatenate([D, np.swapaxes(D, -1, -2)]), quantile)
    return D_T, {"pairs": int(len(free)), "source": source, "quantile": float(quantile)}


def dataset_meta(data: str | Path, ds: Dataset) -> dict:
    m = ds.manifest
    return {
        "path": str(data),
        "pairs": len(ds),
        "preset": m.get("preset"),
        "body": m.get("body", "open"),
        "code_version": m.get("code_version"),
        "seeds": m.get("seeds", m.get("seed")),
    }


def run_meta(cfg, data: str | Path, ds: Dataset, loop, **extra) -> dict:
    from gnochi_core.models.config import config_to_dict

    return {
        "train_config": config_to_dict(cfg),
        "dataset": dataset_meta(data, ds),
        "steps": loop.step,
        "train_seconds": round(loop.elapsed, 1),
        "code_version": code_version(),
        **extra,
    }
