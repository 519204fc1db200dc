"""The dataset builder: plan, splits, workers, determinism, resume after SIGKILL, Ray, CLI.

Most tests build with a small local source (two example poses facing each other, placed in
contact) and simple exact stages (lattice intersection volume, a translation-only resolver),
so the builder is tested apart from the synthesizer and the penalty resolver; the tiny preset
runs end to end with the real stages.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from gnochi_core.body.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from gnochi_core.dataset.augment import Stages, project_limits
from gnochi_core.dataset.build import build_dataset, verify_complete
from gnochi_core.dataset.plan import assign_splits, make_plan
from gnochi_core.dataset.presets import BuildConfig, get_preset
from gnochi_core.dataset.stats import dataset_stats
from gnochi_core.io.dataset_folder import SHARD_KEYS, load_dataset
from gnochi_core.pose import Pose

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent


# --------------------------------------------------------------- a small local source
def _verts(body, p: Pose) -> np.ndarray:
    return body.forward(p.axis_angle, p.transl).vertices


def vertex_gap(va, vb) -> float:
    """Nearest vertex-to-vertex distance (an upper bound on the surface distance); inf > 5 cm."""
    from gnochi_core.dataset.bvh_pairs import nearest_vertex_distance

    return nearest_vertex_distance(va, vb, margin=0.05)


def inter_cm3(va, vb, faces) -> float:
    from gnochi_core.collision.metrics.volume import intersection_volume

    return intersection_volume(va, faces, vb, faces) * 1e6


class ToySource:
    """Example poses facing each other, B slid along Z until the nearest vertices are 4 mm apart."""

    name = "synth"
    POSES = ("handshake", "high_five", "hand_on_shoulder")

    def groups(self, options: dict, seed: int) -> list[dict]:
        names = list(self.POSES)[: options.get("max_archetypes") or None]
        n = int(options.get("pairs_per_group", 2))
        out = []
        for name in names:
            for g in range(int(options.get("groups_per_archetype", 2))):
                out.append(
                    {
                        "name": f"toy/{name}/{g}",
                        "archetype": name,
                        "base_pairs": n,
                        "identity": f"toy:{name}:{seed}:{g}",
                        "params": {"pose": name, "seed": seed, "g": g},
                    }
                )
        return out

    def load(self, group, start, stop, body):
        from gnochi_core.io.examples import resolve_pose

        p = group["params"]
        base = resolve_pose(p["pose"])
        out = []
        for i in range(start, stop):
            rng = np.random.default_rng([p["seed"], p["g"], i])
            a = Pose(base.axis_angle, base.transl)
            aa_b = np.array(base.axis_angle)
            yaw = np.pi + rng.uniform(-0.2, 0.2)
            aa_b[0] = matrix_to_axis_angle(
                axis_angle_to_matrix(np.array([0.0, yaw, 0.0])) @ axis_angle_to_matrix(aa_b[0])
            )
            va = _verts(body, a)
            lo, hi = 0.1, 1.3
            for _ in range(10):  # bisection on the vertex gap (to about 1 mm)
                z = 0.5 * (lo + hi)
                g = vertex_gap(va, _verts(body, Pose(aa_b, base.transl + (0.0, 0.0, z))))
                lo, hi = (z, hi) if g < 0.004 else (lo, z)
            out.append((a, Pose(aa_b, base.transl + (0.0, 0.0, hi))))
        return out


def toy_check(body, a, b) -> dict:
    """Exact lattice Inter; the vertex gap as an upper bound on the surface distance."""
    va, vb = _verts(body, a), _verts(body, b)
    inter = inter_cm3(va, vb, body.faces)
    return {"inter_cm3": inter, "min_distance_m": -0.001 if inter > 0 else vertex_gap(va, vb)}


def toy_resolve(body, a, b):
    """Slide B away from A horizontally, by the smallest distance that clears Inter."""
    d = np.asarray(b.transl - a.transl, dtype=np.float64)
    d[1] = 0.0
    d /= max(np.linalg.norm(d), 1e-9)
    va = _verts(body, a)
    lo, hi = 0.0, 0.4
    for _ in range(10):
        s = 0.5 * (lo + hi)
        vb = _verts(body, Pose(b.axis_angle, b.transl + s * d))
        lo, hi = (s, hi) if inter_cm3(va, vb, body.faces) > 0 else (lo, s)
    return a, Pose(b.axis_angle, b.transl + hi * d), {"push_m": hi}


TOY_STAGES = Stages(check=toy_check, resolve=toy_resolve, project=project_limits)
TOY_SOURCES = {"synth": ToySource()}


def toy_config(**kw) -> BuildConfig:
    base = dict(
        preset="micro",
        variants=2,
        shard_base_pairs=2,
        projection="limits",
        synth={"max_archetypes": 2, "groups_per_archetype": 2, "pairs_per_group": 2},
        bvh={"takes": []},
        hi4d={"root": ""},
    )
    return BuildConfig(**{**base, **kw})


def toy_build(out, workers=2, backend="local", **kw):
    return build_dataset(
        out,
        toy_config(**kw),
        workers=workers,
        backend=backend,
        stages=TOY_STAGES,
        sources=TOY_SOURCES,
        progress=False,
    )


def shard_arrays(folder: Path) -> dict:
    out = {}
    for f in sorted(folder.glob("shard-*.npz")):
        with np.load(f, allow_pickle=False) as z:
            out[f.name] = {k: z[k] for k in SHARD_KEYS}
    return out


def assert_same_arrays(x: dict, y: dict):
    assert x.keys() == y.keys()
    for name in x:
        for k in SHARD_KEYS:
            np.testing.assert_array_equal(x[name][k], y[name][k], err_msg=f"{name}:{k}")
            assert x[name][k].dtype == y[name][k].dtype


@pytest.fixture(scope="module")
def toy_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("toy") / "D"
    summary = toy_build(out, workers=2)
    return out, summary


# ------------------------------------------------------------------------------- tests
def test_splits_are_grouped_deterministic_and_about_76_24():
    groups = [
        {"name": f"synth/{a}/{g:03d}", "source": "synth", "archetype": a}
        for a in "abcdefghij"
        for g in range(10)
    ]
    s1 = assign_splits(groups, 0.24, seed=5)
    assert s1 == assign_splits(list(reversed(groups)), 0.24, seed=5)
    n_test = sum(v == "test" for v in s1.values())
    assert 20 <= n_test <= 28, n_test
    assert s1 != assign_splits(groups, 0.24, seed=6)
    # adding another source's groups does not move the synth groups
    more = groups + [{"name": f"bvh/t{i}", "source": "bvh", "archetype": "bvh"} for i in range(7)]
    s2 = assign_splits(more, 0.24, seed=5)
    assert {k: s2[k] for k in s1} == s1
    # both splits are non-empty with two or more groups
    small = [{"name": f"g{i}", "source": "synth", "archetype": f"a{i}"} for i in range(2)]
    for seed in range(20):
        assert sorted(assign_splits(small, 0.24, seed).values()) == ["test", "train"]


def test_plan_keys_and_shards():
    p1 = make_plan(toy_config(), TOY_SOURCES)
    p2 = make_plan(toy_config(), TOY_SOURCES)
    assert p1.key == p2.key and [s["key"] for s in p1.shards] == [s["key"] for s in p2.shards]
    assert len(p1.groups) == 4 and len(p1.shards) == 4 and p1.items == 4 * 2 * 3
    assert make_plan(toy_config(seed=1), TOY_SOURCES).key != p1.key
    assert make_plan(toy_config(variants=3), TOY_SOURCES).key != p1.key
    assert make_plan(toy_config(), TOY_SOURCES, TOY_STAGES).key != p1.key  # other stages
    assert p1.config.projection == "limits"
    assert len(p1.code["fingerprint"]) == 64


def test_build_is_valid_and_grouped(toy_dataset, open_body_data):
    out, summary = toy_dataset
    m = verify_complete(out)
    st = dataset_stats(out, verify=True)
    assert st["pairs"] == summary["pairs"] > 0
    assert st["shared_groups"] == 0
    assert st["train_groups"] > 0 and st["test_groups"] > 0
    assert st["train_pairs"] + st["test_pairs"] == st["pairs"]
    assert st["contact_rate"] == 1.0 and st["inter_cm3_max"] <= 1.0
    assert summary["attempted"] == sum(summary["rejected"].values()) + summary["pairs"]
    assert set(m["counts"]) >= {"pairs", "train_pairs", "test_pairs"}
    assert m["config"]["seed"] == 0 and m["preset"] == "micro" and "code_version" in m
    # every stored pair re-checked from scratch: exact Inter <= 1 cm3 and in contact
    from gnochi_core.body.model import Body
    from gnochi_core.collision.metrics.check import PairChecker

    check = PairChecker(Body(open_body_data))
    ds = load_dataset(out)
    for i in range(len(ds)):
        c = check(ds.pair(i).a, ds.pair(i).b)
        assert c["inter_cm3"] <= 1.0 and c["contact"], (i, c)
    # augmented variants follow their base pair's group and split
    splits = ds.split_of_group()[ds["group"]]
    for g in np.unique(ds["group"]):
        assert len(set(splits[ds["group"] == g])) == 1


def test_same_seed_same_dataset_any_worker_count(toy_dataset, tmp_path):
    out, _ = toy_dataset
    toy_build(tmp_path / "D1", workers=1)
    assert_same_arrays(shard_arrays(out), shard_arrays(tmp_path / "D1"))
    # another seed gives other variants of the same base pairs
    from gnochi_core.dataset.plan import WorkerSpec
    from gnochi_core.dataset.shard import build_shard

    def first_shard(seed):
        plan = make_plan(toy_config(seed=seed), TOY_SOURCES)
        spec = WorkerSpec(
            body="open",
            seed=seed,
            variants=2,
            include_base=True,
            noise=plan.noise,
            filter=plan.config.filter,
            stages=TOY_STAGES,
            sources=TOY_SOURCES,
        )
        g, s = plan.groups[0], plan.shards[0]
        return build_shard(spec, g, s["start"], s["stop"])[0]

    a0, a1 = first_shard(0), first_shard(1)
    assert not np.array_equal(a0["b_axis_angle"], a1["b_axis_angle"])


_KILL_SCRIPT = """
import sys
sys.path.insert(0, {tests!r})
import test_dataset_build as t

