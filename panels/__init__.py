"""Sidebar panels (draw only)."""
from . import model_panel, prt_panel

classes = model_panel.classes + prt_panel.classes
