"""The automatic bone map: SMPL joints -> the bones of a rig no preset knows, from the chain topology
from the hips and the bone names.

Topology (rest heads in world space, so Y-up and centimetre rigs read the same; Z up):

* the hips are the first bone (parents first) with two child branches reaching the floor (the
  lowest 15 % of the rig's height) on opposite sides: the legs;
* a leg's chain follows, from the hips, the child that reaches lowest; its ankle is the first bone
  whose head is in the lowest 15 % (or a bone named foot/ankle), knee and hip the two before it
  (or bones named calf/shin/knee/lowerleg/leg, thigh/upleg/upperleg); its toe is the ankle's
  child named toe/ball, else the one reaching farthest from the ankle;
* the spine follows the child of the hips that reaches highest; the chest (SMPL spine3) is the last
  spine bone with side branches (reaching sideways more than 15 % of the height): the arms; the
  spine bones below it give spine1 and spine2 (first and middle), the bones above it neck and head
  (a bone named head, else the last one; tip bones named end/top/nub/tip are skipped);
* an arm's chain follows the child that reaches farthest sideways; its wrist is a bone named
  hand/wrist (else the first with three or more children: the fingers), elbow and shoulder the two
  before it, the collar the one before those if there is one; SMPL's hand joint is the first bone
  of the middle finger (named middle, not metacarpal; else the wrist's chain child).

Names: a namespace ('mixamorig:'), case, separators (. _ - space, camelCase) and side markers
(left/right, l/r as a word, .L/_l, 'Left' prefixes, VRoid's _L_) are normalised; a side marker
decides left and right (else the side of the rest pose: left = +X, as Blender characters face -Y).
"""
import re

import numpy as np

SIDE_WORDS = {"left": "L", "l": "L", "right": "R", "r": "R"}
TIP_WORDS = {"end", "top", "nub", "tip", "leaf"}
NAMES = {  # role -> words that name it (any token, or the tokens joined)
    "hips": {"hips", "pelvis", "hip"},
    "thigh": {"thigh", "upleg", "upperleg", "legupper"},
    "knee": {"calf", "shin", "knee", "lowerleg", "leglower", "leg"},
    "ankle": {"foot", "ankle"},
    "toe": {"toe", "toes", "toebase", "ball"},
    "collar": {"clavicle", "collar", "shoulder"},
    "upperarm": {"upperarm", "uparm", "arm", "armupper"},
    "forearm": {"forearm", "lowerarm", "elbow", "armlower"},
    "wrist": {"hand", "wrist"},
    "head": {"head"},
}


def parse_name(name):
    """(side 'L' | 'R' | '', [lower-case word tokens without the side marker or namespace])."""
    base = re.split(r"[:|]", name)[-1]
    base = re.sub(r"([a-z0-9])([A-Z])", r"\1 \2", base)
    tokens = [t for t in re.split(r"[\s._\-]+", base.lower()) if t]
    side = ""
    for i, t in enumerate(tokens):
        if t in SIDE_WORDS and (len(t) > 1 or i == 0 or all(u.isdigit() for u in tokens[i + 1:])
                                or tokens[:i] in (["j", "bip"], ["bip"])):
            side = SIDE_WORDS[t]
            tokens = tokens[:i] + tokens[i + 1:]
            break
    return side, tokens


def _is(name, role):
    tokens = parse_name(name)[1]
    words = NAMES[role]
    return any(t in words for t in tokens) or "".join(tokens) in words or any(
        "".join(tokens[i:i + 2]) in words for i in range(len(tokens) - 1))


def _is_tip(name):
    return any(t in TIP_WORDS for t in parse_name(name)[1])


