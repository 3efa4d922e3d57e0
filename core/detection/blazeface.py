"""Face boxes with MediaPipe's short-range face detector (BlazeFace, 128×128 input).

Pre- and post-processing follow MediaPipe's ``face_detection_short_range`` graph: the photo is
letterboxed (aspect kept, black borders) into 128×128 with values in [−1, 1]; 896 SSD anchors
(strides 8, 16, 16, 16; two anchors per cell and layer, fixed size); box centre/size and six
keypoints are offsets from the anchor in units of 1/128; scores are sigmoid(clip(raw, ±100));
boxes above 0.5 are merged by weighted non-maximum suppression (IoU > 0.3, score-weighted mean).
Keypoints, in the subject's terms: 0 right eye, 1 left eye, 2 nose tip, 3 mouth centre,
4 right ear tragion, 5 left ear tragion.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import crops

INPUT = 128
MIN_SCORE = 0.5
NMS_IOU = 0.3


@dataclass(frozen=True)
class FaceBox:
    """A detected face: score in (0, 1), box (x0, y0, x1, y1) and keypoints (6, 2), in
    continuous pixel coordinates of the photo."""
    score: float
    box: tuple
    keypoints: np.ndarray

    @property
    def size(self) -> float:
        return float(max(self.box[2] - self.box[0], self.box[3] - self.box[1]))


def anchors() -> np.ndarray:
    """(896, 2) anchor centres in [0, 1] (x, y); anchor width and height are 1."""
    out = []
    for stride, per_cell in ((8, 2), (16, 6)):
        n = INPUT // stride
        ys, xs = np.meshgrid((np.arange(n) + 0.5) / n, (np.arange(n) + 0.5) / n, indexing="ij")
        centres = np.stack([xs.ravel(), ys.ravel()], 1)
        out.append(np.repeat(centres, per_cell, axis=0))
    return np.concatenate(out)


_ANCHORS = anchors()


def letterbox(width: int, height: int) -> crops.Rect:
    """The square region of the photo that the 128×128 input shows (centred, aspect kept)."""
    side = float(max(width, height))
    return crops.Rect(width / 2.0, height / 2.0, side, side, 0.0)


def decode(regressors: np.ndarray, scores: np.ndarray):
    """Raw model outputs → (scores (K,), boxes (K, 4) x0 y0 x1 y1, keypoints (K, 6, 2)) in [0, 1]
    input coordinates, for the anchors above ``MIN_SCORE``."""
    raw = regressors.reshape(-1, 16).astype(np.float64)
    s = 1.0 / (1.0 + np.exp(-np.clip(scores.reshape(-1).astype(np.float64), -100, 100)))
    keep = s >= MIN_SCORE
    raw, s, a = raw[keep], s[keep], _ANCHORS[keep]
    cx = raw[:, 0] / INPUT + a[:, 0]
    cy = raw[:, 1] / INPUT + a[:, 1]
    w, h = raw[:, 2] / INPUT, raw[:, 3] / INPUT
    boxes = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], 1)
    kp = raw[:, 4:].reshape(-1, 6, 2) / INPUT + a[:, None, :]
    return s, boxes, kp


def iou(box, boxes):
    x0 = np.maximum(box[0], boxes[:, 0])
    y0 = np.maximum(box[1], boxes[:, 1])
    x1 = np.minimum(box[2], boxes[:, 2])
    y1 = np.minimum(box[3], boxes[:, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    area = lambda b: (b[..., 2] - b[..., 0]) * (b[..., 3] - b[..., 1])
    return inter / np.maximum(area(box) + area(boxes) - inter, 1e-12)


def weighted_nms(scores, boxes, keypoints):
    """MediaPipe's weighted NMS: clusters by IoU with the best remaining box; the cluster's
    boxes and keypoints are averaged with score weights; the cluster keeps the best score."""
    order = np.argsort(-scores)
    scores, boxes, keypoints = scores[order], boxes[order], keypoints[order]
    remaining = np.ones(len(scores), bool)
    out = []
    for i in range(len(scores)):
        if not remaining[i]:
            continue
        member = remaining & (iou(boxes[i], boxes) > NMS_IOU)
        member[i] = True
        wgt = scores[member][:, None]
        box = (boxes[member] * wgt).sum(0) / wgt.sum()
        kp = (keypoints[member] * wgt[:, :, None]).sum(0) / wgt.sum()
        out.append((float(scores[i]), box, kp))
        remaining &= ~member
    return out


def detect_faces(model, rgb: np.ndarray) -> list:
    """Faces in an (H, W, 3) [0, 1] photo, best score first (``model`` = the short-range TFLite)."""
    h, w = rgb.shape[:2]
    roi = letterbox(w, h)
    A = roi.crop_to_image(INPUT, INPUT)
    x = crops.warp(rgb, A, INPUT, INPUT, border="zero") * 2.0 - 1.0
    out = model.run(x[None])
    s, boxes, kp = decode(out["regressors"], out["classificators"])
    faces = []
    for score, box, points in weighted_nms(s, boxes, kp):
        corners = crops.apply(A, np.array([[box[0], box[1]], [box[2], box[3]]]) * INPUT)
        pts = crops.apply(A, points * INPUT)
        faces.append(FaceBox(score, (corners[0, 0], corners[0, 1], corners[1, 0], corners[1, 1]), pts))
    return faces


__all__ = ["FaceBox", "anchors", "decode", "iou", "weighted_nms", "detect_faces", "letterbox"]
