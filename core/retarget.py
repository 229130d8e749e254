"""Retargeting the fitted 18-joint motion onto another humanoid armature (no bpy).

A **bone map** says which of our joints drives which bone of the user's armature:

* ``pairs``: (source joint, target bone, align). The target bone takes the world-space
  rotation the source joint's bone made from its rest pose. With ``align`` the target's
  rest direction is first turned onto the source bone's rest direction (the smallest
  rotation between the two), which absorbs an A-pose against a T-pose rest: the target
  bone then points exactly where the source bone points on every frame. Without it
  (trunk, pelvis, clavicles, whose bones run along other lines than ours) the target
  rotates by the source's rotation from rest, as is.
* ``root``: the target bone that carries root motion (hips, or Rigify's ``torso``), and
  the source joint whose travel it follows (HipCenter), scaled by the ratio of leg
  lengths so a smaller character takes smaller steps.

Several target bones may follow one source joint (Mixamo's Spine and Spine1 both follow
our Spine). Bones of the target not in the map keep their rest pose relative to their
parent.

Preset file (JSON, ``*.json``)::

    {"format": "depth_pose.bone_map", "version": 1, "name": "Mixamo",
     "root": {"source": "HipCenter", "target": "mixamorig:Hips"},
     "pairs": [{"source": "ShoulderLeft", "target": "mixamorig:LeftArm", "align": true},
               ...]}

``source`` names are joints of ``core.skeleton.JOINT_NAMES``; ``target`` names are the
bone names of the user's armature, exactly; ``align`` defaults to true; ``root`` may be
null (no root motion). Unknown keys are ignored so later versions can add some.
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import skeleton as sk
from .errors import DepthPoseError

PRESET_FORMAT = "depth_pose.bone_map"
PRESET_VERSION = 1


@dataclass(frozen=True)
class BonePair:
    source: str          # one of skeleton.JOINT_NAMES
    target: str          # a bone of the user's armature
    align: bool = True   # turn the target's rest direction onto the source's first


@dataclass(frozen=True)
class BoneMap:
    """Which of our joints drives which target bone; see the module docstring.

    kind: what the guess recognised ("depth_pose", "rigify_metarig", "rigify",
    "rigify_deform", "mixamo", "generic" or "preset").
    """

    pairs: tuple[BonePair, ...]
    root_target: str | None = None
    root_source: str = "HipCenter"
    name: str = ""
    kind: str = "generic"
    unmapped: tuple[str, ...] = field(default=())   # our joints no target bone follows

    def targets(self) -> tuple[str, ...]:
        return tuple(p.target for p in self.pairs)


# ---- the known humanoids -------------------------------------------------------------------

# (source joint, target base name, align). Trunk bones, pelvis and clavicles copy the
# source's world rotation (align False): their bones do not run along ours (our Spine bone
# points down the trunk, theirs up; we have no clavicle bone, the ShoulderCenter rotation
# carries the shoulders).
_RIGIFY_BASE = (
    ("HipCenter", "spine", False),           # pelvis
    ("Spine", "spine.001", False),           # lower trunk
    ("Spine", "spine.002", False),
    ("ShoulderCenter", "spine.003", False),  # chest
    ("ShoulderCenter", "spine.004", True),   # neck: ShoulderCenter's bone runs to the head
    ("ShoulderCenter", "spine.005", True),
    ("Head", "spine.006", True),
    ("ShoulderCenter", "shoulder.L", False), ("ShoulderCenter", "shoulder.R", False),
    ("ShoulderLeft", "upper_arm.L", True), ("ShoulderRight", "upper_arm.R", True),
    ("ElbowLeft", "forearm.L", True), ("ElbowRight", "forearm.R", True),
    ("WristLeft", "hand.L", True), ("WristRight", "hand.R", True),
    ("HipLeft", "thigh.L", True), ("HipRight", "thigh.R", True),
    ("KneeLeft", "shin.L", True), ("KneeRight", "shin.R", True),
    ("AnkleLeft", "foot.L", True), ("AnkleRight", "foot.R", True),
    ("FootLeft", "toe.L", True), ("FootRight", "toe.R", True),
)

# A generated Rigify rig is driven through its FK controls (the DEF- bones are constrained
# to ORG- bones that follow the FK or IK chain). The spine: torso takes the root motion,
# hips and chest the pelvis and chest turns, and the FK spine controls the segments between
# (with them the trunk line follows ours within 4.6 degrees of its rest angle on the test
# motion, 9.2 with hips and chest alone; the lower back within 11.7 either way). Limbs must be switched to FK
# (the "IK_FK" property of upper_arm_parent / thigh_parent set to 1), see blend/retarget.py.
_RIGIFY_RIG = (
    ("HipCenter", "hips", False),
    ("ShoulderCenter", "chest", False),
    ("HipCenter", "spine_fk", False),
    ("Spine", "spine_fk.001", False),
    ("ShoulderCenter", "spine_fk.002", False),
    ("ShoulderCenter", "spine_fk.003", False),
    ("ShoulderCenter", "neck", True),
    ("Head", "head", True),
    ("ShoulderCenter", "shoulder.L", False), ("ShoulderCenter", "shoulder.R", False),
    ("ShoulderLeft", "upper_arm_fk.L", True), ("ShoulderRight", "upper_arm_fk.R", True),
    ("ElbowLeft", "forearm_fk.L", True), ("ElbowRight", "forearm_fk.R", True),
    ("WristLeft", "hand_fk.L", True), ("WristRight", "hand_fk.R", True),
    ("HipLeft", "thigh_fk.L", True), ("HipRight", "thigh_fk.R", True),
    ("KneeLeft", "shin_fk.L", True), ("KneeRight", "shin_fk.R", True),
    ("AnkleLeft", "foot_fk.L", True), ("AnkleRight", "foot_fk.R", True),
    ("FootLeft", "toe_fk.L", True), ("FootRight", "toe_fk.R", True),
)

_MIXAMO = (
    ("HipCenter", "Hips", False),
    ("Spine", "Spine", False), ("Spine", "Spine1", False),
    ("ShoulderCenter", "Spine2", False),
    ("ShoulderCenter", "Neck", True), ("Head", "Head", True),
    ("ShoulderCenter", "LeftShoulder", False), ("ShoulderCenter", "RightShoulder", False),
    ("ShoulderLeft", "LeftArm", True), ("ShoulderRight", "RightArm", True),
    ("ElbowLeft", "LeftForeArm", True), ("ElbowRight", "RightForeArm", True),
    ("WristLeft", "LeftHand", True), ("WristRight", "RightHand", True),
    ("HipLeft", "LeftUpLeg", True), ("HipRight", "RightUpLeg", True),
    ("KneeLeft", "LeftLeg", True), ("KneeRight", "RightLeg", True),
    ("AnkleLeft", "LeftFoot", True), ("AnkleRight", "RightFoot", True),
    ("FootLeft", "LeftToeBase", True), ("FootRight", "RightToeBase", True),
)


def _from_table(table, names: set[str], prefix: str, root: str | None, kind: str,
                name: str) -> BoneMap:
    pairs = tuple(BonePair(s, prefix + t, a) for s, t, a in table if prefix + t in names)
    root_target = prefix + root if root is not None and prefix + root in names else None
    return _finish(BoneMap(pairs, root_target, name=name, kind=kind))


def _finish(bone_map: BoneMap) -> BoneMap:
    used = {p.source for p in bone_map.pairs}
    return BoneMap(bone_map.pairs, bone_map.root_target, bone_map.root_source, bone_map.name,
                   bone_map.kind, tuple(j for j in sk.JOINT_NAMES if j not in used))


# ---- fuzzy names -----------------------------------------------------------------------------

# Side markers, tried on the name without its namespace prefix ("mixamorig:", "Armature|").
_SIDE_PATTERNS = {
    "Left": (re.compile(r"(?:^|[._\-\s])(?:l|left)(?:$|[._\-\s\d])", re.IGNORECASE),
             re.compile(r"left", re.IGNORECASE), re.compile(r"^l(?=[A-Z])")),   # Daz "lHand"
    "Right": (re.compile(r"(?:^|[._\-\s])(?:r|right)(?:$|[._\-\s\d])", re.IGNORECASE),
              re.compile(r"right", re.IGNORECASE), re.compile(r"^r(?=[A-Z])")),
}
# Helper bones of other rigs that must never take the motion.
_SKIP = re.compile(r"twist|roll|(?:^|[._\-\s])ik|ik(?:$|[._\-\s])|pole|target|mch|"
                   r"tweak|nub|finger|thumb|index|middle|ring|pinky|eye|jaw|breast|ctrl|"
                   r"helper|socket|prop|weapon", re.IGNORECASE)
#: End bones ("HeadTop_End", "LeftToe_End", "hand_end"), not "lShldrBend".
_END = re.compile(r"[._\-\s][Ee]nd$|End$")
# (category, keywords in the cleaned name, checked in order: the first match wins).
_CATEGORIES = (
    ("hand", ("hand", "wrist", "palm")),
    ("forearm", ("forearm", "lowerarm", "elbow", "lowarm", "arm2")),
    ("clavicle", ("clavicle", "collar", "shoulder")),
    ("upper_arm", ("upperarm", "uparm", "shldr", "arm1", "arm")),
    ("toe", ("toe", "ball")),
    ("foot", ("foot", "ankle")),
    ("thigh", ("thigh", "upleg", "upperleg", "femur", "leg1")),
    ("shin", ("shin", "calf", "lowerleg", "lowleg", "knee", "leg2", "leg")),
    ("head", ("head",)),
    ("neck", ("neck",)),
    ("pelvis", ("hips", "hip", "pelvis", "root")),
    ("chest", ("chest", "thorax", "upperchest")),
    ("spine", ("spine", "abdomen", "torso", "back", "waist")),
)
_SIDED = {"hand": "Wrist", "forearm": "Elbow", "upper_arm": "Shoulder", "toe": "Foot",
          "foot": "Ankle", "thigh": "Hip", "shin": "Knee"}


def _base(name: str) -> str:
    """The name without a namespace prefix ("mixamorig:", "Armature|")."""
    return re.split(r"[:|]", name)[-1]


def _side(base: str) -> str | None:
    for side, patterns in _SIDE_PATTERNS.items():
        if any(p.search(base) for p in patterns):
            return side
    return None


def _clean(base: str) -> str:
    """Lower-case letters and digits, side markers removed."""
    s = re.sub(r"^[lr](?=[A-Z])", "", base)
    s = re.sub(r"(?i)(?:^|[._\-\s])(?:l|r|left|right)(?=$|[._\-\s\d])", " ", s)
    s = re.sub(r"(?i)left|right", "", s)
    return re.sub(r"[^a-z0-9]", "", s.lower())


def _category(clean: str) -> str | None:
    for category, words in _CATEGORIES:
        if any(w in clean for w in words):
            return category
    return None


def _chain_key(name: str) -> tuple[int, int, str]:
    """Order spine bones bottom to top by the last number in their name."""
    numbers = re.findall(r"\d+", _base(name))
    return (int(numbers[-1]) if numbers else -1, len(name), name)


def _guess_generic(names: list[str]) -> BoneMap:
    found: dict[str, list[str]] = {}
    for name in names:
        base = _base(name)
        if (_SKIP.search(base) or _END.search(base)) and not re.search(r"(?i)hips?$", base):
            continue
        clean = _clean(base)
        category = _category(clean)
        if category is None:
            continue
        side = _side(base)
        if category in _SIDED:
            if side is None:
                continue
            key = _SIDED[category] + side
        elif category == "pelvis" and side is not None:   # "LeftHip": a thigh
            key = "Hip" + side
        elif category == "clavicle":
            if side is None:
                continue
            key = "clavicle" + side
        else:
            key = category
        found.setdefault(key, []).append(name)
    pairs = []
    for joint in sk.JOINT_NAMES:
        if joint in found and joint not in ("Head", "Spine"):
            pairs.append(BonePair(joint, min(found[joint], key=len), True))
    for side in ("Left", "Right"):
        if "clavicle" + side in found:
            pairs.append(BonePair("ShoulderCenter", min(found["clavicle" + side], key=len), False))
    if "head" in found:
        pairs.append(BonePair("Head", min(found["head"], key=len), True))
    if "neck" in found:
        for n in sorted(found["neck"], key=_chain_key):
            pairs.append(BonePair("ShoulderCenter", n, True))
    spine = sorted(found.get("spine", []), key=_chain_key)
    chest = sorted(found.get("chest", []), key=_chain_key)
    if spine and not chest and len(spine) >= 2:
        spine, chest = spine[:-1], spine[-1:]
    for n in spine:
        pairs.append(BonePair("Spine", n, False))
    for n in chest:
        pairs.append(BonePair("ShoulderCenter", n, False))
    root = None
    if "pelvis" in found:
        root = min(found["pelvis"], key=lambda n: (("root" in n.lower()), len(n)))
        pairs.insert(0, BonePair("HipCenter", root, False))
    elif spine:
        root = spine[0]
    return _finish(BoneMap(tuple(pairs), root, name="Guessed", kind="generic"))


def guess_bone_map(bone_names) -> BoneMap:
    """Guess the map onto an armature from its bone names.

    Recognises, in this order: a generated Rigify rig (FK controls ``upper_arm_fk.L``,
    root motion on ``torso``), a Rigify deform-only rig (``DEF-`` names, or ``ORG-``), the
    Rigify human metarig (``spine``, ``upper_arm.L`` ...), Mixamo names with any prefix
    (``mixamorig:Hips``, ``Character1_Hips``), and any other humanoid by fuzzy names (left
    and right as ``.L``/``_l``/``Left``/``L_``; hips, spine, chest, neck, head, arm,
    forearm, hand, thigh, shin, foot, toe in the usual spellings). bone_names: iterable
    of str. Returns a BoneMap (possibly with few pairs: check ``unmapped``).
    """
    names = list(bone_names)
    if not names:
        raise DepthPoseError("the target armature has no bones; pick the armature of the "
                             "character to animate")
    have = set(names)
    for name in names:                              # our own skeleton, maybe prefixed
        if name.endswith("ShoulderCenter"):
            prefix = name[:-len("ShoulderCenter")]
            if all(prefix + j in have for j in sk.JOINT_NAMES):
                pairs = tuple(BonePair(j, prefix + j, True) for j in sk.JOINT_NAMES)
                return _finish(BoneMap(pairs, prefix + sk.JOINT_NAMES[sk.ROOT],
                                       sk.JOINT_NAMES[sk.ROOT], name="Depth Pose skeleton",
                                       kind="depth_pose"))
    if {"torso", "upper_arm_fk.L", "thigh_fk.L"} <= have:
        return _from_table(_RIGIFY_RIG, have, "", "torso", "rigify", "Rigify (generated rig)")
    for prefix in ("DEF-", "ORG-"):
        if {prefix + "upper_arm.L", prefix + "thigh.L", prefix + "spine"} <= have:
            return _from_table(_RIGIFY_BASE, have, prefix, "spine", "rigify_deform",
                               f"Rigify ({prefix} bones)")
    if {"spine", "spine.001", "upper_arm.L", "thigh.L"} <= have:
        return _from_table(_RIGIFY_BASE, have, "", "spine", "rigify_metarig",
                           "Rigify (human metarig)")
    for name in names:
        if name.endswith("Hips"):
            prefix = name[:-len("Hips")]
            if {prefix + "LeftArm", prefix + "LeftUpLeg"} <= have:
                return _from_table(_MIXAMO, have, prefix, "Hips", "mixamo", "Mixamo")
    return _guess_generic(names)


# ---- presets ---------------------------------------------------------------------------------

def bone_map_to_dict(bone_map: BoneMap) -> dict:
    return {
        "format": PRESET_FORMAT, "version": PRESET_VERSION, "name": bone_map.name,
        "root": None if bone_map.root_target is None else
        {"source": bone_map.root_source, "target": bone_map.root_target},
        "pairs": [{"source": p.source, "target": p.target, "align": bool(p.align)}
                  for p in bone_map.pairs],
    }


def bone_map_from_dict(data: dict, where: str = "bone map") -> BoneMap:
    """A BoneMap from the preset layout (module docstring); DepthPoseError if malformed."""
    if not isinstance(data, dict) or data.get("format") != PRESET_FORMAT:
        raise DepthPoseError(f"{where}: not a Depth Pose bone map (needs \"format\": "
                             f"\"{PRESET_FORMAT}\"); save one from the Retarget panel")
    if int(data.get("version", 0)) > PRESET_VERSION:
        raise DepthPoseError(f"{where}: bone map version {data.get('version')} is newer than "
                             f"this add-on reads ({PRESET_VERSION}); update the add-on")
    pairs = []
    for i, item in enumerate(data.get("pairs", [])):
        try:
            source, target = str(item["source"]), str(item["target"])
        except (KeyError, TypeError):
            raise DepthPoseError(f"{where}: pair {i} needs a \"source\" and a \"target\"") \
                from None
        if source not in sk.JOINT_INDEX:
            raise DepthPoseError(f"{where}: pair {i}: {source!r} is not one of the 18 joints "
                                 f"({', '.join(sk.JOINT_NAMES)})")
        pairs.append(BonePair(source, target, bool(item.get("align", True))))
    root = data.get("root")
    root_target, root_source = None, "HipCenter"
    if root:
        root_target = str(root.get("target"))
        root_source = str(root.get("source", "HipCenter"))
        if root_source not in sk.JOINT_INDEX:
            raise DepthPoseError(f"{where}: root source {root_source!r} is not a joint")
    return _finish(BoneMap(tuple(pairs), root_target, root_source,
                           name=str(data.get("name", "")), kind="preset"))


def save_bone_map(path, bone_map: BoneMap) -> Path:
    """Write the preset JSON to ``path``; returns the path."""
    path = Path(path)
    if not path.parent.is_dir():
        raise DepthPoseError(f"{path.parent}: folder not found; choose an existing folder "
                             "for the bone map preset")
    path.write_text(json.dumps(bone_map_to_dict(bone_map), indent=1) + "\n", encoding="utf-8")
    return path


def load_bone_map(path) -> BoneMap:
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DepthPoseError(f"{path}: bone map preset not found; pick a .json file saved "
                             "from the Retarget panel") from None
    except (OSError, ValueError) as e:
        raise DepthPoseError(f"{path}: not readable as JSON ({e}); pick a bone map preset") \
            from None
    return bone_map_from_dict(data, str(path))


def check_bone_map(bone_map: BoneMap, target_bones) -> None:
    """DepthPoseError naming the target bones the map needs that the armature lacks."""
    have = set(target_bones)
    missing = [t for t in bone_map.targets() if t not in have]
    if bone_map.root_target is not None and bone_map.root_target not in have:
        missing.append(bone_map.root_target)
    if missing:
        raise DepthPoseError(f"the bone map names bones the target armature lacks: "
                             f"{', '.join(sorted(set(missing)))}; guess the map again or "
                             "edit it in the Retarget panel")
    if not bone_map.pairs:
        raise DepthPoseError("the bone map is empty; guess it from the target's bone names "
                             "or load a preset")


# ---- the math --------------------------------------------------------------------------------

def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotations (..., 3, 3) taking unit directions a onto b (..., 3).

    Opposite directions turn half a turn about an axis perpendicular to a.
    """
    a, b = _unit(np.asarray(a, float)), _unit(np.asarray(b, float))
    v = np.cross(a, b)
    c = np.sum(a * b, axis=-1)
    s = np.linalg.norm(v, axis=-1)
    # axis: v / s, or any perpendicular of a when the two are (anti)parallel
    helper = np.where((np.abs(a[..., :1]) < 0.9), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]))
    perp = _unit(np.cross(a, helper))
    axis = np.where((s > 1e-9)[..., None], v / np.maximum(s, 1e-12)[..., None], perp)
    angle = np.arctan2(s, c)
    k = np.zeros(axis.shape + (3,))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -axis[..., 2], axis[..., 1], -axis[..., 0]
    k[..., 1, 0], k[..., 2, 0], k[..., 2, 1] = axis[..., 2], -axis[..., 1], axis[..., 0]
    eye = np.broadcast_to(np.eye(3), k.shape)
    sin, cos = np.sin(angle)[..., None, None], np.cos(angle)[..., None, None]
    return eye + sin * k + (1 - cos) * (k @ k)


