"""`gnochi resolve` keeps the Copilot refine's promise; `gnochi generate` refines by default.

The promise (docs/contracts.md, "Refine"): exact Inter <= 1 cm³, and in contact when the
input was. The pairs are built here from the shipped `standing` pose: B turned to face A and
placed `gap` metres in front of it along +Z, so a small gap sinks the chests into each other.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from gnochi_core.body.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from gnochi_core.copilot.refine import REFINE_INTER_CM3
from gnochi_core.pose import Pair, Pose

#: B's pelvis this far in front of A's: 3,844 cm³ of chest in chest, min distance -5.7 cm.
DEEP_GAP_M = 0.20
#: Clear of each other (Inter 0) with 0.4 cm between them: clean and in contact.
TOUCHING_GAP_M = 0.37
#: Clear, 3.4 cm apart: clean and out of contact.
APART_GAP_M = 0.40


def facing_pair(gap: float) -> Pair:
    from gnochi_core.io.examples import resolve_pose

    a = resolve_pose("standing")
    aa = np.array(a.axis_angle, dtype=np.float64)
    turn = axis_angle_to_matrix(np.array([0.0, np.pi, 0.0]))
    aa[0] = matrix_to_axis_angle(turn @ axis_angle_to_matrix(aa[0]))
    b = Pose(aa, np.asarray(a.transl, dtype=np.float64) + [0.0, 0.0, gap], body=a.body)
    return Pair(a, b, "open", {})


def resolve_json(tmp_path, capsys, pair: Pair, *extra) -> tuple[dict, Pair, str]:
    from gnochi_core.cli.main import main
    from gnochi_core.io.posefile import read_pair, write_pair

    src = write_pair(tmp_path / "p.json", pair)
    dst = tmp_path / "q.json"
    rc = main(["resolve", "--pair", str(src), "--out", str(dst), "--json", *map(str, extra)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    return json.loads(captured.out), read_pair(dst), captured.err


def assert_same_pair(p: Pair, q: Pair) -> None:
    for x, y in ((p.a, q.a), (p.b, q.b)):
        np.testing.assert_allclose(x.axis_angle, y.axis_angle, atol=1e-9)
        np.testing.assert_allclose(x.transl, y.transl, atol=1e-9)


# ---------------------------------------------------------------------------- resolve
def test_deep_chest_overlap_ends_valid_and_in_contact(tmp_path, capsys, open_body):
    """The resolver stops at its step limit deep inside (here a limit of 0 steps, so it stops
    at once, as it does after 40 on deeper pairs); the refine's backstop ends it valid."""
    from gnochi_core.collision.metrics.check import CONTACT_M, check_pair

    pair = facing_pair(DEEP_GAP_M)
    r, out, err = resolve_json(tmp_path, capsys, pair, "--max-steps", 0, "--no-check")
    g = r["guarantee"]
    assert r["steps"] == 0 and not r["converged"]
    assert g["inter_before_cm3"] > 1000 and g["contact_before"]
    assert g["held"] == "a" and g["refined"] == "b"
    assert g["stage"].startswith("refine: backstop") and g["backstop_m"] > 0
    assert g["met"] and g["contact_kept"] and g["warning"] is None and "warning" not in err
    assert g["inter_after_cm3"] <= REFINE_INTER_CM3 and g["contact_after"]
    assert out.a == pair.a  # A is held
    exact = check_pair(open_body, out.a, out.b)
    assert exact["inter_cm3"] <= REFINE_INTER_CM3
    assert exact["inter_cm3"] == pytest.approx(g["inter_after_cm3"])
    assert exact["contact"] and exact["min_distance_m"] <= CONTACT_M


def test_a_clean_pair_is_returned_unchanged(tmp_path, capsys):
    pair = facing_pair(TOUCHING_GAP_M)
    r, out, _ = resolve_json(tmp_path, capsys, pair)
    g = r["guarantee"]
    assert r["before"]["inter_cm3"] == 0 and r["before"]["contact"]
    assert g["stage"] == "resolver" and g["refined"] is None and g["met"]
    assert g["measured_by"] == "check" and g["contact_kept"]
    assert_same_pair(out, pair)
    assert r["after"]["inter_cm3"] == 0 and r["after"]["contact"]


def test_the_refine_holds_b_with_fixed_b(tmp_path, capsys):
    pair = facing_pair(APART_GAP_M)
    r, out, _ = resolve_json(tmp_path, capsys, pair, "--fixed", "b", "--no-check")
    g = r["guarantee"]
    assert g["held"] == "b" and g["stage"] == "resolver" and g["met"]
    assert not g["contact_before"] and not g["contact_after"]  # apart, and no contact asked
    assert_same_pair(out, pair)


