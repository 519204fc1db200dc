"""The public inference API: given one pose, propose partner poses in close contact (numpy only).

    from gnochi_core.copilot.copilot import Copilot
    from gnochi_core.io.examples import resolve_pose

    cp = Copilot.default()                     # the open body + the shipped weights
    reactions = cp.generate(resolve_pose("hug_open"), n=8, seed=0)
    mid = cp.decode(pose_c, Copilot.interpolate(reactions[0].z, reactions[1].z, 0.5))

Pipeline (paper 4.4, plus our exact refine): θ_C and z ~ N(0, I) go into the cVAE decoder,
giving R relative to C's root; CapFix corrects capsule collisions; R is placed back into C's
world frame; the optional exact refine runs the SDF penalty resolver on R alone (C held
fixed), with rigid backstops that guarantee an exact Inter <= 1 cm³, and slides an R that
does not touch C towards it until it does (`refine.Refiner`, `make_contact`);
with contact targets (``touch=``: a label, "left_shoulder_top:right_palm", pairs) the refine
then brings R into those contacts, still valid, or says per target why not
(`contact_refine.TouchRefiner`).

Interactions: weights with an interaction vocabulary (variant e) decode R for a chosen label
(``interaction="hug"``; `interactions` lists them). "any" lets the copilot choose: with
``any_mode="classifier"`` (the default) each sample draws its label from the cVAE's
p(label | θ_C), so samples stay in one interaction's placement each instead of averaging
several; ``"token"`` decodes with the "any" slot the training's label dropout taught. With a
label and the refine, the refine also brings R into the label's declared contacts (as
``touch=label`` does), unless ``touch`` names other targets. An explicit touch with "any"
draws each sample's label among the interactions whose declared contacts include that touch
(`touch_labels`: a palm on a shoulder decodes R where a hand on the shoulder puts it), so the
refine starts from a placement that can make it.

Determinism: z comes from ``numpy.random.default_rng(seed)`` (PCG64, the same stream on every
machine), the labels drawn for "any" from a second stream of the same seed (so z is the same
with or without labels), and the networks are plain float32 numpy, so one (pose_c, seed) gives
one answer.
"""

from __future__ import annotations

import logging
import zlib

import numpy as np

from gnochi_core.body.model import Body
from gnochi_core.body.relative import place_root
from gnochi_core.body.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from gnochi_core.collision.metrics.check import in_contact
from gnochi_core.copilot.reaction import Reaction
from gnochi_core.pose import Pose
from gnochi_core.util.memo import once

log = logging.getLogger(__name__)

MAX_SAMPLES = 1000
ANY = "any"
ANY_MODES = ("classifier", "token")