def rest_offsets(bone_map: BoneMap, source_rest: np.ndarray, target_rest: np.ndarray
                 ) -> np.ndarray:
    """Per-pair rest offsets (P, 3, 3), world axes: the rotation that turns the target
    bone's rest direction (its Y axis) onto the source bone's, identity where the pair
    does not align.

    source_rest (18, 3, 3): our bones' rest rotations in world space (columns X, Y, Z,
    Y along the bone); target_rest (P, 3, 3): the mapped target bones' (pair order).
    """
    src = np.asarray(source_rest, float)[[sk.JOINT_INDEX[p.source] for p in bone_map.pairs]]
    offsets = rotation_between(np.asarray(target_rest, float)[..., :, 1], src[..., :, 1])
    keep = np.array([not p.align for p in bone_map.pairs], bool)
    offsets[keep] = np.eye(3)
    return offsets


def retarget_rotations(bone_map: BoneMap, source_rest: np.ndarray, source_posed: np.ndarray,
                       target_rest: np.ndarray) -> np.ndarray:
    """World rotations (F, P, 3, 3) of the mapped target bones, pair order.

    source_rest (18, 3, 3), source_posed (F, 18, 3, 3): our bones' world rotations at rest
    and on each frame; target_rest (P, 3, 3): the target bones' world rest rotations.
    Target bone k of pair (j, k) gets ``D_j O_k T_k``: ``D_j = S_j(t) S_j(rest)^T`` the
    source's turn from rest in world space, ``O_k`` its rest offset
    (:func:`rest_offsets`), ``T_k`` its rest rotation. With ``align`` the target's Y axis
    is then the source's Y axis on every frame.
    """
    src_rest = np.asarray(source_rest, float)
    src_posed = np.asarray(source_posed, float)
    tgt = np.asarray(target_rest, float)
    idx = [sk.JOINT_INDEX[p.source] for p in bone_map.pairs]
    delta = np.einsum("fpab,pcb->fpac", src_posed[:, idx], src_rest[idx])   # S(t) S(rest)^T
    offsets = rest_offsets(bone_map, src_rest, tgt)
    return np.einsum("fpab,pbc,pcd->fpad", delta, offsets, tgt)


