"""Self-shadowing by precomputed radiance transfer: the transfer maths, occlusion rays (and
Embree), the linear transfer model over shape and expression, and the deluminated colour model."""
