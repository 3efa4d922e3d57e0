"""What a fit is made of, as files and values: :class:`FitInputs`.

It is what every way into a fit holds — the CLI's arguments, the Fit operator's settings, the
worker's job, the record stored on a fitted face (``Object.momo_prt.fit_inputs``, its JSON) —
and :meth:`.setup.FitSetup.from_inputs` builds the fit from it. Paths are absolute or as the
caller gave them; ``landmarks`` is a TLMS 2D path or the points themselves
(``(name, (x, y), visible)``, window pixels: x right, y down, pixel i sampled at coordinate i).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, replace

from ...files.landmarks import TLMSLandmark, read_tlms
from .options import FitOptions, as_dict, from_values


@dataclass(frozen=True)
class FitInputs:
    model: str                          # Morphable Model HDF5 (for a PRT fit: the deluminated model)
    image: str                          # the photo ("" for a target given as an array, e.g. rendered)
    landmarks: object                   # TLMS 2D path, or a tuple of (name, (x, y), visible)
    options: FitOptions = FitOptions()
    transfer_model: str | None = None   # transfer model HDF5: a PRT fit; None: the local model
    init: str | None = None             # initial render parameters (.rps); None: the default square

    def __post_init__(self):
        if not isinstance(self.landmarks, str):
            object.__setattr__(self, "landmarks", tuple((str(n), (float(p[0]), float(p[1])), bool(v))
                                                        for n, p, v in self.landmarks))

    def with_options(self, options: FitOptions) -> FitInputs:
        return replace(self, options=options)

    def with_landmarks(self, landmarks) -> FitInputs:
        """The same inputs with these landmarks (TLMSLandmark or (name, (x, y), visible) items)."""
        return replace(self, landmarks=[(lm.name, lm.point[:2], lm.visible) if isinstance(lm, TLMSLandmark) else lm
                                        for lm in landmarks])

    def read_landmarks(self) -> list:
        """The target landmarks as TLMSLandmark (the TLMS file read, if a path)."""
        if isinstance(self.landmarks, str):
            return read_tlms(self.landmarks, 2)
        return [TLMSLandmark(n, p, v) for n, p, v in self.landmarks]

    def as_dict(self) -> dict:
        """Plain data (JSON-ready): options as :func:`.options.as_dict` gives them."""
        landmarks = self.landmarks if isinstance(self.landmarks, str) else [[n, list(p), v]
                                                                            for n, p, v in self.landmarks]
        return {"model": self.model, "image": self.image, "landmarks": landmarks, "options": as_dict(self.options),
                "transfer_model": self.transfer_model, "init": self.init}

    def to_json(self) -> str:
        return json.dumps(self.as_dict())

    @classmethod
    def from_dict(cls, d: dict) -> FitInputs:
        """From :meth:`as_dict`'s layout; options missing from it take their defaults."""
        return cls(d["model"], d["image"], d["landmarks"], from_values(d.get("options", {})),
                   d.get("transfer_model") or None, d.get("init") or None)

    @classmethod
    def from_json(cls, text: str) -> FitInputs:
        return cls.from_dict(json.loads(text))
