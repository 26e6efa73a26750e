"""Blender side of test_addon.py::test_panel_fits_the_default_sidebar: every string the vMDM
panels draw fits the sidebar at its default width, measured with blf in this Blender's UI font
(DejaVu Sans in 3.4, Inter in 4.x and 5.0).

The panels' draw() runs against a layout stand-in (FitLayout) that records the tree of columns,
rows, splits and boxes and the items in them; widths are then given out as Blender's layout does
at the default sidebar width, and each item's need is measured:

  width      the sidebar's default, 220 px at UI scale 1 (UI_SIDEBAR_PANEL_WIDTH; the screenshot
             test measures it in a window), less what items do not get: the tab strip 20, the
             panel's margins 2 x 8 and inner space 2 x 8, 1 more (measured on screenshots of 3.4);
             a box takes 2 x 5 more
  column     every child gets the whole width;  split(factor): the first child that part, the
             others the rest, shared;  row: icon-only buttons 20 px each, the others share the rest
             equally (Blender gives them shares in proportion to their own estimates: an equal
             share that fits leaves no item short when all fit)
  need       label: text + icon 20 + margin 8;  button (operator, toggle): the same, centred;
             checkbox: box 20 + text + 8;  number field: name + value + 24;  menu: the longest
             item's name + icon + the arrow 20 + 8;  a menu, text field or object field that
             shows its own name is refused (Blender gives that name a cut share of the row: the
             panel puts such names beside the value with panel.field).  Text and object values
             (paths, names) are data, which Blender elides itself.

Also checked: every drawn property and operator has a tooltip (description), so that the short
labels lose nothing.  Scenes: a fresh one with the bundled model; after a Generate of 2 takes
(Takes row, Keep This Take box, a take rig's name); a generation running; vmdm not importable;
a model path with no file; each sub-panel is drawn in each.

Usage: blender -b --python addon_panel_fit.py -- MODEL OUT.json
"""
import json
import os
import sys

import bpy

model, out_path = sys.argv[sys.argv.index("--") + 1:][:2]

import vmdm_blender  # noqa: E402
from vmdm_blender import operators, panel, props, runtime  # noqa: E402

vmdm_blender.register()
assert runtime.vmdm_status()[0], runtime.vmdm_status()[1]

SIDEBAR = 220  # px at UI scale 1
INSET, BOX, ICON, MARGIN, ARROW, POINTS = 53, 10, 20, 8, 20, 11


def scale():
    prefs = bpy.context.preferences
    return getattr(prefs.system, "ui_scale", 0.0) or prefs.view.ui_scale


def text_px(text):
    import blf

    s = scale()
    try:
        blf.size(0, POINTS * s)
    except TypeError:
        blf.size(0, POINTS * s, 72)
    return blf.dimensions(0, text)[0]


class Node:
    def __init__(self, kind, factor=None):
        self.kind, self.factor, self.children = kind, factor, []
        self.enabled, self.scale_y, self.scale_x, self.alignment = True, 1.0, 1.0, "EXPAND"
        self.active = True
        self.use_property_split = self.use_property_decorate = False

    def _add(self, node):
        self.children.append(node)
        return node

    def column(self, **kw):
        return self._add(Node("column"))

    def row(self, **kw):
        return self._add(Node("row"))

    def box(self):
        return self._add(Node("box"))

    def split(self, factor=0.0, **kw):
        return self._add(Node("split", factor or 0.5))

    def separator(self, **kw):
        pass

    def label(self, text="", icon="NONE", **kw):
        self.children.append(Item("label", text=text, icon=icon))

    def operator(self, idname, text=None, icon="NONE", **kw):
        module, name = idname.split(".")
        rna = getattr(getattr(bpy.ops, module), name).get_rna_type()
        self.children.append(Item("operator", text=rna.name if text is None else text, icon=icon, idname=idname,
                                  tooltip=rna.description))
        return None

    def prop(self, data, name, text=None, icon="NONE", toggle=False, **kw):
        p = data.bl_rna.properties[name]
        self.children.append(Item("prop", text=p.name if text is None else text, icon=icon, data=data, name=name,
                                  p=p, toggle=toggle, tooltip=p.description))


class Item:
    def __init__(self, kind, **kw):
        self.kind, self.__dict__ = kind, {**kw, "kind": kind}

    def icon_only(self):
        return self.kind in ("operator", "prop") and self.text == "" and self.icon != "NONE" and \
            not (self.kind == "prop" and self.p.type in ("ENUM", "STRING", "POINTER", "INT", "FLOAT"))


def _enum_names(item):
    p, data = item.p, item.data
    names = [e.name for e in p.enum_items]
    if not names:  # dynamic items (labels of the model, bone maps)
        if item.name.startswith("label_"):
            names = [n for _, n, *_ in props._label_items(int(item.name.split("_")[1]))(data, bpy.context)]
        elif item.name == "bone_map":
            names = [n for _, n, *_ in props.bone_map_items(data, bpy.context)]
        else:
            names = [str(getattr(data, item.name))]
    return names


def _number_text(item):
    p, value = item.p, getattr(item.data, item.name)
    if p.type == "INT":
        return str(max(abs(value), 100))  # 3 digits at least
    units = {"TIME_ABSOLUTE": " sec", "LENGTH": " m"}
    return f"{max(abs(value), 10.0):.{max(p.precision, 2)}f}" + units.get(p.unit, "")


