"""What a reviewer opens: the Rerun recording (entities, blueprint, sink), the viewer, screenshots, repair.

``rerun_log`` is the one module of the project that imports rerun; ``viewer`` finds the viewer binary without it.
May import ``tracker.geometry``, ``tracker.errors`` / ``tracker.types``; never the stages (``measure``, ``choose``, ``run``).
"""
