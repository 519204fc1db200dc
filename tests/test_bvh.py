"""BVH parse / write / import (gnochi_core.io.bvh, io.bvh_write), and two-person BVH takes as
pairs (gnochi_core.dataset.bvh_pairs)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy_only import run_numpy_only

from gnochi_core.body.model import Body
from gnochi_core.body.rotations import axis_angle_to_matrix
from gnochi_core.body.skeleton import JOINT_INDEX, JOINT_NAMES
from gnochi_core.dataset.bvh_pairs import (
    import_bvh,
    import_bvh_pair,
    import_bvh_pair_to_dir,
    nearest_vertex_distance,
)
from gnochi_core.io.bvh import (
    Bvh,
    bvh_to_rig,
    euler_to_matrix,
    matrix_to_euler,
    parse_bvh,
    read_bvh,
)
from gnochi_core.io.bvh_write import bvh_from_pose, bvh_from_smpl, format_bvh, write_bvh
from gnochi_core.io.pairs_folder import read_pairs_dir, write_pairs_dir
from gnochi_core.io.posefile import read_pair
from gnochi_core.pose import Pair, Pose
from gnochi_core.rig.bone_maps import detect_bone_map
from gnochi_core.rig.frames import gnochi_to_blender
from gnochi_core.rig.retarget import Retargeter, retarget_to_smpl
from gnochi_core.rig.skeleton import Rig, basis_to_world, smpl_pose_world, smpl_rig

ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")


@pytest.fixture(scope="module")
def body(toy_body_data) -> Body:
    return Body(toy_body_data)


def _random_pose(rng, n=5, scale=0.5):
    return rng.normal(scale=scale, size=(n, 24, 3)), rng.normal(scale=0.3, size=(n, 3))


def _rotdiff(a, b) -> float:
    return float(np.abs(axis_angle_to_matrix(a) - axis_angle_to_matrix(b)).max())


# ------------------------------------------------------------------------------ Euler
@pytest.mark.parametrize("order", ORDERS)
def test_euler_round_trip(order):
    rng = np.random.default_rng(0)
    deg = rng.uniform(-180, 180, size=(200, 3))
    deg[:, 1] = rng.uniform(-89.9, 89.9, size=200)
    R = euler_to_matrix(deg, order)
    np.testing.assert_allclose(matrix_to_euler(R, order), deg, atol=1e-9)
    # gimbal lock: the matrix is still reproduced
    lock = deg.copy()
    lock[:, 1] = 90.0
    R = euler_to_matrix(lock, order)
    np.testing.assert_allclose(euler_to_matrix(matrix_to_euler(R, order), order), R, atol=1e-9)


def test_euler_matches_axis_products():
    a, b, c = 10.0, -20.0, 30.0
    Rx = euler_to_matrix([[a]], "X")[0]
    Ry = euler_to_matrix([[b]], "Y")[0]
    Rz = euler_to_matrix([[c]], "Z")[0]
    np.testing.assert_allclose(euler_to_matrix([a, b, c], "XYZ"), Rx @ Ry @ Rz)
    np.testing.assert_allclose(Rz[:2, :2], [[np.cos(np.pi / 6), -0.5], [0.5, np.cos(np.pi / 6)]])


# ----------------------------------------------------------------------------- parsing
TINY = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Chest
  {
    OFFSET 0 10 0
    CHANNELS 3 Xrotation Zrotation Yrotation
    JOINT Arm
    {
      OFFSET 5 0 0
      CHANNELS 6 Yrotation Xposition Zrotation Yposition Xrotation Zposition
      End Site
      {
        OFFSET 4 0 0
      }
    }
  }
  JOINT Tail
  {
    OFFSET 0 -1 -2
    End Site
    {
      OFFSET 0 0 -3
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.0083333
1 2 3 0 0 0 0 0 0 0 0 0 5 0 0
1 2 3 90 0 0 0 0 0 0 0 0 5 0 0
"""


