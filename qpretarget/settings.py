"""Settings as data: the checks of a setting's value, and the base of every configuration.

A configuration (:class:`Config`) is a frozen dataclass whose fields are settings: each
field is declared once, with :func:`setting`, holding its default and its :class:`Check`,
and its documentation is the class's ``Attributes`` section. ``__post_init__`` runs every
check (normalising what it accepts), so a value is checked in one place whoever gives it: a
constructor's keyword, a JSON file, the command line. A configuration round-trips exactly
through plain data (:meth:`Config.to_dict` / :meth:`Config.from_dict`, :meth:`Config.to_json`
/ :meth:`Config.from_json`), refusing unknown keys with the list of known ones.

The controllers' configurations live beside the controllers that use them
(:class:`~qpretarget.control.qp_controller.QPConfig`,
:class:`~qpretarget.control.hierarchy.HierarchyConfig`,
:class:`~qpretarget.control.clik.CLIKConfig`); the Retargeter's in :mod:`qpretarget.config`.
This module imports nothing of theirs.

Errors are :class:`~qpretarget.exceptions.InvalidParameter` carrying ``parameter=`` (the
field's name), so the command line can name its flag.

Example:
    >>> from dataclasses import dataclass
    >>> @dataclass(frozen=True)
    ... class ToyConfig(Config):
    ...     gain: float = setting(0.5, Number(0.0, 1.0, low_open=True))  # in (0, 1] [-]
    >>> ToyConfig(gain=1).gain
    1.0
    >>> ToyConfig.build(None, {"gain": 0.25}, owner="The toy").gain
    0.25
    >>> ToyConfig.choices("gain") is None
    True
"""

from __future__ import annotations

import dataclasses
import json
import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from .atomic_files import write_text_atomic
from .bounds import ReadBudget, load_json, read_bytes
from .exceptions import InputFileNotFound, InvalidInputFile, InvalidParameter

__all__ = ["Check", "Choice", "Config", "Data", "Flag", "Integer", "Number", "Text",
           "check_failure", "json_data", "read_json_file", "setting"]

ConfigType = TypeVar("ConfigType", bound="Config")


# --- the checks: one per kind of value, each normalising what it accepts ------------------


class Check:
    """A field's check: returns the value normalised, or raises ``InvalidParameter``."""

    def __call__(self, name: str, value: Any) -> Any:
        return value

    def data(self, name: str, value: Any) -> Any:
        """The value as JSON data."""
        return value


def check_failure(name: str, requirement: str, value: Any, hint: str = "") -> InvalidParameter:
    return InvalidParameter(f"{{option}} must be {requirement}, got {value!r}"
                            f"{f' ({hint})' if hint else ''}.", parameter=name)


class Number(Check):
    """A finite real number within bounds (a float), or None when ``optional``."""

    def __init__(self, low: float | None = None, high: float | None = None, *,
                 low_open: bool = False, high_open: bool = False, unit: str = "",
                 hint: str = "", optional: bool = False):
        self.low, self.high, self.low_open, self.high_open = low, high, low_open, high_open
        self.unit, self.hint, self.optional = unit, hint, optional

    def requirement(self) -> str:
        unit = f" [{self.unit}]" if self.unit else ""
        if self.low is not None and self.high is not None:
            return (f"in {'(' if self.low_open else '['}{self.low:g}, {self.high:g}"
                    f"{')' if self.high_open else ']'}{unit}")
        if self.low is not None:
            return f"{'>' if self.low_open else '>='} {self.low:g}{unit}"
        return f"a finite number{unit}"

    def __call__(self, name: str, value: Any) -> float | None:
        if value is None and self.optional:
            return None
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
            raise check_failure(name, f"a number {self.requirement()}"
                        + (" or null" if self.optional else ""), value, self.hint)
        number = float(value)
        fine = math.isfinite(number)
        if fine and self.low is not None:
            fine = number > self.low if self.low_open else number >= self.low
        if fine and self.high is not None:
            fine = number < self.high if self.high_open else number <= self.high
        if not fine:
            raise check_failure(name, self.requirement(), number, self.hint)
        return number


