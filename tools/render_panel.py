"""A picture of the FZ Fit sidebar panel, drawn from the panels' own ``draw()`` code, headless.

The bpy module has no window, so Blender's interface cannot be captured. This dev tool does the
next best thing, with the real code and the real data:

1. registers the extension from this source folder (as ``tests/blender_harness.py`` does);
2. sets up a realistic scene: a synthetic recording (``core.synth``: one chair room, two frames)
   is imported, both frames are fitted with Fit Sequence, and the fitted body is selected, so the
   Selected Body panel shows the fit's real NC / VNC / PM / time values;
3. calls every panel's ``poll()`` and ``draw()`` (``draw_header()`` where a panel has one) with
   ``RecordingLayout``, a stand-in for ``bpy.types.UILayout`` that records the layout tree. The
   property names, values and enum item names come from the properties' RNA, the operator labels
   and ``poll()`` results from the operators' RNA (``bpy.ops.<group>.<name>``), the colours from
   Blender's default theme (``preferences.themes[0]``);
4. lays the tree out and draws it with Pillow in those colours, at 2x, with Blender's own UI font
   (Inter, from the bpy wheel; DejaVu Sans if that cannot be loaded). Blender's icons are compiled
   into Blender, so the icons are simple stand-ins. A caption at the bottom says all this.

Usage::

    .venv/bin/python tools/render_panel.py [--out docs/panel.png] [--tree TREE.json] [--work DIR] [--fast]
    .venv/bin/python tools/render_panel.py --from-tree TREE.json --out panel.png   # no bpy needed

``--fast`` fits with the tests' quick config (``blender_harness.FAST_OVERRIDES``) instead of the
default one: on the 2-core development machine the whole run takes about 10 s instead of 15-25 s.
``docs/panel.png`` is made without it, with ``--work /tmp/fz_panel`` (the data root it shows). The layout is an approximation of
Blender's (``interface_layout.cc``): columns, rows sized by their items' text, aligned groups,
boxes, grid flows, property split, sub-panels; widths, gaps and corner radii are close, not exact.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import tempfile
import time
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# == recording: a stand-in for bpy.types.UILayout ================================================
_LAYOUT_FLAGS = ("enabled", "active", "alert", "use_property_split", "use_property_decorate", "scale_x",
                 "scale_y", "alignment", "emboss", "operator_context", "activate_init", "active_default",
                 "ui_units_x", "ui_units_y")
_INHERITED = ("use_property_split", "use_property_decorate")  # sub-layouts start with the parent's value


def _jsonable(v):
    if isinstance(v, (bool, int, float, str)) or v is None:
        return v
    if isinstance(v, (set, frozenset)):
        return sorted(_jsonable(x) for x in v)
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    try:
        return [_jsonable(x) for x in v]  # mathutils vectors, bpy_prop_array
    except TypeError:
        return str(v)


class RecordingLayout:
    """Records what a panel's ``draw()`` asks of its layout, as a tree of plain dicts.

    ``describe`` (``RnaDescriber``) turns ``prop(data, name)`` and ``operator(idname)`` into what
    Blender would show: RNA names, values, enum item names, operator labels and poll results.
    Calls this class does not know (``prop_search``, ``menu``, ``template_*``...) are recorded as
    ``{"type": "other", "call": name}`` and return a sub-layout, so a draw() never fails here."""

    def __init__(self, kind: str, describe, parent: "RecordingLayout | None" = None, **options):
        node = {"type": kind, "children": [], "enabled": True, "active": True, "alert": False,
                "use_property_split": False, "use_property_decorate": True}
        if parent is not None:
            for k in _INHERITED:
                node[k] = parent._node[k]
        node.update({k: _jsonable(v) for k, v in options.items()})
        object.__setattr__(self, "_node", node)
        object.__setattr__(self, "_describe", describe)

    # -- layout flags: ``row.enabled = False`` and the like --------------------------------
    def __setattr__(self, name, value):
        if name in _LAYOUT_FLAGS:
            self._node[name] = _jsonable(value)
        else:
            self._node.setdefault("set", {})[name] = _jsonable(value)

    @property
    def tree(self) -> dict:
        return self._node

    def _add(self, item: dict) -> dict:
        self._node["children"].append(item)
        return item

    def _sub(self, kind, **options):
        sub = RecordingLayout(kind, self._describe, self, **options)
        self._add(sub._node)
        return sub

    # -- sub-layouts -----------------------------------------------------------------------
    def row(self, align=False, heading="", heading_ctxt="", translate=True):
        return self._sub("row", align=bool(align), heading=heading)

    def column(self, align=False, heading="", heading_ctxt="", translate=True):
        return self._sub("column", align=bool(align), heading=heading)

    def box(self):
        return self._sub("box")

    def split(self, factor=0.0, align=False):
        return self._sub("split", factor=float(factor), align=bool(align))

    def grid_flow(self, row_major=False, columns=0, even_columns=False, even_rows=False, align=False):
        return self._sub("grid_flow", row_major=bool(row_major), columns=int(columns),
                         even_columns=bool(even_columns), even_rows=bool(even_rows), align=bool(align))

    def column_flow(self, columns=0, align=False):
        return self._sub("column_flow", columns=int(columns), align=bool(align))

    # -- items -----------------------------------------------------------------------------
    def label(self, text="", text_ctxt="", translate=True, icon="NONE", icon_value=0):
        self._add({"type": "label", "text": str(text), "icon": icon})

    def separator(self, factor=1.0, type="AUTO"):  # noqa: A002 - Blender's keyword
        self._add({"type": "separator", "factor": float(factor)})

    def separator_spacer(self):
        self._add({"type": "spacer"})

    def prop(self, data, property, text=None, text_ctxt="", translate=True, icon="NONE", placeholder="",  # noqa: A002
             expand=False, slider=False, toggle=-1, icon_only=False, event=False, full_event=False, emboss=True,
             index=-1, icon_value=0, invert_checkbox=False):
        item = {"type": "prop", "prop": property, "text": text, "icon": icon, "toggle": toggle in (True, 1),
                "expand": bool(expand), "icon_only": bool(icon_only), "emboss": bool(emboss)}
        item.update(self._describe.prop(data, property))
        self._add(item)

    def operator(self, operator, text=None, text_ctxt="", translate=True, icon="NONE", emboss=True, depress=False,
                 icon_value=0, search_weight=0.0):
        item = {"type": "operator", "idname": operator, "text": text, "icon": icon, "emboss": bool(emboss),
                "depress": bool(depress), "props_set": {}}
        item.update(self._describe.operator(operator))
        self._add(item)
        return _RecordingOperatorProps(item)

    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)
        if name in _LAYOUT_FLAGS:  # read back a flag a draw() set (or its default)
            return self._node.get(name)

        def other(*args, **kwargs):
            self._add({"type": "other", "call": name, "args": [str(a) for a in args if isinstance(a, str)]})
            return self._sub("column")
        return other


class _RecordingOperatorProps:
    """What ``layout.operator()`` returns: records the properties a panel sets on the button."""

    def __init__(self, item):
        object.__setattr__(self, "_item", item)

    def __setattr__(self, name, value):
        item = self._item
        item["props_set"][name] = _jsonable(value)
        if name not in item.get("op_props", []):
            item.setdefault("bad_props", []).append(name)


class RnaDescriber:
    """Reads what Blender shows for a property or an operator from the real RNA."""

    def __init__(self, bpy):
        self.bpy = bpy

    def prop(self, data, name: str) -> dict:
        rna = data.bl_rna.properties.get(name) if hasattr(data, "bl_rna") else None
        if rna is None:
            return {"exists": False, "rna_type": None, "name": name, "value": None}
        d = {"exists": True, "owner": data.bl_rna.identifier, "rna_type": rna.type, "subtype": rna.subtype,
             "name": rna.name, "description": rna.description}
        value = getattr(data, name)
        if rna.type == "ENUM":
            items = [(i.identifier, i.name) for i in rna.enum_items]
            d["items"] = [n for _, n in items]
            d["value"] = sorted(value) if isinstance(value, set) else value
            d["display"] = dict(items).get(value, str(value)) if isinstance(value, str) else ", ".join(sorted(value))
        elif rna.type in ("INT", "FLOAT"):
            d["value"] = _jsonable(value)
            d["unit"] = getattr(rna, "unit", "NONE")
            d["precision"] = int(getattr(rna, "precision", 0))
        else:
            d["value"] = _jsonable(value)
        return d

    def operator(self, idname: str) -> dict:
        group, _, name = idname.partition(".")
        try:
            op = getattr(getattr(self.bpy.ops, group), name)
            rna = op.get_rna_type()
        except (AttributeError, KeyError):
            return {"exists": False, "label": idname, "poll": False, "op_props": []}
        try:
            poll = bool(op.poll())
        except Exception:  # noqa: BLE001 - a poll that raises shows greyed out
            poll = False
        return {"exists": True, "label": rna.name, "description": rna.description, "poll": poll,
                "op_props": [p.identifier for p in rna.properties if p.identifier != "rna_type"]}


class _PanelSelf:
    """``self`` for a panel's draw(): the class attributes, plus ``layout``."""

    def __init__(self, cls, layout):
        self._cls, self.layout = cls, layout

    def __getattr__(self, name):
        return getattr(self._cls, name)


