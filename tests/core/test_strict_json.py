"""Every JSON the project writes parses with a strict parser: a result that is not finite is
refused with one line naming the file and the field; a photo too small to fit is refused first."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from momo_prt.core.errors import MomoError
from momo_prt.core.files import strict_json


def strict_loads(text):
    def refuse(name):
        raise ValueError(f"not JSON: {name}")
    return json.loads(text, parse_constant=refuse)


def test_finite_documents_are_written_and_parse_strictly(tmp_path):
    doc = {"a": 1.5, "b": [1, 2.0, {"c": -0.0}], "d": None, "e": "NaN"}
    strict_json.write(tmp_path / "x.json", doc)
    assert strict_loads((tmp_path / "x.json").read_text()) == doc


@pytest.mark.parametrize("doc, where", [({"avgImageError": math.nan}, "avgImageError"),
                                        ({"photos": [{"e": 1.0}, {"e": math.inf}]}, "photos[1].e"),
                                        ([0.0, -math.inf], "[1]")])
def test_a_value_that_is_not_finite_is_named_and_nothing_is_written(tmp_path, doc, where):
    import re
    with pytest.raises(MomoError, match=rf"summary.json: {re.escape(where)}: not a finite"):
        strict_json.write(tmp_path / "summary.json", doc)
    assert not (tmp_path / "summary.json").exists()


def test_a_photo_too_small_to_fit_is_refused_naming_it(fake_ao):
    from momo_prt.core.fitting.problem.inputs import FitInputs
    from momo_prt.core.fitting.problem.options import FitOptions
    from momo_prt.core.fitting.problem.setup import FitSetup
    from momo_prt.core.synthetic import synthesize
    model = synthesize("low", 0, fake_ao).face
    inputs = FitInputs("face.h5", "tiny.png", [("center.nose.tip", (0.5, 0.5), True)], FitOptions())
    with pytest.raises(MomoError, match=r"tiny.png: 1×1 pixels; a fit needs at least 16×16"):
        FitSetup.from_inputs(inputs, target=np.zeros((1, 1, 3)), read_model=lambda path: model)
    with pytest.raises(MomoError, match=r"target image is 15×40 pixels"):
        FitSetup(model, np.zeros((40, 15, 3)), ())
