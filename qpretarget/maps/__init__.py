"""Keypoint maps shipped for external robot models, as JSON data files (no Python API).

:data:`qpretarget.models.BUILTIN_MAPS` names them, :func:`qpretarget.models.maps_dir` finds
this folder, and :meth:`qpretarget.models.KeypointMap.load` (through
``load_model(path, keypoint_map=NAME)``) reads one by its name.
"""

__all__: list[str] = []
