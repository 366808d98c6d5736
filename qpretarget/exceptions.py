"""Exceptions and warnings raised by qpretarget, each saying what to do next."""

from __future__ import annotations

from collections.abc import Iterable

# The task and limit errors below also derive from mink's own, so code written for mink
# (``except mink.exceptions.TargetNotSet``) keeps working with our tasks.
from mink import exceptions as _mink


class QPRetargetError(Exception):
    """Root of every error raised by qpretarget."""


class QPRetargetWarning(UserWarning):
    """Root of every warning issued by qpretarget (soft problems that were handled)."""


def _listing(names: Iterable[str], limit: int = 40) -> str:
    names = sorted(names)
    shown = ", ".join(names[:limit])
    if len(names) > limit:
        shown += f", ... ({len(names) - limit} more)"
    return shown


class ModelNotFound(QPRetargetError):
    """A model name or path does not resolve to an MJCF file."""

    def __init__(self, name: str, known: Iterable[str]):
        self.name = name
        self.known = sorted(known)
        super().__init__(
            f"Unknown model {name!r}. Use a built-in model ({_listing(self.known)}) "
            "or the path of an MJCF file ending in .xml."
        )


class InvalidKeypointMap(QPRetargetError):
    """A keypoint map names a site or body the model does not have, or is malformed."""

    def __init__(self, message: str, missing: str | None = None, available: Iterable[str] = ()):
        self.missing = missing
        self.available = sorted(available)
        if self.available:
            message += f" The model has: {_listing(self.available)}."
        super().__init__(message)


class InvalidKeypoints(QPRetargetError):
    """Keypoint input has the wrong shape, units or content."""


class InvalidInputFile(QPRetargetError):
    """An input file cannot be read as a keypoint sequence."""


class DegeneratePointSet(QPRetargetError):
    """A point set has too few non-collinear points for a unique similarity fit."""


class InvalidParameter(QPRetargetError, ValueError):
    """A parameter is out of its allowed range."""


class UnknownController(QPRetargetError):
    """A controller name is not registered."""

    def __init__(self, name: str, known: Iterable[str]):
        self.name = name
        self.known = sorted(known)
        super().__init__(f"Unknown controller {name!r}. Choose one of: {_listing(self.known)}.")


class SolverNotInstalled(QPRetargetError):
    """A QP solver was requested that qpsolvers cannot find."""

    def __init__(self, solver: str, available: Iterable[str]):
        self.solver = solver
        self.available = sorted(available)
        super().__init__(
            f"QP solver {solver!r} is not installed (installed: {_listing(self.available)}). "
            f"Install it, e.g. `pip install qpsolvers[{solver}]`."
        )


class JointLimitClampWarning(QPRetargetWarning):
    """A controller's raw output left the joint limits and was clamped back."""


class NonFiniteInput(InvalidKeypoints, ValueError):
    """An array given to a filter, a fit or the scaling holds NaN or infinity.

    Callers skip non-finite HPE frames (see :func:`qpretarget.keypoints.frame_is_finite`)
    and count them before filtering; this error makes sure NaN never enters a state.
    """


class InvalidRotation(QPRetargetError, ValueError):
    """A matrix that should be a proper rotation (orthonormal, det +1) is not one."""


class UnknownFilter(QPRetargetError, ValueError):
    """A filter name is not known to :func:`qpretarget.filters.make_filter`."""

    def __init__(self, name: str, known: Iterable[str]):
        self.name = name
        self.known = sorted(known)
        super().__init__(f"Unknown filter {name!r}. Choose one of: {_listing(self.known)}.")


class UnknownTrajectory(QPRetargetError, KeyError):
    """A synthetic trajectory name is not registered in :data:`qpretarget.synth.TRAJECTORIES`."""

    def __init__(self, name: str, known: Iterable[str]):
        self.name = name
        self.known = sorted(known)
        super().__init__(f"Unknown trajectory {name!r}. Choose one of: {_listing(self.known)}.")

    def __str__(self) -> str:
        # KeyError would print the message in quotes; show it as written.
        return str(self.args[0])


class InputFileNotFound(InvalidInputFile, FileNotFoundError):
    """An input file does not exist (also a FileNotFoundError, for callers that catch that)."""


class UnknownKeypoint(QPRetargetError, ValueError):
    """A keypoint name or index is not one of the 21 MediaPipe keypoints."""

    def __init__(self, keypoint: object, known: Iterable[str]):
        self.keypoint = keypoint
        self.known = list(known)
        super().__init__(
            f"Unknown keypoint {keypoint!r}. Give an index 0-{len(self.known) - 1} or one of: "
            f"{', '.join(self.known)}."
        )


class UnknownFinger(QPRetargetError, ValueError):
    """A finger name is not one of the five fingers."""

    def __init__(self, finger: object, known: Iterable[str]):
        self.finger = finger
        self.known = list(known)
        super().__init__(f"Unknown finger {finger!r}. Choose one of: {', '.join(self.known)}.")


class UnknownTaskFrame(QPRetargetError, ValueError):
    """A task was asked to work in a frame it does not support."""

    def __init__(self, frame: object, known: Iterable[str]):
        self.frame = frame
        self.known = list(known)
        super().__init__(f"Unknown task frame {frame!r}. Choose one of: {', '.join(self.known)}.")


class UnknownJoint(QPRetargetError, ValueError):
    """A joint name is not in the model."""

    def __init__(self, joint: object, known: Iterable[str]):
        self.joint = joint
        self.known = sorted(known)
        super().__init__(f"Unknown joint {joint!r}. The model has: {_listing(self.known)}.")


class TargetNotSet(QPRetargetError, _mink.TargetNotSet):
    """A task was evaluated before its target was set (also a mink ``TargetNotSet``)."""

    def __init__(self, cls_name: str, setter: str = "set_target"):
        Exception.__init__(
            self,
            f"No target set for {cls_name}. Call {setter}(...) or "
            "set_target_from_configuration(configuration) first.",
        )


class InvalidTarget(QPRetargetError, _mink.InvalidTarget, ValueError):
    """A task target has the wrong shape or holds NaN or infinity (also mink's)."""


class InvalidTaskDefinition(QPRetargetError, _mink.TaskDefinitionError, ValueError):
    """A task is ill-formed, e.g. a cost of the wrong shape or negative (also mink's)."""


class NoCoupledJoints(QPRetargetError):
    """A coupling task found no joint pairs to couple."""


class NoCollisionPairs(QPRetargetError):
    """A collision limit was built from geom pairs that can never collide."""


class PeerNotInstalled(QPRetargetError, ImportError):
    """A peer retargeting library (e.g. dex-retargeting) is not importable (also ImportError).

    The message carries the pip command that installs it.
    """

    def __init__(self, peer: str, reason: str, pip_command: str):
        self.peer = peer
        self.pip_command = pip_command
        super().__init__(f"{peer} is not available ({reason}). Install it with `{pip_command}`.")


class PeerAssetsNotFound(QPRetargetError, FileNotFoundError):
    """A peer's robot description (e.g. the dex-urdf Shadow Hand URDF) cannot be found."""
