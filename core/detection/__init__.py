"""Landmarks found in a photo, offline: MediaPipe's face detector, face mesh and iris model run by
a TensorFlow Lite interpreter written in numpy, their points named as the Basel models name them."""
