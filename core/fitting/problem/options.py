"""The fit's options: one dataclass, the single source of their defaults, ranges, units and help.

The CLI's flags (:func:`add_arguments`, :func:`from_arguments`), the Blender scene properties
and the ``bpy.ops.momo_prt.fit(...)`` properties (``blender/props.py``) are all derived from
:data:`OPTION_SPECS`, so ``cli.py fit`` and the Fit button run the same fit on the same inputs.
Booleans become ``--name`` / ``--no-name`` flags.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
from dataclasses import dataclass, field

from ...errors import MomoError


def _opt(default, label, help, *, minimum=None, maximum=None, soft_max=None, unit="", optional=False):
    return field(default=default, metadata={"label": label, "help": help, "min": minimum, "max": maximum,
                                             "soft_max": soft_max, "unit": unit, "optional": optional})


# While sampling, the image counts as this many independent pixels (temperature = image pixels /
# this): chosen with bench/calibration.py, where it brings the 2σ band's mean coverage of the true
# surface of synthetic fits closest to nominal (docs/results.md, Uncertainty).
SAMPLE_EFFECTIVE_PIXELS = 8.0

# The image chain's default length: the reference's 10,000 iterations alone; after the mode
# finder 2,000 reach the same image error as 10,000 (bench/mode_finder.py, docs/results.md), and
# for one photo 500 as good as 2,000 (real photos, the likeness set; docs/results.md, "The camera
# on real photos") — a joint fit's photos with 500 each were not (one person 0.65 mm worse).
ITERATIONS_ALONE = 10000
ITERATIONS_AFTER_MODE = 2000
ITERATIONS_AFTER_MODE_ONE_PHOTO = 500
# Expression components fitted by default of a PCA expression model (BFM 2017's are ordered by
# variance; a blendshape model's are not ordered, so all of them are fitted)
PCA_EXPRESSIONS = 5


@dataclass(frozen=True)
class FitOptions:
    """Options of one fit (scalismo-faces' standard fit, the tutorial's settings by default)."""

    iterations: int | None = _opt(None, "Iterations",
                                  f"image-chain Metropolis-Hastings iterations (per photo); none: {ITERATIONS_ALONE:,}, "
                                  f"or after the mode finder {ITERATIONS_AFTER_MODE_ONE_PHOTO:,} for one photo and "
                                  f"{ITERATIONS_AFTER_MODE:,} a photo for several", minimum=0, soft_max=50000,
                                  optional=True)
    landmark_iterations: int = _opt(1000, "Landmark iterations",
                                    "landmark-only chain after the pose initialisation (pose proposals)",
                                    minimum=0, soft_max=10000)
    with_pose_initialization: bool = _opt(True, "Pose initialisation",
                                          "estimate pose, distance and shape from the landmarks first "
                                          "(off: start from the initial parameters)")
    exposure_prior: bool = _opt(True, "Exposure prior",
                                "a prior on the SH light's overall intensity (exposure — the irradiance facing the camera — N(1, 0.3²), its tint N(0, 0.1²)), so "
                                "that the skin's brightness comes from the photo, not from the colour model's "
                                "mean; off: no light prior (the reference's)")
    physical_light: bool = _opt(True, "Physical light",
                                "keep the SH light to what a real scene can give — a radiance that is nowhere "
                                "negative (its moment matrix positive semi-definite: e.g. no light falls off "
                                "across the face faster than a single distant lamp); off: any coefficients (the "
                                "reference's), under which hair and background in the face region are explained "
                                "by a light no scene has")
    render_parts: bool = _opt(True, "Eyes and mouth",
                              "render the model's eyeballs, eye sockets, teeth and mouth interior with the face "
                              "(ICT-FaceKit's parts, fixed colours; local fits): the eye openings and an open "
                              "mouth are explained, not holes the eyelids and lips are pulled over; off: the face "
                              "region alone")
    segmentation: bool = _opt(False, "Occlusion segmentation",
                              "segment each photo into face and what no model explains (hair, glasses, hands, "
                              "beards; Egger et al. 2018) as the fit goes: those pixels leave the image "
                              "likelihood and the light; written as segmentation.png")
    image_evidence: bool = _opt(True, "Image evidence",
                                "count the photo's pixels for the shape, expression, pose and camera at the "
                                "evidence they hold: the residual beyond the pixel σ (its robust RMS r per "
                                "channel) errs together over A pixels, so those moves see the image term divided "
                                "by T = 1 + (r²/σ² − 1)·A, at least 1, estimated at the chain's best every 1,000 "
                                "iterations; albedo and light see every pixel. On a real photo T is thousands and "
                                "the landmarks keep the face's shape; where the residual is within σ (a face the "
                                "model explains) T is 1 and the fit is the reference's. Off: every pixel "
                                "independent evidence for everything")
    with_shl_optimizer: bool = _opt(True, "SH light optimiser",
                                    "least-squares SH light at the start and as a proposal")
    adapt_distance: bool = _opt(True, "Fit distance", "also fit the distance to the camera")
    with_focal_length: bool = _opt(True, "Fit focal length", "also fit the focal length")
    n_shape: int = _opt(50, "Shape components", "shape components fitted (at most the model's)",
                        minimum=1, maximum=500)
    n_color: int = _opt(30, "Colour components", "colour components fitted (at most the model's)",
                        minimum=1, maximum=500)
    n_expression: int | None = _opt(None, "Expression components",
                                    f"expression components fitted (at most the model's; a model without an "
                                    f"expression model: none, with a note); none: {PCA_EXPRESSIONS} of a PCA "
                                    f"expression model, every blendshape of a blendshape model (ICT's 53 ARKit "
                                    f"shapes)", minimum=0, maximum=500, optional=True)
    pixel_sdev: float = _opt(0.043, "Pixel σ", "pixel colour standard deviation (colour values in [0, 1])",
                             minimum=1e-4, maximum=1.0)
    lm_sdev: float = _opt(2.0, "Landmark σ", "landmark position standard deviation", minimum=0.01,
                          maximum=100.0, unit="px")
    dense_lm_sdev: float = _opt(6.0, "Dense landmark σ",
                                "position standard deviation of the detector's dense face-mesh points "
                                "(mediapipe.NNN, for models that have their correspondence): hundreds of points "
                                "whose errors are correlated count less each", minimum=0.01, maximum=100.0,
                                unit="px")
    contour: bool = _opt(True, "Sliding outline",
                         "fit the detector's face outline (mediapipe.NNN of the jaw, chin and cheeks, for "
                         "models that have it) to the model's silhouette, each point free to slide along it; "
                         "off: the outline's points are not used")
    fit_size: int | None = _opt(256, "Fitting size",
                                "photos larger than this (longer side) are fitted on a square crop around the "
                                "landmarks, scaled to this size; results are for the whole photo; none: the "
                                "photo as it is", minimum=16, maximum=4096, unit="px", optional=True)
    mode_finder: bool | None = _opt(None, "Mode finder",
                                    "before the image chain, search the posterior's mode by Levenberg–Marquardt on "
                                    "the fit's own objective (analytic Jacobians), and polish the chain's best after "
                                    "it; off: the reference's chain alone; none (auto): on where the image evidence "
                                    "is (a photo's pixels then hold the geometry only as far as the model explains "
                                    "them) and for several photos, off otherwise", optional=True)
    mode_finder_iterations: int = _opt(40, "Mode-finder iterations",
                                       "at most this many Levenberg–Marquardt iterations per start", minimum=1,
                                       maximum=1000)
    mode_finder_sharpen: bool = _opt(True, "Sharpen mode",
                                     "after the mode finder's search, search again with the pixel σ set to "
                                     "how well the mode explains the photo (its RMS colour residual), while that "
                                     "is well below the pixel σ: the shape the photo pins down; the chain keeps "
                                     "the pixel σ")
    mode_finder_starts: int = _opt(2, "Mode-finder starts",
                                   "starts of the mode finder, the highest posterior kept: 1 the landmark chain's "
                                   "best state, 2 also the pose initialisation's, 3 and 4 also the first moved along "
                                   "the distance–focal-length ridge (× 0.8, × 1.25)", minimum=1, maximum=4)
    mode_finder_hold_distance: bool = _opt(False, "Hold distance in the mode finder",
                                           "the mode finder holds the camera distance and focal length where the "
                                           "landmarks put them (the chain still moves them): out of model, a face "
                                           "larger and further away can explain the photo's pixels better than "
                                           "the person's size at the right distance (docs/results.md, Occlusions)")
    mode_finder_focal_sdev: float | None = _opt(0.25, "Mode-finder focal σ",
                                                "where the model does not explain the photo (image temperature above 1), "
                                                "the mode finder's prior on the focal length: log-normal around where the "
                                                "landmark stage put it, of this σ in log focal length (0.25: a factor 1.28 "
                                                "either way); none: no prior (a photo hardly tells a longer lens from a "
                                                "further camera, and the pixels the model cannot explain beside the face "
                                                "otherwise walk the search to a fisheye camera and a long, narrow head)",
                                                minimum=0.001, maximum=10.0, optional=True)
    mode_finder_coarse: bool = _opt(False, "Coarse to fine",
                                    "the mode finder searches from its starts at half the fitting image's size "
                                    "first (each pixel a quarter of the cost), then at full size from the best "
                                    "(fitting images of 96 px and more); faster, but on real photos it can end in "
                                    "another mode (docs/results.md, Speed on real models)")
    seed: int = _opt(0, "Seed", "random seed of the fit (same seed and inputs: the same fit)", minimum=0)
    robust_light: float | None = _opt(None, "Robust light",
                                      "fraction of worst-fitting pixels the light solver drops (hair, "
                                      "background in the face region); none: all pixels",
                                      minimum=0.0, maximum=0.9, optional=True)
    samples: int = _opt(0, "Posterior samples",
                        "after the fit, keep this many states of the image chain, run on at the sampling "
                        "temperature, for the uncertainty (samples.h5, uncertainty.png); 0: none",
                        minimum=0, maximum=100000, soft_max=1000)
    sample_every: int = _opt(20, "Sample every", "image-chain iterations between kept samples", minimum=1,
                             maximum=10000)
    sample_burn_in: int = _opt(2000, "Sampling burn-in",
                               "iterations at the sampling temperature before the first kept sample (the "
                               "proposals adapt during it)", minimum=0,
                               maximum=1000000)
    sample_effective_pixels: float | None = _opt(
        SAMPLE_EFFECTIVE_PIXELS, "Effective pixels",
        "while sampling, the image counts as this many independent pixels: its log-likelihood is divided by "
        "T = image pixels / this (the independent-pixel likelihood counts thousands of correlated pixels as "
        "independent and makes the raw posterior far too narrow); none: the raw likelihood (T = 1); the default "
        "is calibrated on synthetic targets (docs/results.md, Uncertainty)", minimum=0.01, maximum=1e8, optional=True)
    reference_bugs: bool = _opt(False, "Reference deviations",
                                "reproduce scalismo-faces' known deviations (pixel normaliser, discarded "
                                "colour proposals, missing proposal Jacobians)")


    @property
    def chain_iterations(self) -> int:
        """The image chain's iterations (per photo): ``iterations``, or by default 10,000 (2,000
        after the mode finder; :meth:`resolved` sets one photo's 500). Of resolved options; auto
        counts as off."""
        if self.iterations is not None:
            return self.iterations
        return ITERATIONS_AFTER_MODE if self.mode_finder else ITERATIONS_ALONE

    def resolved(self, photos: int) -> "FitOptions":
        """The options a fit of ``photos`` photos runs with — the one place where what "auto"
        means is decided: the mode finder (``mode_finder`` None) on with ``image_evidence`` and
        for several photos; off for one photo with every pixel independent (the reference's chain:
        the mode of that likelihood is not the person on a real photo). Measured on real photos,
        the likeness set and in model: docs/results.md, "The mode finder on the image's evidence".
        And the image chain's length where ``iterations`` is none: after the mode finder
        ``ITERATIONS_AFTER_MODE_ONE_PHOTO`` for one photo (:attr:`chain_iterations` otherwise)."""
        o = self if self.mode_finder is not None else dataclasses.replace(
            self, mode_finder=photos > 1 or self.image_evidence)
        if o.iterations is None and o.mode_finder and photos == 1:
            o = dataclasses.replace(o, iterations=ITERATIONS_AFTER_MODE_ONE_PHOTO)
        return o


@dataclass(frozen=True)
class OptionSpec:
    name: str
    type: type            # bool, int or float
    default: object
    label: str
    help: str
    minimum: float | None
    maximum: float | None
    soft_max: float | None
    unit: str             # "" or "px"
    optional: bool        # None allowed (Blender: 0 means none)

    @property
    def none_value(self):
        """What stands for none where a number must be given (Blender): 0, or −1 for an optional
        count whose 0 means something (iterations); a switch's none is None (Blender: "AUTO")."""
        if self.type is bool:
            return None
        return -1 if self.type is int and self.minimum == 0 else 0

    @property
    def flag(self) -> str:
        return "--" + CLI_NAMES.get(self.name, self.name).replace("_", "-")


