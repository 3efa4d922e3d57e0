"""Morphable Models: the PCA model maths (:mod:`.morphable`), triangle-mesh helpers
(:mod:`.mesh`) and the built-in synthetic face (:mod:`.synthetic`)."""
