"""Bad input named in one line (issue: outputs as one set, bad input): non-finite options and
numbers, render parameters with bad numbers or deep JSON, landmark names given twice, a landmark
far outside the photo."""
from __future__ import annotations

import json

import pytest


def test_non_finite_numbers_are_refused_with_their_name():
    import argparse
    from momo_prt.commands.common import floats
    from momo_prt.core.errors import MomoError
    from momo_prt.core.fitting.options import from_values
    with pytest.raises(MomoError, match="fit option pixel_sdev = nan is not a finite number"):
        from_values({"pixel_sdev": float("nan")})
    with pytest.raises(MomoError, match="lm_sdev = inf is not a finite number"):
        from_values({"lm_sdev": float("inf")})
    with pytest.raises(argparse.ArgumentTypeError, match="expected finite numbers, got 'nan,1'"):
        floats("nan,1")


def test_render_parameters_with_bad_numbers_name_the_field(tmp_path):
    import copy
    from momo_prt.core.errors import MomoError
    from momo_prt.core.files.params_io import read_rps, to_json
    from momo_prt.core.render.params import RenderParameter
    good = to_json(RenderParameter.default_square())
    for edit, field in ((lambda d: d["camera"].__setitem__("near", 0), "camera.near: must be > 0"),
                        (lambda d: d["pose"].__setitem__("roll", float("nan")), "pose.roll"),
                        (lambda d: d["camera"].__setitem__("focalLength", float("inf")), "camera.focalLength")):
        d = copy.deepcopy(good)
        edit(d)
        path = tmp_path / "p.rps"
        path.write_text(json.dumps(d))                   # json writes NaN / Infinity tokens, as a hand edit might
        with pytest.raises(MomoError, match=field):
            read_rps(path)
    (tmp_path / "deep.rps").write_text("[" * 100000 + "]" * 100000)
    with pytest.raises(MomoError, match="deep.rps: JSON nested too deeply"):
        read_rps(tmp_path / "deep.rps")


def test_landmarks_duplicates_and_an_outlier_outside_the_photo(fake_ao):
    import numpy as np
    from momo_prt.core.errors import LandmarkFileError, MomoError
    from momo_prt.core.files.landmarks import TLMSLandmark, parse_tlms
    from momo_prt.core.fitting.options import FitOptions
    from momo_prt.core.fitting.setup import FitSetup
    from momo_prt.core.model.synthetic import photo_target, synthesize
    with pytest.raises(LandmarkFileError, match=r"a.tlms:3: landmark 'x' is given twice \(first on line 1\)"):
        parse_tlms("x 1 1 2\ny 1 3 4\nx 1 5 6\n", 2, "a.tlms")
    model = synthesize("low", 0, fake_ao).face
    img, lms, truth = photo_target(model, 160, 5)
    big = np.zeros((800, 800, 4))
    big[:160, :160] = img                              # a photo larger than the fitting size: cropped
    bad = [TLMSLandmark(lms[0].name, (-3000.0, 10.0), True)] + list(lms[1:])
    setup = FitSetup(model, big, bad, FitOptions(fit_size=128))
    names, _, notes = setup.landmark_data
    assert lms[0].name not in names and len(names) == len(lms) - 1          # the outlier skipped …
    assert any("outside the image" in n and lms[0].name in n for n in notes)
    assert setup.crop.scale > 0.2                       # … and the crop is still around the face
    few = [TLMSLandmark(l.name, (-3000.0, 5.0), True) for l in lms[:-2]] + list(lms[-2:])
    with pytest.raises(MomoError, match="only 2 usable target landmarks .*; .* outside the image were skipped"):
        FitSetup(model, img, few, FitOptions()).landmark_data
