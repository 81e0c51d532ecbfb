"""The stages composed: the streaming pass, the offline pass, summaries, batches, the demo, `tracker solve`.

Opens a recording (``tracker.io``), runs measure -> candidates -> choose, hands results to a sink and the exports.
May import every subpackage above it except ``tracker.review``'s rerun internals through its sink; never ``tracker.cli``.
"""