def test_parse_tiny_bvh():
    bvh = parse_bvh(TINY)
    assert bvh.names == ("Hips", "Chest", "Arm", "Tail")
    assert list(bvh.parents) == [-1, 0, 1, 0]
    assert bvh.channels[2] == (
        "Yrotation",
        "Xposition",
        "Zrotation",
        "Yposition",
        "Xrotation",
        "Zposition",
    )
    assert bvh.channels[3] == ()
    assert bvh.num_frames == 2 and bvh.frame_time == pytest.approx(0.0083333)
    np.testing.assert_allclose(bvh.end_sites[2], [4, 0, 0])
    np.testing.assert_allclose(bvh.rest_heads(), [[0, 0, 0], [0, 10, 0], [5, 10, 0], [0, -1, -2]])
    np.testing.assert_allclose(bvh.rest_tails()[2], [9, 10, 0])
    W = bvh.world_transforms()
    # frame 0: root at (1, 2, 3); Arm's position channels replace its offset with (0, 5, 0)
    np.testing.assert_allclose(W[0, 0, :3, 3], [1, 2, 3])
    np.testing.assert_allclose(W[0, 2, :3, 3], [1, 17, 3])
    # frame 1: the root turns 90 degrees about Z: Chest's offset +Y becomes -X
    np.testing.assert_allclose(W[1, 1, :3, 3], [1 - 10, 2, 3], atol=1e-12)
    np.testing.assert_allclose(W[1, 3, :3, 3], [1 + 1, 2, 3 - 2], atol=1e-12)
    # and format -> parse reproduces everything
    again = parse_bvh(format_bvh(bvh))
    for name in ("parents", "offsets", "motion"):
        np.testing.assert_allclose(getattr(again, name), getattr(bvh, name))
    assert again.channels == bvh.channels and again.names == bvh.names
    assert again.frame_time == pytest.approx(bvh.frame_time, rel=1e-9)


def _replace_line(text: str, lineno: int, new: str) -> str:
    lines = text.splitlines()
    lines[lineno - 1] = new
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize(
    "line, new, words",
    [
        (1, "HIERARCY", ["line 1", "HIERARCHY"]),
        (4, "  OFFSET 0 zero 0", ["line 4", "OFFSET y", "'zero'"]),
        (
            5,
            "  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Wrotation",
            ["line 5", "channel name", "Wrotation"],
        ),
        (6, "  JIONT Chest", ["line 6", "expected 'JOINT', 'End Site' or '}'", "JIONT"]),
        (30, "Frames: many", ["line 30", "Frames: <whole number>"]),
        (31, "Frame Tim: 0.1", ["line 31", "Frame Time:"]),
        (32, "1 2 3 0 0 0 0 0 0 0 5 0 0 0", ["line 32", "frame 0 has 14 values", "15 channels"]),
        (33, "1 2 3 90 0 0 0 0 nan? 0 5 0 0 0 0", ["line 33", "frame 1", "nan?"]),
        (30, "Frames: 3", ["'Frames: 3' declares 3 frames, found 2"]),
        (22, "    OFFSET 0 -1 -2 {", ["line 22"]),
    ],
)
def test_malformed_bvh_names_the_line(line, new, words):
    with pytest.raises(ValueError) as e:
        parse_bvh(_replace_line(TINY, line, new), source="take.bvh")
    msg = str(e.value)
    assert msg.startswith("take.bvh: ")
    for w in words:
        assert w in msg


def test_truncated_and_empty_bvh():
    with pytest.raises(ValueError, match="end of file: the file ends early"):
        parse_bvh("\n".join(TINY.splitlines()[:12]))
    with pytest.raises(ValueError, match="ends early"):
        parse_bvh("")
    dup = "HIERARCHY\nROOT Hips\n{\nOFFSET 0 0 0\nJOINT Hips\n{\nOFFSET 0 1 0\n}\n}\nMOTION\nFrames: 0\nFrame Time: 1\n"
    with pytest.raises(ValueError, match="line 5: joint name 'Hips' is used twice"):
        parse_bvh(dup)
    with pytest.raises(FileNotFoundError):
        read_bvh("/nonexistent/take.bvh")


# -------------------------------------------------------------------------- round trip
def _smpl_bvh(body, aa, transl, rng):
    rig = smpl_rig(body)
    P = smpl_pose_world(aa, transl, body)
    orders = [ORDERS[i] for i in rng.integers(0, 6, size=24)]
    six = [0, JOINT_INDEX["left_elbow"], JOINT_INDEX["spine2"]]
    return rig, P, bvh_from_pose(rig, P, order=orders, position_joints=six, frame_time=1 / 120)


