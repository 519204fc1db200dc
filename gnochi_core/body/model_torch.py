"""TorchBody: the differentiable twin of `model.Body`, for training losses.

An `nn.Module` that only holds buffers from a `BodyData` and chains the pure functions of
`kinematics_torch`; its forward agrees with `Body.forward` (tests check 1e-6 in float64).
"""

from __future__ import annotations

import torch

from gnochi_core.body import kinematics_torch as K
from gnochi_core.body.data import BodyData
from gnochi_core.body.model import BodyOutput, broadcast_batch
from gnochi_core.body.rotations_torch import axis_angle_to_matrix
from gnochi_core.body.skeleton import NUM_JOINTS

__all__ = ["TorchBody"]


def _check(name: str, x: torch.Tensor, trailing: tuple, finite: bool) -> torch.Tensor:
    if not isinstance(x, torch.Tensor):
        raise ValueError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    n = len(trailing)
    if x.ndim < n or any(
        s is not None and s != d for s, d in zip(trailing, x.shape[x.ndim - n :], strict=True)
    ):
        want = "(..., " + ", ".join("*" if s is None else str(s) for s in trailing) + ")"
        raise ValueError(f"{name}: expected shape {want}, got {tuple(x.shape)}")
    if finite and not bool(torch.isfinite(x).all()):
        raise ValueError(f"{name}: contains NaN or inf")
    return x


class TorchBody(torch.nn.Module):
    """TorchBody(data: BodyData, dtype=torch.float32, check_finite=True).

    Buffers: v_template (V, 3), weights (V, 24), J_regressor (24, V), shapedirs (V, 3, K) and
    posedirs (V, 3, 207) when the body has them, rest_joints (24, 3) for the mean shape.
    `.to(device)` / `.double()` move and cast them. Set check_finite=False to skip the NaN
    scan (it synchronizes a GPU).
    """

    def __init__(
        self, data: BodyData, dtype: torch.dtype = torch.float32, check_finite: bool = True
    ):
        super().__init__()
        if not isinstance(data, BodyData):
            raise TypeError(f"TorchBody needs a BodyData, got {type(data).__name__}")
        self.data = data
        self.check_finite = check_finite

        def buf(name, arr):
            t = None if arr is None else torch.as_tensor(arr, dtype=dtype).contiguous()
            self.register_buffer(name, t, persistent=False)

        buf("v_template", data.v_template)
        buf("weights", data.weights)
        buf("J_regressor", data.J_regressor)
        buf("shapedirs", data.shapedirs)
        buf("posedirs", data.posedirs)
        self.register_buffer(
            "faces", torch.as_tensor(data.faces, dtype=torch.int64), persistent=False
        )
        self.parents = tuple(int(p) for p in data.parents)
        K.tree_levels(self.parents)
        buf("rest_joints_mean", K.regress_joints(self.J_regressor, self.v_template).detach())

    @property
    def num_vertices(self) -> int:
        return self.data.num_vertices

    @property
    def num_betas(self) -> int:
        return self.data.num_betas

    def _betas(self, betas):
        if betas is None:
            return None
        b = _check("betas", betas, (None,), self.check_finite)
        if b.shape[-1] > self.num_betas:
            raise ValueError(
                f"betas: got {b.shape[-1]} shape coefficients, this body has {self.num_betas}"
            )
        return b.to(self.v_template.dtype)

    def rest_vertices(self, betas: torch.Tensor | None = None) -> torch.Tensor:
        """betas (..., K') or None. Returns T-pose vertices (..., V, 3)."""
        return K.shape_blend(self.v_template, self.shapedirs, self._betas(betas))

    def rest_joints(self, betas: torch.Tensor | None = None) -> torch.Tensor:
        """betas (..., K') or None. Returns T-pose joints (..., 24, 3)."""
        b = self._betas(betas)
        if b is None:
            return self.rest_joints_mean
        return K.regress_joints(self.J_regressor, K.shape_blend(self.v_template, self.shapedirs, b))

    def forward(
        self,
        axis_angle: torch.Tensor,
        transl: torch.Tensor | None = None,
        betas: torch.Tensor | None = None,
    ) -> BodyOutput:
        """axis_angle (..., 24, 3) radians, transl (..., 3) or None, betas (..., K') or None.

        Returns a `BodyOutput` of tensors: vertices (..., V, 3), joints (..., 24, 3),
        transforms (..., 24, 4, 4), world frame (transl added after posing, SMPL style).
        """
        dt = self.v_template.dtype
        aa = _check("axis_angle", axis_angle, (NUM_JOINTS, 3), self.check_finite).to(dt)
        t = None if transl is None else _check("transl", transl, (3,), self.check_finite).to(dt)
        b = self._betas(betas)
        batch = broadcast_batch(
            axis_angle=tuple(aa.shape[:-2]),
            transl=() if t is None else tuple(t.shape[:-1]),
            betas=() if b is None else tuple(b.shape[:-1]),
        )
        # 1. Shape blend and rest joints
        if b is None:
            v_shaped, rest = self.v_template, self.rest_joints_mean
        else:
            v_shaped = K.shape_blend(self.v_template, self.shapedirs, b)
            rest = K.regress_joints(self.J_regressor, v_shaped)
        # 2. Pose correctives
        rot = axis_angle_to_matrix(aa)
        v_posed = (
            v_shaped if self.posedirs is None else v_shaped + K.pose_correctives(rot, self.posedirs)
        )
        # 3. Forward kinematics and skinning
        G, joints = K.forward_kinematics(rot, rest, self.parents)
        verts = K.lbs(v_posed, self.weights, K.skinning_transforms(G, rest))
        # 4. Root translation
        if t is not None:
            verts = verts + t[..., None, :]
            joints = joints + t[..., None, :]
            shift = torch.zeros(batch + (NUM_JOINTS, 4, 4), dtype=dt, device=G.device)
            shift[..., :3, 3] = t[..., None, :]
            G = G + shift
        return BodyOutput(vertices=verts, joints=joints, transforms=G)
