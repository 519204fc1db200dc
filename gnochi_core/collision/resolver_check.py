"""The exact pair check the resolver reports before and after (`gnochi resolve`, tests, bench).

`check_pair(body, pose_a, pose_b)` is `gnochi_core.collision.metrics.check_pair` when that
module is present; otherwise the same keys from `volume` directly (training/tooling: igl for
the min distance):
``{"inter_cm3", "iou", "min_distance_m", "contact", "self_inter_cm3"}``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["check_pair", "pair_checker", "CONTACT_M"]

#: DESIGN.md: a pair is in contact when its min distance is <= 1 cm or Inter > 0.
CONTACT_M = 0.01


def pair_checker(body):
    """A callable (pose_a, pose_b) -> check dict with the per-body set-up done once."""
    try:
        from .metrics import PairChecker
    except ImportError:
        return lambda a, b: _check_pair_volume(body, a, b)
    checker = PairChecker(body)
    return lambda a, b: dict(checker(a, b))


def check_pair(body, pose_a, pose_b) -> dict:
    """The exact check of one pair (see the module docstring)."""
    return pair_checker(body)(pose_a, pose_b)


def _check_pair_volume(body, pose_a, pose_b) -> dict:
    from .sdf_exact import mesh_components
    from .volume import intersection_volume, iou, mesh_volume, min_surface_distance

    faces = np.asarray(body.faces)
    shell = faces[mesh_components(faces)[0]]
    va = body.forward(pose_a.axis_angle, pose_a.transl).vertices
    vb = body.forward(pose_b.axis_angle, pose_b.transl).vertices
    inter = intersection_volume(va, shell, vb, shell)
    dmin = min_surface_distance(va, shell, vb, shell)
    return {
        "inter_cm3": inter * 1e6,
        "iou": iou(inter, mesh_volume(va, shell), mesh_volume(vb, shell)),
        "min_distance_m": float(dmin),
        "contact": bool(dmin <= CONTACT_M or inter > 0),
        "self_inter_cm3": None,
    }