def test_bvh_round_trip_equals_source_pose(body, tmp_path):
    """A generated BVH (mixed channel orders, 6-channel joints) -> file -> import -> SMPL pose
    equals the source pose to 1e-6."""
    rng = np.random.default_rng(1)
    aa, transl = _random_pose(rng)
    rig, P, bvh = _smpl_bvh(body, aa, transl, rng)
    path = write_bvh(tmp_path / "take.bvh", bvh)
    back = read_bvh(path)
    assert back.num_frames == 5 and back.frame_time == pytest.approx(1 / 120)
    rig2, W = bvh_to_rig(back, scale=1.0)
    order = [rig2.index(n) for n in JOINT_NAMES]
    np.testing.assert_allclose(W[:, order], P, atol=1e-6)
    preset, mapping = detect_bone_map(rig2.names, rig2.parent_names())
    assert preset == "smpl"
    aa2, transl2 = retarget_to_smpl(rig2, W, mapping, body)
    assert _rotdiff(aa, aa2) <= 1e-6
    assert np.abs(transl2 - transl).max() <= 1e-6
    # the high-level helper, with the scale detected from the skeleton's height
    aa3, transl3, info = import_bvh(path, body)
    assert info["preset"] == "smpl" and info["scale"] != 1.0
    assert _rotdiff(aa, aa3) <= 1e-6 and np.abs(transl3 - transl).max() <= 1e-6


def test_export_our_poses_as_bvh(body, tmp_path):
    rng = np.random.default_rng(9)
    aa, transl = _random_pose(rng, n=3)
    bvh = bvh_from_smpl(aa, transl, body, frame_time=1 / 24)
    assert set(bvh.names) == set(JOINT_NAMES) and bvh.channels[0][:3] == (
        "Xposition",
        "Yposition",
        "Zposition",
    )
    assert (
        all(len(c) == 3 for c in bvh.channels[1:]) and len(bvh.end_sites) == 5
    )  # head, feet, hands
    write_bvh(tmp_path / "ours.bvh", bvh)
    aa2, t2, info = import_bvh(tmp_path / "ours.bvh", body, scale=1.0)
    assert info["preset"] == "smpl" and info["frame_time"] == pytest.approx(1 / 24)
    assert _rotdiff(aa, aa2) <= 1e-6 and np.abs(t2 - transl).max() <= 1e-6
    one = bvh_from_smpl(aa[0], transl[0], body)  # a single pose is one frame
    assert one.num_frames == 1


def test_bvh_in_centimetres_and_z_up(body, tmp_path):
    rng = np.random.default_rng(2)
    aa, transl = _random_pose(rng, n=3)
    rig = smpl_rig(body)
    P = smpl_pose_world(aa, transl, body)
    # Z-up (Blender-like) file in centimetres
    rig_z = Rig(rig.names, rig.parents, gnochi_to_blender(rig.rest, unit=0.01))
    bvh = bvh_from_pose(rig_z, gnochi_to_blender(P, unit=0.01))
    write_bvh(tmp_path / "z.bvh", bvh)
    rig2, W = bvh_to_rig(read_bvh(tmp_path / "z.bvh"), scale=0.01, up="z")
    order = [rig2.index(n) for n in JOINT_NAMES]
    np.testing.assert_allclose(W[:, order][..., :3, 3], P[..., :3, 3], atol=1e-6)
    # bone axes differ (BVH's are the file's world axes), the world deltas W Rs^T do not
    D = W[:, order][..., :3, :3] @ np.swapaxes(rig2.rest[order][:, :3, :3], -1, -2)
    np.testing.assert_allclose(D, P[..., :3, :3], atol=1e-6)
    aa2, transl2, info = import_bvh(tmp_path / "z.bvh", body, up="z")
    assert 0.001 < info["scale"] < 0.02
    assert _rotdiff(aa, aa2) <= 1e-6 and np.abs(transl2 - transl).max() <= 1e-6


def _cgspeed_like(body) -> str:
    """A CMU/cgspeed-style hierarchy on our rest joints: zero-length LHipJoint, LowerBack,
    Neck and LeftShoulder bones, as in the real files (T-pose, 1 unit = 1/0.056 m)."""
    Jt = {n: body.rest_joints()[i] / 0.056 for i, n in enumerate(JOINT_NAMES)}
    spec = [("Hips", None, Jt["pelvis"])]
    spec += [
        ("LowerBack", "Hips", Jt["pelvis"]),
        ("Spine", "LowerBack", Jt["spine2"]),
        ("Spine1", "Spine", Jt["spine3"]),
        ("Neck", "Spine1", Jt["spine3"]),
        ("Neck1", "Neck", Jt["neck"]),
        ("Head", "Neck1", Jt["head"]),
    ]
    for s, side in (("L", "left"), ("R", "right")):
        S = "Left" if s == "L" else "Right"
        spec += [
            (f"{s}HipJoint", "Hips", Jt["pelvis"]),
            (f"{S}UpLeg", f"{s}HipJoint", Jt[f"{side}_hip"]),
            (f"{S}Leg", f"{S}UpLeg", Jt[f"{side}_knee"]),
            (f"{S}Foot", f"{S}Leg", Jt[f"{side}_ankle"]),
            (f"{S}ToeBase", f"{S}Foot", Jt[f"{side}_foot"]),
            (f"{S}Shoulder", "Spine1", Jt["spine3"]),
            (f"{S}Arm", f"{S}Shoulder", Jt[f"{side}_shoulder"]),
            (f"{S}ForeArm", f"{S}Arm", Jt[f"{side}_elbow"]),
            (f"{S}Hand", f"{S}ForeArm", Jt[f"{side}_wrist"]),
            (f"{S}FingerBase", f"{S}Hand", Jt[f"{side}_hand"]),
        ]
    names = [n for n, _, _ in spec]
    rig = Rig.from_heads(names, [p for _, p, _ in spec], np.array([h for _, _, h in spec]))
    rng = np.random.default_rng(3)
    B = np.tile(np.eye(4), (4, len(names), 1, 1))  # only the root moves: turns and steps 10 units
    B[1:, 0, :3, :3] = axis_angle_to_matrix(rng.normal(scale=0.3, size=(3, 3)))
    B[:, 0, :3, 3] = [0.0, 0.0, 10.0]
    W = basis_to_world(rig, B)
    return format_bvh(bvh_from_pose(rig, W, order="ZYX"))


