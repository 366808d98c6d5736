"""The results file every controller writes (OUT.npz): one row per control step.

Keys (the contract; readers may rely on them, new keys may be added):

========================  ==========================================================
``t``                     (K,) control-step times [s]
``q``                     (K, nq) joint configuration after each step [rad]
``joint_names``           (nq,) joint names in qpos order
``targets``               (K, 21, 3) world-frame targets tracked at each step [m]
                          (NaN where the controller tracks no point)
``desired``               (K, 21, 3) world-frame desired points after scaling, all 21 [m]
``robot_points``          (K, 21, 3) the robot's keypoint sites by forward kinematics of q
``site_names``            (21,) robot point behind each keypoint (site or body+offset)
``model``                 model name or path
``model_xml``             MJCF of the compiled model: it compiles to the run's joint
                          ranges exactly, and names its files (meshes, textures) by
                          the keys of ``model_assets``, without folders
``model_assets``          (B,) uint8: a zip archive of those files (empty for a model
                          without files); see "Reading a results file" below
``step_time``             (K,) wall seconds spent in the controller's step
``hpe_t``, ``keypoints``  the input as read: (N,), (N, 21, 3)
``settings``              JSON string of every setting of the run; ``settings["config"]``
                          is the :class:`~qpretarget.config.RetargeterConfig` as a dict
                          (null when it held an object, such as a filter object), from
                          which ``Retargeter(config=...)`` or ``qpretarget retarget
                          --config`` rebuilds the run; ``settings["skipped_readings"]``
                          counts the skipped readings by reason (every reason of
                          ``preprocess.SKIP_REASONS``, 0 included), with their total
                          ``readings_skipped`` beside ``readings_used``
``palm_pose``             (K, 4, 3) the hand frame's world pose: position, then rotation rows
``palm_target``           (K, 4, 3) the palm pose the arm tracks (NaN when not tracked)
``desired_unfiltered``    (K, 21, 3) ``desired`` without the low-pass filter (for lag)
``lower``, ``upper``      (nq,) joint limits of the model
========================  ==========================================================

Hand-frame targets are placed in the world with the palm pose of ``q`` at the same step, so
``robot_points - targets`` is the finger tracking error, whatever the arm's error.

Reading a results file with numpy and MuJoCo only (no qpretarget)::

    import io, zipfile
    import mujoco, numpy as np

    with np.load("out.npz") as out:
        with zipfile.ZipFile(io.BytesIO(out["model_assets"].tobytes())) as archive:
            assets = {name: archive.read(name) for name in archive.namelist()}
        model = mujoco.MjModel.from_xml_string(str(out["model_xml"]), assets=assets)
        # model.jnt_range equals out["lower"] / out["upper"] on the limited joints

With qpretarget, :meth:`RetargetResult.compile_model` does the same. Files written before
``model_assets`` existed lack the key; read them as having no files.
"""

from __future__ import annotations

import io
import json
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .atomic_files import write_with
from .embedded_model import compile_embedded_model, read_assets_zip
from .exceptions import InvalidInputFile, InvalidParameter

__all__ = [
    "REQUIRED_KEYS",
    "RetargetResult",
]

REQUIRED_KEYS = ("t", "q", "joint_names", "targets", "robot_points", "site_names", "model",
                 "model_xml", "step_time", "hpe_t", "keypoints", "settings")


