"""`Reaction`: one proposal of the copilot, with lazily computed diagnostics."""

from __future__ import annotations

import numpy as np

from gnochi_core.collision.metrics.check import in_contact
from gnochi_core.pose import Pose


class Reaction:
    """One proposal: R's world `pose`, its latent `z` (latent,), the `interaction` label it
    was decoded with ("any" for weights without labels), and diagnostics.

    `prior_energy` and the contact diagnostics (`min_distance_m`, `contact`, `inter_cm3`,
    `iou`, fast numpy estimates from `collision.metrics.estimate`) are computed on first
    access, the energy once for the whole batch, so generation and the slider's decode stay
    light.
    """

    __slots__ = ("index", "z", "pose", "info", "interaction", "_energy", "_diag", "_diag_fn")

    def __init__(
        self,
        index: int,
        z: np.ndarray,
        pose: Pose,
        prior_energy,
        info: dict | None = None,
        diag_fn=None,
        interaction: str = "any",
    ):
        """prior_energy: a float, or a callable giving the batch's energies (n,) (called once
        and cached by `util.once`), of which this reaction's is entry `index`."""
        self.index, self.z, self.pose = index, z, pose
        self._energy, self.info = prior_energy, dict(info or {})
        self._diag, self._diag_fn = None, diag_fn
        self.interaction = interaction

    @property
    def prior_energy(self) -> float:
        if callable(self._energy):
            self._energy = float(self._energy()[self.index])
        return self._energy

    def diagnostics(self) -> dict:
        """{min_distance_m, inter_cm3, iou, contact} estimates against C (cached)."""
        if self._diag is None:
            if self._diag_fn is None:
                raise ValueError("this reaction has no conditioning body to measure against")
            d = dict(self._diag_fn(self.pose))
            d["contact"] = in_contact(d["min_distance_m"], d["inter_cm3"])
            self._diag = d
        return self._diag

    @property
    def min_distance_m(self) -> float:
        return float(self.diagnostics()["min_distance_m"])

    @property
    def inter_cm3(self) -> float:
        return float(self.diagnostics()["inter_cm3"])

    @property
    def iou(self) -> float:
        return float(self.diagnostics()["iou"])

    @property
    def contact(self) -> bool:
        return bool(self.diagnostics()["contact"])

    def to_dict(self) -> dict:
        from gnochi_core.io.posefile import pose_to_dict

        return {
            "index": self.index,
            "interaction": self.interaction,
            "z": self.z.tolist(),
            "pose": pose_to_dict(self.pose),
            "inter_cm3": self.inter_cm3,
            "iou": self.iou,
            "min_distance_m": self.min_distance_m,
            "contact": self.contact,
            "prior_energy": self.prior_energy,
            **self.info,
        }
