"""Pure numpy/scipy/h5py core of momo_prt.

Nothing in this package imports ``bpy`` or ``mathutils``: it runs in any Python
with numpy, scipy and h5py, and is what the tests exercise most.
"""
