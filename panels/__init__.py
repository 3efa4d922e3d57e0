"""Sidebar panels (draw only)."""
from . import fit_panel, model_panel, prt_panel

classes = model_panel.classes + prt_panel.classes + fit_panel.classes
