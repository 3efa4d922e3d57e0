"""How sure a fit is: summaries of the posterior samples (:mod:`.posterior`: spreads in the
placed and model frames, calibration, the uncertainty files) and the Laplace approximation at
given parameters (:mod:`.laplace`), an independent check of the sampler."""
