"""The synthesizer optimizer's fast paths against slow, obvious references, bit for bit.

`_nearest` works one sample at a time and `_Posed` skins in an (S, 3, 4, P) layout with a
custom backward; both must give exactly the numbers (and gradients) of the batched dense
formulation they replace, so the synthesized pairs do not change.
"""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from gnochi_core.body import kinematics_torch as KT  # noqa: E402
from gnochi_core.body.rotations_torch import axis_angle_to_matrix  # noqa: E402
from gnochi_core.body.skeleton import NUM_JOINTS, PARENTS  # noqa: E402
from gnochi_core.synth import optimize as SO  # noqa: E402


def _nearest_ref(xa, xb):
    c = 0.5 * (xa.mean(1, keepdim=True) + xb.mean(1, keepdim=True))
    a, b = xa - c, xb - c
    a2, b2 = (a * a).sum(-1), (b * b).sum(-1)
    d2 = torch.baddbmm(b2[:, None, :], a, b.transpose(1, 2), alpha=-2.0)
    best_ab, idx_ab = d2.min(-1)
    best_ba, idx_ba = (d2 + a2[:, :, None]).min(-2)
    return (
        idx_ab,
        torch.sqrt((best_ab + a2).clamp(min=0.0)),
        idx_ba,
        torch.sqrt(best_ba.clamp(min=0.0)),
    )


def _skin_ref(pt, aa, transl):
    R = axis_angle_to_matrix(aa)
    G, _ = KT.forward_kinematics(R, pt["rest"], PARENTS)
    A = KT.skinning_transforms(G, pt["rest"])
    P, nj = A.shape[0], A.shape[1]
    T = pt["w"] @ A[:, :, :3, :].reshape(P, nj, 12).transpose(0, 1).reshape(nj, -1)
    T = T.reshape(-1, P, 3, 4).transpose(0, 1)
    x = (T * pt["vh"][None, :, None, :]).sum(-1) + transl[:, None, :]
    n = (T[..., :3] * pt["n"][None, :, None, :]).sum(-1)
    return x, n / n.norm(dim=-1, keepdim=True).clamp(min=1e-9)


def test_nearest_matches_dense_reference():
    g = torch.Generator().manual_seed(0)
    xa = torch.rand(5, 300, 3, generator=g)
    xb = torch.rand(5, 280, 3, generator=g) + 0.3
    xb[:, :20] = xa[:, :20]  # exact duplicates: ties keep the first index
    for u, v in zip(SO._nearest(xa, xb), _nearest_ref(xa, xb), strict=True):
        assert torch.equal(u, v)


def test_posed_samples_match_reference_with_gradients():
    rng = np.random.default_rng(1)
    s = 200
    w = rng.random((s, NUM_JOINTS)) * (rng.random((s, NUM_JOINTS)) < 0.2)
    w[:, 0] += 1e-3
    w /= w.sum(1, keepdims=True)
    nrm = rng.normal(size=(s, 3))
    pt = {
        "rest": torch.as_tensor(rng.normal(size=(NUM_JOINTS, 3)) * 0.3, dtype=torch.float32),
        "w": torch.as_tensor(w, dtype=torch.float32),
        "vh": torch.as_tensor(np.c_[rng.normal(size=(s, 3)), np.ones(s)], dtype=torch.float32),
        "n": torch.as_tensor(nrm / np.linalg.norm(nrm, axis=1, keepdims=True), dtype=torch.float32),
        "caps": torch.as_tensor(
            np.c_[rng.normal(size=(NUM_JOINTS, 6)) * 0.1, np.full(NUM_JOINTS, 0.05)],
            dtype=torch.float32,
        ),
    }
    aa0 = torch.as_tensor(rng.normal(size=(6, NUM_JOINTS, 3)) * 0.4, dtype=torch.float32)
    t0 = torch.as_tensor(rng.normal(size=(6, 3)), dtype=torch.float32)
    wx = torch.as_tensor(rng.normal(size=(6, s, 3)), dtype=torch.float32)
    wn = torch.as_tensor(rng.normal(size=(6, s, 3)), dtype=torch.float32)
    outs = []
    for f in (
        lambda a, t: (lambda p: (p.x, p.n))(SO._Posed(pt, a, t)),
        lambda a, t: _skin_ref(pt, a, t),
    ):
        aa, tr = aa0.clone().requires_grad_(True), t0.clone().requires_grad_(True)
        x, n = f(aa, tr)
        ((x * wx).sum() + (n * wn).sum()).backward()
        outs.append((x.detach(), n.detach(), aa.grad, tr.grad))
    for u, v in zip(*outs, strict=True):
        assert torch.equal(u, v)
