"""The live lists of a QP controller: its tasks, limits and hard tasks, and the tasks' levels.

A QP controller keeps the solver objects it builds from its tasks and limits (buffers, a
warm workspace), so it must know when the lists change. :class:`TaskList` is a ``list``
that counts every change on a shared :class:`Revision`; the controller compares one integer
per step and rebuilds its solvers at the next step after a change. Editing a task itself
(its target, cost, gain or damping) needs no rebuild: the solvers read those at every solve.

Example:
    >>> import mink
    >>> from qpretarget.models import load_model
    >>> model = load_model("shadow_hand").model
    >>> revision = Revision()
    >>> limits = TaskList([mink.ConfigurationLimit(model)], kind="limit", revision=revision)
    >>> limits.append(mink.VelocityLimit(model, {"WRJ1": 1.0}))
    >>> revision.count, len(limits)
    (1, 2)
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from typing import Any, SupportsIndex

from ..exceptions import InvalidParameter

__all__ = ["Revision", "TaskLevels", "TaskList", "is_limit", "is_single", "is_task"]


def is_task(value: Any) -> bool:
    """Whether ``value`` is a task a QP can take: a ``mink.Task`` or any object with mink's
    ``compute_qp_objective``.

    Example:
        >>> import mink
        >>> from qpretarget.models import load_model
        >>> is_task(mink.PostureTask(load_model("shadow_hand").model, cost=1.0)), is_task(3)
        (True, False)
    """
    return callable(getattr(value, "compute_qp_objective", None))


def is_limit(value: Any) -> bool:
    """Whether ``value`` is a limit a QP can take: a ``mink.Limit`` or any object with
    mink's ``compute_qp_inequalities``.

    Example:
        >>> import mink
        >>> from qpretarget.models import load_model
        >>> is_limit(mink.ConfigurationLimit(load_model("shadow_hand").model))
        True
    """
    return callable(getattr(value, "compute_qp_inequalities", None))


def is_single(value: Any) -> bool:
    """Whether ``value`` is one task or limit rather than a collection of them.

    Example:
        >>> import mink
        >>> from qpretarget.models import load_model
        >>> posture = mink.PostureTask(load_model("shadow_hand").model, cost=1.0)
        >>> is_single(posture), is_single([posture])
        (True, False)
    """
    return is_task(value) or is_limit(value)


class Revision:
    """A counter of changes, shared by the live lists of one controller.

    Example:
        >>> revision = Revision()
        >>> revision.bump(); revision.count
        1
    """

    def __init__(self) -> None:
        self.count = 0

    def bump(self) -> None:
        """Count one change."""
        self.count += 1


_CHECKS: dict[str, Callable[[Any], bool]] = {"task": is_task, "limit": is_limit}
_WHAT = {"task": "a mink task (mink.Task, or an object with compute_qp_objective)",
         "limit": "a mink limit (mink.Limit, or an object with compute_qp_inequalities)"}


class TaskList(list):
    """A list of tasks or limits that counts its changes on a :class:`Revision`.

    Every ``list`` method works; the ones that change the list also check what they add
    (a task, or a limit, by ``kind``) and bump the revision, so the controller that owns
    the list solves the changed problem from its next step.

    Args:
        items: The first items.
        kind: ``"task"`` or ``"limit"``: what the list holds.
        revision: The counter to bump (the owner's); a new one by default.
        owner: How messages name the list, e.g. ``"qp-weighted's limits"``.

    Example:
        >>> import mink
        >>> from qpretarget.models import load_model
        >>> tasks = TaskList([], kind="task")
        >>> tasks.append(mink.PostureTask(load_model("shadow_hand").model, cost=1.0))
        >>> tasks.append("a posture")
        Traceback (most recent call last):
        ...
        qpretarget.exceptions.InvalidParameter: The tasks take a mink task (mink.Task, \
or an object with compute_qp_objective), not 'a posture' (str).
    """

    def __init__(self, items: Iterable[Any] = (), *, kind: str = "task",
                 revision: Revision | None = None, owner: str | None = None):
        self.kind = kind
        self.revision = revision if revision is not None else Revision()
        self.owner = owner or f"The {kind}s"
        super().__init__(self._checked(items))

    def _checked(self, items: Iterable[Any]) -> list[Any]:
        items = list(items)
        check = _CHECKS[self.kind]
        for item in items:
            if not check(item):
                raise InvalidParameter(f"{self.owner} take {_WHAT[self.kind]}, not {item!r} "
                                       f"({type(item).__name__}).")
        return items

    def __reduce_ex__(self, protocol: SupportsIndex) -> Any:
        # A list subclass pickles its items through append, which would bump the copy's
        # revision before its __dict__ is back: rebuild it from its arguments instead.
        return (_rebuild_task_list, (list(self), self.kind, self.revision, self.owner))

    def append(self, item: Any) -> None:
        super().append(self._checked([item])[0])
        self.revision.bump()

    def extend(self, items: Iterable[Any]) -> None:
        super().extend(self._checked(items))
        self.revision.bump()

    def insert(self, index: SupportsIndex, item: Any) -> None:
        super().insert(index, self._checked([item])[0])
        self.revision.bump()

    def remove(self, item: Any) -> None:
        super().remove(item)
        self.revision.bump()

    def pop(self, index: SupportsIndex = -1) -> Any:
        item = super().pop(index)
        self.revision.bump()
        return item

    def clear(self) -> None:
        super().clear()
        self.revision.bump()

    def sort(self, *args: Any, **kwargs: Any) -> None:
        super().sort(*args, **kwargs)
        self.revision.bump()

    def reverse(self) -> None:
        super().reverse()
        self.revision.bump()

    def __setitem__(self, index: Any, value: Any) -> None:
        if isinstance(index, slice):
            super().__setitem__(index, self._checked(value))
        else:
            super().__setitem__(index, self._checked([value])[0])
        self.revision.bump()

    def __delitem__(self, index: Any) -> None:
        super().__delitem__(index)
        self.revision.bump()

    def __iadd__(self, items: Iterable[Any]) -> TaskList:  # type: ignore[misc]
        self.extend(items)
        return self

    def __imul__(self, times: SupportsIndex) -> TaskList:
        super().__imul__(times)
        self.revision.bump()
        return self


def _rebuild_task_list(items: list[Any], kind: str, revision: Revision,
                       owner: str) -> TaskList:
    return TaskList(items, kind=kind, revision=revision, owner=owner)


class TaskLevels:
    """The priority level of each task of a strict hierarchy, by the task's identity.

    Level 0 is the top. A task without a level here is solved at :attr:`default`, a level
    of its own below the controller's built-in ones. Setting or deleting a level bumps the
    revision, as a :class:`TaskList` change does.

    Example:
        >>> import mink
        >>> from qpretarget.models import load_model
        >>> posture = mink.PostureTask(load_model("shadow_hand").model, cost=1.0)
        >>> levels = TaskLevels(default=3)
        >>> levels[posture], posture in levels
        (3, False)
        >>> levels[posture] = 1
        >>> levels[posture], levels.revision.count
        (1, 1)
    """

    def __init__(self, default: int, revision: Revision | None = None):
        self.default = int(default)
        self.revision = revision if revision is not None else Revision()
        self._levels: dict[int, tuple[Any, int]] = {}

    def __getitem__(self, task: Any) -> int:
        entry = self._levels.get(id(task))
        return self.default if entry is None else entry[1]

    def __setitem__(self, task: Any, level: Any) -> None:
        self._levels[id(task)] = (task, self.check(level))
        self.revision.bump()

    def __delitem__(self, task: Any) -> None:
        del self._levels[id(task)]
        self.revision.bump()

    def __contains__(self, task: Any) -> bool:
        return id(task) in self._levels

    def __iter__(self) -> Iterator[Any]:
        return (task for task, _ in self._levels.values())

    def __len__(self) -> int:
        return len(self._levels)

    def __getstate__(self) -> dict[str, Any]:
        # Keyed by identity: a copy keys its own copies of the tasks.
        return {"default": self.default, "revision": self.revision,
                "entries": list(self._levels.values())}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.default, self.revision = state["default"], state["revision"]
        self._levels = {id(task): (task, level) for task, level in state["entries"]}

    @staticmethod
    def check(level: Any) -> int:
        """``level`` as a level number, or raise (a whole number >= 0; 0 is the top).

        Example:
            >>> TaskLevels.check(2.0)
            2
        """
        if isinstance(level, bool) or not isinstance(level, (int, float)) or \
                float(level) != int(level) or level < 0:
            raise InvalidParameter(
                f"A task's level is a whole number >= 0 (0 is the top), got {level!r}.",
                parameter="extra_tasks")
        return int(level)
