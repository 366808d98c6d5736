"""The applications built on the library: the command line, benchmarks, evaluation, peers.

* :mod:`qpretarget.apps.cli`: the ``qpretarget`` command (``demo``, ``retarget``,
  ``bench``, ``eval``, ``models``, ``controllers``);
* :mod:`qpretarget.apps.bench` (``bench step``) and :mod:`qpretarget.apps.bench_stream`
  (``bench`` / ``bench stream``);
* :mod:`qpretarget.apps.evaluation`: the paper's experiments (``eval paper``);
* :mod:`qpretarget.apps.plots`: the figures;
* :mod:`qpretarget.apps.peers`: other retargeting libraries run beside ours;
* :mod:`qpretarget.apps.shared`: where the optional ``shared`` folder of real data is.

They use the library as any user does. The core (everything else in ``qpretarget``)
never imports them (``tests/test_architecture.py`` checks it), so importing the library
costs none of their dependencies and knows none of their file layouts.

Example:
    >>> from qpretarget.apps.cli import build_parser
    >>> build_parser().prog
    'qpretarget'
"""

# The applications are the submodules above; the package itself re-exports nothing (and
# imports none of them, so that importing one costs no other's dependencies).
__all__: list[str] = []
