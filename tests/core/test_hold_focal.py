"""The mode finder's focal length held where the model does not explain the photo
(``mode_finder_hold_focal``, core/fitting/mode/photo_system.py)."""
from __future__ import annotations

import numpy as np

from cli import load_package

load_package()
from momo_prt.core.render.params import RenderParameter  # noqa: E402


def test_the_mode_finder_can_hold_the_focal_length_where_the_model_does_not_explain_the_photo():
    """PhotoSystem's layout: the focal length moves at T = 1 and, by default, at T > 1; with
    ``mode_finder_hold_focal`` it is held at T > 1 only."""
    from momo_prt.core.fitting.mode.photo_system import PhotoSystem
    from momo_prt.core.fitting.problem.options import FitOptions
    from momo_prt.core.fitting.problem.setup import FitSetup
    from momo_prt.core.fitting.problem.terms import PhotoTerms
    from momo_prt.core.synthetic import synthesize
    from momo_prt.core.render.renderer import MoMoRenderer
    from momo_prt.core.render.params import ImageSize
    face = synthesize("low", 0, lambda p, t, n: np.ones(len(p))).face
    truth = RenderParameter.default_square().with_image_size(ImageSize(64, 64))
    r = MoMoRenderer(face)
    img = r.render(truth)
    lms = r.render_landmarks(truth)
    for hold in (False, True):
        setup = FitSetup(face, img, lms, FitOptions(n_shape=3, n_color=3, n_expression=0, mode_finder_hold_focal=hold))
        terms = PhotoTerms(setup)
        p = setup.initial_parameters
        assert PhotoSystem(terms, 1.0).blocks(p).fit_focal
        assert PhotoSystem(terms, 50.0).blocks(p).fit_focal != hold
