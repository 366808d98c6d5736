"""The Retargeter's configuration, and every configuration by one import.

* :class:`RetargeterConfig`: a :class:`~qpretarget.retarget.Retargeter` (model, keypoint
  map, controller and its configuration, filters, rates). A run's OUT.npz holds it as
  ``settings["config"]``, and ``Retargeter(config=...)`` or
  ``qpretarget retarget --config FILE.json`` rebuilds the same run.
* The controllers' configurations, each defined beside the controller that uses it and
  importable from here: :class:`QPConfig` (``qp-weighted``, ``mink-ik``;
  :mod:`qpretarget.control.qp_controller`), :class:`HierarchyConfig` (``qp-hierarchy``;
  :mod:`qpretarget.control.hierarchy`) and :class:`CLIKConfig` (the paper's baseline;
  :mod:`qpretarget.control.clik`).
* :class:`~qpretarget.settings.Config`, their base, and the checks of a setting:
  :mod:`qpretarget.settings`.

Example:
    >>> from qpretarget.config import RetargeterConfig
    >>> config = RetargeterConfig.from_dict({"controller": "qp-hierarchy",
    ...                                      "controller_config": {"iterations": 2}})
    >>> config.controller_config.iterations, config.controller_config.solver
    (2, 'daqp')
    >>> RetargeterConfig.from_json(config.to_json()) == config
    True
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .control.base import controller_config_class
from .control.clik import (
    CLIK_PRESETS,
    DAMPING_MODES,
    POSE_BLENDS,
    PRIORITIZATIONS,
    WEIGHTING_RULES,
    CLIKConfig,
)
from .control.hierarchy import HierarchyConfig
from .control.qp_controller import (
    COUPLINGS,
    POINT_FRAMES,
    QPConfig,
    coupling_law_from_dict,
    coupling_law_to_dict,
)
from .exceptions import InvalidKeypointMap, InvalidParameter
from .settings import (
    Check,
    Choice,
    Config,
    Data,
    Flag,
    Number,
    Text,
    check_failure,
    json_data,
    read_json_file,
    setting,
)

__all__ = ["CLIK_PRESETS", "COUPLINGS", "DAMPING_MODES", "POINT_FRAMES", "POSE_BLENDS",
           "PRIORITIZATIONS", "WEIGHTING_RULES", "CLIKConfig", "Config", "HierarchyConfig",
           "QPConfig", "RetargeterConfig", "controller_config_class", "coupling_law_from_dict",
           "coupling_law_to_dict", "keypoint_map_to_dict", "read_json_file"]


class KeypointMapSetting(Check):
    """None (the model's own), a shipped map's name or a JSON path, or the map as data."""

    def __call__(self, name: str, value: Any) -> str | dict[str, Any] | None:
        from .models import KeypointMap

        if value is None:
            return None
        if isinstance(value, Path):
            return str(value)
        if isinstance(value, str):
            return Text()(name, value)
        if isinstance(value, KeypointMap):
            return keypoint_map_to_dict(value)
        if isinstance(value, Mapping):
            data = json_data(name, value)
            try:
                KeypointMap.from_dict(data)  # the map's own checks
            except InvalidKeypointMap as error:
                raise InvalidKeypointMap(f"{{option}}: {error}", parameter=name) from None
            return data
        raise check_failure(name, "null, a shipped map's name, a JSON file or the map as a dict",
                    value)


def keypoint_map_to_dict(kmap: Any) -> dict[str, Any]:
    """A :class:`~qpretarget.models.KeypointMap` in its JSON form.

    Example:
        >>> from qpretarget.models import KeypointMap
        >>> keypoint_map_to_dict(KeypointMap.from_sites())["keypoints"]["wrist"]
        {'site': 'wrist'}
    """
    data: dict[str, Any] = {"hand_frame": kmap.hand_frame,
                            "keypoints": json_data("keypoint_map", kmap.entries)}
    if kmap.description:
        data["description"] = kmap.description
    if getattr(kmap, "floating_base", False):
        data["floating_base"] = True
    if getattr(kmap, "model", None):
        data["model"] = kmap.model
    return data


class FilterSetting(Check):
    """A filter's name (made canonical: ``lowpass``, ``one-euro``) or a filter object."""

    def __call__(self, name: str, value: Any) -> Any:
        from .filters import filter_name

        if value is None:
            return "lowpass"
        if isinstance(value, str):
            return filter_name(value)
        if callable(getattr(value, "update", None)) and callable(getattr(value, "reset", None)):
            return value
        raise check_failure(name, "a filter's name (lowpass, one-euro) or a filter object with "
                    "update(x, t) and reset()", value)

    def data(self, name: str, value: Any) -> Any:
        if not isinstance(value, str):
            raise InvalidParameter(
                f"{{option}} is a {type(value).__name__} object, which has no data form; "
                "give the filter by name (lowpass, one-euro) and its filter_params to save "
                "or load the configuration.", parameter=name)
        return value



def _carried(config: Config | None, target: type[Config] | None) -> Config | None:
    """``config`` for a controller whose configuration class is ``target``: the fields they
    share when the classes are of one family (one derives from the other, as QPConfig and
    HierarchyConfig), else ``target``'s defaults."""
    if target is None:
        return None
    if config is None or not (isinstance(config, target) or issubclass(target, type(config))):
        return target()
    return target(**{key: getattr(config, key) for key in target.keys()
                     if hasattr(config, key)})


# --- the Retargeter -----------------------------------------------------------------------


@dataclass(frozen=True)
class RetargeterConfig(Config):
    """Everything a :class:`~qpretarget.retarget.Retargeter` is built from, as data.

    Attributes:
        model: A built-in model's name (``shadow_ur10``, ``shadow_hand``) or an MJCF path.
        keypoint_map: None (the model's keypoint-named sites, or the shipped map that fits),
            a shipped map's name, a JSON file's path, or the map itself in its JSON form.
        controller: A registered controller's name (default ``qp-weighted``).
        controller_config: That controller's configuration (:class:`QPConfig`,
            :class:`HierarchyConfig` or :class:`CLIKConfig`), or its dict; None or missing
            keys take the defaults. None for a controller without a configuration class.
        alpha: Low-pass factor of the paper's eq. 2, in (0, 1] (1: no filtering).
        pose_alpha: Low-pass factor of the palm pose, in (0, 1], or None for ``alpha``.
        control_rate: Control steps per second, > 0 [Hz].
        track_palm: Drive the palm pose with the arm; None: when the model has an arm.
        keypoint_filter: ``"lowpass"`` (eq. 2 with ``alpha``) or ``"one-euro"``, or a
            filter object (which has no data form: such a configuration cannot be saved).
        filter_params: Arguments of a filter given by name (``min_cutoff``, ``beta``,
            ``d_cutoff`` for ``"one-euro"``; none for ``"lowpass"``).
        hand: The human hand the input shows: ``"right"`` (default; a mirror-image
            reading is skipped as ``"wrong_hand"``), ``"left"`` (every reading mirrored)
            or ``"auto"`` (judged per reading); see
            :class:`~qpretarget.preprocess.Preprocessor`.
        strict: Raise :class:`~qpretarget.exceptions.BadReading` for a bad reading instead
            of skipping and counting it (default False: a control loop keeps running).

    Example:
        >>> config = RetargeterConfig(controller="clik-prioritized", alpha=0.3)
        >>> config.model, type(config.controller_config).__name__
        ('shadow_ur10', 'CLIKConfig')
        >>> config.updated(controller="qp-hierarchy").controller_config.solver
        'daqp'
    """

    model: str = setting("shadow_ur10", Text("a built-in model's name or an MJCF path"))
    keypoint_map: str | dict[str, Any] | None = setting(None, KeypointMapSetting())
    controller: str = setting("qp-weighted", Text("a registered controller's name"))
    controller_config: Any = None
    alpha: float = setting(0.2, Number(0.0, 1.0, low_open=True, hint="1 = no filtering"))
    pose_alpha: float | None = setting(None, Number(0.0, 1.0, low_open=True, optional=True,
                                                      hint="null: the same as alpha"))
    control_rate: float = setting(100.0, Number(0.0, low_open=True, unit="Hz"))
    track_palm: bool | None = setting(None, Flag(optional=True,
                                                   hint="null: when the model has an arm"))
    keypoint_filter: Any = setting("lowpass", FilterSetting())
    filter_params: dict[str, Any] = setting(check=Data(), factory=dict)
    hand: str = setting("right", Choice(("right", "left", "auto"),
                                          hint="the human hand the input shows"))
    strict: bool = setting(False, Flag(hint="true: raise for a bad reading"))

    def check_together(self) -> None:
        """The controller is registered and its configuration is of its class; the filter
        takes ``filter_params``."""
        from .preprocess import _build_keypoint_filter

        config_class = controller_config_class(self.controller)
        if config_class is None:
            if self.controller_config is not None:
                raise InvalidParameter(
                    f"The controller {self.controller!r} has no configuration class, so "
                    "{option} must be null; set its parameters in code.",
                    parameter="controller_config")
        else:
            object.__setattr__(self, "controller_config", config_class.coerce(
                self.controller_config, owner=f"Controller {self.controller!r}"))
        # The filter's own checks, on a throw-away instance.
        _build_keypoint_filter(self.keypoint_filter, self.alpha, self.filter_params)

    def to_dict(self) -> dict[str, Any]:
        data = super().to_dict()
        if self.controller_config is not None:
            data["controller_config"] = self.controller_config.to_dict()
        return data

    def updated(self, controller_params: Mapping[str, Any] | None = None,
                **changes: Any) -> RetargeterConfig:
        """A copy with ``changes``, as a caller overriding some settings means them.

        * A new ``model`` without a ``keypoint_map`` drops the old map (a map fits one
          model); a new ``keypoint_filter`` without ``filter_params`` drops the old
          filter's parameters.
        * A new ``controller`` without a ``controller_config`` keeps the settings the two
          controllers share when their configuration classes are of one family
          (``qp-weighted``, ``mink-ik`` and ``qp-hierarchy``), and takes the new one's
          defaults otherwise (a CLIK gain is not a QP gain).
        * ``controller_params`` then change single fields of the controller's configuration.

        Example:
            >>> base = RetargeterConfig(controller="qp-hierarchy",
            ...                         controller_config={"iterations": 3})
            >>> base.updated(controller="qp-weighted").controller_config.iterations
            3
            >>> base.updated(controller="clik-single").controller_config.gain
            20.0
        """
        self.refuse_unknown(changes)
        if "model" in changes and "keypoint_map" not in changes and changes["model"] != \
                self.model:
            changes["keypoint_map"] = None
        if "keypoint_filter" in changes and "filter_params" not in changes:
            named = FilterSetting()("keypoint_filter", changes["keypoint_filter"])
            if named != self.keypoint_filter:
                changes["filter_params"] = {}
        controller = changes.get("controller", self.controller)
        if controller != self.controller and "controller_config" not in changes:
            changes["controller_config"] = _carried(self.controller_config,
                                                    controller_config_class(controller))
        updated = dataclasses.replace(self, **changes)
        if controller_params:
            if updated.controller_config is None:
                raise InvalidParameter(
                    f"The controller {controller!r} has no configuration class; it takes no "
                    f"{', '.join(sorted(controller_params))} here.")
            updated.controller_config.refuse_unknown(controller_params,
                                                     f"Controller {controller!r}")
            updated = dataclasses.replace(updated, controller_config=dataclasses.replace(
                updated.controller_config, **controller_params))
        return updated
