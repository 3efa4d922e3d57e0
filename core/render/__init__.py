"""Rendering as scalismo-faces does it: render parameters, the projection pipeline, spherical
harmonics, the rasterizer, the local and PRT renderers, and the per-vertex shading
decomposition that *Inspect* shows (:mod:`.shading_modes`)."""
