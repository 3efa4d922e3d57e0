"""Every panel's draw() in every state, against a layout that checks what it names.

The real UI test only sees the panels that are open by default; the closed sub-panels
(Self-shadowing, Options, Inspect, Experiments) draw only when a user opens them. Here each
draw runs with a stand-in layout that fails on a property the data does not have, an
unknown operator or operator property, or an unknown icon.
"""
import bpy
import pytest

import momo_prt
from momo_prt.panels import classes as PANELS

ICONS = set(bpy.types.UILayout.bl_rna.functions["label"].parameters["icon"].enum_items.keys())


class _OperatorProps:
    def __init__(self, idname):
        module, name = idname.split(".")
        try:
            rna = getattr(getattr(bpy.ops, module), name).get_rna_type()
        except (AttributeError, KeyError):
            raise AssertionError(f"unknown operator {idname!r}") from None
        object.__setattr__(self, "_rna", rna)

    def __setattr__(self, key, value):
        assert key in self._rna.properties, f"operator {self._rna.identifier} has no property {key!r}"
        object.__setattr__(self, key, value)


class CheckingLayout:
    """Stands in for ``bpy.types.UILayout``; records what was drawn."""

    def __init__(self, drawn):
        self.drawn = drawn
        self.enabled = self.active = self.alert = True
        self.scale_x = self.scale_y = 1.0

    def _child(self, *args, **kwargs):
        return CheckingLayout(self.drawn)

    row = column = box = split = column_flow = grid_flow = _child

    def _icon(self, icon):
        assert icon in ICONS, f"unknown icon {icon!r}"

    def label(self, text="", icon="NONE", **kwargs):
        self._icon(icon)
        self.drawn.append(("label", text))

    def prop(self, data, name, text=None, icon="NONE", **kwargs):
        self._icon(icon)
        assert name in data.bl_rna.properties, f"{data.bl_rna.identifier} has no property {name!r}"
        getattr(data, name)
        self.drawn.append(("prop", name))

    def operator(self, idname, text=None, icon="NONE", **kwargs):
        self._icon(icon)
        props = _OperatorProps(idname)
        self.drawn.append(("operator", idname))
        return props

    def progress(self, factor=0.0, text="", **kwargs):
        assert 0.0 <= factor <= 1.0
        self.drawn.append(("progress", text))

    def separator(self, **kwargs):
        pass


class _Self:
    def __init__(self, cls, layout):
        self._cls, self.layout = cls, layout

    def __getattr__(self, name):
        return getattr(self._cls, name)


def _draw_all(context):
    drawn = {}
    for cls in PANELS:
        if hasattr(cls, "poll") and not cls.poll(context):
            continue
        out = []
        cls.draw(_Self(cls, CheckingLayout(out)), context)
        drawn[cls.bl_idname] = out
    return drawn


def _states(face_path, expression_model):
    s = bpy.context.scene.momo_prt
    yield "empty scene"
    bpy.ops.momo_prt.import_model(filepath=str(expression_model))
    yield "a model with expressions"
    bpy.ops.momo_prt.import_model(filepath=str(face_path))
    yield "face"
    s.prt_backend = "CYCLES"
    s.fit_use_prt = True
    yield "cycles backend, PRT fit without models"
    s.transfer_model_path = s.deluminated_model_path = str(face_path)
    s.fit_image = s.fit_landmarks = str(face_path)
    s.experiment_report = str(face_path)
    bpy.context.active_object.momo_prt.fit_rps = "{}"
    yield "everything set, a fit result"
    s.fit_photos.add().image = str(face_path)
    s.fit_photos.add().points = '[["center.nose.tip", [10.0, 12.0], true]]'
    yield "more photos, one with its landmarks placed on it"
    st = bpy.context.window_manager.momo_prt
    st.is_running, st.progress, st.status_text = True, 0.4, "fitting"
    yield "a job running"
    st.is_running = False
    s.prt_backend = "BVH"
    bpy.ops.object.select_all(action="DESELECT")
    bpy.context.view_layer.objects.active = None
    yield "nothing active"


def test_every_panel_draws_in_every_state(synthetic_low, scalismo_data):
    seen = {}
    for state in _states(synthetic_low["face"], scalismo_data / "random-momo.h5"):
        try:
            drawn = _draw_all(bpy.context)
        except AssertionError as e:
            pytest.fail(f"{state}: {e}")
        for panel, items in drawn.items():
            seen.setdefault(panel, set()).update(items)
    assert {cls.bl_idname for cls in PANELS} <= set(seen), set(c.bl_idname for c in PANELS) - set(seen)
    shadowing = seen["MOMO_PRT_PT_shadowing"]
    assert ("prop", "prt_ray_method") in shadowing and ("prop", "prt_device") in shadowing
    assert ("operator", "momo_prt.build_transfer_model") in shadowing
    assert ("progress", "40 %") in seen["MOMO_PRT_PT_fit"] or ("prop", "progress") in seen["MOMO_PRT_PT_fit"]
    assert ("operator", "momo_prt.inspect") in seen["MOMO_PRT_PT_inspect"]
    assert ("operator", "momo_prt.photo_edit") in seen["MOMO_PRT_PT_fit"]


def test_the_checking_layout_catches_a_wrong_name():
    layout = CheckingLayout([])
    with pytest.raises(AssertionError, match="no property"):
        layout.prop(bpy.context.scene.momo_prt, "prt_no_such_setting")
    with pytest.raises(AssertionError, match="unknown operator"):
        layout.operator("momo_prt.no_such_operator")
    with pytest.raises(AssertionError, match="icon"):
        layout.label(text="x", icon="NO_SUCH_ICON")
    with pytest.raises(AssertionError, match="no property"):
        layout.operator("momo_prt.inspect").no_such_property = 1
    assert momo_prt.panels.classes
