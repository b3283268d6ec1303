"""A stand-in for ``bpy.types.UILayout`` that records what a panel's ``draw()`` asks for.

Blender's bpy module has no window, so the tests cannot look at the sidebar. Instead they run
each panel's ``poll()`` / ``draw_header()`` / ``draw()`` with ``RecordingLayout`` and check the
recorded tree: every property a panel shows exists in the RNA, every operator button names a
registered operator, and the labels show the fit's values (``blender_harness.py``).
"""
from __future__ import annotations

import traceback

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
        except Exception:  # noqa: BLE001 - recorded; the other panels are still drawn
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

