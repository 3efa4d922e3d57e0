"""The files the project reads and writes: Morphable Models (scalismo-faces / BFM HDF5), render
parameters (``.rps``), landmarks (TLMS, scalismo JSON), PNG and PLY, and atomic writes."""