def record_panels(bpy, panel_classes, context=None) -> list[dict]:
    """Run ``poll`` / ``draw_header`` / ``draw`` of each panel class (in order) with
    ``RecordingLayout``; returns one dict per panel. A panel whose poll() fails is listed (with
    ``poll: False``) but not drawn, as in Blender; a closed one is drawn (its tree is recorded)
    and marked ``closed``."""
    context = context or bpy.context
    describe = RnaDescriber(bpy)
    out = []
    for cls in panel_classes:
        cls = getattr(bpy.types, cls.bl_idname, cls)  # the registered class
        entry = {"idname": cls.bl_idname, "label": getattr(cls, "bl_label", cls.bl_idname),
                 "parent": getattr(cls, "bl_parent_id", ""), "space": getattr(cls, "bl_space_type", ""),
                 "region": getattr(cls, "bl_region_type", ""), "category": getattr(cls, "bl_category", ""),
                 "closed": "DEFAULT_CLOSED" in getattr(cls, "bl_options", set()),
                 "hide_header": "HIDE_HEADER" in getattr(cls, "bl_options", set()),
                 "registered": hasattr(bpy.types, cls.bl_idname), "error": None}
        try:
            entry["poll"] = bool(cls.poll(context)) if hasattr(cls, "poll") else True
            if entry["poll"]:
                if hasattr(cls, "draw_header"):
                    header = RecordingLayout("header", describe)
                    cls.draw_header(_PanelSelf(cls, header), context)
                    entry["header"] = header.tree
                layout = RecordingLayout("panel", describe)
                cls.draw(_PanelSelf(cls, layout), context)
                entry["layout"] = layout.tree
        except Exception:  # noqa: BLE001 - recorded, the picture shows the others
            entry["error"] = traceback.format_exc()
        out.append(entry)
    return out


def walk(node: dict):
    """Every node of a recorded layout tree, depth first."""
    yield node
    for child in node.get("children", []):
        yield from walk(child)


def panel_items(panels: list[dict], kind: str | None = None) -> list[dict]:
    """The items (``kind``: 'operator', 'prop', 'label', ...) of every drawn panel, in order."""
    return [n for p in panels for root in (p.get("header"), p.get("layout")) if root
            for n in walk(root) if kind is None or n["type"] == kind]