def test_cgspeed_style_tpose_reads_as_our_tpose(body):
    bvh = parse_bvh(_cgspeed_like(body))
    assert bvh.channels[0][:3] == ("Xposition", "Yposition", "Zposition")
    rig, W = bvh_to_rig(bvh)
    preset, mapping = detect_bone_map(rig.names, rig.parent_names())
    assert preset == "cmu" and mapping["spine1"] == "LowerBack" and mapping["neck"] == "Neck1"
    rt = Retargeter(rig, mapping, body)
    aa, transl = rt.to_smpl(W)
    assert np.abs(aa[:, 1:]).max() < 1e-6  # every joint but the root stays straight
    np.testing.assert_allclose(axis_angle_to_matrix(aa[:, 0]), W[:, 0, :3, :3], atol=1e-6)
    np.testing.assert_allclose(transl, np.tile([0.0, 0.0, 0.56], (4, 1)), atol=1e-6)  # 10 units


# ------------------------------------------------------------------------------ pairs
def _pair_take(body, tmp_path, z_b, rng, name="take"):
    """Person A at the origin, person B facing A at distance z_b (per frame); two BVH files."""
    n = len(z_b)
    aa_a, t_a = rng.normal(scale=0.1, size=(n, 24, 3)), np.zeros((n, 3))
    aa_b = rng.normal(scale=0.1, size=(n, 24, 3))
    aa_b[:, 0] = [0.0, np.pi, 0.0]  # turned to face A
    t_b = np.stack([np.full(n, 0.05), np.zeros(n), z_b], axis=-1)
    rig = smpl_rig(body)
    pa, pb = tmp_path / f"{name}_a.bvh", tmp_path / f"{name}_b.bvh"
    write_bvh(pa, bvh_from_pose(rig, smpl_pose_world(aa_a, t_a, body), frame_time=1 / 60))
    write_bvh(pb, bvh_from_pose(rig, smpl_pose_world(aa_b, t_b, body), frame_time=1 / 60))
    return pa, pb, (aa_a, t_a, aa_b, t_b)


def test_two_bvh_files_in_one_frame_import_as_a_pair(body, tmp_path):
    rng = np.random.default_rng(4)
    pa, pb, (aa_a, t_a, aa_b, t_b) = _pair_take(body, tmp_path, np.linspace(1.0, 0.3, 8), rng)
    pairs = import_bvh_pair(pa, pb, body, contact_threshold=None, subsample=1, body_name="open")
    assert len(pairs) == 8
    for k, p in enumerate(pairs):
        assert isinstance(p, Pair) and p.body == "open"
        assert (
            p.meta["source"] == "bvh"
            and p.meta["frame"] == k
            and p.meta["group"] == "take_a+take_b"
        )
        assert (
            _rotdiff(p.a.axis_angle, aa_a[k]) <= 1e-6 and _rotdiff(p.b.axis_angle, aa_b[k]) <= 1e-6
        )
        np.testing.assert_allclose(p.a.transl, t_a[k], atol=1e-6)
        np.testing.assert_allclose(p.b.transl, t_b[k], atol=1e-6)
        np.testing.assert_allclose(p.b.transl - p.a.transl, t_b[k] - t_a[k], atol=1e-6)
    # subsample and max_pairs
    some = import_bvh_pair(pa, pb, body, contact_threshold=None, subsample=3, max_pairs=2)
    assert [p.meta["frame"] for p in some] == [0, 3]