if __name__ == "__main__":
    t.toy_build({out!r}, workers=1)
"""


def test_resume_after_sigkill(toy_dataset, tmp_path):
    out = tmp_path / "D"
    script = tmp_path / "run_build.py"
    script.write_text(textwrap.dedent(_KILL_SCRIPT.format(tests=str(TESTS), out=str(out))))
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, str(script)],
        cwd=tmp_path,
        env=env,
        start_new_session=True,
        stderr=subprocess.PIPE,
    )
    first = out / "progress" / "shard-00000.json"
    deadline = time.time() + 240
    while not first.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # the driver and its workers, mid-build
    proc.wait()
    assert first.exists(), proc.stderr.read().decode()[-2000:]
    assert not (out / "manifest.json").exists()
    n_before = len(list(out.glob("shard-*.npz")))
    assert n_before < 4
    summary = toy_build(out, workers=1)
    assert summary["resumed_shards"] >= 1
    verify_complete(out)
    assert dataset_stats(out)["shared_groups"] == 0
    clean, _ = toy_dataset  # the same config, built without interruption
    assert_same_arrays(shard_arrays(out), shard_arrays(clean))
    # a rerun of a complete build does nothing and leaves it intact
    again = toy_build(out, workers=1)
    assert again["resumed_shards"] == 4
    assert_same_arrays(shard_arrays(out), shard_arrays(clean))


def test_other_build_in_folder_is_refused(toy_dataset, tmp_path):
    out, _ = toy_dataset
    with pytest.raises(FileExistsError, match="different build"):
        toy_build(out, workers=0, seed=3)


def test_ray_and_local_give_the_same_dataset(toy_dataset, tmp_path):
    pytest.importorskip("ray")
    out, _ = toy_dataset
    toy_build(tmp_path / "R", workers=2, backend="ray")
    assert_same_arrays(shard_arrays(out), shard_arrays(tmp_path / "R"))


def test_ray_missing_names_the_extra(monkeypatch):
    import builtins

    from gnochi_core.dataset import ray_runner as ray_backend

    real = builtins.__import__

    def fake(name, *a, **k):
        if name == "ray":
            raise ImportError("No module named 'ray'")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", fake)
    with pytest.raises(ImportError, match=r"pip install 'gnochi\[ray\]'"):
        ray_backend.import_ray()


def test_cli_stats_and_show(toy_dataset, tmp_path):
    out, _ = toy_dataset
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run(
        [sys.executable, "-m", "gnochi_core", "dataset", "stats", str(out), "--json"],
        capture_output=True,
        text=True,
        env=env,
        check=True,
    )
    st = json.loads(r.stdout)
    for k in (
        "pairs",
        "groups",
        "train_pairs",
        "test_pairs",
        "train_groups",
        "test_groups",
        "shared_groups",
        "contact_rate",
        "inter_cm3_mean",
        "inter_cm3_max",
        "per_source",
    ):
        assert k in st
    assert st["shared_groups"] == 0 and "synth" in st["per_source"]
    png = tmp_path / "pair.png"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "gnochi_core",
            "dataset",
            "show",
            str(out),
            "--index",
            "0",
            "--png",
            str(png),
            "--renderer",
            "numpy",
            "--json",
        ],
        capture_output=True,
        text=True,
        env=env,
        check=True,
    )
    shown = json.loads(r.stdout)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shown["index"] == 0
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "gnochi_core",
            "dataset",
            "show",
            str(out),
            "--index",
            "100000",
            "--png",
            str(png),
        ],
        capture_output=True,
        text=True,
        env=env,
    )
    assert r.returncode == 2 and "out of range" in r.stderr


def test_hi4d_source_reads_sequences(tmp_path, open_body_data):
    from gnochi_core.body.model import Body
    from gnochi_core.dataset.sources import SMPL_PELVIS, Hi4DSource

    rng = np.random.default_rng(0)
    for seq in ("pair00/hug00", "pair01/dance02"):
        d = tmp_path / seq / "smpl"
        d.mkdir(parents=True)
        for f in range(5):
            np.savez(
                d / f"{f:06d}.npz",
                global_orient=rng.normal(size=(2, 3)),
                body_pose=rng.normal(size=(2, 69)),
                transl=rng.normal(size=(2, 3)),
                betas=np.zeros((2, 10)),
            )
    src = Hi4DSource()
    groups = src.groups({"root": str(tmp_path), "stride": 2}, seed=0)
    assert [g["name"] for g in groups] == ["hi4d/pair00/hug00", "hi4d/pair01/dance02"]
    assert [g["archetype"] for g in groups] == ["hug", "dance"]
    assert groups[0]["base_pairs"] == 3  # frames 0, 2, 4
    body = Body(open_body_data)
    a, b = src.load(groups[0], 1, 2, body)[0]
    with np.load(tmp_path / "pair00/hug00/smpl/000002.npz") as z:
        np.testing.assert_allclose(a.axis_angle[1:], z["body_pose"][0].reshape(23, 3))
        shift = SMPL_PELVIS - body.rest_joints()[0]
        np.testing.assert_allclose(b.transl, z["transl"][1] + shift)
    assert src.groups({"root": ""}, 0) == []
    with pytest.raises(FileNotFoundError, match="GNOCHI_HI4D_ROOT"):
        src.groups({"root": str(tmp_path / "nope")}, 0)


def _real_stages_missing() -> str | None:
    import importlib.util

    for mod in (
        "gnochi_core.synth.synthesizer",
        "gnochi_core.collision.metrics.check",
        "gnochi_core.collision.resolver.solver",
    ):
        if importlib.util.find_spec(mod) is None:
            return f"{mod} is not in this checkout yet"
    return None


@pytest.mark.slow
def test_tiny_preset_end_to_end(tmp_path):
    """`gnochi dataset build --preset tiny` with the real stages: >= 100 valid pairs."""
    why = _real_stages_missing()
    if why:
        pytest.skip(why)
    out = tmp_path / "tiny"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    t = time.perf_counter()
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "gnochi_core",
            "dataset",
            "build",
            "--preset",
            "tiny",
            "--out",
            str(out),
            "--workers",
            "2",
            "--json",
        ],
        capture_output=True,
        text=True,
        env=env,
    )
    seconds = time.perf_counter() - t
    assert r.returncode == 0, r.stderr[-3000:]
    summary = json.loads(r.stdout)
    st = dataset_stats(out, verify=True)
    assert st["pairs"] == summary["pairs"] >= 100
    assert st["shared_groups"] == 0 and st["contact_rate"] == 1.0 and st["inter_cm3_max"] <= 1.0
    assert st["train_groups"] > 0 and st["test_groups"] > 0
    print(f"tiny build: {st['pairs']} pairs in {seconds:.1f} s; {summary['cpu_seconds_per_item']}")
    # the exact check, rerun on every stored pair
    from gnochi_core.body.model import Body
    from gnochi_core.body.registry import load_body_data
    from gnochi_core.collision.metrics.check import PairChecker

    check = PairChecker(Body(load_body_data("open")))
    ds = load_dataset(out)
    for i in range(len(ds)):
        c = check(ds.pair(i).a, ds.pair(i).b)
        assert c["inter_cm3"] <= 1.0 and c["contact"], (i, c)


def test_presets_are_valid():
    for name in ("micro", "tiny", "default"):
        cfg = get_preset(name)
        assert BuildConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="unknown preset"):
        get_preset("huge")


def test_bvh_source_takes_every_stride_frame(tmp_path, open_body_data, monkeypatch):
    from gnochi_core.body.model import Body
    from gnochi_core.dataset.bvh_pairs import import_bvh_pair
    from gnochi_core.dataset.sources import BVH_ENV, BvhSource
    from gnochi_core.io.bvh_write import bvh_from_pose, write_bvh
    from gnochi_core.rig.skeleton import smpl_pose_world, smpl_rig

    body = Body(open_body_data)
    rng = np.random.default_rng(3)
    n = 7
    aa = rng.normal(scale=0.1, size=(2, n, 24, 3))
    aa[1, :, 0] = (0.0, np.pi, 0.0)
    tr = np.zeros((2, n, 3))
    tr[1, :, 2] = 0.4
    rig = smpl_rig(body)
    files = []
    for k in range(2):
        p = tmp_path / f"take_{'ab'[k]}.bvh"
        write_bvh(p, bvh_from_pose(rig, smpl_pose_world(aa[k], tr[k], body), frame_time=1 / 30))
        files.append(str(p))
    src = BvhSource()
    monkeypatch.setenv(BVH_ENV, ",".join(files))
    (g,) = src.groups({"takes": None, "stride": 2}, seed=0)  # from the environment
    assert g["name"] == "bvh/take_a+take_b" and g["base_pairs"] == 4  # frames 0, 2, 4, 6
    got = src.load(g, 1, 3, body)
    want = import_bvh_pair(files[0], files[1], body, contact_threshold=None, subsample=1)
    for (a, b), k in zip(got, (2, 4), strict=True):
        np.testing.assert_allclose(a.axis_angle, want[k].a.axis_angle, atol=1e-9)
        np.testing.assert_allclose(b.transl, want[k].b.transl, atol=1e-9)
    assert src.groups({"takes": [], "stride": 2}, 0) == []
    with pytest.raises(ValueError, match="A.bvh,B.bvh"):
        src.groups({"takes": [files[0]]}, 0)