def auto_bone_map(obj):
    """{"bones": {smpl joint: bone}, "matched": [(smpl joint, bone)], "unmatched_joints": [SMPL
    joints not found], "unmapped_bones": [bones of the rig left out], "notes": [what was guessed]}."""
    bones = obj.data.bones
    Mw = np.array(obj.matrix_world)
    head = {b.name: Mw[:3, :3] @ np.array(b.head_local) + Mw[:3, 3] for b in bones}
    tail = {b.name: Mw[:3, :3] @ np.array(b.tail_local) + Mw[:3, 3] for b in bones}
    kids = {b.name: [c.name for c in b.children] for b in bones}
    parent = {b.name: b.parent.name if b.parent else None for b in bones}
    order = [b.name for b in bones]  # parents first
    pts = np.array(list(head.values()) + list(tail.values()))
    zmin, zmax = float(pts[:, 2].min()), float(pts[:, 2].max())
    height = max(zmax - zmin, 1e-9)
    center_x = float(np.median(pts[:, 0]))
    notes = []

    def subtree(n):
        out, stack = [], [n]
        while stack:
            m = stack.pop()
            out.append(m)
            stack.extend(kids[m])
        return out

    sub = {n: subtree(n) for n in order}

    def reach(n, key):
        return max(key(head[m]) for m in sub[n])

    low = lambda p: -p[2]  # noqa: E731
    high = lambda p: p[2]  # noqa: E731

    def floor_side(n):
        m = min(sub[n], key=lambda m: head[m][2])
        return head[m][0] - center_x

    def chain(start, key):
        out = [start]
        while kids[out[-1]]:
            out.append(max(kids[out[-1]], key=lambda c: reach(c, key)))
        return out

    result = {}
    # Hips: the first bone with two floor-reaching branches on opposite sides.
    hips, legs = None, []
    for n in order:
        down = [c for c in kids[n] if reach(c, low) > -(zmin + 0.15 * height)]
        if len(down) >= 2:
            down.sort(key=floor_side)
            if floor_side(down[0]) < 0 < floor_side(down[-1]):
                hips, legs = n, [down[-1], down[0]]  # +X (left), -X (right)
                break
    if hips is None:
        return {"bones": {}, "matched": [], "unmatched_joints": _all_joints(), "unmapped_bones": order,
                "notes": ["no bone has two leg chains reaching the floor on either side (the hips)"]}
    result["pelvis"] = hips

    def sided(chains, what):
        """[(side, chain)] with sides from the names when they disagree on nothing, else geometry."""
        named = [parse_name(c[0])[0] or parse_name(c[min(1, len(c) - 1)])[0] for c in chains]
        if sorted(named) == ["L", "R"]:
            return list(zip(named, chains))
        notes.append(f"{what}: sides taken from the rest pose (left = +X), the names carry no left/right")
        return list(zip(["L", "R"], chains))

    # Legs.
    for side, ch in sided([chain(c, low) for c in legs], "legs"):
        pre = "left_" if side == "L" else "right_"
        named = [i for i, n in enumerate(ch) if _is(n, "ankle") and not _is(n, "toe")]
        lowest = [i for i, n in enumerate(ch) if head[n][2] < zmin + 0.15 * height]
        ai = named[0] if named else (lowest[0] if lowest else len(ch) - 1)
        above = ch[:ai]
        knee = next((n for n in reversed(above) if _is(n, "knee") and not _is(n, "thigh")), above[-1] if above else None)
        ki = ch.index(knee) if knee else None
        thigh = next((n for n in reversed(ch[:ki]) if _is(n, "thigh")), ch[ki - 1] if ki else None) if ki else None
        for j, n in (("hip", thigh), ("knee", knee), ("ankle", ch[ai])):
            if n is not None:
                result[pre + j] = n
        toes = [c for c in kids[ch[ai]] if not _is_tip(c)]
        if toes:
            named_toe = [c for c in toes if _is(c, "toe")]
            result[pre + "foot"] = named_toe[0] if named_toe else max(
                toes, key=lambda c: max(np.linalg.norm((head[m] - head[ch[ai]])[:2]) for m in sub[c]))

    # Spine, neck, head.
    ups = [c for c in kids[hips] if c not in legs]
    if ups:
        spine = chain(max(ups, key=lambda c: reach(c, high)), high)
        side_reach = lambda n: max(abs(head[m][0] - center_x) for m in sub[n])  # noqa: E731
        arms_at = [i for i, n in enumerate(spine)
                   if len([c for c in kids[n] if (i + 1 >= len(spine) or c != spine[i + 1]) and side_reach(c) > 0.15 * height]) >= 2]
        if arms_at:
            ci = arms_at[-1]
            chest = spine[ci]
            below = spine[:ci]
            result["spine3"] = chest
            if below:
                result["spine1"] = below[0]
            if len(below) >= 2:
                result["spine2"] = below[len(below) // 2]
            upper = [n for n in spine[ci + 1:] if not _is_tip(n)]
            head_bone = next((n for n in upper if _is(n, "head")), upper[-1] if upper else None)
            if head_bone is not None:
                result["head"] = head_bone
                if upper[0] != head_bone:
                    result["neck"] = upper[0]
            arms = [c for c in kids[chest] if (ci + 1 >= len(spine) or c != spine[ci + 1]) and side_reach(c) > 0.15 * height]
            arms.sort(key=lambda c: head[max(sub[c], key=lambda m: abs(head[m][0] - center_x))][0] - center_x)
            arm_chains = [chain(c, lambda p: abs(p[0] - center_x)) for c in (arms[-1], arms[0])]
            for side, ch in sided(arm_chains, "arms"):
                pre = "left_" if side == "L" else "right_"
                named = [i for i, n in enumerate(ch) if _is(n, "wrist")]
                fingers = [i for i, n in enumerate(ch) if len(kids[n]) >= 3]
                wi = named[0] if named else (fingers[0] if fingers else None)
                if wi is None or wi < 2:
                    notes.append(f"{pre[:-1]} arm: no wrist found in {', '.join(ch[:5])}")
                    continue
                result[pre + "wrist"] = ch[wi]
                result[pre + "elbow"] = ch[wi - 1]
                result[pre + "shoulder"] = ch[wi - 2]
                if wi >= 3:
                    result[pre + "collar"] = ch[wi - 3]
                middle = [m for m in sub[ch[wi]] if "middle" in parse_name(m)[1] and "metacarpal" not in parse_name(m)[1]]
                middle.sort(key=lambda m: order.index(m))
                if middle:
                    result[pre + "hand"] = middle[0]
                elif wi + 1 < len(ch) and not _is_tip(ch[wi + 1]):
                    result[pre + "hand"] = ch[wi + 1]
        else:
            notes.append("no spine bone has arm chains on both sides")
    else:
        notes.append(f"'{hips}' (the hips) has no chain going up (the spine)")

    joints = _all_joints()
    result = {j: result[j] for j in joints if j in result}
    used = set(result.values())
    return {"bones": result, "matched": list(result.items()), "unmatched_joints": [j for j in joints if j not in result],
            "unmapped_bones": [n for n in order if n not in used], "notes": notes}


def _all_joints():
    from . import rig

    return list(rig.smpl_skeleton()[0])


def describe(report, limit=6):
    """One line for an operator's report."""
    extra = report["unmapped_bones"]
    text = f"auto map: {len(report['bones'])} of 24 joints"
    if report["unmatched_joints"]:
        text += f"; not found: {', '.join(report['unmatched_joints'])}"
    if extra:
        text += f"; {len(extra)} bones left out ({', '.join(extra[:limit])}{', ...' if len(extra) > limit else ''})"
    if report["notes"]:
        text += "; " + "; ".join(report["notes"])
    return text