def test_keep_contact_pulls_a_clear_reaction_back_into_contact(open_body):
    """`Refiner.run(keep_contact=True)`: what resolve asks when its resolver pushed the bodies
    apart. A valid R 3.4 cm from C is slid back until it touches."""
    from gnochi_core.collision.sdf.asset import load_part_sdf
    from gnochi_core.copilot.refine import Refiner, main_skin_faces

    pair = facing_pair(APART_GAP_M)
    faces = np.asarray(open_body.faces, dtype=np.int64)
    skin = np.ascontiguousarray(faces[main_skin_faces(faces)])
    ref = Refiner(open_body, load_part_sdf(), skin, pair.a)
    aa, t = pair.b.axis_angle, pair.b.transl
    assert not ref.touching(aa, t, ref.inter(aa, t))
    _, t_keep, info = ref.run(aa, t)  # not touching as given: nothing to keep
    assert info["refine_stage"] == "resolver"
    np.testing.assert_allclose(t_keep, t, atol=1e-9)
    aa2, t2, info = ref.run(aa, t, keep_contact=True)
    assert info["refine_stage"] == "pull-in" and info["refine_inter_cm3"] <= REFINE_INTER_CM3
    assert ref.touching(aa2, t2, info["refine_inter_cm3"])


def test_without_a_part_sdf_the_promise_is_judged_not_assumed(toy_body_data):
    from gnochi_core.body.model import Body
    from gnochi_core.cli.resolve import judge, keep_promise

    body = Body(toy_body_data)
    pose = Pose(np.zeros((24, 3)), np.zeros(3), body="open")
    pair = Pair(pose, pose, "open", {})
    out, info = keep_promise(body, pair, pair)
    assert out is pair and info["stage"] == "resolver" and "part SDF" in info["reason"]
    g = judge(info, None, None)  # --no-check: nothing measured it
    assert g["met"] is None and g["warning"].startswith("not verified")
    check = {"inter_cm3": 5.0, "contact": True}
    g = judge(info, check, check)
    assert g["met"] is False and g["measured_by"] == "check"
    assert "5.00 cm3 > 1 cm3" in g["warning"] and "part SDF" in g["warning"]


def test_a_broken_promise_is_a_warning_line_and_a_field(capsys):
    from gnochi_core.cli.resolve import format_text, judge

    info = {"held": "a", "refined": "b", "stage": "refine: pull-in", "refine_steps": 3}
    info |= {"backstop_m": 0.0, "reason": None, "seconds": 0.1}
    info |= {"inter_before_cm3": 50.0, "inter_after_cm3": 0.0}
    info |= {"contact_before": True, "contact_after": False}
    g = judge(info, None, None)
    assert g["met"] is False and not g["contact_kept"] and g["measured_by"] == "refine"
    assert "no longer" in g["warning"]
    r = {"steps": 3, "seconds": 0.1, "converged": True, "before": None, "after": None}
    r |= {"guarantee": g, "joint_rotation_change_deg": {"a": 0, "b": 1}, "out": "q.json"}
    assert "WARNING: promise not kept" in format_text(r)


def test_resolve_warns_and_still_writes_the_pair(tmp_path, capsys, caplog, monkeypatch):
    """A warning record (stderr under the console script), met false, the pair written."""
    import gnochi_core.cli.resolve as resolve

    real = resolve.keep_promise

    def lost_contact(*a, **k):  # a refine whose pull-in found nothing to touch
        out, info = real(*a, **k)
        return out, info | {"contact_before": True, "contact_after": False}

    monkeypatch.setattr(resolve, "keep_promise", lost_contact)
    r, out, _ = resolve_json(tmp_path, capsys, facing_pair(APART_GAP_M), "--no-check")
    assert r["guarantee"]["met"] is False and not r["guarantee"]["contact_kept"]
    (line,) = [x.getMessage() for x in caplog.records if x.levelname == "WARNING"]
    assert line.startswith("gnochi resolve: warning: ") and "promise not kept" in line
    assert str(tmp_path / "p.json") in line
    assert_same_pair(out, facing_pair(APART_GAP_M))


# ---------------------------------------------------------------------------- generate
def _generate(tmp_path, capsys, *extra) -> dict:
    from gnochi_core.cli.main import main

    argv = ["generate", "--pose", "hug_open", "--samples", "1", "--seed", "0", "--no-png"]
    rc = main(argv + ["--out", str(tmp_path / "out"), "--json", *extra])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    return json.loads(captured.out)


def test_generate_refines_by_default(tmp_path, capsys):
    r = _generate(tmp_path, capsys)
    (s,) = r["samples"]
    assert r["refine"] is True and "refine_stage" in s
    assert s["metrics"] == "exact" and s["inter_cm3"] <= REFINE_INTER_CM3
    assert s["refine_inter_cm3"] <= REFINE_INTER_CM3


def test_generate_no_refine_does_not_run_the_refine(tmp_path, capsys, monkeypatch):
    from gnochi_core.copilot.refine import Refiner

    def refused(*a, **k):
        raise AssertionError("the refine ran under --no-refine")

    monkeypatch.setattr(Refiner, "run", refused)
    r = _generate(tmp_path, capsys, "--no-refine")
    (s,) = r["samples"]
    assert r["refine"] is False and "refine_stage" not in s


def test_generate_refine_flags(tmp_path, capsys):
    from gnochi_core.cli.main import build_parser, main

    parse = build_parser().parse_args
    base = ["generate", "--pose", "hug_open", "--out", "o"]
    assert parse(base).refine is True
    assert parse(base + ["--refine"]).refine is True  # the default, still accepted
    assert parse(base + ["--no-refine"]).refine is False
    assert main(base + ["--refine", "--no-refine"]) == 2
    out = tmp_path / "touch"
    argv = base[:-1] + [str(out), "--touch", "left_shoulder_top:right_palm", "--no-refine"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "--touch" in err and "--no-refine" in err and not out.exists()
