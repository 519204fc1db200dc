"""The slider's refine carry: each candidate's refine change, blended along the slider, gives
the stored (refined) poses at the ends and agrees with its one-joint-at-a-time reference."""

from __future__ import annotations

import numpy as np

from gnochi_core.copilot.carry import (
    carry_corrections,
    carry_corrections_reference,
    refine_correction,
)


def _pose(rng, scale=0.6):
    return rng.normal(scale=scale, size=(24, 3)), rng.normal(scale=0.3, size=3)


def test_ends_are_the_refined_poses_and_the_middle_is_between():
    rng = np.random.default_rng(0)
    plain_a, plain_b = _pose(rng), _pose(rng)
    ref_a = (plain_a[0] + rng.normal(scale=0.2, size=(24, 3)), plain_a[1] + [0.05, 0.0, -0.1])
    ref_b = (plain_b[0] + rng.normal(scale=0.2, size=(24, 3)), plain_b[1] + [0.0, 0.02, 0.1])
    ca, cb = refine_correction(*plain_a, *ref_a), refine_correction(*plain_b, *ref_b)
    from gnochi_core.body.rotations import axis_angle_to_matrix as R

    for plain, ref, t in ((plain_a, ref_a, 0.0), (plain_b, ref_b, 1.0)):
        aa, tr = carry_corrections(*plain, ca, cb, t)
        assert np.abs(R(aa) - R(ref[0])).max() < 1e-9 and np.allclose(tr, ref[1])
    # zero corrections give the live decode back
    zero = (np.zeros((24, 3)), np.zeros(3))
    aa, tr = carry_corrections(*plain_a, zero, zero, 0.3)
    assert np.abs(R(aa) - R(plain_a[0])).max() < 1e-9 and np.allclose(tr, plain_a[1])
    # the root offset is blended linearly
    _, tr = carry_corrections(*plain_a, ca, cb, 0.25)
    assert np.allclose(tr, plain_a[1] + 0.75 * ca[1] + 0.25 * cb[1])


def test_fast_and_reference_agree():
    rng = np.random.default_rng(1)
    live = _pose(rng)
    ca = (rng.normal(scale=0.3, size=(24, 3)), rng.normal(scale=0.1, size=3))
    cb = (rng.normal(scale=0.3, size=(24, 3)), rng.normal(scale=0.1, size=3))
    from gnochi_core.body.rotations import axis_angle_to_matrix as R

    for t in (0.0, 0.3, 0.5, 0.9, 1.0):
        fast = carry_corrections(*live, ca, cb, t)
        ref = carry_corrections_reference(*live, ca, cb, t)
        assert np.abs(R(fast[0]) - R(ref[0])).max() < 1e-9
        assert np.allclose(fast[1], ref[1])