class Integer(Check):
    """An integer >= ``minimum`` and, when given, <= ``maximum`` (an integral float such as
    2.0 is taken as 2). A count of work per step needs a maximum: a huge one would make
    the first step never return.

    Example:
        >>> Integer(1, maximum=10)("iterations", 3.0)
        3
    """

    def __init__(self, minimum: int, hint: str = "", maximum: int | None = None):
        self.minimum, self.hint, self.maximum = minimum, hint, maximum

    def __call__(self, name: str, value: Any) -> int:
        integral = (isinstance(value, numbers.Integral)
                    or (isinstance(value, numbers.Real) and math.isfinite(value)
                        and float(value).is_integer()))
        if (isinstance(value, (bool, np.bool_)) or not integral or int(value) < self.minimum
                or (self.maximum is not None and int(value) > self.maximum)):
            requirement = (f"an integer >= {self.minimum}" if self.maximum is None
                           else f"an integer in [{self.minimum}, {self.maximum}]")
            raise check_failure(name, requirement, value, self.hint)
        return int(value)


class Choice(Check):
    """One of fixed values (None among them when it is allowed)."""

    def __init__(self, values: Sequence[Any], hint: str = ""):
        self.values, self.hint = tuple(values), hint

    def __call__(self, name: str, value: Any) -> Any:
        if not any(value is v or (isinstance(value, str) and value == v) for v in self.values):
            shown = ", ".join("null" if v is None else repr(v) for v in self.values)
            raise check_failure(name, f"one of {shown}", value, self.hint)
        return value


class Flag(Check):
    """True or False (or None when ``optional``); a string such as "false" is refused."""

    def __init__(self, optional: bool = False, hint: str = ""):
        self.optional, self.hint = optional, hint

    def __call__(self, name: str, value: Any) -> bool | None:
        if value is None and self.optional:
            return None
        if not isinstance(value, (bool, np.bool_)):
            raise check_failure(name, "true or false" + (" or null" if self.optional else ""),
                                value, self.hint)
        return bool(value)


class Text(Check):
    """A non-empty string (a path is taken as its string)."""

    def __init__(self, hint: str = ""):
        self.hint = hint

    def __call__(self, name: str, value: Any) -> str:
        if isinstance(value, Path):
            value = str(value)
        if not isinstance(value, str) or not value.strip():
            raise check_failure(name, "a non-empty string", value, self.hint)
        return value