def theme_colors(bpy) -> dict:
    """The colours the sidebar is drawn with, from Blender's current (default) theme."""
    theme = bpy.context.preferences.themes[0]
    ui, v3d = theme.user_interface, theme.view_3d.space

    def rgba(c):
        c = list(c)
        return [float(x) for x in (c + [1.0])[:4]]

    widgets = {}
    for w in ("wcol_regular", "wcol_tool", "wcol_text", "wcol_option", "wcol_toggle", "wcol_menu", "wcol_box",
              "wcol_num"):
        c = getattr(ui, w)
        widgets[w[5:]] = {"inner": rgba(c.inner), "inner_sel": rgba(c.inner_sel), "outline": rgba(c.outline),
                          "text": rgba(c.text), "text_sel": rgba(c.text_sel), "roundness": float(c.roundness)}
    style = bpy.context.preferences.ui_styles[0]
    return {"widgets": widgets, "region_back": rgba(v3d.button), "panel_header": rgba(v3d.panelcolors.header),
            "panel_back": rgba(v3d.panelcolors.back), "panel_sub_back": rgba(v3d.panelcolors.sub_back),
            "text": rgba(v3d.text), "title": rgba(v3d.button_title), "tab_active": rgba(v3d.tab_active),
            "tab_inactive": rgba(v3d.tab_inactive), "tab_back": rgba(v3d.tab_back),
            "tab_outline": rgba(v3d.tab_outline), "widget_emboss": rgba(ui.widget_emboss),
            "panel_roundness": float(ui.panel_roundness), "icon_object": rgba(ui.icon_object),
            "icon_object_data": rgba(ui.icon_object_data), "icon_scene": rgba(ui.icon_scene),
            "icon_folder": rgba(ui.icon_folder), "widget_points": float(style.widget.points),
            "title_points": float(style.panel_title.points)}


# == drawing the tree with Pillow ================================================================
UNIT = 20.0  # UI_UNIT_Y: a widget's height, logical pixels
HEADER_H = 24.0  # PNL_HEADER
TAB_W = 22.0  # the category tabs at the region's right edge
MARGIN = 5.0  # between the region's edge and a panel, and between panels
PAD = 8.0  # style->panelspace: a panel's content margin
SUB_INSET = 3.0
GAP_Y = 2.0  # style->buttonspacey
GAP_X = 4.0
BOX_PAD = 5.0  # style->boxspace
TEXT_MARGIN = 6.0
SPLIT = 0.4  # use_property_split: the label column's share
SEPARATOR = 6.0  # 0.3 * UI_UNIT_X
ICON = 16.0
SUPERSAMPLE = 2
CAPTION = ("Drawn by tools/render_panel.py from the panels' own draw() code, run headless with the bpy "
           "module (Blender {blender}) after importing a synthetic recording and fitting it with Fit Sequence "
           "({config} fit config); painted with Pillow in Blender's default theme colours. Not a screen "
           "capture: sizes are approximate and the icons are stand-ins.")


