"""Body: pose an SMPL-compatible body with numpy (the runtime used inside Blender).

`Body` holds a `BodyData` and calls the pure functions of `kinematics`; it reads no files
(`Body.from_npz` is the one convenience loader, and it defers to `BodyData.from_npz`).

Root translation is SMPL's: the body is posed around its rest pelvis, then ``transl`` is added
to every vertex, joint and joint transform.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gnochi_core.body import kinematics as K
from gnochi_core.body.data import BodyData
from gnochi_core.body.rotations import axis_angle_to_matrix
from gnochi_core.body.skeleton import NUM_JOINTS
from gnochi_core.util.arrays import check_array

__all__ = ["Body", "BodyOutput", "broadcast_batch"]


@dataclass(frozen=True)
class BodyOutput:
    """vertices (..., V, 3), joints (..., 24, 3) and transforms G (..., 24, 4, 4), world frame.

    G's rotation is each joint's accumulated global rotation and its translation the posed
    joint position (transl included). numpy arrays from `Body`, tensors from `TorchBody`.
    """

    vertices: object
    joints: object
    transforms: object


def broadcast_batch(**shapes: tuple) -> tuple:
    """The broadcast of several batch shapes, or a ValueError naming them all."""
    try:
        return tuple(np.broadcast_shapes(*shapes.values()))
    except ValueError:
        desc = ", ".join(f"{k} {tuple(v)}" for k, v in shapes.items())
        raise ValueError(f"batch shapes do not broadcast: {desc}") from None


class Body:
    """An SMPL-style body: shape blend, pose correctives, FK and LBS on numpy arrays.

    Body(data: BodyData, dtype=np.float64). float32 halves memory and time; float64 is the
    reference. Inputs are validated (shape, NaN/inf) with a ValueError naming the argument.
    """

    def __init__(self, data: BodyData, dtype=np.float64):
        if not isinstance(data, BodyData):
            raise TypeError(
                f"Body needs a BodyData, got {type(data).__name__}; "
                "load one with BodyData.from_npz(path) or Body.from_npz(path)"
            )
        self._data = data
        self.dtype = np.dtype(dtype)
        dt = self.dtype
        self._v_template = np.ascontiguousarray(data.v_template, dtype=dt)
        self._weights = np.ascontiguousarray(data.weights, dtype=dt)
        self._J_regressor = np.ascontiguousarray(data.J_regressor, dtype=dt)
        self._shapedirs = None if data.shapedirs is None else np.asarray(data.shapedirs, dtype=dt)
        self._posedirs = None if data.posedirs is None else np.asarray(data.posedirs, dtype=dt)
        self._parents = np.asarray(data.parents, dtype=np.int64)
        K.tree_levels(self._parents)  # validate the tree once
        self._rest_joints = K.regress_joints(self._J_regressor, self._v_template)
        self._rest_joints.setflags(write=False)

    @classmethod
    def from_npz(cls, path: str | Path, dtype=np.float64) -> "Body":
        """Load a `gnochi-body/1` file with `BodyData.from_npz` and build a Body from it."""
        return cls(BodyData.from_npz(path), dtype=dtype)

    # ------------------------------------------------------------ properties
    @property
    def data(self) -> BodyData:
        return self._data

    @property
    def faces(self) -> np.ndarray:
        """(F, 3) int64 triangles."""
        return self._data.faces

    @property
    def num_vertices(self) -> int:
        return self._data.num_vertices

    @property
    def num_betas(self) -> int:
        return self._data.num_betas

    @property
    def parents(self) -> np.ndarray:
        return self._parents

    @property
    def weights(self) -> np.ndarray:
        """(V, 24) LBS weights, in this body's dtype."""
        return self._weights

    # ------------------------------------------------------------ rest pose
    def _betas(self, betas) -> np.ndarray | None:
        if betas is None:
            return None
        b = check_array("betas", betas, (None,))
        if b.shape[-1] > self.num_betas:
            raise ValueError(
                f"betas: got {b.shape[-1]} shape coefficients, this body has {self.num_betas}"
            )
        return b.astype(self.dtype, copy=False)

    def rest_vertices(self, betas=None) -> np.ndarray:
        """betas: (..., K') or None (mean shape). Returns T-pose vertices (..., V, 3)."""
        b = self._betas(betas)
        return K.shape_blend(self._v_template, self._shapedirs, b).copy()

    def rest_joints(self, betas=None) -> np.ndarray:
        """betas: (..., K') or None. Returns T-pose joints (..., 24, 3); cached for the mean shape."""
        b = self._betas(betas)
        if b is None:
            return self._rest_joints.copy()
        return K.regress_joints(
            self._J_regressor, K.shape_blend(self._v_template, self._shapedirs, b)
        )

    # ------------------------------------------------------------ posing
    def forward(self, axis_angle, transl=None, betas=None) -> BodyOutput:
        """Pose the body.

        axis_angle: (..., 24, 3) radians, parent-local, joint 0 = global orientation.
        transl: (..., 3) metres or None, added after posing around the rest pelvis.
        betas: (..., K') shape coefficients (K' <= num_betas) or None for the mean shape.
        Leading batch shapes broadcast. Returns a `BodyOutput` in this body's dtype.
        """
        aa = check_array("axis_angle", axis_angle, (NUM_JOINTS, 3)).astype(self.dtype, copy=False)
        t = (
            None
            if transl is None
            else check_array("transl", transl, (3,)).astype(self.dtype, copy=False)
        )
        b = self._betas(betas)
        batch = broadcast_batch(
            axis_angle=aa.shape[:-2],
            transl=() if t is None else t.shape[:-1],
            betas=() if b is None else b.shape[:-1],
        )
        # 1. Shape blend and rest joints
        if b is None:
            v_shaped, rest = self._v_template, self._rest_joints
        else:
            v_shaped = K.shape_blend(self._v_template, self._shapedirs, b)
            rest = K.regress_joints(self._J_regressor, v_shaped)
        # 2. Pose correctives
        rot = axis_angle_to_matrix(aa)
        v_posed = (
            v_shaped
            if self._posedirs is None
            else v_shaped + K.pose_correctives(rot, self._posedirs)
        )
        # 3. Forward kinematics and skinning
        G, joints = K.forward_kinematics(rot, rest, self._parents)
        A = K.skinning_transforms(G, rest)
        verts = K.lbs(v_posed, self._weights, A)
        # 4. Root translation (SMPL: added after posing around the rest pelvis)
        if t is not None:
            verts = verts + t[..., None, :]
            joints = joints + t[..., None, :]
            G = np.array(np.broadcast_to(G, batch + G.shape[-3:]))
            G[..., :3, 3] += t[..., None, :]
        return BodyOutput(vertices=verts, joints=joints, transforms=G)

    __call__ = forward
