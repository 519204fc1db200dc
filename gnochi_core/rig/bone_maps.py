"""Bone maps: which bone of a source rig drives each of SMPL's 24 joints.

A bone map is a plain dict ``{smpl_joint_name: source_bone_name}`` (SMPL names from
`gnochi_core.body.skeleton.JOINT_NAMES`). `detect_bone_map` picks a preset from the rig's bone
names; `check_bone_map` validates a hand-made map (the add-on's custom maps go through it).

Presets (each joint lists candidate names, the first present wins):

- ``mixamo``: Mixamo (``mixamorig:Hips`` ...; any ``namespace:`` prefix such as ``mixamorig1:``
  is ignored, so unprefixed Mixamo BVH exports match too).
- ``cmu``: the cgspeed BVH conversion of the CMU database and CMU-MotionBuilder rigs (``Hips,
  LHipJoint, LeftUpLeg, LowerBack, Spine, Spine1, Neck, Neck1, Head, LeftShoulder, LeftArm``...).
  Blender's BVH importer keeps these names, so it covers CMU takes imported into Blender.
- ``cmu_daz``: the "Daz-friendly" CMU BVH release (``hip, abdomen, chest, lThigh, lShldr`` ...).
- ``rigify``: a generated Rigify human (``DEF-spine`` ... ``DEF-spine.006``, ``DEF-thigh.L``,
  ``DEF-upper_arm.L`` ...) or its metarig (same names without ``DEF-``). Blender's metarig puts the
  neck on spine.004; MPFB's Rigify metarig puts the shoulders on spine.004 and the neck on
  spine.005 (``rigify_mpfb``, which `detect_bone_map` picks when its `parents` put the
  shoulder under spine.004).
- ``mpfb``: the MakeHuman / MPFB default rig (``root, spine05..spine01, neck01, head,
  pelvis.L, upperleg01.L, lowerleg01.L, foot.L, toe1-1.L, clavicle.L, upperarm01.L, lowerarm01.L,
  wrist.L`` ...); also its no-toes variant.
- ``game_engine``: MPFB's game-engine / Unreal-mannequin names (``pelvis, spine_01, thigh_l`` ...).
- ``smplx``: the SMPL-X Blender add-on (``pelvis, left_hip, ... left_wrist``, hands
  ``left_middle1``); ``smpl``: our own 24 names (BVH exported by `gnochi_core.io.bvh`);
  ``smpl_fbx``: SMPL's FBX / Unity names (``Pelvis, L_Hip, ... L_Hand``, with or without the
  ``m_avg_`` / ``f_avg_`` prefix).

Joint roles when a rig lacks a bone (`REQUIRED_JOINTS`, `INTERPOLATED_JOINTS`,
`IDENTITY_JOINTS`):

- required: pelvis, hips, knees, ankles, head, shoulders, elbows, wrists, and at least one of
  spine1 / spine2 / spine3. A map without them raises a ValueError listing them.
- interpolated: spine1, spine2, spine3, neck. A missing one shares the rotation between its
  nearest mapped neighbours on the pelvis-spine-neck-head chain equally (`retarget`).
- identity: collars, feet (toes) and hands. A missing one keeps the identity parent-local
  rotation (its child, if mapped, carries the whole world rotation).

Control rigs (`rigify_control_map`): a generated Rigify rig is read from its DEF- bones, but those
follow constraints (Copy Transforms / Stretch To from ORG, MCH and tweak bones), so a pose is
written onto the controls an animator keys: the FK chain (``spine_fk``.., ``neck``, ``head``,
``shoulder.L``, ``upper_arm_fk.L``, ``forearm_fk.L``, ``hand_fk.L``, ``thigh_fk.L``, ``shin_fk.L``,
``foot_fk.L``, ``toe_fk.L``; ``f_index/middle/ring/pinky.01.L`` for SMPL's hand joint), ``torso``
for the placement, the Y-twist tweaks (``upper_arm_tweak.L``, ``thigh_tweak.L``,
``tweak_spine.001``..) where Rigify takes a DEF bone's twist from a neighbour, ``hips`` /
``chest`` back at rest, and ``IK_FK`` = 1 (FK) on ``upper_arm_parent.L`` / ``thigh_parent.L``.
The math is `control_rig.ControlDrive`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from gnochi_core.body.skeleton import JOINT_INDEX, JOINT_NAMES

__all__ = [
    "PRESETS",
    "PRESET_DESCRIPTIONS",
    "REQUIRED_JOINTS",
    "SPINE_JOINTS",
    "INTERPOLATED_JOINTS",
    "IDENTITY_JOINTS",
    "BONEMAP_FORMAT",
    "detect_bone_map",
    "preset_bone_map",
    "check_bone_map",
    "normalize_bone_name",
    "read_bone_map",
    "write_bone_map",
    "ControlMap",
    "RIGIFY_CONTROLS",
    "rigify_control_map",
]

BONEMAP_FORMAT = "gnochi-bonemap/1"

REQUIRED_JOINTS: tuple[str, ...] = (
    "pelvis",
    "left_hip",
    "right_hip",
    "left_knee",
    "right_knee",
    "left_ankle",
    "right_ankle",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
)
#: At least one of these is required.
SPINE_JOINTS: tuple[str, ...] = ("spine1", "spine2", "spine3")
INTERPOLATED_JOINTS: tuple[str, ...] = ("spine1", "spine2", "spine3", "neck")
IDENTITY_JOINTS: tuple[str, ...] = (
    "left_collar",
    "right_collar",
    "left_foot",
    "right_foot",
    "left_hand",
    "right_hand",
)


def _sided(table: dict[str, list[str]], left: str, right: str) -> dict[str, list[str]]:
    """Expand {joint: [names with '{s}']} into left_/right_ joints with the side tokens."""
    out: dict[str, list[str]] = {}
    for joint, names in table.items():
        if "{s}" in "".join(names):
            out["left_" + joint] = [n.format(s=left) for n in names]
            out["right_" + joint] = [n.format(s=right) for n in names]
        else:
            out[joint] = list(names)
    return out


_LIMB_KEYS = ("hip", "knee", "ankle", "foot", "collar", "shoulder", "elbow", "wrist", "hand")

PRESETS: dict[str, dict[str, list[str]]] = {
    "mixamo": _sided(
        {
            "pelvis": ["Hips"],
            "spine1": ["Spine"],
            "spine2": ["Spine1"],
            "spine3": ["Spine2"],
            "neck": ["Neck"],
            "head": ["Head"],
            "hip": ["{s}UpLeg"],
            "knee": ["{s}Leg"],
            "ankle": ["{s}Foot"],
            "foot": ["{s}ToeBase"],
            "collar": ["{s}Shoulder"],
            "shoulder": ["{s}Arm"],
            "elbow": ["{s}ForeArm"],
            "wrist": ["{s}Hand"],
            "hand": ["{s}HandMiddle1"],
        },
        "Left",
        "Right",
    ),
    "cmu": _sided(
        {
            "pelvis": ["Hips"],
            "spine1": ["LowerBack"],
            "spine2": ["Spine"],
            "spine3": ["Spine1"],
            "neck": ["Neck1", "Neck"],
            "head": ["Head"],
            "hip": ["{s}UpLeg"],
            "knee": ["{s}Leg"],
            "ankle": ["{s}Foot"],
            "foot": ["{s}ToeBase"],
            "collar": ["{s}Shoulder"],
            "shoulder": ["{s}Arm"],
            "elbow": ["{s}ForeArm"],
            "wrist": ["{s}Hand"],
            "hand": ["{s}FingerBase"],
        },
        "Left",
        "Right",
    ),
    "cmu_daz": _sided(
        {
            "pelvis": ["hip"],
            "spine1": ["abdomen"],
            "spine3": ["chest"],
            "neck": ["neck"],
            "head": ["head"],
            "hip": ["{s}Thigh"],
            "knee": ["{s}Shin"],
            "ankle": ["{s}Foot"],
            "collar": ["{s}Collar"],
            "shoulder": ["{s}Shldr"],
            "elbow": ["{s}ForeArm"],
            "wrist": ["{s}Hand"],
        },
        "l",
        "r",
    ),
    "rigify": _sided(
        {
            "pelvis": ["DEF-spine", "spine"],
            "spine1": ["DEF-spine.001", "spine.001"],
            "spine2": ["DEF-spine.002", "spine.002"],
            "spine3": ["DEF-spine.003", "spine.003"],
            "neck": ["DEF-spine.004", "spine.004"],
            "head": ["DEF-spine.006", "spine.006"],
            "hip": ["DEF-thigh.{s}", "thigh.{s}"],
            "knee": ["DEF-shin.{s}", "shin.{s}"],
            "ankle": ["DEF-foot.{s}", "foot.{s}"],
            "foot": ["DEF-toe.{s}", "toe.{s}"],
            "collar": ["DEF-shoulder.{s}", "shoulder.{s}"],
            "shoulder": ["DEF-upper_arm.{s}", "upper_arm.{s}"],
            "elbow": ["DEF-forearm.{s}", "forearm.{s}"],
            "wrist": ["DEF-hand.{s}", "hand.{s}"],
            "hand": ["DEF-f_middle.01.{s}", "f_middle.01.{s}"],
        },
        "L",
        "R",
    ),
    "mpfb": _sided(
        {
            "pelvis": ["root"],
            "spine1": ["spine04"],
            "spine2": ["spine02"],
            "spine3": ["spine01"],
            "neck": ["neck01"],
            "head": ["head"],
            "hip": ["upperleg01.{s}"],
            "knee": ["lowerleg01.{s}"],
            "ankle": ["foot.{s}"],
            "foot": ["toe1-1.{s}"],
            "collar": ["clavicle.{s}"],
            "shoulder": ["upperarm01.{s}"],
            "elbow": ["lowerarm01.{s}"],
            "wrist": ["wrist.{s}"],
            "hand": ["finger3-1.{s}"],
        },
        "L",
        "R",
    ),
    "game_engine": _sided(
        {
            "pelvis": ["pelvis"],
            "spine1": ["spine_01"],
            "spine2": ["spine_02"],
            "spine3": ["spine_03"],
            "neck": ["neck_01"],
            "head": ["head"],
            "hip": ["thigh_{s}"],
            "knee": ["calf_{s}"],
            "ankle": ["foot_{s}"],
            "foot": ["ball_{s}"],
            "collar": ["clavicle_{s}"],
            "shoulder": ["upperarm_{s}"],
            "elbow": ["lowerarm_{s}"],
            "wrist": ["hand_{s}"],
            "hand": ["middle_01_{s}"],
        },
        "l",
        "r",
    ),
    "smplx": {
        **{n: [n] for n in JOINT_NAMES[:22]},
        "left_hand": ["left_middle1"],
        "right_hand": ["right_middle1"],
    },
    "smpl": {n: [n] for n in JOINT_NAMES},
    "smpl_fbx": _sided(
        {
            "pelvis": ["Pelvis"],
            "spine1": ["Spine1"],
            "spine2": ["Spine2"],
            "spine3": ["Spine3"],
            "neck": ["Neck"],
            "head": ["Head"],
            **{k: ["{s}_" + k.capitalize()] for k in _LIMB_KEYS},
        },
        "L",
        "R",
    ),
}

# MPFB's Rigify metarig: shoulders on spine.004, the neck on spine.005 (see the module doc).
PRESETS["rigify_mpfb"] = {
    **PRESETS["rigify"],
    "spine1": ["DEF-spine.001", "spine.001"],
    "spine2": ["DEF-spine.003", "spine.003"],
    "spine3": ["DEF-spine.004", "spine.004"],
    "neck": ["DEF-spine.005", "spine.005"],
}

PRESET_DESCRIPTIONS: dict[str, str] = {
    "mixamo": "Mixamo (mixamorig:*)",
    "cmu": "CMU mocap, cgspeed BVH / MotionBuilder names (also after Blender's BVH import)",
    "cmu_daz": "CMU mocap, Daz-friendly BVH release",
    "rigify": "Rigify human (DEF- bones, or the metarig)",
    "rigify_mpfb": "Rigify human from MPFB (neck on spine.005)",
    "mpfb": "MakeHuman / MPFB default rig",
    "game_engine": "MPFB game-engine / Unreal mannequin names",
    "smplx": "SMPL-X Blender add-on",
    "smpl": "GNOCHI / SMPL joint names",
    "smpl_fbx": "SMPL FBX / Unity names (m_avg_*, f_avg_*)",
}

_PREFIX = re.compile(r"^(?:.*[:|])?(?:[mfn]_avg_)?")


def normalize_bone_name(name: str) -> str:
    """The name a preset matches: drops a ``namespace:`` / ``a|b`` path prefix and SMPL's
    ``m_avg_`` / ``f_avg_`` prefix (``mixamorig1:LeftArm`` -> ``LeftArm``)."""
    return _PREFIX.sub("", str(name), count=1)


def _lookup(bone_names) -> tuple[dict[str, str], dict[str, str]]:
    exact: dict[str, str] = {}
    folded: dict[str, str] = {}
    for b in bone_names:
        key = normalize_bone_name(b)
        exact.setdefault(key, b)
        folded.setdefault(key.casefold(), b)
    return exact, folded


def _resolve(preset: str, bone_names, exact=None, folded=None) -> dict[str, str]:
    if exact is None:
        exact, folded = _lookup(bone_names)
    table = PRESETS[preset]
    out: dict[str, str] = {}
    for joint in JOINT_NAMES:
        for cand in table.get(joint, ()):
            bone = exact.get(cand) or folded.get(cand.casefold())
            if bone is not None and bone not in out.values():
                out[joint] = bone
                break
    return out


def _missing(mapping: dict[str, str]) -> list[str]:
    miss = [j for j in REQUIRED_JOINTS if j not in mapping]
    if not any(j in mapping for j in SPINE_JOINTS):
        miss.append("spine1|spine2|spine3")
    return miss


def _describe_missing(preset: str | None, missing: list[str]) -> str:
    parts = []
    for j in missing:
        if preset is None:
            parts.append(j)
            continue
        joints = SPINE_JOINTS if "|" in j else (j,)
        cands = [c for jj in joints for c in PRESETS[preset].get(jj, ())]
        parts.append(f"{j} (bone {' or '.join(repr(c) for c in cands)})" if cands else j)
    return ", ".join(parts)


def preset_bone_map(preset: str, bone_names) -> dict[str, str]:
    """The map of one named preset on these bones; ValueError listing the missing bones."""
    if preset not in PRESETS:
        raise ValueError(f"unknown bone-map preset {preset!r}; presets: {', '.join(PRESETS)}")
    names = list(bone_names)
    mapping = _resolve(preset, names)
    missing = _missing(mapping)
    if missing:
        raise ValueError(
            f"the rig lacks bones that the {preset!r} preset ({PRESET_DESCRIPTIONS[preset]}) "
            f"needs: {_describe_missing(preset, missing)}. Rename those bones or pass a custom "
            "bone map {smpl_joint: bone}"
        )
    return mapping


def detect_bone_map(
    bone_names, parents: dict[str, str] | None = None, preset: str | None = None
) -> tuple[str, dict[str, str]]:
    """Pick the preset that maps the most joints of this rig.

    bone_names: the rig's bone names (any order). parents: optional ``{bone: parent_bone}``
    (only used to tell Rigify's two spine layouts apart). preset: force one preset.
    Returns ``(preset_name, {smpl_joint: bone_name})`` with the rig's own (prefixed) names;
    joints the rig lacks are left out (see the module doc for how they are filled). Raises
    ValueError listing the missing bones of the best preset when none has every required joint.
    """
    names = [str(b) for b in bone_names]
    if not names:
        raise ValueError("the rig has no bones")
    if preset is not None:
        return preset, preset_bone_map(preset, names)
    exact, folded = _lookup(names)
    best = None  # (complete, joints mapped, -preset order)
    for order, name in enumerate(PRESETS):
        if name == "rigify_mpfb":
            continue
        mapping = _resolve(name, names, exact, folded)
        key = (not _missing(mapping), len(mapping), -order)
        if best is None or key > best[0]:
            best = (key, name, mapping)
    (complete, _, _), name, mapping = best
    if not complete:
        missing = _missing(mapping)
        found = ", ".join(f"{j}={b}" for j, b in mapping.items()) or "nothing"
        raise ValueError(
            f"no bone-map preset fits this rig. Closest: {name!r} ({PRESET_DESCRIPTIONS[name]}), "
            f"which lacks: {_describe_missing(name, missing)}; it found {found}. Presets: "
            f"{', '.join(PRESETS)}; pass a custom bone map {{smpl_joint: bone}} for other rigs"
        )
    if name == "rigify" and parents and _rigify_mpfb_layout(mapping, parents):
        name, mapping = "rigify_mpfb", preset_bone_map("rigify_mpfb", names)
    return name, mapping


def _rigify_mpfb_layout(mapping: dict[str, str], parents: dict[str, str]) -> bool:
    for side in ("left_collar", "right_collar"):
        bone = mapping.get(side)
        parent = parents.get(bone) if bone else None
        if parent:
            return (
                normalize_bone_name(parent).removeprefix("DEF-").removeprefix("ORG-") == "spine.004"
            )
    return False


def check_bone_map(mapping: dict, bone_names) -> dict[str, str]:
    """Validate ``{smpl_joint: bone}`` against the rig's bones; returns a clean copy.

    Raises ValueError naming unknown joints, bones the rig lacks, bones used twice and missing
    required joints. Entries mapped to None or "" are dropped (joint left unmapped).
    """
    if not isinstance(mapping, dict):
        raise ValueError(
            f"a bone map must be a dict {{smpl_joint: bone}}, got {type(mapping).__name__}"
        )
    names = set(str(b) for b in bone_names)
    clean: dict[str, str] = {}
    problems = []
    unknown = [j for j in mapping if j not in JOINT_INDEX]
    if unknown:
        problems.append(
            f"unknown SMPL joints {unknown} (expected names from {', '.join(JOINT_NAMES)})"
        )
    absent = sorted(
        f"{j}={b}" for j, b in mapping.items() if b and str(b) not in names and j in JOINT_INDEX
    )
    if absent:
        problems.append(f"bones not in the rig: {', '.join(absent)}")
    seen: dict[str, str] = {}
    for j in JOINT_NAMES:
        b = mapping.get(j)
        if not b:
            continue
        b = str(b)
        if b in seen:
            problems.append(f"bone {b!r} is mapped to both {seen[b]} and {j}")
        seen[b] = j
        clean[j] = b
    missing = _missing(clean)
    if missing:
        problems.append(f"missing required joints: {', '.join(missing)}")
    if problems:
        raise ValueError("invalid bone map: " + "; ".join(problems))
    return clean


def write_bone_map(path: str | Path, mapping: dict[str, str], name: str = "custom") -> Path:
    """Save a map as ``{"format": "gnochi-bonemap/1", "name", "map"}`` JSON (atomic)."""
    from gnochi_core.util.files import atomic_write_json

    return atomic_write_json(
        path,
        {
            "format": BONEMAP_FORMAT,
            "name": name,
            "map": {j: mapping[j] for j in JOINT_NAMES if j in mapping},
        },
    )


def read_bone_map(path: str | Path) -> tuple[str, dict[str, str]]:
    """Read a ``gnochi-bonemap/1`` JSON file: ``(name, {smpl_joint: bone})`` (not yet checked
    against a rig: call `check_bone_map`)."""
    from gnochi_core.util.files import read_json

    path = Path(path)
    obj = read_json(path, "bone map file")
    if not isinstance(obj, dict) or obj.get("format") != BONEMAP_FORMAT:
        raise ValueError(f'{path}: expected a JSON object with "format": "{BONEMAP_FORMAT}"')
    m = obj.get("map")
    if not isinstance(m, dict) or not all(isinstance(v, str) for v in m.values()):
        raise ValueError(f'{path}: "map" must be an object {{smpl_joint: bone_name}}')
    return str(obj.get("name", path.stem)), dict(m)


# ------------------------------------------------------------------------- control rigs
@dataclass(frozen=True)
class ControlMap:
    """Which controls pose a rig whose deform bones follow constraints (`rigify_control_map`).

    drives: ``{control: deform bone}``: the control moves rigidly with that deform bone's body
    part. root: the control that also takes a location; pivot: the bone whose rest head is the
    point the root turns the trunk about (the root follows the driven deform bone whose head is
    nearest it). twist: ``{deform bone: tweak}``: a tweak whose Y rotation twists that deform bone.
    swing_only: deform bones whose twist the rig takes from elsewhere, with no tweak for it (the
    finger bases follow the palm's twist). rest: controls put back at rest. switches: ``(bone,
    custom property, value)`` to set (FK).
    """

    drives: dict
    root: str
    pivot: str
    twist: dict
    swing_only: tuple
    rest: tuple
    switches: tuple

    @property
    def written(self) -> tuple[str, ...]:
        """Every bone whose pose the map writes (and Keyframe keys)."""
        out = [self.root, *self.rest, *self.drives, *self.twist.values()]
        return tuple(dict.fromkeys(out))


#: Generated Rigify human: the FK control of each SMPL joint's DEF- bone ('{s}': L / R). The spine
#: joints take ``spine_fk`` plus the mapped DEF-spine bone's suffix (DEF-spine.002 -> spine_fk.002),
#: Rigify's own naming, so both spine layouts (rigify, rigify_mpfb) resolve.
RIGIFY_CONTROLS: dict[str, str] = {
    "neck": "neck",
    "head": "head",
    **{
        f"{side}_{k}": v.format(s=s)
        for side, s in (("left", "L"), ("right", "R"))
        for k, v in {
            "collar": "shoulder.{s}",
            "shoulder": "upper_arm_fk.{s}",
            "elbow": "forearm_fk.{s}",
            "wrist": "hand_fk.{s}",
            "hand": "f_middle.01.{s}",
            "hip": "thigh_fk.{s}",
            "knee": "shin_fk.{s}",
            "ankle": "foot_fk.{s}",
            "foot": "toe_fk.{s}",
        }.items()
    },
}
#: Rigify takes these DEF- bones' twist from a neighbour (the first upper-arm / thigh segment
#: from the shoulder / pelvis, the spine from the bone below): their tweak's Y rotation adds it.
_RIGIFY_TWIST = {"DEF-upper_arm.{s}": "upper_arm_tweak.{s}", "DEF-thigh.{s}": "thigh_tweak.{s}"}
_RIGIFY_SWITCHES = ("upper_arm_parent.{s}", "thigh_parent.{s}")
_RIGIFY_SPINE = ("pelvis", "spine1", "spine2", "spine3")


def rigify_control_map(mapping: dict[str, str], bone_names) -> ControlMap:
    """The controls that pose a generated Rigify rig whose DEF- bones `mapping` maps.

    mapping: ``{smpl_joint: DEF- bone}`` (the ``rigify`` / ``rigify_mpfb`` preset on the rig).
    Raises ValueError naming the controls the rig lacks and the fix (a metarig, or a rig with
    DEF- bones only, has none of them)."""
    names = set(str(b) for b in bone_names)
    drives: dict[str, str] = {}
    wanted = ["torso"]
    for joint, bone in mapping.items():
        if joint in _RIGIFY_SPINE:
            if not bone.startswith("DEF-spine"):
                continue
            control = "spine_fk" + bone[len("DEF-spine") :]
        else:
            control = RIGIFY_CONTROLS.get(joint)
            if control is None:
                continue
        wanted.append(control)
        drives[control] = bone
        if joint.endswith("_hand"):  # SMPL's hand joint bends all four fingers as one part
            side = control[-2:]
            drives.update(
                {
                    f: bone
                    for f in (f"f_{k}.01{side}" for k in ("index", "ring", "pinky"))
                    if f in names
                }
            )
    missing = [c for c in wanted if c not in names]
    if missing:
        raise ValueError(
            "this Rigify rig lacks the controls that GNOCHI poses its DEF- bones through: "
            f"{', '.join(missing)}. Generate the rig with Rigify (select the metarig, then Object "
            "Data Properties > Rigify > Generate Rig) and pick the generated rig as the reaction"
        )
    twist = {d.format(s=s): t.format(s=s) for s in ("L", "R") for d, t in _RIGIFY_TWIST.items()}
    twist.update(
        {
            b: "tweak_spine" + b[len("DEF-spine") :]
            for j, b in mapping.items()
            if j in _RIGIFY_SPINE[1:] and b.startswith("DEF-spine.")
        }
    )
    twist = {d: t for d, t in twist.items() if d in drives.values() and t in names}
    switches = tuple(
        (b.format(s=s), "IK_FK", 1.0)
        for s in ("L", "R")
        for b in _RIGIFY_SWITCHES
        if b.format(s=s) in names
    )
    swing_only = tuple(dict.fromkeys(d for d in drives.values() if d.startswith("DEF-f_")))
    return ControlMap(
        drives=drives,
        root="torso",
        pivot="hips" if "hips" in names else "torso",
        twist=twist,
        swing_only=swing_only,
        rest=tuple(b for b in ("hips", "chest") if b in names),
        switches=tuple(dict.fromkeys(switches)),
    )
