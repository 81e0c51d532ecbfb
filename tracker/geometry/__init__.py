"""The pure geometric core: cameras and rays, N-view triangulation, the skeleton, the chain solver, plausibility.

Arrays in, arrays out; world metres, camera frame OpenCV RDF. May import numpy, numba, cv2 (camera
models only) and ``tracker.errors`` / ``tracker.types``; never IO, filterpy, rerun or another subpackage.
"""