LEG_CHAIN = (("HipLeft", "KneeLeft"), ("KneeLeft", "AnkleLeft"),
             ("HipRight", "KneeRight"), ("KneeRight", "AnkleRight"))


def root_scale(bone_map: BoneMap, source_heads: np.ndarray, target_lengths: dict) -> float:
    """Ratio of the target's leg length to ours (1 when the legs are not mapped).

    source_heads (18, 3) m: our rest joints; target_lengths: target bone name -> rest
    length (m) in world units. Legs: thigh and shin bones (the bones of HipX and KneeX).
    """
    by_source = {}
    for p in bone_map.pairs:
        if p.target in target_lengths:
            by_source.setdefault(p.source, target_lengths[p.target])
    src, tgt = 0.0, 0.0
    for a, b in LEG_CHAIN:
        if a in by_source:
            src += float(np.linalg.norm(source_heads[sk.JOINT_INDEX[b]]
                                        - source_heads[sk.JOINT_INDEX[a]]))
            tgt += float(by_source[a])
    return tgt / src if src > 0 and tgt > 0 else 1.0


def root_motion(source_rest_head: np.ndarray, source_heads: np.ndarray,
                target_rest_head: np.ndarray, scale: float) -> np.ndarray:
    """World positions (F, 3) of the target root's head: its rest head plus the source
    root's travel from rest (F, 3) times ``scale`` (:func:`root_scale`)."""
    travel = np.asarray(source_heads, float) - np.asarray(source_rest_head, float)
    return np.asarray(target_rest_head, float) + scale * travel


def angle_between_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angles in degrees between directions a and b (..., 3)."""
    c = np.sum(_unit(np.asarray(a, float)) * _unit(np.asarray(b, float)), axis=-1)
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))