# CLI flag names that differ from the field names (the flags users know)
CLI_NAMES = {"with_pose_initialization": "pose_init", "with_shl_optimizer": "shl_optimizer",
             "with_focal_length": "focal_length", "n_shape": "shape_components", "n_color": "color_components",
             "n_expression": "expression_components"}


def _spec(f) -> OptionSpec:
    kind = {"int": int, "bool": bool, "float": float, "float | None": float, "int | None": int,
            "bool | None": bool}[str(f.type)]
    m = f.metadata
    return OptionSpec(f.name, kind, f.default, m["label"], m["help"], m["min"], m["max"], m["soft_max"],
                      m["unit"], m["optional"])


OPTION_SPECS = tuple(_spec(f) for f in dataclasses.fields(FitOptions))


def _help(spec: OptionSpec) -> str:
    unit = f" {spec.unit}" if spec.unit else ""
    if spec.type is bool:
        return f"{spec.help} (default: {'auto' if spec.default is None else 'on' if spec.default else 'off'})"
    return f"{spec.help} (default {spec.default if spec.default is not None else 'none'}{unit})"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add one flag per option (booleans as --x / --no-x) to an argparse parser."""
    for spec in OPTION_SPECS:
        dest = "opt_" + spec.name
        if spec.type is bool:
            parser.add_argument(spec.flag, dest=dest, action=argparse.BooleanOptionalAction, default=spec.default,
                                help=_help(spec))   # an optional switch: neither flag given is none (auto)
        else:
            parser.add_argument(spec.flag, dest=dest, type=spec.type, default=spec.default, help=_help(spec),
                                metavar="PX" if spec.unit == "px" else spec.type.__name__.upper())


def from_arguments(args: argparse.Namespace) -> FitOptions:
    return from_values({s.name: getattr(args, "opt_" + s.name) for s in OPTION_SPECS})


def from_values(values: dict) -> FitOptions:
    """FitOptions from plain values (e.g. Blender properties), checked against the ranges; an
    optional option's ``none_value`` (or None) means none."""
    out = {}
    for spec in OPTION_SPECS:
        if spec.name not in values:
            continue
        v = values[spec.name]
        if spec.optional and (v is None or v == spec.none_value):
            out[spec.name] = None
            continue
        v = spec.type(v)
        if spec.type is float and not math.isfinite(v):
            raise MomoError(f"fit option {spec.name} = {v} is not a finite number")
        if spec.type is not bool and ((spec.minimum is not None and v < spec.minimum)
                                      or (spec.maximum is not None and v > spec.maximum)):
            raise MomoError(f"fit option {spec.name} = {v} is outside [{spec.minimum}, {spec.maximum}]")
        out[spec.name] = v
    return FitOptions(**out)


def as_dict(options: FitOptions) -> dict:
    return {s.name: getattr(options, s.name) for s in OPTION_SPECS}