@dataclass
class RetargetResult:
    """A retargeting run, step by step; see the module docstring for every field.

    Example:
        >>> import numpy as np
        >>> result = RetargetResult.empty(nq=2, joint_names=["a", "b"])
        >>> result.q.shape
        (0, 2)
    """

    t: np.ndarray
    q: np.ndarray
    joint_names: np.ndarray
    targets: np.ndarray
    desired: np.ndarray
    robot_points: np.ndarray
    site_names: np.ndarray
    step_time: np.ndarray
    hpe_t: np.ndarray
    keypoints: np.ndarray
    model: str = ""
    model_xml: str = ""
    settings: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    model_assets: dict[str, bytes] = field(default_factory=dict)

    @classmethod
    def empty(cls, nq: int, joint_names) -> RetargetResult:
        """A result with no steps (for type-stable construction)."""
        return cls(np.zeros(0), np.zeros((0, nq)), np.asarray(joint_names),
                   np.zeros((0, 21, 3)), np.zeros((0, 21, 3)), np.zeros((0, 21, 3)),
                   np.asarray([""] * 21), np.zeros(0), np.zeros(0), np.zeros((0, 21, 3)))

    def save(self, path: str | Path) -> Path:
        """Write the result as a compressed ``.npz`` (the OUT.npz contract).

        Raises:
            InvalidParameter: ``path`` does not end in ``.npz`` (numpy would add the
                suffix, and the file would not be where the caller said).
        """
        path = Path(path)
        if path.suffix != ".npz":
            raise InvalidParameter(
                f"Results files are .npz archives; {path} ends otherwise (numpy would write "
                f"{path}.npz). Give a name ending in .npz, in lower case.")
        if not path.parent.exists():
            path.parent.mkdir(parents=True, exist_ok=True)
        # Any: numpy's stub types savez_compressed(**arrays) against its keyword
        # ``allow_pickle: bool`` as well, so a dict of arrays is rejected.
        extra: dict[str, Any] = self.extra
        arrays = dict(
            t=self.t, q=self.q, joint_names=np.asarray(self.joint_names, dtype=str),
            targets=self.targets, desired=self.desired, robot_points=self.robot_points,
            site_names=np.asarray(self.site_names, dtype=str), model=np.asarray(self.model),
            model_xml=np.asarray(self.model_xml), step_time=self.step_time, hpe_t=self.hpe_t,
            keypoints=self.keypoints, settings=np.asarray(json.dumps(self.settings)),
            model_assets=zip_files(self.model_assets), **extra)
        # Whole or not at all: an interrupt or a full disk leaves the previous file.
        return write_with(path, lambda stream: np.savez_compressed(stream, **arrays))

    @property
    def config(self) -> Any:
        """The run's :class:`~qpretarget.config.RetargeterConfig` (from
        ``settings["config"]``), or None when the settings hold none.

        Example:
            >>> from qpretarget import Retargeter
            >>> from qpretarget.synth import sample_hpe, slow_trajectory
            >>> retargeter = Retargeter("shadow_hand", controller="clik-single")
            >>> result = retargeter.run(*sample_hpe(slow_trajectory(duration=0.2), rate=10.0))
            >>> result.config == retargeter.config
            True
        """
        from .config import RetargeterConfig

        data = self.settings.get("config")
        return None if data is None else RetargeterConfig.from_dict(data)

    def compile_model(self, label: str = "the results"):
        """The ``mujoco.MjModel`` of ``model_xml`` with ``model_assets``, from any folder,
        and from them alone (:func:`~qpretarget.embedded_model.compile_embedded_model`:
        no file of the disk is read, sizes are bounded; ``label`` names the file in an
        error).

        Raises:
            InvalidInputFile: The model is refused, or does not compile.

        Example:
            >>> from qpretarget.models import load_model
            >>> robot = load_model("shadow_hand")
            >>> result = RetargetResult.empty(robot.nq, robot.joint_names)
            >>> result.model_xml = robot.to_xml()
            >>> result.compile_model().nq
            24
        """
        return compile_embedded_model(self.model_xml, self.model_assets, label)

    @classmethod
    def load(cls, path: str | Path) -> RetargetResult:
        """Read a results file written by :meth:`save`."""
        with np.load(path, allow_pickle=False) as data:
            missing = [key for key in REQUIRED_KEYS if key not in data.files]
            if missing:
                raise InvalidInputFile(
                    f"{path} is not a qpretarget results file: it lacks {', '.join(missing)}.")
            known = set(REQUIRED_KEYS) | {"desired", "model_assets"}
            desired = data["desired"] if "desired" in data.files else data["targets"]
            assets = (read_assets_zip(data["model_assets"], str(path))
                      if "model_assets" in data.files else {})
            try:
                settings = json.loads(str(data["settings"]))
            except ValueError as error:  # JSONDecodeError, or nested past the recursion limit
                raise InvalidInputFile(f"{path}: its settings are not JSON ({error}).") from None
            except RecursionError:
                raise InvalidInputFile(f"{path}: its settings are nested too deep to read.") \
                    from None
            if not isinstance(settings, dict):
                raise InvalidInputFile(f"{path}: its settings are {type(settings).__name__}, "
                                       "not a JSON object.")
            return cls(data["t"], data["q"], data["joint_names"], data["targets"], desired,
                       data["robot_points"], data["site_names"], data["step_time"],
                       data["hpe_t"], data["keypoints"], str(data["model"]),
                       str(data["model_xml"]), settings,
                       {k: data[k] for k in data.files if k not in known}, assets)


def zip_files(files: Mapping[str, bytes]) -> np.ndarray:
    """A zip archive of ``files`` as a uint8 array (stored, not deflated: the npz is): the
    ``model_assets`` of a results or trial file.

    Example:
        >>> zip_files({}).dtype, zip_files({"a.stl": b"solid"}).size > 0
        (dtype('uint8'), True)
    """
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_STORED) as archive:
        for name in sorted(files):
            # A fixed date, so that the same files give the same bytes.
            archive.writestr(zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0)),
                             files[name])
    return np.frombuffer(buffer.getvalue(), dtype=np.uint8)

