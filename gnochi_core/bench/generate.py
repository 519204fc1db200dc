"""`gnochi bench generate`: the Copilot's inference figures on one core (milliseconds).

- ``generate_10``: 10 reactions with CapFix (decode + CapFix + world placement), against the
  torch forward of the same networks on the CPU (1 thread), same inputs.
- ``interpolate_decode``: one slerp + decode (the Blender slider), against the torch decoder.
- ``refine``: the exact refine (resolver on R alone, C fixed, the numpy fast SDF) per reaction,
  against the resolver on igl's exact signed distance.
- ``refine_touch``: the touch refine (the exact refine, then R's right palm brought onto C's
  left shoulder top) per reaction, against the plain exact refine of the same reactions in
  the same run; ``met`` counts the targets realized.
- ``diagnostics``: the numpy contact estimate per reaction, against the exact voxel check.
"""

from __future__ import annotations

import numpy as np

from gnochi_core.bench.timing import figure, median_time


def run(repeat: int = 7) -> dict:
    import torch

    from gnochi_core.body.rotations import axis_angle_to_matrix
    from gnochi_core.copilot.copilot import Copilot
    from gnochi_core.io.examples import resolve_pose
    from gnochi_core.models.nets_torch import from_weights
    from gnochi_core.models.weights_io import default_weights_dir, load_weights

    cp = Copilot.default()
    pose = resolve_pose("hug_open")
    z = cp.sample_latents(10, 0)
    theta_c = np.ascontiguousarray(axis_angle_to_matrix(pose.axis_angle[1:])[..., :2]).reshape(
        23, 6
    )
    out = {}
    wdir = default_weights_dir()
    cvae_t = from_weights(load_weights(wdir / "cvae.npz", "cvae"))
    capfix_t = from_weights(load_weights(wdir / "capfix.npz", "capfix"))
    c_t = torch.from_numpy(np.broadcast_to(theta_c, (10, 23, 6)).astype(np.float32).copy())
    z_t = torch.from_numpy(z.astype(np.float32))

    def torch_react():
        with torch.no_grad():
            th, rot, tr = cvae_t.decode(c_t, z_t)
            capfix_t(c_t, th, rot, tr)

    def torch_decode_one():
        with torch.no_grad():
            cvae_t.decode(c_t[:1], z_t[:1])

    ours = median_time(lambda: cp.generate(pose, n=10, seed=0), repeat * 5)
    base = median_time(torch_react, repeat * 5)
    out["generate_10"] = figure(
        ours * 1e3, "ms", "torch CPU forward (decoder + CapFix)", base * 1e3, False
    )

    za, zb = z[0], z[1]
    ours = median_time(lambda: cp.decode(pose, Copilot.interpolate(za, zb, 0.37)), repeat * 5)
    base = median_time(torch_decode_one, repeat * 5)
    out["interpolate_decode"] = figure(
        ours * 1e3, "ms", "torch CPU decoder forward", base * 1e3, False
    )

    from gnochi_core.collision.resolver.solver import resolve_poses

    aa, tr = cp.decode_poses(pose, z[:3])

    def refine_exact():
        for i in range(len(aa)):
            resolve_poses(
                cp.body, pose.axis_angle, pose.transl, aa[i], tr[i], fixed=("a",), sdf="exact"
            )

    # the Copilot's own refine (the fast SDF with its exact blend-zone walk)
    ours = median_time(lambda: cp._refine(pose, aa, tr), max(1, repeat // 2)) / len(aa)
    base = median_time(refine_exact, 1) / len(aa)
    out["refine"] = figure(ours * 1e3, "ms", "same resolver on igl exact SDF", base * 1e3, False)

    # the touch refine: the same reactions, each brought onto C's left shoulder top with its
    # right palm (`contact_refine`), against the plain exact refine of this run
    alts = cp.contact_targets("left_shoulder_top:right_palm")
    met = []

    def refine_touch():
        met[:] = [
            t["met"]
            for i in cp._refine(pose, aa, tr, None, [alts] * len(aa))[2]
            for t in i["targets"]
        ]

    plain = median_time(lambda: cp._refine(pose, aa, tr), max(1, repeat // 2)) / len(aa)
    ours = median_time(refine_touch, max(1, repeat // 2)) / len(aa)
    out["refine_touch"] = figure(
        ours * 1e3, "ms", "plain exact refine of the same reactions", plain * 1e3, False
    )
    out["refine_touch"]["met"] = f"{sum(met)}/{len(met)}"

    from gnochi_core.collision.metrics.check import check_pair
    from gnochi_core.pose import Pose

    reactions = cp.generate(pose, n=3, seed=1)

    def diag():
        for r in reactions:
            r._diag = None
            r.diagnostics()

    def exact():
        for r in reactions:
            check_pair(cp.body, pose, Pose(r.pose.axis_angle, r.pose.transl))

    ours = median_time(diag, repeat) / 3
    base = median_time(exact, 1) / 3
    out["diagnostics"] = figure(
        ours * 1e3, "ms", "exact voxel check (igl winding numbers)", base * 1e3, False
    )
    return out