def _font_paths() -> list[Path]:
    paths = []
    try:
        import importlib.util

        spec = importlib.util.find_spec("bpy")
        if spec and spec.origin:
            paths += sorted(Path(spec.origin).parent.glob("*/datafiles/fonts/Inter.woff2"))
    except (ImportError, ValueError):
        pass
    try:
        import matplotlib

        paths.append(Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf")
    except ImportError:
        pass
    paths += [Path("/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf")]
    return [p for p in paths if p.is_file()]


class _Fonts:
    def __init__(self, px_per_unit: float):
        from PIL import ImageFont

        self.k = px_per_unit
        self.path, self._cache = None, {}
        for p in _font_paths():
            try:
                ImageFont.truetype(str(p), 12)
                self.path = str(p)
                break
            except OSError:
                continue
        self.name = Path(self.path).name if self.path else "Pillow default"

    def get(self, points: float):
        from PIL import ImageFont

        size = max(1, int(round(points * self.k)))
        if size not in self._cache:
            self._cache[size] = (ImageFont.truetype(self.path, size) if self.path
                                 else ImageFont.load_default(size))
        return self._cache[size]

    def width(self, text: str, points: float) -> float:
        if not text:
            return 0.0
        return self.get(points).getlength(text) / self.k


def _mix(a, b, t):
    """``a`` over ``b`` with opacity ``t`` (RGB tuples 0..1)."""
    return tuple(a[i] * t + b[i] * (1.0 - t) for i in range(3))


def _over(rgba, back):
    return _mix(rgba[:3], back, rgba[3] if len(rgba) > 3 else 1.0)


def _rgb255(c):
    return tuple(int(round(255 * max(0.0, min(1.0, x)))) for x in c[:3])


class PanelPainter:
    """Lays out recorded panels and paints them (logical pixels, scaled on output)."""

    def __init__(self, tree: dict, scale: float = 2.0, width: float = 300.0):
        from PIL import Image, ImageDraw

        self.tree, self.theme = tree, tree["theme"]
        self.scale, self.width = scale, width
        self.k = scale * SUPERSAMPLE
        self.fonts = _Fonts(self.k)
        self.pt = self.theme.get("widget_points", 11.0)
        self._Image, self._ImageDraw = Image, ImageDraw
        self.ops: list = []  # deferred drawing: (function, args)

    # -- geometry helpers ------------------------------------------------------------------
    def _px(self, v):
        return int(round(v * self.k))

    def _box(self, x, y, w, h):
        return [self._px(x), self._px(y), self._px(x + w) - 1, self._px(y + h) - 1]

    def op(self, fn, *args):
        self.ops.append((fn, args))

    # -- measuring -------------------------------------------------------------------------
    def _text_of(self, item) -> str:
        t = item.get("text")
        if item["type"] == "operator":
            return item.get("label", item["idname"]) if t is None else t
        if item["type"] == "prop":
            return item.get("name", item["prop"]) if t is None else t
        return t or ""

    def estimate(self, node) -> float:
        """Blender's estimated width of an item or a layout (ui_item_size / ui_layout_estimate)."""
        t = node["type"]
        if t in ("row", "split"):
            kids = [self.estimate(c) for c in node["children"]]
            return sum(kids) + (0 if node.get("align") else GAP_X) * max(0, len(kids) - 1)
        if t in ("column", "box", "grid_flow", "column_flow", "panel"):
            return max([self.estimate(c) for c in node["children"]] or [0.0]) + (2 * BOX_PAD if t == "box" else 0)
        if t in ("separator", "spacer"):
            return SEPARATOR
        text = self._text_of(node)
        icon = ICON + 2 if node.get("icon", "NONE") != "NONE" else 0.0
        tw = self.fonts.width(text, self.pt)
        if t == "label":
            return tw + icon + 2 * TEXT_MARGIN
        if t == "operator":
            return tw + icon + 2 * TEXT_MARGIN + 4
        if t == "prop":
            kind = node.get("rna_type")
            if kind == "BOOLEAN" and not node.get("toggle"):
                return UNIT + tw + TEXT_MARGIN
            if kind == "BOOLEAN":
                return tw + icon + 2 * TEXT_MARGIN
            if kind in ("INT", "FLOAT"):
                return max(UNIT * 5, tw + self.fonts.width(self._number(node), self.pt) + 3 * TEXT_MARGIN)
            return UNIT * 5 + (tw if text else 0)
        return UNIT * 4

    # -- layout + painting -----------------------------------------------------------------
    def layout(self, node, x, y, w, st, dry=False, corners=(True, True, True, True)) -> float:
        """Place ``node`` at (x, y), width ``w``; paints unless ``dry``; returns its height.
        ``st``: inherited state {'enabled', 'active', 'alert', 'bg'}."""
        st = dict(st or {"enabled": True, "active": True, "alert": False, "bg": (0, 0, 0)})
        if node["type"] not in ("label", "prop", "operator", "separator", "spacer", "other"):
            st["enabled"] = st["enabled"] and node.get("enabled", True)
            st["active"] = st["active"] and node.get("active", True)
            st["alert"] = st["alert"] or node.get("alert", False)
        t = node["type"]
        kids = node.get("children", [])
        if t in ("column", "panel", "column_flow", "header"):
            gap = 0.0 if node.get("align") else GAP_Y
            if t == "panel":
                gap = GAP_Y * 2
            cy = y
            n = len(kids)
            for i, c in enumerate(kids):
                cc = corners
                if node.get("align") and n > 1:
                    top, bottom = i == 0, i == n - 1
                    cc = (corners[0] and top, corners[1] and top, corners[2] and bottom, corners[3] and bottom)
                h = self.layout(c, x, cy, w, st, dry, cc)
                cy += h + (gap if i < n - 1 and h > 0 else 0)
            return cy - y
        if t in ("row", "split"):
            return self._row(node, x, y, w, st, dry, corners)
        if t == "box":
            h = self.layout({**node, "type": "column"}, x + BOX_PAD, y + BOX_PAD, w - 2 * BOX_PAD,
                            {**st, "bg": _over(self.theme["widgets"]["box"]["inner"], st["bg"])}, True)
            total = h + 2 * BOX_PAD
            if not dry:
                wc = self.theme["widgets"]["box"]
                self.op(self._rounded, (x, y, w, total), _over(wc["inner"], st["bg"]), _over(wc["outline"], st["bg"]),
                        wc["roundness"] * UNIT / 2, (True,) * 4)
                self.layout({**node, "type": "column"}, x + BOX_PAD, y + BOX_PAD, w - 2 * BOX_PAD,
                            {**st, "bg": _over(wc["inner"], st["bg"])}, False)
            return total
        if t == "grid_flow":
            cols = node.get("columns") or 1
            cw = w / cols
            rows = [kids[i:i + cols] for i in range(0, len(kids), cols)]
            cy = y
            for r in rows:
                hs = [self.layout(c, x + j * cw, cy, cw, st, dry) for j, c in enumerate(r)]
                cy += max(hs or [0.0]) + (0.0 if node.get("align") else GAP_Y)
            return cy - y
        if t == "separator":
            return SEPARATOR * node.get("factor", 1.0)
        if t == "spacer":
            return 0.0
        if not dry:
            self._item(node, x, y, w, st, corners)
        return UNIT

    def _row(self, node, x, y, w, st, dry, corners):
        kids = node.get("children", [])
        if not kids:
            return 0.0
        align = node.get("align")
        gap = 0.0 if align else GAP_X
        avail = w - gap * (len(kids) - 1)
        if node["type"] == "split" and node.get("factor"):
            first = avail * node["factor"]
            rest = (avail - first) / max(1, len(kids) - 1)
            widths = [first] + [rest] * (len(kids) - 1)
        else:
            est = [self.estimate(c) for c in kids]
            total = sum(est) or 1.0
            widths = [avail * e / total for e in est]
        cx, hmax, n = x, 0.0, len(kids)
        for i, (c, cw) in enumerate(zip(kids, widths)):
            cc = corners
            if align and n > 1:
                left, right = i == 0, i == n - 1
                cc = (corners[0] and left, corners[1] and right, corners[2] and right, corners[3] and left)
            hmax = max(hmax, self.layout(c, cx, y, cw, st, dry, cc))
            cx += cw + gap
        return hmax

    # -- items -----------------------------------------------------------------------------
    def _state_colors(self, wc, st, selected=False):
        bg = st["bg"]
        inner = _over(wc["inner_sel"] if selected else wc["inner"], bg)
        text = (wc["text_sel"] if selected else wc["text"])[:3]
        outline = _over(wc["outline"], bg)
        if not st["enabled"] or not st["active"]:
            inner, text, outline = _mix(inner, bg, 0.5), _mix(text, bg, 0.5), _mix(outline, bg, 0.5)
        if st["alert"]:
            inner = _mix((0.8, 0.2, 0.2), inner, 0.6)
        return inner, text, outline

    def _text_color(self, st):
        c = self.theme["text"][:3]
        return c if st["enabled"] and st["active"] else _mix(c, st["bg"], 0.5)

    def _item(self, node, x, y, w, st, corners):
        t = node["type"]
        text = self._text_of(node)
        if t == "label":
            self._label(text, node.get("icon", "NONE"), x, y, w, self._text_color(st), st)
            return
        if t == "operator":
            st = {**st, "enabled": st["enabled"] and node.get("poll", True) and node.get("exists", True)}
            wc = self.theme["widgets"]["tool"]
            inner, tc, outline = self._state_colors(wc, st, node.get("depress", False))
            self._widget(x, y, w, inner, outline, wc, corners, st)
            self._centred(text, node.get("icon", "NONE"), x, y, w, tc, st)
            return
        if t == "prop":
            self._prop(node, text, x, y, w, st, corners)
            return
        # an unknown call: a flat placeholder
        wc = self.theme["widgets"]["regular"]
        inner, tc, outline = self._state_colors(wc, st)
        self._widget(x, y, w, inner, outline, wc, corners, st)
        self._centred(f"{node.get('call', '?')}()", "NONE", x, y, w, tc, st)

    def _prop(self, node, text, x, y, w, st, corners):
        kind, sub = node.get("rna_type"), node.get("subtype", "NONE")
        toggle = node.get("toggle")
        split = node.get("_split", False)
        if split and not (kind == "BOOLEAN"):
            lw = w * SPLIT
            if text:
                tw = self.fonts.width(text, self.pt)
                self.op(self._text, text, x + lw - TEXT_MARGIN - tw, y, self._text_color(st))
            x, w, text = x + lw, w - lw, ""
        if kind == "BOOLEAN" and toggle:
            wc = self.theme["widgets"]["toggle"]
            inner, tc, outline = self._state_colors(wc, st, bool(node.get("value")))
            self._widget(x, y, w, inner, outline, wc, corners, st)
            self._centred(text, node.get("icon", "NONE"), x, y, w, tc, st)
        elif kind == "BOOLEAN":
            wc = self.theme["widgets"]["option"]
            on = bool(node.get("value"))
            inner, tc, outline = self._state_colors(wc, st, on)
            s = UNIT * 0.7
            bx, by = x + 2, y + (UNIT - s) / 2
            self.op(self._rounded, (bx, by, s, s), inner, outline, wc["roundness"] * s / 2, (True,) * 4)
            if on:
                self.op(self._check, bx, by, s, tc)
            self.op(self._text, text, bx + s + TEXT_MARGIN, y, self._text_color(st))
        elif kind in ("INT", "FLOAT"):
            wc = self.theme["widgets"]["num"]
            inner, tc, outline = self._state_colors(wc, st)
            self._widget(x, y, w, inner, outline, wc, corners, st)
            value = self._number(node)
            vw = self.fonts.width(value, self.pt)
            if text:
                self.op(self._text, self._fit(text, w - vw - 3 * TEXT_MARGIN), x + TEXT_MARGIN, y, tc)
                self.op(self._text, value, x + w - TEXT_MARGIN - vw, y, tc)
            else:
                self.op(self._text, value, x + (w - vw) / 2, y, tc)
        elif kind == "ENUM":
            wc = self.theme["widgets"]["menu"]
            inner, tc, outline = self._state_colors(wc, st)
            self._widget(x, y, w, inner, outline, wc, corners, st)
            shown = node.get("display", "")
            label = f"{text}: {shown}" if text and not split else shown
            self.op(self._text, self._fit(label, w - 2 * TEXT_MARGIN - ICON), x + TEXT_MARGIN, y, tc)
            self.op(self._chevron, x + w - TEXT_MARGIN - 8, y, tc)
        else:  # STRING (and anything else shown as text)
            if text:  # a label before the field, as ui_item_with_label does outside property split
                lw = w * SPLIT
                self.op(self._text, self._fit(text, lw - TEXT_MARGIN), x + 2, y, self._text_color(st))
                x, w = x + lw, w - lw
            browse = sub in ("DIR_PATH", "FILE_PATH", "FILE_NAME")
            fw = w - UNIT if browse else w
            wc = self.theme["widgets"]["text"]
            inner, tc, outline = self._state_colors(wc, st)
            fc = (corners[0], False, False, corners[3]) if browse else corners
            self._widget(x, y, fw, inner, outline, wc, fc, st)
            value = str(node.get("value") or "")
            self.op(self._text, self._fit(value, fw - 2 * TEXT_MARGIN, left=True), x + TEXT_MARGIN, y, tc)
            if browse:
                bc = self.theme["widgets"]["tool"]
                binner, btc, boutline = self._state_colors(bc, st)
                self._widget(x + fw, y, UNIT, binner, boutline, bc, (False, corners[1], corners[2], False), st)
                self.op(self._icon, "FILEBROWSER", x + fw + (UNIT - ICON) / 2, y + (UNIT - ICON) / 2, btc)

    def _number(self, node) -> str:
        v = node.get("value")
        if isinstance(v, list):
            v = v[0] if v else 0
        if node.get("rna_type") == "INT":
            return str(int(v))
        p = node.get("precision", 3)
        s = f"{float(v):.{max(p, 0)}f}"
        if node.get("unit") not in (None, "NONE"):
            s = s.rstrip("0").rstrip(".") if "." in s else s
            s += {"LENGTH": " m", "TIME": " s", "MASS": " kg", "ROTATION": "°"}.get(node["unit"], "")
        return s

    def _fit(self, text, width, left=False) -> str:
        """``text`` cut to ``width`` with an ellipsis (paths keep their end, as Blender does)."""
        if self.fonts.width(text, self.pt) <= width:
            return text
        ell = "\u2026"
        lo, hi = 0, len(text)
        while lo < hi:
            mid = (lo + hi + 1) // 2
            cand = (ell + text[len(text) - mid:]) if left else (text[:mid] + ell)
            if self.fonts.width(cand, self.pt) <= width:
                lo = mid
            else:
                hi = mid - 1
        return (ell + text[len(text) - lo:]) if left else (text[:lo] + ell)

    def _widget(self, x, y, w, inner, outline, wc, corners, st):
        r = wc["roundness"] * UNIT / 2
        emboss = _over(self.theme["widget_emboss"], st["bg"])
        self.op(self._rounded, (x, y + 1, w, UNIT - 1), emboss, None, r, corners)
        self.op(self._rounded, (x, y, w, UNIT - 1), inner, outline, r, corners)

    def _label(self, text, icon, x, y, w, color, st):
        tx = x + 2
        if icon != "NONE":
            self.op(self._icon, icon, tx, y + (UNIT - ICON) / 2, color)
            tx += ICON + 4
        self.op(self._text, self._fit(text, x + w - tx - 2), tx, y, color)

    def _centred(self, text, icon, x, y, w, color, st):
        has_icon = icon != "NONE"
        avail = w - 2 * TEXT_MARGIN - (ICON + 4 if has_icon else 0)
        text = self._fit(text, avail)
        tw = self.fonts.width(text, self.pt)
        total = tw + ((ICON + (4 if text else 0)) if has_icon else 0)
        cx = x + (w - total) / 2
        if has_icon:
            self.op(self._icon, icon, cx, y + (UNIT - ICON) / 2, color)
            cx += ICON + (4 if text else 0)
        if text:
            self.op(self._text, text, cx, y, color)

    # -- panels ----------------------------------------------------------------------------
    def panel(self, p, by_parent, x, y, w, level, dry=False) -> float:
        back = self.theme["panel_back"][:3] if level == 0 else _over(self.theme["panel_sub_back"], self._parent_bg)
        bg_index = len(self.ops)
        closed = p.get("closed", False)
        if not dry:
            tri = self._mix_text(0.85)
            self.op(self._triangle, x + 9, y + HEADER_H / 2, not closed, tri)
            self.op(self._text, p["label"], x + 22, y + (HEADER_H - UNIT) / 2,
                    self.theme["title"][:3], self.theme.get("title_points", self.pt))
        h = HEADER_H
        if not closed:
            st = {"enabled": True, "active": True, "alert": False, "bg": back}
            if p.get("error"):
                if not dry:
                    self.op(self._text, "draw() raised: see the tree", x + PAD, y + h, (1.0, 0.4, 0.4))
                h += UNIT
            if p.get("layout"):
                lay = self._prepare(p["layout"])
                h += 2 + self.layout(lay, x + PAD, y + h + 2, w - 2 * PAD, st, dry) + PAD
            saved = getattr(self, "_parent_bg", None)
            self._parent_bg = back
            for child in by_parent.get(p["idname"], []):
                ch = self.panel(child, by_parent, x + SUB_INSET, y + h, w - 2 * SUB_INSET, level + 1, dry)
                h += ch + SUB_INSET
            self._parent_bg = saved
        if not dry:
            r = self.theme["panel_roundness"] * UNIT / 2
            fill = back
            self.ops.insert(bg_index, (self._rounded, ((x, y, w, h), fill, None, r, (True,) * 4)))
            if level == 0 and not closed:
                header = self.theme["panel_header"][:3]
                self.ops.insert(bg_index + 1, (self._rounded, ((x, y, w, HEADER_H), header, None, r,
                                                               (True, True, False, False))))
        return h

    def _mix_text(self, t):
        return _mix(self.theme["text"][:3], self.theme["panel_back"][:3], t)

    def _prepare(self, node):
        """Marks props drawn with use_property_split (the flag of the layout holding them)."""
        node = dict(node)
        kids = []
        for c in node.get("children", []):
            c = self._prepare(c)
            if c["type"] == "prop" and node.get("use_property_split") and node["type"] != "row":
                c["_split"] = True
            kids.append(c)
        node["children"] = kids
        return node

    # -- primitives (device pixels) ---------------------------------------------------------
    def _rounded(self, rect, fill, outline, radius, corners):
        x, y, w, h = rect
        box = self._box(x, y, w, h)
        rad = max(0, int(round(radius * self.k)))
        self.draw.rounded_rectangle(box, radius=rad, fill=_rgb255(fill),
                                    outline=_rgb255(outline) if outline is not None else None,
                                    width=max(1, int(self.k)) if outline is not None else 0, corners=tuple(corners))

    def _text(self, text, x, y, color, points=None):
        if not text:
            return
        font = self.fonts.get(points or self.pt)
        self.draw.text((self._px(x), self._px(y + UNIT / 2)), text, font=font, fill=_rgb255(color), anchor="lm")

    def _triangle(self, cx, cy, down, color):
        s = 4.0
        pts = ([(cx - s, cy - s / 2), (cx + s, cy - s / 2), (cx, cy + s * 0.75)] if down
               else [(cx - s / 2, cy - s), (cx - s / 2, cy + s), (cx + s * 0.75, cy)])
        self.draw.polygon([(self._px(a), self._px(b)) for a, b in pts], fill=_rgb255(color))

    def _chevron(self, x, y, color):
        cy = y + UNIT / 2
        pts = [(x, cy - 2), (x + 4, cy + 2), (x + 8, cy - 2)]
        self.draw.line([(self._px(a), self._px(b)) for a, b in pts], fill=_rgb255(color), width=int(1.5 * self.k),
                       joint="curve")

    def _check(self, x, y, s, color):
        pts = [(x + s * 0.22, y + s * 0.52), (x + s * 0.42, y + s * 0.72), (x + s * 0.78, y + s * 0.3)]
        self.draw.line([(self._px(a), self._px(b)) for a, b in pts], fill=_rgb255(color), width=int(2 * self.k),
                       joint="curve")

    def _icon(self, name, x, y, color):
        _draw_icon(self.draw, name, self._px(x), self._px(y), self._px(ICON), color, self.theme, self.k)

    # -- the whole picture -----------------------------------------------------------------
    def render(self, path=None):
        panels = [p for p in self.tree["panels"] if p.get("poll", True)]
        by_parent: dict = {}
        for p in panels:
            by_parent.setdefault(p.get("parent", ""), []).append(p)
        self._parent_bg = self.theme["panel_back"][:3]
        pw = self.width - TAB_W - 2 * MARGIN
        heights = [self.panel(p, by_parent, MARGIN, 0.0, pw, 0, dry=True) for p in by_parent.get("", [])]
        self.ops = []
        region_h = MARGIN + sum(h + MARGIN for h in heights) + UNIT
        cap_pt = self.pt * 0.82
        config = self.tree.get("context", {}).get("fit_config", "?")
        lines = self._wrap(CAPTION.format(blender=self.tree.get("blender", "?"), config=config),
                           self.width - 2 * PAD, cap_pt)
        cap_h = PAD + len(lines) * UNIT * 0.8 + PAD
        H = region_h + cap_h
        img = self._Image.new("RGB", (self._px(self.width), self._px(H)), _rgb255(self.theme["region_back"]))
        self.draw = self._ImageDraw.Draw(img)
        # the category tab strip: this extension's tab
        tab_x = self.width - TAB_W
        self.draw.rectangle(self._box(tab_x, 0, TAB_W, region_h), fill=_rgb255(self.theme["tab_back"]))
        label = self.tree.get("category", "FZ Fit")
        tab_len = self.fonts.width(label, self.pt) + 2 * TEXT_MARGIN + 8
        self._rounded((tab_x + 2, MARGIN, TAB_W - 2, tab_len), self.theme["tab_active"][:3],
                      self.theme["tab_outline"][:3], 4, (True, False, False, True))
        font = self.fonts.get(self.pt)
        tw = int(font.getlength(label)) + 2
        th = self._px(UNIT)
        strip = self._Image.new("RGB", (tw, th), _rgb255(self.theme["tab_active"]))
        self._ImageDraw.Draw(strip).text((0, th // 2), label, font=font, fill=_rgb255(self.theme["title"]), anchor="lm")
        strip = strip.rotate(-90, expand=True)
        img.paste(strip, (self._px(tab_x + 2 + (TAB_W - 2) / 2) - strip.width // 2,
                          self._px(MARGIN + (tab_len - self.fonts.width(label, self.pt)) / 2)))
        y = MARGIN
        for p in by_parent.get("", []):
            y += self.panel(p, by_parent, MARGIN, y, pw, 0) + MARGIN
        for fn, args in self.ops:
            fn(*args)
        # the caption
        cap_back = _mix(self.theme["region_back"][:3], (0, 0, 0), 0.6)
        self.draw.rectangle(self._box(0, region_h, self.width, cap_h + 1), fill=_rgb255(cap_back))
        cy = region_h + PAD - UNIT * 0.1
        for line in lines:
            self.draw.text((self._px(PAD), self._px(cy + UNIT * 0.4)), line, font=self.fonts.get(cap_pt),
                           fill=_rgb255((0.72, 0.72, 0.72)), anchor="lm")
            cy += UNIT * 0.8
        out = img.resize((self._px(self.width) // SUPERSAMPLE, self._px(H) // SUPERSAMPLE), self._Image.LANCZOS)
        # 256 colours are plenty for flat widgets and antialiased text, and the file is 2.5x smaller
        out = out.quantize(256, method=self._Image.Quantize.MEDIANCUT, dither=self._Image.Dither.NONE)
        if path is not None:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            out.save(path, optimize=True)
        return out.convert("RGB")

    def _wrap(self, text, width, points):
        lines, cur = [], ""
        for word in text.split():
            cand = f"{cur} {word}".strip()
            if self.fonts.width(cand, points) <= width or not cur:
                cur = cand
            else:
                lines.append(cur)
                cur = word
        return lines + ([cur] if cur else [])


def _draw_icon(draw, name, x, y, s, color, theme, k):
    """Stand-ins for Blender's icons (which are compiled into Blender): simple shapes."""
    col = color
    if name.startswith("OUTLINER_OB_"):
        col = theme["icon_object"][:3]
    elif name in ("POINTCLOUD_DATA", "MESH_DATA"):
        col = theme["icon_object_data"][:3]
    elif name == "SCENE_DATA":
        col = theme["icon_scene"][:3]
    elif name == "FILEBROWSER":
        col = theme["icon_folder"][:3]
    c = _rgb255(col)
    lw = max(1, int(round(1.4 * k)))

    def P(u, v):
        return (x + u * s, y + v * s)

    if name == "FILEBROWSER":
        draw.polygon([P(0.08, 0.25), P(0.4, 0.25), P(0.48, 0.35), P(0.92, 0.35), P(0.92, 0.82), P(0.08, 0.82)], fill=c)
    elif name in ("HIDE_OFF", "HIDE_ON"):
        draw.ellipse([P(0.06, 0.28), P(0.94, 0.72)], outline=c, width=lw)
        draw.ellipse([P(0.36, 0.34), P(0.64, 0.66)], fill=c)
        if name == "HIDE_ON":
            draw.line([P(0.15, 0.85), P(0.85, 0.15)], fill=c, width=lw)
    elif name == "ERROR":
        draw.polygon([P(0.5, 0.08), P(0.95, 0.9), P(0.05, 0.9)], fill=(230, 160, 40))
        draw.line([P(0.5, 0.35), P(0.5, 0.65)], fill=(40, 40, 40), width=lw)
        draw.ellipse([P(0.45, 0.72), P(0.55, 0.82)], fill=(40, 40, 40))
    elif name == "INFO":
        draw.ellipse([P(0.08, 0.08), P(0.92, 0.92)], outline=c, width=lw)
        draw.line([P(0.5, 0.42), P(0.5, 0.75)], fill=c, width=lw)
        draw.ellipse([P(0.44, 0.22), P(0.56, 0.34)], fill=c)
    elif name == "PREFERENCES":
        for a in range(8):
            t = a * math.pi / 4
            draw.line([P(0.5 + 0.28 * math.cos(t), 0.5 + 0.28 * math.sin(t)),
                       P(0.5 + 0.44 * math.cos(t), 0.5 + 0.44 * math.sin(t))], fill=c, width=lw * 2)
        draw.ellipse([P(0.2, 0.2), P(0.8, 0.8)], outline=c, width=lw)
    elif name in ("RENDER_STILL", "RENDER_ANIMATION"):
        draw.rounded_rectangle([P(0.06, 0.3), P(0.94, 0.84)], radius=int(0.1 * s), outline=c, width=lw)
        draw.rectangle([P(0.3, 0.18), P(0.62, 0.3)], fill=c)
        draw.ellipse([P(0.34, 0.4), P(0.66, 0.74)], outline=c, width=lw)
    elif name == "EXPORT":
        draw.line([P(0.1, 0.6), P(0.1, 0.9), P(0.9, 0.9), P(0.9, 0.6)], fill=c, width=lw)
        draw.line([P(0.5, 0.1), P(0.5, 0.68)], fill=c, width=lw)
        draw.polygon([P(0.28, 0.32), P(0.72, 0.32), P(0.5, 0.08)], fill=c)
    elif name == "OUTLINER_OB_ARMATURE":
        draw.line([P(0.28, 0.72), P(0.72, 0.28)], fill=c, width=lw * 2)
        for u, v in ((0.22, 0.78), (0.78, 0.22)):
            draw.ellipse([P(u - 0.14, v - 0.14), P(u + 0.14, v + 0.14)], fill=c)
    elif name == "OUTLINER_OB_MESH":
        draw.polygon([P(0.5, 0.1), P(0.92, 0.86), P(0.08, 0.86)], outline=c, width=lw)
        draw.line([P(0.5, 0.1), P(0.5, 0.62), P(0.92, 0.86)], fill=c, width=lw)
        draw.line([P(0.5, 0.62), P(0.08, 0.86)], fill=c, width=lw)
    elif name in ("OUTLINER_OB_POINTCLOUD", "POINTCLOUD_DATA"):
        for u, v in ((0.25, 0.3), (0.62, 0.2), (0.78, 0.58), (0.4, 0.62), (0.2, 0.82), (0.68, 0.86)):
            draw.ellipse([P(u - 0.1, v - 0.1), P(u + 0.1, v + 0.1)], fill=c)
    elif name == "SCENE_DATA":
        draw.polygon([P(0.1, 0.88), P(0.35, 0.25), P(0.6, 0.88)], fill=c)
        draw.ellipse([P(0.52, 0.3), P(0.92, 0.7)], outline=c, width=lw)
    elif name == "SEQUENCE":
        for i, (u0, u1) in enumerate(((0.1, 0.6), (0.3, 0.9), (0.1, 0.75))):
            v = 0.22 + 0.28 * i
            draw.rounded_rectangle([P(u0, v - 0.09), P(u1, v + 0.09)], radius=int(0.05 * s), fill=c)
    elif name == "MOD_MASK":
        draw.ellipse([P(0.1, 0.1), P(0.9, 0.9)], outline=c, width=lw)
        draw.pieslice([P(0.1, 0.1), P(0.9, 0.9)], 90, 270, fill=c)
    elif name == "SORTTIME":
        draw.ellipse([P(0.08, 0.08), P(0.92, 0.92)], outline=c, width=lw)
        draw.line([P(0.5, 0.22), P(0.5, 0.5), P(0.72, 0.62)], fill=c, width=lw)
    else:
        draw.rounded_rectangle([P(0.15, 0.15), P(0.85, 0.85)], radius=int(0.15 * s), outline=c, width=lw)


def render_tree(tree: dict, path=None, scale: float = 2.0, width: float = 300.0):
    """Paint a recorded tree (``record_state``'s output) to a PIL image, saved at ``path``."""
    return PanelPainter(tree, scale=scale, width=width).render(path)


# == the realistic state, in Blender ===============================================================
def _harness():
    tests = str(ROOT / "tests")
    if tests not in sys.path:
        sys.path.insert(0, tests)
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    import blender_harness

    return blender_harness


def record_state(work: Path, fast: bool = False, log=print) -> dict:
    """Register the extension, import and fit a synthetic recording, select the body, record
    every panel. Runs in this process (it imports bpy); unregisters before returning."""
    H = _harness()
    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    os.environ["BLENDER_USER_RESOURCES"] = str(work / "blender_user")  # before bpy is imported
    os.environ.setdefault("FZ_CACHE_DIR", str(Path.home() / ".cache" / "fz_fit"))  # Anny's warm cache
    t0 = time.monotonic()
    timings = {}
    log("building the synthetic recording ...")
    fixture = H.build_fit_fixture(work / "data")
    timings["fixture"] = time.monotonic() - t0

    import bpy  # noqa: I001 - bpy first: it puts Blender's own modules (addon_utils) on the path
    import addon_utils
    from importlib import import_module

    H.register_from_source(bpy, work)
    addon_utils.enable(H.MODULE, default_set=True)
    try:
        scene = bpy.context.scene
        p = scene.fz_fit
        p.data_root, p.recording, p.frames, p.method = fixture["root"], fixture["recording"], "0:2", "ours"
        p.overrides = "; ".join(H.FAST_OVERRIDES) if fast else ""
        calls = {}
        for name, op in (("import_scene", bpy.ops.fz.import_scene), ("import_frame", bpy.ops.fz.import_frame),
                         ("fit_sequence", bpy.ops.fz.fit_sequence)):
            t = time.monotonic()
            log(f"{name} ...")
            calls[name] = H.call_operator(op)
            timings[name] = time.monotonic() - t
            if calls[name]["error"]:
                raise RuntimeError(f"{name}: {calls[name]['error']}")
        if fast:
            p.overrides = ""  # the picture shows the settings a user starts from
        scene.frame_set(1)
        body = bpy.context.active_object
        panels_mod = import_module(f"{H.MODULE}.fz_blender_addon.panels")
        t = time.monotonic()
        panels = record_panels(bpy, panels_mod.CLASSES)
        timings["record"] = time.monotonic() - t
        ours = sorted(n for n in dir(bpy.types) if n.startswith("FZ_PT_"))
        return {"blender": bpy.app.version_string, "category": panels_mod.CATEGORY, "panels": panels,
                "registered_panels": ours, "theme": theme_colors(bpy),
                "context": {"active_object": body.name if body else None, "frame_current": scene.frame_current,
                            "fit_config": "the tests' quick" if fast else "the default"},
                "fixture": fixture, "calls": calls, "timings": timings}
    finally:
        addon_utils.disable(H.MODULE, default_set=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(ROOT / "docs" / "panel.png"), help="PNG to write (default: docs/panel.png)")
    ap.add_argument("--tree", default=None, help="also write the recorded layout tree (JSON) here")
    ap.add_argument("--from-tree", default=None, help="render this recorded tree instead of recording (no bpy)")
    ap.add_argument("--work", default=None, help="working folder (data, Blender user folder); default: a temporary one")
    ap.add_argument("--fast", action="store_true", help="fit with the tests' quick config (for the tests)")
    ap.add_argument("--scale", type=float, default=2.0, help="pixels per logical pixel (default: 2)")
    ap.add_argument("--width", type=float, default=300.0, help="sidebar width in logical pixels (default: 300)")
    args = ap.parse_args(argv)
    if args.from_tree:
        tree = json.loads(Path(args.from_tree).read_text())
    else:
        work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="fz_panel_"))
        try:
            tree = record_state(work, fast=args.fast, log=lambda m: print(m, file=sys.stderr, flush=True))
        finally:
            if not args.work:
                shutil.rmtree(work, ignore_errors=True)
        if args.tree:
            Path(args.tree).parent.mkdir(parents=True, exist_ok=True)
            Path(args.tree).write_text(json.dumps(tree, indent=1))
    errors = [p["idname"] for p in tree["panels"] if p.get("error")]
    img = render_tree(tree, args.out, scale=args.scale, width=args.width)
    print(f"{args.out}: {img.size[0]} x {img.size[1]}", flush=True)
    if errors:
        print(f"error: draw() failed in {', '.join(errors)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
