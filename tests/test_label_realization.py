"""Label realization: whether a reaction makes the declared contacts of its interaction."""

from __future__ import annotations

import numpy as np
import pytest

from gnochi_core.body.model import Body
from gnochi_core.body.regions import body_regions
from gnochi_core.body.registry import load_body_data
from gnochi_core.synth.contacts import (
    LABEL_M,
    label_realization,
    label_targets,
    region_faces,
    surface_distance_reference,
)


@pytest.fixture(scope="module")
def pair():
    from gnochi_core.synth.synthesizer import synthesize

    (p,) = synthesize("hand_on_shoulder", n=1, seed=0)
    body = Body(load_body_data("open"))
    va = body.forward(p.a.axis_angle, p.a.transl).vertices
    vb = body.forward(p.b.axis_angle, p.b.transl).vertices
    return body, body_regions(body.data), va, vb, p


def test_a_synthesized_pair_realizes_its_label_in_both_roles(pair):
    body, regions, va, vb, p = pair
    r = label_realization(va, vb, body.faces, regions, "hand_on_shoulder")
    assert r["realized"] and r["worst_m"] <= LABEL_M
    # the contact is the one the synthesizer declared, measured on the surface
    (ra, rb) = p.meta["contacts"][0]
    faces = np.asarray(body.faces)
    # C = B: R's (A's) region ra against the surface of C's region rb
    want = surface_distance_reference(va[regions[ra]], vb[faces[region_faces(faces, regions[rb])]])
    got = label_realization(vb, va, body.faces, regions, "hand_on_shoulder", c_role="b")
    assert got["distances_m"] == pytest.approx([want], abs=1e-9)
    assert got["realized"]


def test_another_label_is_not_realized(pair):
    body, regions, va, vb, _ = pair
    r = label_realization(va, vb, body.faces, regions, "hug")
    assert not r["realized"] and r["worst_m"] > 0.1
    assert len(r["distances_m"]) == len(label_targets("hug", "a"))


def test_moving_r_away_breaks_the_realization(pair):
    body, regions, va, vb, _ = pair
    far = vb + np.array([0.0, 0.0, 0.05])  # 5 cm is more than the 2 cm of LABEL_M
    shifted = label_realization(va, far, body.faces, regions, "hand_on_shoulder")
    assert shifted["worst_m"] > LABEL_M and not shifted["realized"]


def test_unknown_label_lists_the_valid_ones(pair):
    body, regions, va, vb, _ = pair
    with pytest.raises(ValueError, match="labels: hug"):
        label_realization(va, vb, body.faces, regions, "tango")


def test_labels_for_a_touch_are_those_that_make_it():
    """A palm on a shoulder is made in the shoulder interactions (with C as either person,
    mirrored or not), never in a handshake; a touch no interaction makes gives none."""
    from gnochi_core.synth.contacts import labels_for_targets

    shoulder = labels_for_targets("left_shoulder_top:right_palm")
    assert "hand_on_shoulder" in shoulder and "hands_on_shoulders" in shoulder
    assert "handshake" not in shoulder and "hug" not in shoulder
    # the mirror of the same touch is made by the same one-handed interaction
    assert "hand_on_shoulder" in labels_for_targets("right_shoulder_top:left_palm")
    # every target must be among one reading's contacts
    both = labels_for_targets("left_upper_back:right_palm,right_upper_back:left_palm")
    assert "hug" in both and "handshake" not in both
    assert set(both) <= set(labels_for_targets("left_upper_back:right_palm"))
    assert labels_for_targets("left_sole:left_sole") == []
    assert labels_for_targets("upper_back:upper_back", ["hug", "back_to_back"]) == ["back_to_back"]
    with pytest.raises(ValueError, match="valid regions"):
        labels_for_targets("left_shoulder_top:flipper")
