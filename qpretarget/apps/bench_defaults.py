"""Defaults of the stream benchmark that its command line shows before it runs.

They live apart from :mod:`qpretarget.apps.bench_stream` so that building the
``qpretarget`` argument parser (``--help``, every subcommand) loads no benchmark code.

Example:
    >>> DEFAULT_ITERATIONS, QUICK_FRAMES
    (5, 75)
"""

#: Control steps per HPE frame by default.
DEFAULT_ITERATIONS = 5
#: Frames of ``--quick``.
QUICK_FRAMES = 75
