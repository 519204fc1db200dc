"""An interaction label through augmentation: which joints the noise leaves alone, and whether
a stored pair still makes its label's declared contacts.

A synthesized base pair makes its archetype's contacts (``archetypes.toml``): a hug's palms on
the partner's back. Per-joint noise of up to 30° at a shoulder and 35° at an elbow moves a
palm 15-25 cm, so an augmented copy keeps the pair's closeness but, most of the time, not its
label: it is a pair in contact, not a hug. Two things keep the label honest:

- **Hold** (`contact_hold`): the joints that carry a declared contact get no noise, in both
  people: the joints whose skin the contact's regions lie on (by dominant skinning weight) and
  every joint above them, up to the root. The contact's reading (which person is A, mirrored
  or not) is the one the base pair realizes best (`synth.contacts.label_realization`). The
  rest of the body (legs, head, the free arm) is varied as before.
- **Check** (`label_realized`): after the resolver and the contact filter, a stored pair's
  declared contacts are measured again, with the same 2 cm rule as `gnochi eval --labels`.
  The shard stores the answer per pair (``label_realized``); training conditions on the
  label only the pairs that realize it and trains the others as ``any``.
"""

from __future__ import annotations

import numpy as np

from gnochi_core.body.regions import body_regions
from gnochi_core.body.skeleton import NUM_JOINTS
from gnochi_core.pose import Pose
from gnochi_core.synth.contacts import LABEL_M, label_realization, touch_alternatives

__all__ = ["region_joints", "contact_hold", "label_realized", "pair_vertices"]


def region_joints(data, region: np.ndarray) -> np.ndarray:
    """(24,) bool: the joints a region's vertices are dominated by, and all their ancestors."""
    parents = np.asarray(data.parents)
    out = np.zeros(NUM_JOINTS, bool)
    for j in np.unique(np.asarray(data.weights)[np.asarray(region)].argmax(1)):
        while j >= 0 and not out[j]:
            out[j] = True
            j = int(parents[j])
    return out


def pair_vertices(body, a: Pose, b: Pose) -> tuple[np.ndarray, np.ndarray]:
    """The posed vertices (V, 3) of both people."""
    return (
        body.forward(a.axis_angle, a.transl).vertices,
        body.forward(b.axis_angle, b.transl).vertices,
    )


def label_realized(body, a: Pose, b: Pose, label: str, within_m: float = LABEL_M) -> dict:
    """`synth.contacts.label_realization` of the pair with C = a or b, mirrored or not."""
    va, vb = pair_vertices(body, a, b)
    return label_realization(
        va, vb, body.faces, body_regions(body.data), label, c_role="auto", within_m=within_m
    )


def contact_hold(body, a: Pose, b: Pose, label: str) -> tuple[np.ndarray, dict]:
    """(hold (2, 24) bool: the joints of a and of b that carry the label's contacts, in the
    reading the pair realizes best; that `label_realized` answer)."""
    real = label_realized(body, a, b, label)
    targets = dict(touch_alternatives(label, "auto"))[real["reading"]]
    c_is_a = real["reading"].split(":", 1)[1].startswith("a")
    regions = body_regions(body.data)
    hold = np.zeros((2, NUM_JOINTS), bool)
    for t in targets:
        c, r = (
            region_joints(body.data, regions[t.c_region]),
            region_joints(body.data, regions[t.r_region]),
        )
        hold[0] |= c if c_is_a else r
        hold[1] |= r if c_is_a else c
    return hold, real