def _rot6d(mat: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(mat[..., :, :2]).reshape(mat.shape[:-2] + (6,))


def _from_6d(x: np.ndarray) -> np.ndarray:
    from gnochi_core.models.npnn import rot6d_to_matrix

    return rot6d_to_matrix(np.asarray(x, dtype=np.float64))


def slerp(z_a: np.ndarray, z_b: np.ndarray, t: float) -> np.ndarray:
    """Spherical interpolation of two latents; norms stay typical of N(0, I).

    The direction is slerped and the norm interpolated linearly, so t = 0 / 1 give z_a / z_b
    exactly and the path never dips towards the origin as a straight line would.
    """
    a = np.asarray(z_a, dtype=np.float64)
    b = np.asarray(z_b, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"latents must be two vectors of one length, got {a.shape} and {b.shape}")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise ValueError("latents contain NaN or inf")
    t = float(t)
    if not np.isfinite(t):
        raise ValueError("t must be finite")
    if t == 0.0:
        return a.copy()
    if t == 1.0:
        return b.copy()
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    if na < 1e-12 or nb < 1e-12:
        return (1 - t) * a + t * b
    ua, ub = a / na, b / nb
    omega = np.arccos(np.clip(ua @ ub, -1.0, 1.0))
    if omega < 1e-6:
        u = (1 - t) * ua + t * ub
    else:
        u = (np.sin((1 - t) * omega) * ua + np.sin(t * omega) * ub) / np.sin(omega)
    u = u / np.linalg.norm(u)
    return u * ((1 - t) * na + t * nb)


class Copilot:
    """Reaction generation for one body model and one set of weights."""

    def __init__(
        self,
        body: Body,
        models,
        *,
        part_sdf=None,
        any_mode: str = "classifier",
        make_contact: bool = True,
        touch_turn: bool = True,
    ):
        """make_contact: the refine brings every R into contact with C (a valid R that does not
        touch slides towards C until it does, `Refiner`'s pull-in); False keeps contact only
        where R touched C as decoded. touch_turn: a touch target behind R or beyond its reach
        may turn R about its pelvis to face it (`contact_refine.TouchRefiner`)."""
        if any_mode not in ANY_MODES:
            raise ValueError(f"any_mode must be one of {ANY_MODES}, got {any_mode!r}")
        self.body = body
        self.models = models
        self.any_mode = any_mode
        self.make_contact = bool(make_contact)
        self.touch_turn = bool(touch_turn)
        self._part_sdf = part_sdf
        self._rest_pelvis = body.rest_joints()[0]
        self._theta_c_cache: tuple[bytes | None, np.ndarray | None] = (None, None)
        self._skin_faces = None
        self._touch_model = None

    # ------------------------------------------------------------------ constructors
    @classmethod
    def default(cls) -> "Copilot":
        """The shipped open body and the shipped weights (variant d: cVAE + CapFix)."""
        return cls.from_files()

    @classmethod
    def from_files(cls, body: str = "open", weights=None, variant: str | None = None) -> "Copilot":
        """A user's body ('open', 'smpl' via GNOCHI_SMPL_PATH, or a body/SMPL file) and weights
        (a folder written by `gnochi train`, or None for the shipped ones). variant None: e
        (the label-conditioned cVAE) when the folder has cvae_e.npz, else d."""
        from gnochi_core.body.registry import load_body_data
        from gnochi_core.models.loader import default_variant, load_models

        if variant is None:
            variant = default_variant(weights)
        return cls(Body(load_body_data(body)), load_models(weights, variant=variant))

    @property
    def latent(self) -> int:
        return int(self.models.latent)

    def interactions(self) -> list[str]:
        """The interactions these weights can be asked for: "any", then the labels (empty
        of labels for weights that are not label-conditioned)."""
        return [ANY, *self.models.labels]

    def interaction_docs(self) -> dict[str, str]:
        """{label: the archetype's one-line description} for `interactions` (tooltips)."""
        from gnochi_core.synth.spec import load_archetypes

        arch = load_archetypes()
        docs = {ANY: "Let the copilot choose the interaction from the pose"}
        for name in self.models.labels:
            docs[name] = arch[name].doc if name in arch else name
        return docs

    def check_interaction(self, interaction) -> str:
        """`interaction` if these weights know it, else a ValueError listing the valid ones."""
        valid = self.interactions()
        if not isinstance(interaction, str) or interaction not in valid:
            extra = (
                ""
                if len(valid) > 1
                else " (these weights are not label-conditioned: train variant e for labels)"
            )
            raise ValueError(
                f"unknown interaction {interaction!r}; valid: {', '.join(valid)}{extra}"
            )
        return interaction

    @property
    def part_sdf(self):
        if self._part_sdf is None:
            from gnochi_core.collision.sdf.asset import load_part_sdf

            self._part_sdf = load_part_sdf()
        return self._part_sdf

    # ------------------------------------------------------------------ API
    @staticmethod
    def interpolate(z_a, z_b, t: float) -> np.ndarray:
        """A latent between z_a (t = 0) and z_b (t = 1), by `slerp`."""
        return slerp(z_a, z_b, t)

    def sample_latents(self, n: int, seed: int) -> np.ndarray:
        """(n, latent) latents from N(0, I) for `seed` (PCG64: the same on every machine)."""
        _check_n(n)
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        return np.random.default_rng(int(seed)).standard_normal((n, self.latent))

    def generate(
        self,
        pose_c: Pose,
        n: int = 8,
        seed: int = 0,
        fix: bool = True,
        refine: bool = False,
        touch=None,
        c_role: str = "auto",
        interaction: str = ANY,
    ) -> list[Reaction]:
        """n reactions to `pose_c` (world). The same (pose_c, seed) gives the same reactions.

        touch: contact targets the refine brings R into (needs refine=True): an interaction
        label, "C_REGION:R_REGION[,...]", (c_region, r_region) pairs or `ContactTarget`s
        (`contact_targets`); c_role: how a label's persons map onto C ("a", "b", "auto").
        interaction: "any" or a label of `interactions` (see the module docstring)."""
        z = self.sample_latents(n, seed)
        rng = np.random.default_rng([int(seed), 1])
        return self._react(_check_pose(pose_c), z, fix, refine, touch, c_role, interaction, rng)

    def decode(
        self,
        pose_c: Pose,
        z,
        fix: bool = True,
        refine: bool = False,
        touch=None,
        c_role: str = "auto",
        interaction: str = ANY,
    ) -> Reaction:
        """The reaction for one latent z (latent,): the Blender slider's path. Pass the
        reaction's own `interaction` to decode it again; "any" draws a label from z."""
        z = np.asarray(z, dtype=np.float64)
        if z.shape != (self.latent,):
            raise ValueError(f"z must have shape ({self.latent},), got {z.shape}")
        return self.decode_many(pose_c, z[None], fix, refine, touch, c_role, interaction)[0]

    def decode_many(
        self,
        pose_c: Pose,
        Z,
        fix: bool = True,
        refine: bool = False,
        touch=None,
        c_role: str = "auto",
        interaction: str = ANY,
    ) -> list[Reaction]:
        """The reactions for latents Z (n, latent), in order (reaction i has index i).

        The batch form of `decode`, for latents chosen elsewhere (an evaluation's fixed draws,
        a row of slider stops): one network pass for all n, then the refine per reaction.
        With "any", labels are drawn from a stream seeded by the latents' bytes."""
        Z = np.asarray(Z, dtype=np.float64)
        if Z.ndim != 2 or Z.shape[1] != self.latent:
            raise ValueError(
                f"Z must have shape (n, {self.latent}), got {Z.shape}; use decode for one latent"
            )
        _check_n(len(Z))
        if not np.isfinite(Z).all():
            raise ValueError("z contains NaN or inf")
        rng = np.random.default_rng(zlib.crc32(Z.tobytes()))
        return self._react(_check_pose(pose_c), Z, fix, refine, touch, c_role, interaction, rng)

    def choose_labels(
        self, pose_c: Pose, n: int, interaction: str = ANY, rng=None, among=None
    ) -> list[str]:
        """The label each of n samples decodes with: `interaction` itself, or for "any" with
        `any_mode` "classifier", draws from p(label | θ_C) (`rng`: a numpy Generator).
        among: for "any", label names to draw from instead (by p(label | θ_C) over them, in
        either mode). Weights without labels give "any" throughout."""
        interaction = self.check_interaction(interaction)
        labels = self.models.labels
        among = [a for a in among or () if a in labels]
        if interaction != ANY or not labels or (self.any_mode == "token" and not among):
            return [interaction] * n
        theta_c, _ = self._theta_c(_check_pose(pose_c))
        rng = rng if rng is not None else np.random.default_rng(0)
        slots = self.models.draw_labels(theta_c, n, rng, among=among or None)
        return [labels[i] for i in slots]

    def touch_labels(self, touch) -> list[str]:
        """The labels of these weights in which a person makes the explicit touch `touch`
        ("C_REGION:R_REGION[,...]", `touch.labels_for_targets`); [] for a label as touch, for
        weights without labels, or when no interaction makes that touch."""
        from gnochi_core.synth.contacts import labels_for_targets

        labels = self.models.labels
        if not labels or (isinstance(touch, str) and touch in labels):
            return []
        return labels_for_targets(touch, labels)

    def decode_poses(self, pose_c: Pose, z, fix: bool = True, labels=None):
        """Batch decode, no diagnostics: R's world (axis_angle (n, 24, 3), transl (n, 3)).

        labels: one label name per latent (or one for all; None: "any"), for labelled weights."""
        pose_c = _check_pose(pose_c)
        z = np.atleast_2d(np.asarray(z, dtype=np.float64))
        theta_c, rot_c = self._theta_c(pose_c)
        theta, rot, transl = self.models.react(
            theta_c, z, fix=fix, label=self._onehot(labels, len(z))
        )
        n = z.shape[0]
        # one 6D -> matrix -> axis-angle pass over all 24 joints (the slider's hot path)
        mats = _from_6d(
            np.concatenate([np.reshape(rot, (n, 1, 6)), np.reshape(theta, (n, 23, 6))], axis=1)
        )
        mats[:, 0], transl_w = place_root(
            mats[:, 0],
            np.asarray(transl, dtype=np.float64),
            rot_c,
            pose_c.transl,
            self._rest_pelvis,
        )
        return matrix_to_axis_angle(mats), transl_w

    def _theta_c(self, pose_c: Pose):
        """(θ_C 6D (23, 6), C's root rotation (3, 3)), cached for the last C."""
        key = pose_c.axis_angle.tobytes()
        if self._theta_c_cache[0] != key:  # the slider re-decodes one C many times
            mats = axis_angle_to_matrix(pose_c.axis_angle)
            self._theta_c_cache = (key, (_rot6d(mats[1:]), mats[0]))
        return self._theta_c_cache[1]

    def _onehot(self, labels, n: int):
        """The decoder's label input for `labels` (None / a name / n names), or None."""
        vocab = self.models.labels
        if labels is None:
            return None
        names = [labels] * n if isinstance(labels, str) else list(labels)
        if len(names) != n:
            raise ValueError(f"got {len(names)} labels for {n} latents")
        for name in set(names):
            self.check_interaction(name)
        if not vocab:
            return None
        from gnochi_core.models.cvae import label_index

        return self.models.label_input([label_index(vocab, x) for x in names])

    def refine(
        self,
        pose_c: Pose,
        pose_r: Pose,
        max_steps: int | None = None,
        touch=None,
        c_role: str = "auto",
    ) -> tuple[Pose, dict]:
        """Any pose of R (world) made valid against C held fixed: (refined R, info).

        The exact refine of `generate(refine=True)`: the exact Inter of the result is <= 1 cm³
        (REFINE_INTER_CM3) always, and R ends in contact with C (with `make_contact`, the
        default; else when it was) (`refine.Refiner` has the stages and the info keys). max_steps: the resolver's step limit per pass (None:
        its default). touch, c_role: contact targets to bring R into, as in `generate`
        (`contact_refine.TouchRefiner`: info then holds `targets`, per target met or not and
        why, and the touch_* keys)."""
        pose_c, pose_r = _check_pose(pose_c), _check_pose(pose_r, "pose_r")
        if max_steps is not None and (
            isinstance(max_steps, bool)
            or not isinstance(max_steps, (int, np.integer))
            or max_steps < 0
        ):
            raise ValueError(f"max_steps must be a non-negative integer or None, got {max_steps!r}")
        alts = None if touch is None else [self.contact_targets(touch, c_role)]
        aa, t, info = self._refine(
            pose_c, pose_r.axis_angle[None], pose_r.transl[None], max_steps, alts
        )
        return Pose(aa[0], t[0], body=pose_r.body), info[0]

    @staticmethod
    def contact_targets(touch, c_role: str = "auto") -> list:
        """The readings of a touch request, ``[(name, [ContactTarget, ...]), ...]``
        (`touch.touch_alternatives`): one for explicit targets ("left_shoulder_top:right_palm",
        pairs), up to four for an interaction label (C as person a or b, mirrored or not);
        the refine realizes the reading whose targets lie nearest. ValueError names the valid
        regions and labels."""
        from gnochi_core.synth.contacts import touch_alternatives

        return touch_alternatives(touch, c_role)

    def measure(self, pose_c: Pose, pose_r: Pose) -> dict:
        """Fast numpy estimates {min_distance_m, inter_cm3, iou, contact} for any pose of R."""
        d = dict(self._measure_against(_check_pose(pose_c))(_check_pose(pose_r)))
        d["contact"] = in_contact(d["min_distance_m"], d["inter_cm3"])
        return d

    def prior_energy(self, aa: np.ndarray) -> np.ndarray:
        """Prior energy of each pose's 21 body joints (NaN without a prior)."""
        if self.models.prior is None:
            return np.full(len(aa), np.nan)
        return np.asarray(self.models.prior.energy(aa[:, 1:22]), dtype=np.float64)

    # ------------------------------------------------------------------ internals
    def _react(
        self,
        pose_c: Pose,
        z: np.ndarray,
        fix: bool,
        refine: bool,
        touch=None,
        c_role="auto",
        interaction: str = ANY,
        rng=None,
    ) -> list[Reaction]:
        alts, among = None, None
        if touch is not None:
            if not refine:
                raise ValueError("touch targets are made by the refine: pass refine=True")
            alts = [self.contact_targets(touch, c_role)] * len(z)
            among = self.touch_labels(touch)
        elif refine and interaction != ANY:
            alts = [self.contact_targets(interaction, c_role)] * len(z)
        labels = self.choose_labels(pose_c, len(z), interaction, rng, among)
        aa_r, tr = self.decode_poses(pose_c, z, fix=fix, labels=labels)
        infos = [{} for _ in range(len(z))]
        if refine:
            aa_r, tr, infos = self._refine(pose_c, aa_r, tr, None, alts)
        energy = once(lambda: self.prior_energy(aa_r))
        measure = self._measure_against(pose_c)
        return [
            Reaction(
                index=i,
                z=z[i].copy(),
                pose=Pose(aa_r[i], tr[i], body=pose_c.body),
                prior_energy=energy,
                info=infos[i],
                diag_fn=measure,
                interaction=labels[i],
            )
            for i in range(len(z))
        ]

    def _measure_against(self, pose_c: Pose):
        """A function Pose -> {min_distance_m, inter_cm3, iou} estimates against C (cached C)."""
        from gnochi_core.collision.metrics.estimate import estimate_pair

        cache = {}

        def measure(pose_r: Pose) -> dict:
            if "c" not in cache:
                cache["c"] = self.body.forward(pose_c.axis_angle, pose_c.transl)
            out_r = self.body.forward(pose_r.axis_angle, pose_r.transl)
            return estimate_pair(self.part_sdf, self.body, cache["c"], out_r)

        return measure

    def _refine(
        self,
        pose_c: Pose,
        aa_r: np.ndarray,
        tr: np.ndarray,
        max_steps: int | None = None,
        alternatives=None,
    ):
        """Refine each R; alternatives: None, or per reaction its touch readings (or None)."""
        from gnochi_core.copilot.refine import Refiner

        energy = None if self.models.prior is None else self.prior_energy
        ref = Refiner(self.body, self.part_sdf, self.skin_faces, pose_c, max_steps, energy)
        keep = True if self.make_contact else None
        if alternatives is None:
            out = [ref.run(a, t, keep) for a, t in zip(aa_r, tr)]
        else:
            from gnochi_core.copilot.contact_refine import TouchRefiner

            tref = TouchRefiner(
                ref,
                self.touch_model,
                self.regions,
                self.limits,
                energy=energy,
                turn=self.touch_turn,
            )
            out = [
                ref.run(a, t, keep) if alt is None else tref.run(a, t, alt, keep)
                for a, t, alt in zip(aa_r, tr, alternatives)
            ]
        return np.stack([o[0] for o in out]), np.stack([o[1] for o in out]), [o[2] for o in out]

    @property
    def touch_model(self):
        """The resolver's `BodyModel` of the body (the touch refine's kinematics), built once."""
        if self._touch_model is None:
            from gnochi_core.collision.resolver.body import BodyModel

            self._touch_model = BodyModel(self.body)
        return self._touch_model

    @property
    def regions(self) -> dict:
        """{region name: vertex indices} of the body (`body.regions.body_regions`)."""
        from gnochi_core.body.regions import body_regions

        return body_regions(self.body.data)

    @property
    def limits(self):
        """The joint limits (`body.joint_limits.load_joint_limits`)."""
        from gnochi_core.body.joint_limits import load_joint_limits

        return load_joint_limits()

    @property
    def skin_faces(self) -> np.ndarray:
        """(F', 3) the body's main-skin faces: what the exact check measures (`metrics`)."""
        if self._skin_faces is None:
            faces = np.asarray(self.body.faces, dtype=np.int64)
            from gnochi_core.copilot.refine import main_skin_faces

            self._skin_faces = np.ascontiguousarray(faces[main_skin_faces(faces)])
        return self._skin_faces


def _check_n(n) -> None:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
        raise ValueError(f"the number of samples must be an integer, got {n!r}")
    if n <= 0:
        raise ValueError(f"the number of samples must be at least 1, got {n}")
    if n > MAX_SAMPLES:
        raise ValueError(
            f"at most {MAX_SAMPLES} samples per call, got {n}; call again with another seed"
        )


def _check_pose(pose, name: str = "pose_c") -> Pose:
    if not isinstance(pose, Pose):
        raise ValueError(
            f"{name} must be a gnochi_core.pose.Pose, got {type(pose).__name__}; "
            "read one with gnochi_core.io.posefile.read_pose"
        )
    return pose
