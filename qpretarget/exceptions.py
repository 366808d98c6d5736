"""Exceptions and warnings raised by qpretarget, each saying what to do next."""

from __future__ import annotations

import os
from collections.abc import Iterable

# The task and limit errors below also derive from mink's own, so code written for mink
# (``except mink.exceptions.TargetNotSet``) keeps working with our tasks.
from mink import exceptions as _mink

__all__ = [
    "BadReading",
    "CalibrationWarning",
    "DegeneratePointSet",
    "InaccurateSolutionWarning",
    "InputFileNotFound",
    "InputTooLarge",
    "InvalidInputFile",
    "InvalidKeypointMap",
    "InvalidKeypoints",
    "InvalidModelFile",
    "InvalidParameter",
    "InvalidRotation",
    "InvalidScene",
    "InvalidTarget",
    "InvalidTaskDefinition",
    "IterativeSolverDeadlineWarning",
    "ModelFileNotFound",
    "ModelFileWarning",
    "ModelNotFound",
    "NoCollisionPairs",
    "NoCoupledJoints",
    "NoSolutionFound",
    "NonFiniteInput",
    "OPTION",
    "OutputNotWritable",
    "PeerAssetsNotFound",
    "PeerNotInstalled",
    "QPRetargetError",
    "QPRetargetWarning",
    "RenderingUnavailable",
    "RunTooLarge",
    "SceneNotFound",
    "SkippedReadingWarning",
    "SolverFailureWarning",
    "SolverNotInstalled",
    "TargetNotSet",
    "UnknownController",
    "UnknownFilter",
    "UnknownFinger",
    "UnknownJoint",
    "UnknownKeypoint",
    "UnknownTaskFrame",
    "UnknownTrajectory",
    "UntrustedPickle",
    "VideoExtraNotInstalled",
    "ViewerUnavailable",
]

#: The placeholder for an argument's name in the message of an error about that argument.
OPTION = "{option}"


class QPRetargetError(Exception):
    """Root of every error raised by qpretarget.

    An error about one argument can say which with ``parameter=``: its message is then
    written with ``{option}`` wherever the argument is named. ``str(error)`` names it as
    the Python API does (``fps``); :meth:`message_for` names it the way the caller knows it,
    e.g. as the command line's ``--fps``. ``parameter`` is None for every other error.

    Example:
        >>> error = QPRetargetError("No frame rate: pass {option}=... in Hz.", parameter="fps")
        >>> str(error), error.parameter
        ('No frame rate: pass fps=... in Hz.', 'fps')
        >>> error.message_for("--fps")
        'No frame rate: pass --fps=... in Hz.'
    """

    parameter: str | None = None
    _template: str | None = None

    def __init__(self, *args: object, parameter: str | None = None):
        if parameter is not None and args and isinstance(args[0], str):
            self.parameter = parameter
            self._template = args[0]
            args = (args[0].replace(OPTION, parameter), *args[1:])
        super().__init__(*args)

    def message_for(self, option: str) -> str:
        """The message with the argument named ``option`` (the message itself when the
        error is about no single argument).

        Example:
            >>> InvalidParameter("{option} must be > 0.", parameter="alpha").message_for(
            ...     "--alpha")
            '--alpha must be > 0.'
        """
        if self._template is None:
            return str(self)
        return self._template.replace(OPTION, option)


class QPRetargetWarning(UserWarning):
    """Root of every warning issued by qpretarget (soft problems that were handled)."""


def _listing(names: Iterable[str], limit: int = 40) -> str:
    names = sorted(names)
    shown = ", ".join(names[:limit])
    if len(names) > limit:
        shown += f", ... ({len(names) - limit} more)"
    return shown


class ModelNotFound(QPRetargetError):
    """A model name or path does not resolve to a model that loads.

    The subclasses say why when a file was meant: :class:`ModelFileNotFound` (there is no
    such file) and :class:`InvalidModelFile` (MuJoCo cannot compile it).
    """

    def __init__(self, name: str, known: Iterable[str], message: str | None = None):
        self.name = name
        self.known = sorted(known)
        super().__init__(
            message or f"Unknown model {name!r}. Use a built-in model "
            f"({_listing(self.known)}), the path of an MJCF file ending in .xml, or of a "
            "URDF file ending in .urdf."
        )


class ModelFileNotFound(ModelNotFound, FileNotFoundError):
    """The path of an MJCF file was given, and there is no file there (also a
    FileNotFoundError)."""

    def __init__(self, path: str, known: Iterable[str]):
        super().__init__(
            path, known,
            f"No such file: the model {path!r} (resolved to {os.path.abspath(path)}) does "
            "not exist. Check the path (relative paths start from the current directory), "
            f"or use a built-in model ({_listing(sorted(known))}).")


class InvalidModelFile(ModelNotFound):
    """An MJCF file exists but MuJoCo cannot compile it; the message carries MuJoCo's."""

    def __init__(self, path: str, reason: str, known: Iterable[str] = ()):
        # MuJoCo's messages span lines; one line reads better after "error:".
        self.reason = " ".join(line.strip() for line in str(reason).splitlines()
                               if line.strip())
        super().__init__(
            path, known,
            f"MuJoCo could not compile the model {path}: {self.reason}. Fix the MJCF file "
            "(it must load with mujoco.MjModel.from_xml_path).")


