"""What a reviewer opens: the Rerun recording (entities, blueprint, sink), the viewer, screenshots, repair.

``rerun_log`` is the one module of the project that imports rerun; ``entities`` (paths, timelines, colours) and
``drawing`` (the arrays drawn) are its rerun-free vocabulary; ``viewer`` finds the viewer binary without it.
May import ``tracker.geometry``, ``tracker.errors`` / ``tracker.types``; never the stages (``measure``, ``choose``, ``run``).
"""