def test_pair_contact_filter(body, tmp_path):
    rng = np.random.default_rng(5)
    z = np.linspace(1.2, 0.0, 13)
    pa, pb, (aa_a, t_a, aa_b, t_b) = _pair_take(body, tmp_path, z, rng)
    va = body.forward(aa_a, t_a).vertices
    vb = body.forward(aa_b, t_b).vertices
    dist = np.array(
        [np.sqrt(((va[k][:, None] - vb[k][None]) ** 2).sum(-1)).min() for k in range(len(z))]
    )
    thr = 0.02
    pairs = import_bvh_pair(pa, pb, body, contact_threshold=thr, subsample=1, exact=False)
    kept = [p.meta["frame"] for p in pairs]
    assert kept == [k for k in range(len(z)) if dist[k] <= thr]
    assert 0 < len(kept) < len(z)
    for p in pairs:
        assert p.meta["min_distance_m"] == pytest.approx(dist[p.meta["frame"]], abs=1e-6)
    # and the pairs folder: one gnochi-pair/1 JSON each plus the manifest
    out = tmp_path / "pairs"
    manifest = import_bvh_pair_to_dir(
        pa, pb, out, body, contact_threshold=thr, subsample=1, exact=False, take="18_01+19_01"
    )
    assert manifest["format"] == "gnochi-pairs/1" and manifest["count"] == len(kept)
    assert manifest["take"] == "18_01+19_01" and manifest["kept_frames"] == kept
    assert manifest["candidates"] == len(z) and manifest["presets"] == ["smpl", "smpl"]
    back, m2 = read_pairs_dir(out)
    assert m2 == manifest and len(back) == len(kept)
    first = read_pair(out / manifest["files"][0])
    assert first.meta["take"] == "18_01+19_01"
    np.testing.assert_allclose(first.b.transl, pairs[0].b.transl, atol=1e-11)


def test_write_pairs_dir_replaces_old_files(tmp_path):
    pose = Pose.rest()
    pairs = [Pair(pose, Pose.rest(transl=(0, 0, i)), meta={"group": "g"}) for i in range(3)]
    write_pairs_dir(tmp_path, pairs, {"source": "test"})
    with pytest.raises(FileExistsError, match="--overwrite"):  # an earlier folder is kept
        write_pairs_dir(tmp_path, pairs[:1], {"source": "test"})
    m = write_pairs_dir(tmp_path, pairs[:1], {"source": "test"}, overwrite=True)
    assert (
        m["files"] == ["pair-00000.json"]
        and sorted(p.name for p in tmp_path.glob("pair-*")) == m["files"]
    )
    with pytest.raises(ValueError, match="not a Pair"):
        write_pairs_dir(tmp_path, [pose])
    with pytest.raises(FileNotFoundError, match="manifest"):
        read_pairs_dir(tmp_path / "nowhere")


def test_nearest_vertex_distance_agrees():
    rng = np.random.default_rng(6)
    a = rng.normal(size=(700, 3)) * 0.2
    b = rng.normal(size=(500, 3)) * 0.2 + [0.5, 0, 0]
    brute = float(np.sqrt(((a[:, None] - b[None]) ** 2).sum(-1)).min())
    assert nearest_vertex_distance(a, b, margin=1.0, method="numpy", chunk=64) == pytest.approx(
        brute, abs=1e-9
    )
    pytest.importorskip("scipy")
    assert nearest_vertex_distance(a, b, margin=1.0, method="kdtree") == pytest.approx(
        brute, abs=1e-12
    )
    assert nearest_vertex_distance(a, b + [5, 0, 0], margin=0.1) == float("inf")


def test_bvh_modules_are_numpy_only():
    r = run_numpy_only("""
        import numpy as np
        from gnochi_core.dataset import bvh_pairs
        from gnochi_core.io import bvh, bvh_pose, bvh_write, pairs_folder
        from gnochi_core.rig import bone_maps, frames, retarget, skeleton
        a = np.zeros((3, 3)); b = np.ones((2, 3)) * 0.1
        d = bvh_pairs.nearest_vertex_distance(a, b, margin=1.0)
        assert abs(d - np.sqrt(0.03)) < 1e-9, d
        print("ok")
    """)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "ok"


def test_bvh_dataclass_validation():
    with pytest.raises(ValueError, match="motion must be"):
        Bvh(("a",), np.array([-1]), np.zeros((1, 3)), (("Xrotation",),), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="unknown BVH channel"):
        Bvh(("a",), np.array([-1]), np.zeros((1, 3)), (("Wrotation",),), np.zeros((2, 1)))
    with pytest.raises(ValueError, match="scale"):
        bvh_to_rig(parse_bvh(TINY), scale=-1)