class ModelFileWarning(QPRetargetWarning):
    """A model file was loaded with some of it left out: e.g. URDF meshes in a format
    MuJoCo cannot decode (.glb, .dae). The message names what was dropped and how to keep
    it (convert the files to .obj or .stl)."""


class InvalidKeypointMap(QPRetargetError):
    """A keypoint map names a site or body the model does not have, or is malformed."""

    def __init__(self, message: str, missing: str | None = None, available: Iterable[str] = (),
                 *, parameter: str | None = None):
        self.missing = missing
        self.available = sorted(available)
        if self.available:
            message += f" The model has: {_listing(self.available)}."
        super().__init__(message, parameter=parameter)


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


class VideoExtraNotInstalled(InvalidInputFile, ImportError):
    """A video was given, and MediaPipe (the ``video`` extra) is not installed; the message
    carries the pip command that installs it (also an ImportError)."""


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


class NoSolutionFound(QPRetargetError, _mink.NoSolutionFound):
    """A QP solve found no solution (also mink's ``NoSolutionFound``).

    Attributes:
        solver: The solver's name.
        result: What the back-end returned (a ``QPResult``: its ``status`` says why), or
            None.
    """

    def __init__(self, solver: str, result: object = None):
        self.solver = solver
        self.result = result
        status = getattr(result, "status", "")
        Exception.__init__(
            self,
            f"QP solver {solver} failed to find a solution{f' ({status})' if status else ''}."
            " Check that the limits and hard constraints can be met together, or try another"
            " solver.")


class SolverFailureWarning(QPRetargetWarning):
    """A QP solve failed inside the control loop; the configuration was held."""


class InaccurateSolutionWarning(SolverFailureWarning):
    """A QP solver's answer left its box bounds by more than rounding (but little enough to
    be an inaccurate solution of the problem), and was projected onto them; counted in
    ``stats.projected_solves``. Tighter solver tolerances (``solver_options``) avoid it."""


class IterativeSolverDeadlineWarning(QPRetargetWarning):
    """A controller was built with an iterative QP solver that, as measured, does not meet
    a real-time control period; the message gives the figures and the solver to use."""


class BadReading(InvalidKeypoints):
    """An HPE reading was refused (raised only with ``strict=True``; by default such a
    reading is skipped and counted, see :class:`~qpretarget.preprocess.PreprocessStats`).

    Attributes:
        reason: Why, one of :data:`qpretarget.preprocess.SKIP_REASONS` (``"degenerate"``,
            ``"wrong_hand"``, ...).

    Example:
        >>> error = BadReading("wrong_hand", "The reading is a left hand.")
        >>> error.reason, str(error)
        ('wrong_hand', 'The reading is a left hand.')
    """

    def __init__(self, reason: str, message: str):
        self.reason = reason
        super().__init__(message)


class SkippedReadingWarning(QPRetargetWarning):
    """HPE readings were skipped for a reason worth the user's attention (a left hand, a
    reading out of scale or out of the arm's reach); issued once per reason and stream."""


class CalibrationWarning(QPRetargetWarning):
    """The HPE frame's calibration, taken on the first used reading, was taken again on a
    later one, because the readings after the first agree with each other and not with it
    (see :data:`qpretarget.preprocess.RECALIBRATE_AFTER`)."""


class UntrustedPickle(InvalidInputFile):
    """A pickled input needs more than numpy arrays, lists, dicts and numbers to load, and
    loading it could run code; the message says how to allow it for a trusted file."""


class InputTooLarge(InvalidInputFile):
    """An input file holds, or its headers claim, more than a reader may allocate for it
    (:data:`qpretarget.bounds.MAX_INPUT_BYTES`); refused before allocating."""


class RunTooLarge(InvalidParameter):
    """A run would hold more control steps or resampled readings than the memory bound
    allows; refused before anything is allocated."""


class OutputNotWritable(QPRetargetError, OSError):
    """A file cannot be written (a folder in its place, no folder, no permission, a full
    disk); nothing was left behind, and the file that was there before is unchanged."""


class RenderingUnavailable(QPRetargetError):
    """MuJoCo cannot render offscreen here: no OpenGL back-end starts (EGL, OSMesa or a
    window system); the message carries the back-end's reason and what to install or set."""


class ViewerUnavailable(QPRetargetError):
    """MuJoCo's interactive viewer cannot open here (no display, no GLFW, or macOS without
    ``mjpython``); the message says how to watch the motion anyway."""


class SceneNotFound(QPRetargetError, FileNotFoundError):
    """A scene name or path resolves to no scene file; the message lists the shipped ones."""

    def __init__(self, name: str, known: Iterable[str]):
        self.name = name
        self.known = sorted(known)
        super().__init__(
            f"Unknown scene {name!r}. Use a shipped scene ({_listing(self.known)}) or the "
            "path of an MJCF scene file ending in .xml (copy one from assets/scenes/).")


class InvalidScene(QPRetargetError, ValueError):
    """A scene file does not describe a simulation this library can run; the message says
    what to add or change in the file."""

    def __init__(self, name: str, reason: str):
        self.name = name
        super().__init__(f"The scene {name} cannot be used: {reason}.")
