"""The SDF penalty resolver (paper 3.2): kinematics, CG, the resolve itself, CLI, bad input."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest

from gnochi_core.body.rotations import axis_angle_to_matrix
from gnochi_core.collision.resolver.cg import conjugate_gradient, conjugate_gradient_reference
from gnochi_core.collision.resolver.kinematics import (
    apply_increment,
    joint_points,
    kinetic_metric,
    normal_rows,
    point_jacobians,
    subtree_matrix,
    vertex_arms,
)

log = logging.getLogger(__name__)
N_PAIRS = 24


@pytest.fixture(scope="module")
def body(open_body):
    return open_body


@pytest.fixture(scope="module")
def model(open_body_model):
    return open_body_model


def _random_pose(seed, sigma=0.4):
    rng = np.random.default_rng(seed)
    return rng.normal(0.0, sigma, (24, 3)), rng.normal(0.0, 0.3, 3)


# ----------------------------------------------------------------------------- kinematics
def test_pose_matches_body_forward(body, model):
    aa, t = _random_pose(0)
    v, G, _ = model.pose(axis_angle_to_matrix(aa), t)
    out = body.forward(aa, t)
    np.testing.assert_allclose(v, out.vertices, atol=1e-12)
    np.testing.assert_allclose(G, out.transforms, atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lbs_jacobian_matches_finite_differences(model, seed):
    aa, t = _random_pose(seed)
    R = axis_angle_to_matrix(aa)
    v, G, A = model.pose(R, t)
    rng = np.random.default_rng(10 + seed)
    idx = rng.choice(len(v), 200, replace=False)
    arms = vertex_arms(
        joint_points(A, model.rest_vertices[idx]), model.weights[idx], G[:, :3, 3], model.sub
    )
    jac = point_jacobians(arms)  # (n, 3, 75)
    eps = 1e-6
    dq = rng.normal(size=75)
    R2, t2 = apply_increment(R, G[:, :3, :3], t, eps * dq, model.parents)
    R1, t1 = apply_increment(R, G[:, :3, :3], t, -eps * dq, model.parents)
    fd = (model.pose(R2, t2)[0][idx] - model.pose(R1, t1)[0][idx]) / (2 * eps)
    np.testing.assert_allclose(jac @ dq, fd, atol=1e-6 * np.abs(fd).max())
    # the scalar rows n . J are the same Jacobian projected on normals
    n = rng.normal(size=(len(idx), 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    np.testing.assert_allclose(
        normal_rows(arms, n) @ dq, np.einsum("nc,nc->n", n, jac @ dq), atol=1e-12
    )


def test_increment_keeps_bone_lengths_and_is_a_rotation(model):
    aa, t = _random_pose(3)
    R = axis_angle_to_matrix(aa)
    _, G, _ = model.pose(R, t)
    dq = np.random.default_rng(4).normal(0.0, 0.3, 75)  # large, well beyond linear
    R2, t2 = apply_increment(R, G[:, :3, :3], t, dq, model.parents)
    np.testing.assert_allclose(
        R2 @ np.swapaxes(R2, -1, -2), np.broadcast_to(np.eye(3), R2.shape), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(R2), 1.0, atol=1e-12)
    _, G2, _ = model.pose(R2, t2)
    par = model.parents[1:]
    bone = np.linalg.norm(G[1:, :3, 3] - G[par, :3, 3], axis=1)
    bone2 = np.linalg.norm(G2[1:, :3, 3] - G2[par, :3, 3], axis=1)
    np.testing.assert_allclose(bone2, bone, atol=1e-12)
    np.testing.assert_allclose(
        G2[0, :3, 3], G[0, :3, 3] + dq[72:], atol=1e-12
    )  # root turns in place


def test_subtree_and_kinetic_metric(model):
    sub = subtree_matrix(model.parents)
    assert sub[0].all() and sub[20, 22] == 1 and sub[22, 20] == 0
    aa, t = _random_pose(5, 0.2)
    v, G, A = model.pose(axis_angle_to_matrix(aa), t)
    idx = np.arange(0, len(v), 7)
    arms = vertex_arms(
        joint_points(A, model.rest_vertices[idx]), model.weights[idx], G[:, :3, 3], model.sub
    )
    M = kinetic_metric(arms)
    np.testing.assert_allclose(M, M.T, atol=1e-12)
    assert np.linalg.eigvalsh(M).min() > -1e-12
    np.testing.assert_allclose(M[72:, 72:], np.eye(3), atol=1e-12)  # translation moves every vertex
    # turning a hand moves far fewer vertices than turning the pelvis
    assert M[3 * 22, 3 * 22] < 0.01 * M[0, 0]


@pytest.mark.parametrize("dtype", [np.float64])
def test_cg_matches_dense_solve(dtype):
    rng = np.random.default_rng(0)
    for n in (1, 10, 150):
        G = rng.normal(size=(3 * n, n)).astype(dtype)
        A = G.T @ G + np.diag(rng.uniform(0.1, 10.0, n))
        b = rng.normal(size=n)
        x, it = conjugate_gradient(A, b, tol=1e-12, max_iter=10 * n)
        np.testing.assert_allclose(x, conjugate_gradient_reference(A, b), rtol=1e-8, atol=1e-10)
        assert it <= 10 * n
    x, it = conjugate_gradient(np.eye(3), np.zeros(3))
    assert it == 0 and not x.any()


# ----------------------------------------------------------------------------- resolving
@pytest.fixture(scope="module")
def cases(body):
    from gnochi_core.bench.resolver_cases import make_resolve_cases

    return make_resolve_cases(body, n=N_PAIRS, seed=0)


@pytest.fixture(scope="module")
def resolved(body, cases):
    """Every test pair resolved once: (name, pair, out, result, before, after)."""
    from gnochi_core.collision.metrics.check import pair_checker
    from gnochi_core.collision.resolver.solver import resolve_pair

    check = pair_checker(body)
    out = []
    for name, pair in cases:
        res_pair, r = resolve_pair(body, pair)
        out.append((name, pair, res_pair, r, check(pair.a, pair.b), check(res_pair.a, res_pair.b)))
    return out


@pytest.mark.slow
def test_cases_interpenetrate(resolved):
    assert len(resolved) >= 20
    kinds = {r[1].meta["case"] for r in resolved}
    assert kinds == {"push", "arms"}
    for name, _, _, _, before, _ in resolved:
        assert before["inter_cm3"] > 0.0 and before["min_distance_m"] < 0.0, name


@pytest.mark.slow
def test_resolved_pairs_are_free_and_touching(resolved):
    rows = []
    for name, _, _, r, before, after in resolved:
        rows.append(
            f"{name}: inter {before['inter_cm3']:.1f} -> {after['inter_cm3']:.2f} cm3, "
            f"min dist {100 * before['min_distance_m']:.2f} -> "
            f"{100 * after['min_distance_m']:.2f} cm, {r.steps} steps, {r.seconds:.3f} s"
        )
        assert after["inter_cm3"] <= 1.0, rows[-1]
        if before["contact"]:
            assert after["min_distance_m"] <= 0.01, rows[-1]
    log.info("resolver cases:\n%s", "\n".join(rows))


@pytest.mark.slow
def test_joint_rotation_change_is_small(resolved):
    from gnochi_core.collision.resolver.solver import joint_rotation_change

    changes = []
    for _, pair, out, _, _, _ in resolved:
        for p, q in ((pair.a, out.a), (pair.b, out.b)):
            changes.append(joint_rotation_change(p.axis_angle, q.axis_angle, range(1, 24)))
            # bone lengths unchanged: same body, valid rotations, finite
            assert np.all(np.isfinite(q.axis_angle)) and np.all(np.isfinite(q.transl))
    mean_deg = float(np.degrees(np.mean(changes)))
    log.info("mean joint rotation change over %d bodies: %.2f deg", len(changes), mean_deg)
    print(
        f"\nresolver: mean joint rotation change {mean_deg:.2f} deg "
        f"(max per body {np.degrees(np.max(changes)):.2f} deg)"
    )
    assert mean_deg < 5.0


def test_free_pair_is_untouched(body):
    from gnochi_core.collision.resolver.solver import resolve_poses

    aa = np.zeros((24, 3))
    r = resolve_poses(body, aa, np.zeros(3), aa, np.array([2.0, 0.0, 0.0]))
    assert r.steps == 0 and r.converged and r.penetrating_before == 0
    np.testing.assert_array_equal(r.axis_angle_b, aa)
    np.testing.assert_array_equal(r.transl_b, [2.0, 0.0, 0.0])


def test_fixed_body_stays_put(body, cases):
    from gnochi_core.collision.metrics.check import check_pair
    from gnochi_core.collision.resolver.solver import resolve_pair

    _, pair = cases[1]
    out, r = resolve_pair(body, pair, fixed=("a",))
    np.testing.assert_array_equal(out.a.axis_angle, pair.a.axis_angle)
    np.testing.assert_array_equal(out.a.transl, pair.a.transl)
    assert r.converged and r.steps > 0
    assert check_pair(body, out.a, out.b)["inter_cm3"] <= 1.0
    with pytest.raises(ValueError, match="fixed"):
        resolve_pair(body, pair, fixed=("c",))


def test_bad_arrays_are_rejected(body):
    from gnochi_core.collision.resolver.solver import ResolverConfig, resolve_poses

    aa = np.zeros((24, 3))
    bad = aa.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        resolve_poses(body, bad, np.zeros(3), aa, np.zeros(3))
    with pytest.raises(ValueError, match=r"\(24, 3\)"):
        resolve_poses(body, aa[:23], np.zeros(3), aa, np.zeros(3))
    with pytest.raises(ValueError, match="sdf"):
        ResolverConfig(sdf="voxels")
    with pytest.raises(ValueError, match="stiffness"):
        ResolverConfig(stiffness=-1.0)


# ----------------------------------------------------------------------------------- CLI
def _write(path, obj):
    path.write_text(json.dumps(obj) if not isinstance(obj, str) else obj)
    return path


def test_cli_resolve_json(tmp_path, cases, capsys):
    from gnochi_core.cli.main import main
    from gnochi_core.io.posefile import read_pair, write_pair

    src = write_pair(tmp_path / "p.json", cases[3][1])
    dst = tmp_path / "q.json"
    assert main(["resolve", "--pair", str(src), "--out", str(dst), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("before", "after", "steps", "seconds"):
        assert key in out
    for key in ("inter_cm3", "iou", "min_distance_m", "contact", "self_inter_cm3"):
        assert key in out["before"] and key in out["after"]
    assert out["before"]["inter_cm3"] > 0 and out["after"]["inter_cm3"] <= 1.0
    assert out["after"]["contact"] and out["steps"] >= 1
    read_pair(dst)  # a valid pair file


@pytest.mark.parametrize("kind", ["format", "nan", "missing", "pose_file", "not_json"])
def test_cli_rejects_bad_pair(tmp_path, cases, capsys, kind):
    from gnochi_core.cli.main import main
    from gnochi_core.io.posefile import pair_to_dict

    good = pair_to_dict(cases[3][1])
    if kind == "format":
        bad, expect = dict(good, format="gnochi-pair/9"), "not supported"
    elif kind == "nan":
        bad = json.loads(json.dumps(good))
        bad["b"]["axis_angle"][5][0] = float("nan")
        bad, expect = json.dumps(bad), "NaN"
    elif kind == "missing":
        bad = {k: v for k, v in good.items() if k != "b"}
        expect = "missing field 'b'"
    elif kind == "pose_file":
        bad, expect = good["a"], "pose file"
    else:
        bad, expect = "{not json", "not valid JSON"
    src = _write(tmp_path / "bad.json", bad)
    assert main(["resolve", "--pair", str(src), "--out", str(tmp_path / "q.json")]) == 2
    err = capsys.readouterr().err
    assert "gnochi resolve: error:" in err and expect in err and "Traceback" not in err
    assert not (tmp_path / "q.json").exists()


def test_bench_resolve_small(cases):
    from gnochi_core.bench.resolver import bench_resolve

    fig = bench_resolve(1, baseline=True, cases=[cases[3]])  # a shallow pair: quick even unculled
    for key in ("median", "unit", "baseline", "baseline_median", "ratio", "steps_median", "pairs"):
        assert key in fig
    assert fig["pairs"] == 1 and fig["median"] > 0 and fig["unit"] == "s/pair"
    assert fig["converged"] == 1 and fig["steps_median"] >= 1


def _forearm_in_chest(body):
    """reach_forward with the right forearm folded back through the chest (~100 cm³)."""
    from gnochi_core.body.rotations import matrix_to_axis_angle
    from gnochi_core.io.examples import resolve_pose

    aa = np.array(resolve_pose("reach_forward").axis_angle)
    Rw = body.forward(aa).transforms[:, :3, :3]
    aa[19] = matrix_to_axis_angle(
        Rw[17].T @ axis_angle_to_matrix(np.array([0.0, 2.2, 0.0])) @ Rw[19]
    )
    return aa


def test_self_intersection_is_resolved(body):
    from gnochi_core.collision.metrics.check import check_pair
    from gnochi_core.collision.resolver.sdf import fast_available
    from gnochi_core.collision.resolver.solver import resolve_poses
    from gnochi_core.pose import Pose

    if not fast_available(body):
        pytest.skip("self-intersection needs the numpy part SDF grids")
    aa = _forearm_in_chest(body)
    far = Pose(np.zeros((24, 3)), np.array([3.0, 0.0, 0.0]))
    before = check_pair(body, Pose(aa, np.zeros(3)), far)["self_inter_cm3"]
    r = resolve_poses(body, aa, np.zeros(3), far.axis_angle, far.transl, fixed=("b",), sdf="fast")
    after = check_pair(body, Pose(r.axis_angle_a, r.transl_a), far)["self_inter_cm3"]
    assert before > 20.0 and r.self_penetrating_before > 0
    assert r.converged and r.self_penetrating_after == 0
    assert after <= 1.0, (before, after)


def test_exact_sdf_path(body, cases):
    """sdf='exact' (libigl) resolves too; its answers agree with the grids near the skin."""
    from gnochi_core.collision.metrics.check import check_pair
    from gnochi_core.collision.resolver.solver import resolve_pair

    _, pair = cases[3]
    out, r = resolve_pair(body, pair, sdf="exact")
    assert r.converged and r.steps >= 1
    after = check_pair(body, out.a, out.b)
    assert after["inter_cm3"] <= 1.0 and after["min_distance_m"] <= 0.01


@pytest.mark.slow
def test_rigid_sdf_path(body, cases):
    """sdf='rigid' (the grids as rigid parts, the builder's choice) resolves the same cases
    to the exact filter's bound: exact Inter <= 1 cm³ on nearly all, and contact kept."""
    from gnochi_core.collision.metrics.check import check_pair
    from gnochi_core.collision.resolver.solver import resolve_pair

    ok = 0
    for _, pair in cases[:8]:
        out, r = resolve_pair(body, pair, sdf="rigid")
        assert r.steps >= 1
        after = check_pair(body, out.a, out.b)
        ok += after["inter_cm3"] <= 1.0 and after["min_distance_m"] <= 0.01
    assert ok >= 7, ok


def test_rigid_query_is_the_union_of_rigid_parts(body):
    """PartSDF.pose(G, blend=False) equals the minimum over parts of each rigid grid, and
    agrees with the exact walk away from the blend zones: on points within ~2 cm of the skin
    of a random pose (0.3 rad per joint) half agree exactly and three quarters within 2 mm;
    near strongly bent joints it is centimetres off (95th percentile ~1.7 cm)."""
    from gnochi_core.collision.sdf.asset import load_part_sdf
    from gnochi_core.collision.sdf.fast import sdf_naive_min

    sdf = load_part_sdf()
    rng = np.random.default_rng(3)
    aa = rng.normal(0.0, 0.3, (24, 3))
    out = body.forward(aa)
    pts = out.vertices[rng.choice(len(out.vertices), 3000, replace=False)]
    pts = pts + rng.normal(0.0, 0.02, pts.shape)
    rigid = sdf.pose(out.transforms, blend=False).sdf(pts)
    # the culled twin of the benchmark's unculled baseline (every point through all 24 grids)
    np.testing.assert_allclose(rigid, sdf_naive_min(sdf, pts, out.transforms), atol=1e-6)
    err = np.abs(rigid - sdf.pose(out.transforms).sdf(pts))
    assert np.median(err) < 1e-4 and np.percentile(err, 75) < 2e-3, np.percentile(err, [50, 75])


def test_fast_refine_path_is_numpy_only():
    """The copilot's refine: R alone, C fixed, fast SDF, with torch/igl/scipy unimportable."""
    from numpy_only import run_numpy_only

    out = run_numpy_only("""
        import numpy as np
        from gnochi_core.body.model import Body
        from gnochi_core.body.registry import load_body_data
        from gnochi_core.collision.resolver.solver import resolve_poses
        from gnochi_core.bench.resolver_cases import make_resolve_cases
        from gnochi_core.collision.sdf.asset import load_part_sdf
        body = Body(load_body_data("open"))
        name, pair = make_resolve_cases(body, n=4)[3]
        r = resolve_poses(body, pair.a.axis_angle, pair.a.transl, pair.b.axis_angle,
                          pair.b.transl, fixed=("a",), sdf=load_part_sdf())
        assert np.array_equal(r.axis_angle_a, pair.a.axis_angle) and r.converged and r.steps > 0, r.summary()
        r2 = resolve_poses(body, pair.a.axis_angle, pair.a.transl, pair.b.axis_angle,
                           pair.b.transl, fixed="a", sdf="auto")
        assert r2.converged
        print("OK", r.steps)
    """)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "OK" in out.stdout