def json_data(name: str, value: Any) -> Any:
    """``value`` as JSON data (numpy scalars and arrays to numbers and lists), or raise."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        number = float(value)
        if not math.isfinite(number):
            raise InvalidParameter(
                f"{{option}} holds {number}, which JSON cannot hold; give finite numbers.",
                parameter=name)
        return number
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, (list, tuple)):
        return [json_data(name, item) for item in value]
    if isinstance(value, Mapping):
        if not all(isinstance(key, str) for key in value):
            raise InvalidParameter(f"{{option}} must have string keys, got {list(value)!r}.",
                                   parameter=name)
        return {key: json_data(name, item) for key, item in value.items()}
    raise InvalidParameter(
        f"{{option}} holds {value!r} ({type(value).__name__}), which is not data; give "
        "numbers, strings, booleans, lists or dicts of them.", parameter=name)


class Data(Check):
    """A mapping of settings whose values are JSON data (copied, numpy made plain)."""

    def __call__(self, name: str, value: Any) -> dict[str, Any]:
        if value is None:
            return {}
        if not isinstance(value, Mapping):
            raise check_failure(name, "a mapping of settings (a JSON object)", value)
        return json_data(name, value)



def setting(default: Any = dataclasses.MISSING, check: Check | None = None,
             factory: Any = dataclasses.MISSING) -> Any:
    """A dataclass field with its check in the metadata."""
    metadata = {"check": check} if check is not None else {}
    if factory is not dataclasses.MISSING:
        return field(default_factory=factory, metadata=metadata)
    return field(default=default, metadata=metadata)



def read_json_file(path: str | Path, what: str, hint: str = "") -> object:
    """The JSON content of the file ``path``, with errors in the caller's words.

    Args:
        path: The file.
        what: How to name the file in a message, e.g. ``"--config run.json"``.
        hint: What to give instead, appended to the "not JSON" message.

    The file is read within :mod:`qpretarget.bounds`' limits: a regular file only, no
    larger than :data:`~qpretarget.bounds.MAX_INPUT_BYTES`, nesting no deeper than
    :data:`~qpretarget.bounds.MAX_JSON_DEPTH`.

    Raises:
        InputFileNotFound: There is no such file.
        InvalidInputFile: The file is not JSON, is not a regular file, cannot be read, or
            nests too deep.
        InputTooLarge: The file is larger than the bound.

    Example:
        >>> import tempfile, pathlib
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "a.json"
        >>> _ = path.write_text('{"alpha": 0.3}')
        >>> read_json_file(path, "The file")
        {'alpha': 0.3}
    """
    file = Path(path)
    if not file.exists():
        raise InputFileNotFound(f"{what}: no such file {path} (resolved to {file.resolve()}).")
    return load_json(read_bytes(file, ReadBudget(path), what), f"{what} {path}", hint)


@dataclass(frozen=True)
class Config:
    """Base of the configurations: checks per field, dict and JSON round trip.

    A subclass declares its fields with their defaults and checks; ``__post_init__`` runs
    every field's check (normalising, e.g. ``2.0`` to ``2`` for an integer) and then
    :meth:`check_together` for the rules between fields.

    Example:
        >>> from qpretarget.config import CLIKConfig, HierarchyConfig, QPConfig
        >>> QPConfig(iterations=3).replace(solver="osqp").to_dict()["iterations"]
        3
    """

    def __post_init__(self) -> None:
        for item in fields(self):
            check = item.metadata.get("check")
            if check is not None:
                object.__setattr__(self, item.name, check(item.name, getattr(self, item.name)))
        self.check_together()

    def check_together(self) -> None:
        """Checks that involve several fields (subclasses; the default has none)."""

    @classmethod
    def keys(cls) -> tuple[str, ...]:
        """The field names, in order.

        Example:
            >>> from qpretarget.config import CLIKConfig, HierarchyConfig, QPConfig
            >>> CLIKConfig.keys()[:2]
            ('gain', 'damping')
        """
        return tuple(item.name for item in fields(cls))

    @classmethod
    def refuse_unknown(cls, names: Any, owner: str | None = None) -> None:
        """Raise :class:`InvalidParameter` naming the names that are not fields, and the
        fields (``owner``: how the message names the thing configured)."""
        unknown = sorted(set(names) - set(cls.keys()))
        if unknown:
            raise InvalidParameter(
                f"{owner or cls.__name__} does not take {', '.join(unknown)}; it takes: "
                f"{', '.join(cls.keys())}.")

    @classmethod
    def create(cls: type[ConfigType], owner: str | None = None, /,
               **values: Any) -> ConfigType:
        """``cls(**values)``, refusing unknown names with the list of known ones.

        Example:
            >>> from qpretarget.config import CLIKConfig, HierarchyConfig, QPConfig
            >>> CLIKConfig.create("clik-single", gain=5.0).gain
            5.0
        """
        cls.refuse_unknown(values, owner)
        return cls(**values)

    @classmethod
    def build(cls: type[ConfigType], config: Any = None,
              overrides: Mapping[str, Any] | None = None, owner: str | None = None,
              ) -> ConfigType:
        """The configuration a thing is built from: ``config`` (as :meth:`coerce` takes it)
        with single settings ``overrides``, unknown names refused with the known ones.

        This is how a controller takes its settings: ``Controller(robot, config, **overrides)``.

        Example:
            >>> from qpretarget.config import QPConfig
            >>> QPConfig.build({"iterations": 3}, {"solver": "quadprog"}).iterations
            3
        """
        built = cls.coerce(config, owner=owner)
        if overrides:
            cls.refuse_unknown(overrides, owner)
            built = dataclasses.replace(built, **overrides)
        return built

    @classmethod
    def choices(cls, name: str) -> tuple[Any, ...] | None:
        """The values a setting may take when they are a fixed few (None otherwise): what a
        command line offers as its flag's choices.

        Example:
            >>> from qpretarget.config import QPConfig
            >>> QPConfig.choices("coupling")
            (None, 'hard', 'soft')
        """
        cls.refuse_unknown([name])
        check = next(item for item in fields(cls) if item.name == name).metadata.get("check")
        return check.values if isinstance(check, Choice) else None

    @classmethod
    def default(cls, name: str) -> Any:
        """A setting's default.

        Example:
            >>> from qpretarget.config import QPConfig
            >>> QPConfig.default("solver")
            'daqp'
        """
        cls.refuse_unknown([name])
        item = next(item for item in fields(cls) if item.name == name)
        if item.default_factory is not dataclasses.MISSING:
            return item.default_factory()
        return item.default

    def replace(self: ConfigType, **changes: Any) -> ConfigType:
        """A copy with ``changes``, checked again.

        Example:
            >>> from qpretarget.config import CLIKConfig, HierarchyConfig, QPConfig
            >>> QPConfig().replace(gain=0.5).gain
            0.5
        """
        self.refuse_unknown(changes)
        return dataclasses.replace(self, **changes)

    def to_kwargs(self) -> dict[str, Any]:
        """The fields as keyword arguments of the configured class (objects as they are).

        Example:
            >>> from qpretarget.config import CLIKConfig, HierarchyConfig, QPConfig
            >>> CLIKConfig().to_kwargs()["first_weighting"]
            'growing'
        """
        return {item.name: getattr(self, item.name) for item in fields(self)}

    def to_dict(self) -> dict[str, Any]:
        """The configuration as JSON data (what :meth:`from_dict` takes).

        Raises:
            InvalidParameter: For a field holding an object with no data form (a filter
                object, a coupling law of your own class).

        Example:
            >>> from qpretarget.config import CLIKConfig, HierarchyConfig, QPConfig
            >>> QPConfig(max_velocity=(1.0, 2.0)).to_dict()["max_velocity"]
            [1.0, 2.0]
        """
        data = {}
        for item in fields(self):
            check = item.metadata.get("check")
            value = getattr(self, item.name)
            data[item.name] = check.data(item.name, value) if check is not None else value
        return data

    @classmethod
    def from_dict(cls: type[ConfigType], data: Mapping[str, Any]) -> ConfigType:
        """Build from :meth:`to_dict`'s form; missing keys take their defaults.

        Raises:
            InvalidParameter: For a key that is not a field (the message lists the fields)
                or a value out of range.

        Example:
            >>> from qpretarget.config import CLIKConfig, HierarchyConfig, QPConfig
            >>> QPConfig.from_dict({"coupling": "hard"}).coupling
            'hard'
        """
        if not isinstance(data, Mapping):
            raise InvalidParameter(
                f"{cls.__name__}.from_dict takes a mapping of settings (a JSON object), got "
                f"{type(data).__name__}.")
        cls.refuse_unknown(data)
        return cls(**dict(data))

    def to_json(self, indent: int | None = None) -> str:
        """The configuration as a JSON text (floats written exactly).

        Example:
            >>> from qpretarget.config import CLIKConfig, HierarchyConfig, QPConfig
            >>> CLIKConfig(gain=0.1 + 0.2).to_json().startswith('{"gain": 0.30000000000000004')
            True
        """
        return json.dumps(self.to_dict(), indent=indent, allow_nan=False)

    @classmethod
    def from_json(cls: type[ConfigType], text: str) -> ConfigType:
        """Build from a JSON text of :meth:`to_json`'s form.

        Example:
            >>> from qpretarget.config import CLIKConfig, HierarchyConfig, QPConfig
            >>> HierarchyConfig.from_json('{"rank_tolerance": 1e-8}').rank_tolerance
            1e-08
        """
        try:
            data = json.loads(text)
        except json.JSONDecodeError as error:
            raise InvalidParameter(
                f"A {cls.__name__} is a JSON object of settings; this text is not JSON "
                f"({error}).") from None
        return cls.from_dict(data)

    def save(self, path: str | Path) -> Path:
        """Write :meth:`to_json` (indented) to ``path``; return the path.

        Example:
            >>> from qpretarget.config import CLIKConfig, HierarchyConfig, QPConfig
            >>> import tempfile, pathlib
            >>> path = pathlib.Path(tempfile.mkdtemp()) / "qp.json"
            >>> QPConfig.load(QPConfig(iterations=4).save(path)).iterations
            4
        """
        path = Path(path)
        write_text_atomic(path, self.to_json(indent=2) + "\n")
        return path

    @classmethod
    def load(cls: type[ConfigType], path: str | Path) -> ConfigType:
        """Read a JSON file written by :meth:`save` (or any JSON object of the fields).

        Raises:
            InputFileNotFound: There is no such file.
            InvalidInputFile: The file is not JSON.
        """
        data = read_json_file(path, "The configuration file")
        if not isinstance(data, Mapping):
            raise InvalidInputFile(
                f"The configuration file {path} holds {type(data).__name__}, not a JSON "
                "object of settings.")
        return cls.from_dict(data)

    @classmethod
    def coerce(cls: type[ConfigType], value: Any, owner: str | None = None) -> ConfigType:
        """``value`` as a configuration of this class: None (the defaults), an instance, a
        configuration of a related class (the fields this class has, the others refused), a
        dict (:meth:`from_dict`) or a JSON file's path (:meth:`load`).

        Example:
            >>> from qpretarget.config import CLIKConfig, HierarchyConfig, QPConfig
            >>> HierarchyConfig.coerce(QPConfig(iterations=2)).iterations
            2
        """
        if value is None:
            return cls()
        if type(value) is cls:
            return value
        if isinstance(value, Config):
            return cls.create(owner, **value.to_kwargs())
        if isinstance(value, Mapping):
            return cls.from_dict(value)
        if isinstance(value, (str, Path)):
            return cls.load(value)
        raise InvalidParameter(
            f"{owner or cls.__name__} takes its configuration as a {cls.__name__}, a dict or "
            f"a JSON file's path, not {type(value).__name__}.")

