"""Sidebar panels (draw only)."""
from . import model_panel

classes = model_panel.classes