def need(item):
    """(pixels the item needs, what was measured) or (None, why refused)."""
    s = scale()
    icon = ICON * s if item.icon not in ("NONE", "") else 0
    if item.kind == "label":
        return text_px(item.text) + icon + MARGIN * s, item.text
    if item.kind == "operator":
        if item.text == "":
            return ICON * s, ""
        return text_px(item.text) + icon + MARGIN * s, item.text
    p = item.p
    if p.type == "BOOLEAN":
        if item.text == "":
            return ICON * s, ""
        if item.toggle or item.icon != "NONE":
            return text_px(item.text) + icon + MARGIN * s, item.text
        return ICON * s + text_px(item.text) + MARGIN * s, item.text
    if p.type in ("INT", "FLOAT"):
        value = _number_text(item)
        if item.text == "":
            return text_px(value) + 2 * MARGIN * s, value
        return text_px(item.text) + text_px(value) + 3 * MARGIN * s, f"{item.text} {value}"
    if item.text != "":
        return None, f"{p.type.lower()} '{item.name}' shows its name '{item.text}' in a row Blender cuts: use panel.field"
    if p.type == "ENUM":
        longest = max(_enum_names(item), key=text_px)
        return text_px(longest) + icon + (ARROW + MARGIN) * s, longest
    return 0.0, ""  # a text or object value: data, elided by Blender


def give(node, width, out):
    """Widths down the tree: out gets (item, width)."""
    if isinstance(node, Item):
        out.append((node, width))
        return
    if node.kind == "box":
        width -= BOX * scale()
    kids = node.children
    if not kids:
        return
    if node.kind == "split":
        first = width * node.factor
        give(kids[0], first, out)
        for k in kids[1:]:
            give(k, (width - first) / max(len(kids) - 1, 1), out)
    elif node.kind == "row":
        fixed = [k for k in kids if isinstance(k, Item) and k.icon_only()]
        share = (width - ICON * scale() * len(fixed)) / max(len(kids) - len(fixed), 1)
        for k in kids:
            give(k, ICON * scale() if k in fixed else share, out)
    else:
        for k in kids:
            give(k, width, out)


def check(scene_name, context):
    root_width = (SIDEBAR - INSET) * scale()
    failures, checked, texts = [], 0, []
    for cls in panel.classes:
        root = Node("column")
        try:
            cls.draw(type("Panel", (), {"layout": root})(), context)
        except Exception as e:  # a draw error is a failure too
            import traceback

            traceback.print_exc()
            failures.append(dict(panel=cls.__name__, error=repr(e)))
            continue
        placed = []
        give(root, root_width, placed)
        for item, width in placed:
            px, what = need(item)
            checked += 1
            texts.append(what)
            if px is None:
                failures.append(dict(panel=cls.__name__, refused=what))
            elif px > width + 0.5:
                failures.append(dict(panel=cls.__name__, text=what, kind=item.kind, need=round(px, 1),
                                     width=round(width, 1)))
            tooltip = getattr(item, "tooltip", "") or ""
            if item.kind == "prop" and item.p.type == "ENUM" and not tooltip:  # or each item's own
                tooltip = " ".join(e.description for e in item.p.enum_items)
            if item.kind in ("operator", "prop") and not str(tooltip).strip():
                failures.append(dict(panel=cls.__name__, no_tooltip=getattr(item, "idname", None) or item.name))
    results[scene_name] = dict(failures=failures, checked=checked, texts=texts)


results = {"scale": scale(), "blender": bpy.app.version_string, "content_width": (SIDEBAR - INSET) * scale(),
           "generate_motion_px": text_px("Generate Motion")}
scene = bpy.context.scene
scene.vmdm.model_path = model
check("fresh", bpy.context)

scene.vmdm.num, scene.vmdm.steps, scene.vmdm.label_0 = 2, 5, "walk"
status = sorted(bpy.ops.vmdm.generate_motion())
results["generate"] = status
scene.vmdm.takes_layout = "SIDE_BY_SIDE"
from vmdm_blender import rig as rigmod, view  # noqa: E402

takes = [o for o in bpy.data.objects if rigmod.is_smpl_rig(o)]
results["frame_without_window"] = dict(rigs=len(takes), moved=len(view.frame_new_rigs(bpy.context, takes)),
                                       background=bpy.app.background)
check("after_generate_takes", bpy.context)
scene.vmdm.length, scene.vmdm.schedule, scene.vmdm.loop = 12.0, "0:content=walk,4:content=run", True
check("long_schedule_loop", bpy.context)


class FakeJob:
    what, fraction, done, total, unit = "in-between keyed poses", 0.42, 42, 100, "steps"


operators.SampleJob.current = FakeJob()
check("running", bpy.context)
operators.SampleJob.current = None

scene.vmdm.model_path = "/nonexistent/models/a_model_with_a_long_name_checkpoint.pt"
check("missing_model", bpy.context)
scene.vmdm.model_path = model

status_fn = runtime.vmdm_status
runtime.vmdm_status = lambda: (False, "Cannot import the vmdm module: No module named 'vmdm'. Looked in "
                                      "/home/someone/src/vmdm/build/python (does not exist). Build the project "
                                      "(make) or set Preferences > Add-ons > vMDM > 'vmdm python path' to the "
                                      "build's python folder.")
check("no_vmdm", bpy.context)
runtime.vmdm_status = status_fn

json.dump(results, open(out_path, "w"), indent=1)
for k, r in results.items():
    if isinstance(r, dict) and "failures" in r:
        print(f"{k}: {r['checked']} items, {len(r['failures'])} failures {r['failures'][:5]}")
