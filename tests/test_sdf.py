"""Signed distance: the exact igl path, the fast per-part path, and the two against each other.

The headline check (C2 item 2): on 10 random plausible poses, the fast SDF agrees with the
exact SDF of the LBS-posed mesh within 5 mm for points within 3 cm of the surface, and the
signs agree beyond 5 mm. Points where the posed mesh intersects itself are left out (counted):
there the exact reference is no distance field (its winding-number and pseudonormal signs
disagree). See gnochi_core.collision.sdf.validate.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from gnochi_core.collision.sdf import fast as sdf_fast
from gnochi_core.collision.sdf.asset import PART_SDF_FORMAT, load_part_sdf, part_sdf_path

igl = pytest.importorskip("igl")

from gnochi_core.body.model import Body  # noqa: E402
from gnochi_core.collision.sdf.exact import (  # noqa: E402
    SIGN_TYPES,
    MeshSDF,
    signed_distance_exact,
    winding_number_inside,
)
from gnochi_core.collision.sdf.validate import (  # noqa: E402
    random_plausible_poses,
    sample_near_surface,
    validate_fast_sdf,
)

RADIUS = 0.1


def icosphere(radius: float = RADIUS, subdivisions: int = 4):
    """(V, 3), (F, 3) outward-oriented icosphere (numpy only)."""
    t = (1 + 5**0.5) / 2
    v = np.array(
        [
            [-1, t, 0],
            [1, t, 0],
            [-1, -t, 0],
            [1, -t, 0],
            [0, -1, t],
            [0, 1, t],
            [0, -1, -t],
            [0, 1, -t],
            [t, 0, -1],
            [t, 0, 1],
            [-t, 0, -1],
            [-t, 0, 1],
        ],
        float,
    )
    f = np.array(
        [
            [0, 11, 5],
            [0, 5, 1],
            [0, 1, 7],
            [0, 7, 10],
            [0, 10, 11],
            [1, 5, 9],
            [5, 11, 4],
            [11, 10, 2],
            [10, 7, 6],
            [7, 1, 8],
            [3, 9, 4],
            [3, 4, 2],
            [3, 2, 6],
            [3, 6, 8],
            [3, 8, 9],
            [4, 9, 5],
            [2, 4, 11],
            [6, 2, 10],
            [8, 6, 7],
            [9, 8, 1],
        ]
    )
    verts = list(v / np.linalg.norm(v, axis=1, keepdims=True))

    def mid(cache, a, b):
        key = (min(a, b), max(a, b))
        if key not in cache:
            m = verts[a] + verts[b]
            verts.append(m / np.linalg.norm(m))
            cache[key] = len(verts) - 1
        return cache[key]

    for _ in range(subdivisions):
        cache, nf = {}, []
        for a, b, c in f:
            ab, bc, ca = mid(cache, a, b), mid(cache, b, c), mid(cache, c, a)
            nf += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
        f = np.array(nf)
    return np.asarray(verts) * radius, f.astype(np.int64)


@pytest.fixture(scope="module")
def part_sdf():
    return load_part_sdf()


# ----------------------------------------------------------------------------- exact path
@pytest.mark.parametrize("sign", SIGN_TYPES)
def test_exact_sphere_matches_analytic(sign):
    V, F = icosphere()
    rng = np.random.default_rng(0)
    d = rng.normal(size=(2000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = rng.uniform(0.02, 0.16, size=(2000, 1))
    P = d * r
    got = signed_distance_exact(P, V, F, sign=sign)
    want = r[:, 0] - RADIUS
    # the icosphere's chord error is ~0.05 mm at this resolution
    assert np.abs(got - want).max() < 1e-3
    far = np.abs(want) > 2e-3
    assert np.all(np.sign(got[far]) == np.sign(want[far]))


def test_exact_closest_points_and_reuse():
    V, F = icosphere()
    rng = np.random.default_rng(1)
    P = rng.uniform(-0.15, 0.15, size=(500, 3))
    m = MeshSDF(V, F)
    d, c, n, face = m.query(P, closest=True)
    np.testing.assert_allclose(np.linalg.norm(c, axis=1), RADIUS, atol=1e-3)
    radial = P / np.linalg.norm(P, axis=1, keepdims=True)
    assert np.all(np.einsum("ni,ni->n", n, radial) > 0.99)  # outward
    assert face.shape == (500,) and face.min() >= 0 and face.max() < len(F)
    np.testing.assert_allclose(m.query(P), signed_distance_exact(P, V, F), atol=1e-12)


def test_exact_union_of_overlapping_shells():
    V, F = icosphere()
    V2 = V + np.array([0.12, 0.0, 0.0])
    Vu = np.concatenate([V, V2])
    Fu = np.concatenate([F, F + len(V)])
    P = np.array([[0.06, 0.0, 0.0], [0.06, 0.05, 0.0], [-0.2, 0.0, 0.0], [0.06, 0.2, 0.0]])
    want = np.minimum(np.linalg.norm(P, axis=1), np.linalg.norm(P - [0.12, 0, 0], axis=1)) - RADIUS
    got = signed_distance_exact(P, Vu, Fu)
    assert np.all(got[:2] < 0)  # inside both spheres
    np.testing.assert_allclose(got[2:], want[2:], atol=1e-3)
    assert MeshSDF(Vu, Fu).num_components == 2


def test_winding_number_inside():
    V, F = icosphere()
    P = np.array([[0, 0, 0], [0.05, 0.05, 0], [0.2, 0, 0], [0, 0.11, 0]])
    np.testing.assert_array_equal(winding_number_inside(P, V, F), [True, True, False, False])


def test_exact_bad_inputs():
    V, F = icosphere(subdivisions=1)
    with pytest.raises(ValueError, match="points"):
        signed_distance_exact(np.zeros((4, 2)), V, F)
    with pytest.raises(ValueError, match="NaN"):
        signed_distance_exact(np.array([[np.nan, 0, 0]]), V, F)
    with pytest.raises(ValueError, match="faces"):
        signed_distance_exact(np.zeros((1, 3)), V, F + len(V))
    with pytest.raises(ValueError, match="sign"):
        signed_distance_exact(np.zeros((1, 3)), V, F, sign="ray")


# ----------------------------------------------------------------------------- fast path
def test_fast_at_rest_equals_exact_within_grid_error(part_sdf, open_body_data):
    out = Body(open_body_data).forward(np.zeros((24, 3)))
    P = sample_near_surface(out.vertices, open_body_data.faces, 10000, np.random.default_rng(2))
    e = signed_distance_exact(P, out.vertices, open_body_data.faces)
    f = part_sdf.sdf(P, out.transforms)
    err = np.abs(f - e)
    # 5 mm grid: ~0.8 mm at the 95th percentile, the worst cells on the fingers ~3 mm
    assert np.percentile(err, 95) < 1.2e-3
    assert err.max() < 4e-3
    big = np.abs(e) > 0.005
    assert np.all(np.sign(f[big]) == np.sign(e[big]))


def test_fast_agrees_with_exact_on_random_poses(part_sdf, open_body_data):
    """C2 item 2: within 5 mm for points within 3 cm, signs agree for |d| > 5 mm."""
    r = validate_fast_sdf(part_sdf, open_body_data, n_poses=10, n_points=2000, seed=0, naive=True)
    assert r["points"] > 19000 and r["excluded"] < 0.01 * 20000
    assert r["max_mm"] <= 5.0, r
    assert r["sign_disagree_beyond_5mm"] == 0, r
    assert r["p95_mm"] < 1.5, r
    # the COAP-style min of rigid part SDFs is the measured counter-example
    assert r["naive"]["p95_mm"] > 5.0, r["naive"]


def test_fast_sign_near_a_strongly_twisted_wrist(part_sdf, open_body_data):
    """A reaction the shipped model made (right wrist twisted 2.6 rad): a walk on the folded
    posed mesh ended in the wrong basin and signed a point 5.9 cm outside the body as 6.6 cm
    inside. Deeper than `walk_depth`, a walk's inside answer also needs a part grid's."""
    import json

    d = json.loads((Path(__file__).parent / "data" / "sdf_twisted_wrist.json").read_text())
    out = Body(open_body_data).forward(np.array(d["axis_angle"]), np.array(d["transl"]))
    posed = part_sdf.pose(out.transforms)
    p = np.array(d["point"])[None]
    exact = float(signed_distance_exact(p, out.vertices, open_body_data.faces)[0])
    fast = float(posed.sdf(p)[0])
    assert exact > 0.05 and fast > 0.0, (fast, exact)
    assert abs(fast - exact) < 0.01, (fast, exact)
    # and around it: no point the exact SDF puts outside is signed deep inside
    rng = np.random.default_rng(0)
    q = p + rng.normal(scale=0.03, size=(3000, 3))
    e = np.asarray(signed_distance_exact(q, out.vertices, open_body_data.faces))
    f = posed.sdf(q)
    assert not np.any((e > 0.005) & (f < -0.02)), int(np.sum((e > 0.005) & (f < -0.02)))


def test_fast_gradient_is_the_outward_normal(part_sdf, open_body_data):
    aa = random_plausible_poses(1, seed=3)[0]
    out = Body(open_body_data).forward(aa)
    P = sample_near_surface(out.vertices, open_body_data.faces, 3000, np.random.default_rng(4))
    d, c, n, _ = MeshSDF(out.vertices, open_body_data.faces).query(P, closest=True)
    f, g = part_sdf.sdf_and_grad(P, out.transforms)
    np.testing.assert_allclose(f, part_sdf.sdf(P, out.transforms), atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(g, axis=1), 1.0, atol=1e-4)
    away = np.abs(d) > 0.005
    cos = np.einsum("ni,ni->n", g[away], n[away])
    assert np.percentile(cos, 5) > 0.9
    # a small step along the gradient changes the distance by the step
    step = 1e-3
    f2 = part_sdf.sdf(P[away] + step * g[away], out.transforms)
    assert np.median(np.abs(f2 - f[away] - step)) < 2e-4


def test_fast_batch_shapes_and_pose_reuse(part_sdf, open_body_data):
    out = Body(open_body_data).forward(np.zeros((24, 3)))
    P = out.vertices[:60].reshape(3, 20, 3) + 0.01
    posed = part_sdf.pose(out.transforms)
    d = posed.sdf(P)
    assert d.shape == (3, 20) and d.dtype == np.float32
    np.testing.assert_array_equal(d.reshape(-1), part_sdf.sdf(P.reshape(-1, 3), out.transforms))
    d2, g2 = posed.sdf_and_grad(P)
    assert g2.shape == (3, 20, 3)
    far = part_sdf.sdf(np.array([[5.0, 5.0, 5.0]]), out.transforms)
    assert far[0] == part_sdf.far


def test_fast_parts_subset(part_sdf, open_body_data):
    out = Body(open_body_data).forward(np.zeros((24, 3)))
    hand = out.joints[22] + np.array([0.0, 0.05, 0.0])  # 5 cm above the left fingers
    torso = out.joints[6] + np.array([0.0, 0.0, 0.2])
    P = np.stack([hand, torso])
    full = part_sdf.sdf(P, out.transforms)
    only_hand = part_sdf.sdf(P, out.transforms, parts=[20, 22])
    assert abs(only_hand[0] - full[0]) < 1e-3  # the fingers are what that point sees
    assert only_hand[1] >= full[1]  # excluding parts never brings the body closer
    mask = np.ones((2, 24), dtype=bool)
    mask[0, [20, 22]] = False
    masked = part_sdf.sdf(P, out.transforms, parts=mask)
    assert masked[0] > full[0] + 0.01 and masked[1] == pytest.approx(full[1], abs=1e-6)
    assert part_sdf.sdf(P, out.transforms, parts=[])[0] == part_sdf.far


def test_fast_bad_inputs(part_sdf):
    G = np.tile(np.eye(4), (24, 1, 1))
    with pytest.raises(ValueError, match="points"):
        part_sdf.sdf(np.zeros((5, 2)), G)
    with pytest.raises(ValueError, match="NaN"):
        part_sdf.sdf(np.array([[0.0, np.nan, 0.0]]), G)
    with pytest.raises(ValueError, match=r"\(24, 4, 4\)"):
        part_sdf.sdf(np.zeros((5, 3)), G[:23])
    Gn = G.copy()
    Gn[3, 0, 0] = np.inf
    with pytest.raises(ValueError, match="NaN or inf"):
        part_sdf.sdf(np.zeros((5, 3)), Gn)
    with pytest.raises(ValueError, match="parts"):
        part_sdf.sdf(np.zeros((5, 3)), G, parts=np.ones((4, 24), dtype=bool))
    with pytest.raises(ValueError, match="parts"):
        part_sdf.sdf(np.zeros((5, 3)), G, parts=[0, 24])


def test_asset_version_check(tmp_path: Path):
    src = part_sdf_path()
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    assert str(arrays["format"]) == PART_SDF_FORMAT
    bad = tmp_path / "old.npz"
    np.savez(bad, **{**arrays, "format": np.array("gnochi-part-sdf/0")})
    with pytest.raises(ValueError, match="re-bake"):
        load_part_sdf(bad)
    missing = tmp_path / "missing.npz"
    np.savez(missing, **{k: v for k, v in arrays.items() if k != "face_grid"})
    with pytest.raises(ValueError, match="lacks"):
        load_part_sdf(missing)
    with pytest.raises(FileNotFoundError, match="bake_part_sdf"):
        load_part_sdf(tmp_path / "nope.npz")
    ok = tmp_path / "copy.npz"
    shutil.copy(src, ok)
    assert isinstance(load_part_sdf(ok), sdf_fast.PartSDF)


def test_asset_matches_shipped_body(part_sdf, open_body_data):
    from gnochi_core.collision.sdf.bake import body_fingerprint

    fp = body_fingerprint(open_body_data.v_template, open_body_data.faces, open_body_data.weights)
    assert part_sdf.body_sha256 == fp, "open_body.npz changed: re-run scripts/bake_part_sdf.py"
    assert part_sdf_path().stat().st_size < 4e6
