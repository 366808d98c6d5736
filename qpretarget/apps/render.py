"""Offscreen videos and frames of a retargeting run or a simulation trial (``qpretarget render``).

One renderer serves both kinds of file: a :class:`Playback` is a recorded motion (a MuJoCo
model, its full ``qpos`` over time, the human keypoints and the tracked targets), read from
an OUT.npz (:meth:`Playback.from_result`) or a trial of ``qpretarget sim grasp``
(:meth:`Playback.from_trial`); :func:`render_playback` draws it with
:class:`OffscreenRenderer` into an MP4 (imageio with its ffmpeg plug-in) or PNG frames.
The human hand is drawn as MediaPipe's skeleton beside the robot, so both can be watched
at once; the targets the controller tracks are drawn on the robot as small dots.

Headless machines: MuJoCo picks its OpenGL back-end once, when ``import mujoco`` runs (the
``MUJOCO_GL`` variable), and qpretarget imports MuJoCo on ``import qpretarget``, so setting
the variable later does not change ``mujoco.Renderer``. :func:`offscreen_context` therefore
makes the GL context itself: ``MUJOCO_GL`` when it is set, else EGL when there is no display
(and it sets ``MUJOCO_GL=egl`` for any process started later), else MuJoCo's own choice.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import time
import zipfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from ..atomic_files import atomic_path
from ..embedded_model import compile_embedded_model, read_assets_zip
from ..exceptions import (
    DegeneratePointSet,
    InvalidInputFile,
    InvalidParameter,
    InvalidRotation,
    NonFiniteInput,
    RenderingUnavailable,
)
from ..io import check_regular_file
from ..keypoints import KEYPOINT_NAMES, NUM_KEYPOINTS, PALM_INDICES
from ..registration import umeyama
from ..results import RetargetResult

#: The bones of the drawn human hand: MediaPipe Hands' ``HAND_CONNECTIONS`` (21 pairs of
#: keypoint indices, the wrist to each finger base, each finger's chain, the MCP row).
HAND_BONES: tuple[tuple[int, int], ...] = (
    (0, 1), (1, 2), (2, 3), (3, 4),
    (0, 5), (5, 6), (6, 7), (7, 8),
    (5, 9), (9, 10), (10, 11), (11, 12),
    (9, 13), (13, 14), (14, 15), (15, 16),
    (13, 17), (0, 17), (17, 18), (18, 19), (19, 20),
)  # fmt: skip

#: Colours (RGBA) of the human hand and of the tracked targets.
HUMAN_RGBA = np.array([1.0, 0.55, 0.1, 1.0], dtype=np.float32)
TARGET_RGBA = np.array([0.2, 0.9, 0.3, 1.0], dtype=np.float32)

#: How far beside the robot the human hand is drawn, along the camera's left [m]: a
#: hand's length and a bit, so the two do not overlap.
HUMAN_OFFSET_M = 0.25

#: The default view direction of the automatic camera [deg] (the README picture's).
AUTO_AZIMUTH, AUTO_ELEVATION = 140.0, -20.0

#: The widest shadow map rendered [px]: plenty for frames of a few hundred pixels, and
#: on a CPU (llvmpipe) half the time per frame of MuJoCo's default 4096 (measured on a
#: 320x240 trial frame: 0.11 s against 0.20 s of CPU; 0.03 s without shadows).
SHADOW_MAP_PX = 1024

#: Images up to this height [px] are drawn with spheres and capsules of at most these
#: (slices, stacks), not MuJoCo's (28, 16): no difference to see at 320x240, and on a CPU
#: a frame of the demo's takes about a third of the time.
SMALL_IMAGE_PX, SMALL_IMAGE_SLICES = 480, (16, 8)

#: Video containers written with H.264 (ffmpeg's libx264).
VIDEO_SUFFIXES = (".mp4", ".mkv", ".mov")

#: The OpenGL back-ends of ``MUJOCO_GL`` that need no display.
HEADLESS_BACKENDS = ("egl", "osmesa")

#: The largest image side rendered [px] (8K; an offscreen buffer of that size already
#: takes a few hundred MB), the highest video rate [Hz] and the most frames in one call
#: (about an hour at 30 Hz): larger values are refused before anything is allocated.
MAX_IMAGE_PX, MAX_FPS, MAX_FRAMES = 8192, 1000.0, 100_000


def has_display() -> bool:
    """True when a window system is reachable by name: ``DISPLAY`` or ``WAYLAND_DISPLAY``
    on Linux and the BSDs; always on macOS and Windows.

    Example:
        >>> isinstance(has_display(), bool)
        True
    """
    if sys.platform.startswith(("linux", "freebsd", "openbsd", "netbsd")):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


def prefer_headless_gl() -> str:
    """The OpenGL back-end offscreen rendering uses, as ``MUJOCO_GL`` names it.

    ``MUJOCO_GL`` when set; else, without a display, ``egl``, which this also writes into
    ``MUJOCO_GL`` so that a process started later (and a later ``import mujoco``) uses it;
    else ``""``, MuJoCo's own choice (GLFW).

    Example:
        >>> prefer_headless_gl() in ("", "egl", "osmesa", "glfw", "glx", "cgl", "wgl")
        True
    """
    backend = os.environ.get("MUJOCO_GL", "").strip().lower()
    if not backend and not has_display():
        os.environ["MUJOCO_GL"] = backend = "egl"
    return backend


def offscreen_context(width: int, height: int):
    """A current OpenGL context for offscreen rendering (see the module docstring).

    Raises:
        RenderingUnavailable: No back-end starts; the message says what to install or set.

    Example:
        >>> context = offscreen_context(32, 24)
        >>> context.free()
    """
    backend = prefer_headless_gl()
    missing = _missing_gl_library(backend)
    if missing:
        raise RenderingUnavailable(f"MuJoCo cannot render offscreen with MUJOCO_GL={backend}: "
                                   f"{missing}. Use MUJOCO_GL=egl.")
    try:
        if backend == "egl":
            from mujoco.egl import GLContext
        elif backend == "osmesa":
            from mujoco.osmesa import GLContext
        else:
            GLContext = mujoco.GLContext
        context = GLContext(width, height)
        context.make_current()
    except Exception as error:  # each back-end fails in its own way (ImportError, GLError...)
        hint = ("install the EGL library (Debian: apt-get install libegl1) or set "
                "MUJOCO_GL=osmesa (apt-get install libosmesa6)" if backend == "egl"
                else "set MUJOCO_GL=egl (apt-get install libegl1)")
        raise RenderingUnavailable(
            f"MuJoCo cannot render offscreen with the {backend or 'default (GLFW)'} OpenGL "
            f"back-end: {type(error).__name__}: {error}. To render, {hint}.") from None
    return context


def _missing_gl_library(backend: str) -> str | None:
    """Why ``backend`` cannot start here, when that is known without starting it (which,
    for these, fails with a stack of errors and warnings from the library's destructor
    or from GLFW): OSMesa's library not installed, or a window system's back-end without
    a display. None otherwise."""
    import ctypes.util

    if backend == "osmesa" and not ctypes.util.find_library("OSMesa"):
        return "the OSMesa library is not installed (Debian: apt-get install libosmesa6)"
    if backend in ("", "glfw", "glx") and not has_display():
        return (f"the {backend or 'default (GLFW)'} back-end needs a display, and there is "
                "none (DISPLAY and WAYLAND_DISPLAY are not set)")
    return None


def check_image_size(width: int, height: int) -> None:
    """Refuse an image size outside 1 .. :data:`MAX_IMAGE_PX` on either side.

    Example:
        >>> try:
        ...     check_image_size(100_000, 240)
        ... except InvalidParameter as error:
        ...     print(error.message_for("--width"))
        --width 100000: images are at most 8192 px wide and high; give a smaller size.
    """
    for name, value in (("width", width), ("height", height)):
        if not 1 <= value <= MAX_IMAGE_PX:
            raise InvalidParameter(f"{{option}} {value}: images are at most {MAX_IMAGE_PX} "
                                   "px wide and high; give a smaller size.", parameter=name)


class OffscreenRenderer:
    """MuJoCo's renderer for one model at a fixed image size, in its own GL context.

    Each :meth:`render` builds the scene of a state (``mjv_updateScene``), lets a callback
    add geoms to it (the keypoints: ``mjv_initGeom`` into ``scene.geoms``), draws it into
    the offscreen buffer and reads the pixels back. The model's offscreen buffer is
    enlarged when the image is larger than it (``model.vis.global_.offwidth``), its
    shadow map made :data:`SHADOW_MAP_PX` wide at most, and, for images up to
    :data:`SMALL_IMAGE_PX` high, its spheres and capsules drawn with fewer facets
    (:data:`SMALL_IMAGE_SLICES`): these settings of ``model.vis`` are changed in place.
    Shadows are optional: where OpenGL runs on the CPU they cost most of a frame's time.

    Example:
        >>> from qpretarget.models import load_model
        >>> model = load_model("shadow_hand").model
        >>> data = mujoco.MjData(model)
        >>> mujoco.mj_forward(model, data)
        >>> with OffscreenRenderer(model, 32, 24) as renderer:
        ...     image = renderer.render(data, free_camera(model, [0.0, 0.0, 0.1], 0.5))
        >>> image.shape, image.dtype.name
        ((24, 32, 3), 'uint8')
    """

    def __init__(self, model: mujoco.MjModel, width: int, height: int, max_geom: int = 10000,
                 shadows: bool = True):
        if width < 1 or height < 1:
            raise InvalidParameter(f"An image needs a positive size, got {width}x{height}.")
        check_image_size(width, height)
        self.model, self.width, self.height = model, int(width), int(height)
        visual = model.vis.global_
        visual.offwidth, visual.offheight = (max(visual.offwidth, self.width),
                                             max(visual.offheight, self.height))
        quality = model.vis.quality
        quality.shadowsize = min(quality.shadowsize, SHADOW_MAP_PX)
        if self.height <= SMALL_IMAGE_PX:
            quality.numslices = min(quality.numslices, SMALL_IMAGE_SLICES[0])
            quality.numstacks = min(quality.numstacks, SMALL_IMAGE_SLICES[1])
        self._gl = offscreen_context(self.width, self.height)
        font = (mujoco.mjtFontScale.mjFONTSCALE_100 if self.height < 400
                else mujoco.mjtFontScale.mjFONTSCALE_150)
        self._context = mujoco.MjrContext(model, font)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._context)
        self.scene = mujoco.MjvScene(model, max_geom)
        self.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = shadows
        self.option = mujoco.MjvOption()
        self._perturb = mujoco.MjvPerturb()
        self._viewport = mujoco.MjrRect(0, 0, self.width, self.height)
        self._pixels = np.empty((self.height, self.width, 3), dtype=np.uint8)

    def render(self, data: mujoco.MjData, camera: mujoco.MjvCamera,
               draw: Callable[[mujoco.MjvScene], None] | None = None,
               text: tuple[str, str] | None = None) -> np.ndarray:
        """The (height, width, 3) uint8 image of ``data`` (positions already computed,
        e.g. by ``mj_forward``), seen by ``camera``; ``draw(scene)`` adds geoms first and
        ``text`` (left column, right column) is written in the top-left corner."""
        self._gl.make_current()
        mujoco.mjv_updateScene(self.model, data, self.option, self._perturb, camera,
                               mujoco.mjtCatBit.mjCAT_ALL, self.scene)
        if draw is not None:
            draw(self.scene)
        mujoco.mjr_render(self._viewport, self.scene, self._context)
        if text is not None:
            mujoco.mjr_overlay(mujoco.mjtFont.mjFONT_NORMAL, mujoco.mjtGridPos.mjGRID_TOPLEFT,
                               self._viewport, text[0], text[1], self._context)
        mujoco.mjr_readPixels(self._pixels, None, self._viewport, self._context)
        return np.flipud(self._pixels).copy()  # OpenGL's rows run bottom-up

    def close(self) -> None:
        """Free the GL resources (the renderer cannot render afterwards)."""
        if self._gl is not None:
            self._context.free()
            self._gl.free()
            self._gl = None

    def __enter__(self) -> OffscreenRenderer:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


def free_camera(model: mujoco.MjModel, lookat, distance: float,
                azimuth: float = AUTO_AZIMUTH, elevation: float = AUTO_ELEVATION
                ) -> mujoco.MjvCamera:
    """A free camera looking at ``lookat`` [m] from ``distance`` [m], at ``azimuth`` and
    ``elevation`` [deg] (MuJoCo's convention: it looks along
    :math:`(\\cos e \\cos a, \\cos e \\sin a, \\sin e)`).

    Example:
        >>> from qpretarget.models import load_model
        >>> free_camera(load_model("shadow_hand").model, [0, 0, 0.1], 0.5).distance
        0.5
    """
    camera = mujoco.MjvCamera()
    mujoco.mjv_defaultFreeCamera(model, camera)
    camera.lookat[:] = lookat
    camera.distance, camera.azimuth, camera.elevation = float(distance), azimuth, elevation
    return camera


def camera_right(azimuth: float, elevation: float) -> np.ndarray:
    """The unit vector to the right of the image of a free camera at ``azimuth`` and
    ``elevation`` [deg]: the view direction crossed with the world's up (+z).

    Example:
        >>> (camera_right(90.0, -20.0).round(6) + 0.0).tolist()  # along +y: right is +x
        [1.0, 0.0, 0.0]
    """
    a, e = np.radians(azimuth), np.radians(elevation)
    forward = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    right = np.cross(forward, [0.0, 0.0, 1.0])
    return right / np.linalg.norm(right)


def draw_points(scene: mujoco.MjvScene, points: np.ndarray, rgba: np.ndarray,
                radius: float) -> int:
    """Add a sphere of ``radius`` [m] at each finite row of ``points`` (N, 3) [m] to
    ``scene``; returns how many were added (fewer when the scene is full).

    Example:
        >>> from qpretarget.models import load_model
        >>> scene = mujoco.MjvScene(load_model("shadow_hand").model, 100)
        >>> draw_points(scene, np.array([[0.0, 0.0, 0.1], [np.nan, 0, 0]]), TARGET_RGBA, 0.01)
        1
    """
    added = 0
    for point in np.asarray(points, dtype=float):
        if scene.ngeom >= scene.maxgeom or not np.all(np.isfinite(point)):
            continue
        geom = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_SPHERE, np.array([radius, 0.0, 0.0]),
                            point, np.eye(3).ravel(), rgba)
        geom.castshadow = 0  # a drawing, not a body: no shadow on the table
        scene.ngeom += 1
        added += 1
    return added


def draw_hand(scene: mujoco.MjvScene, points: np.ndarray, rgba: np.ndarray = HUMAN_RGBA,
              radius: float = 0.005) -> int:
    """Add a hand skeleton to ``scene``: a sphere at each of the 21 keypoints (21, 3) [m]
    and a capsule along each of :data:`HAND_BONES`; returns the number of geoms added.

    Example:
        >>> from qpretarget.models import load_model
        >>> from qpretarget.synth import sample_hpe, slow_trajectory
        >>> scene = mujoco.MjvScene(load_model("shadow_hand").model, 100)
        >>> _, frames = sample_hpe(slow_trajectory(duration=0.2), rate=10.0)
        >>> draw_hand(scene, frames[0])
        42
    """
    points = np.asarray(points, dtype=float)
    added = draw_points(scene, points, rgba, radius)
    for start, end in HAND_BONES:
        if scene.ngeom >= scene.maxgeom or not np.all(np.isfinite(points[[start, end]])):
            continue
        geom = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3),
                            np.eye(3).ravel(), rgba)
        mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_CAPSULE, 0.5 * radius,
                             points[start], points[end])
        geom.castshadow = 0
        scene.ngeom += 1
        added += 1
    return added


@dataclass
class Playback:
    """A recorded motion to show: a model, its full state over time, and the points drawn.

    Attributes:
        model: The MuJoCo model the states belong to (the robot, or a whole scene).
        t: (K,) time of each state [s].
        qpos: (K, model.nq) the full ``qpos`` of each state.
        human: (N, 21, 3) human keypoint readings [m], NaN rows where there was none.
        human_index: (K,) the reading shown with each state (-1: none yet).
        human_frame: (K, 21, 3) points to place each reading on (a rigid fit of its palm,
            wrist and MCPs, so the hand is shown at its own size in the robot's pose), or
            None when the readings are world-frame already.
        targets: (K, 21, 3) world-frame points the controller tracked (NaN: none), or None.
        extra_focus: (K, P, 3) more points the automatic camera keeps in view (the object).
        title: A line naming the run (controller, object, outcome).
        kind: ``"result"`` (an OUT.npz) or ``"trial"`` (a simulation trial).

    Example:
        >>> from qpretarget import Retargeter
        >>> from qpretarget.synth import sample_hpe, slow_trajectory
        >>> result = Retargeter("shadow_hand").run(*sample_hpe(slow_trajectory(duration=0.5),
        ...                                                    rate=10.0))
        >>> playback = Playback.from_result(result)
        >>> playback.qpos.shape == (len(result.t), 24), playback.human_at(20).shape
        (True, (21, 3))
    """

    model: mujoco.MjModel
    t: np.ndarray
    qpos: np.ndarray
    human: np.ndarray
    human_index: np.ndarray
    human_frame: np.ndarray | None = None
    targets: np.ndarray | None = None
    extra_focus: np.ndarray | None = None
    title: str = ""
    kind: str = "result"
    _focus_sites: list[int] = field(default_factory=list, init=False, repr=False)

    def __post_init__(self) -> None:
        # The robot's keypoint sites (as the built-in models name them), else every body,
        # are what the automatic camera frames.
        names = set(KEYPOINT_NAMES)
        self._focus_sites = [i for i in range(self.model.nsite)
                             if mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_SITE, i)
                             in names]

    @classmethod
    def from_result(cls, result: str | Path | RetargetResult) -> Playback:
        """The playback of a retargeting run: an OUT.npz path or a
        :class:`~qpretarget.results.RetargetResult`."""
        label = "the results"
        if not isinstance(result, RetargetResult):
            label = str(result)
            result = RetargetResult.load(_existing(result))
        model = result.compile_model(label)
        t = _checked_times(result.t, label)
        q = np.asarray(result.q, dtype=float)
        names = np.asarray(result.joint_names).ravel()
        if q.ndim != 2 or len(q) != len(t) or q.shape[1] not in (model.nq, len(names)):
            raise InvalidInputFile(f"{label}: q has shape {q.shape}; a run of {len(t)} steps "
                                   f"on its model needs ({len(t)}, {len(names)}), a value per "
                                   "joint_names.")
        if not np.all(np.isfinite(q)):
            raise InvalidInputFile(f"{label}: q holds values that are not finite.")
        qpos = (q if q.shape[1:] == (model.nq,)
                else _qpos_from_joints(model, names, q))
        hpe_t = _checked_times(result.hpe_t, label, "hpe_t")
        index = np.searchsorted(hpe_t, np.asarray(result.t) + 1e-9, side="right") - 1
        config = result.settings.get("config") or {}
        controller = config.get("controller") or result.settings.get("controller", "")
        title = f"{controller} on {Path(str(result.model)).name}".strip()
        return cls(model, t, qpos,
                   np.asarray(result.keypoints, dtype=float), index,
                   human_frame=np.asarray(result.desired, dtype=float),
                   targets=np.asarray(result.targets, dtype=float), title=title,
                   kind="result")

    @classmethod
    def from_trial(cls, trial: str | Path | Mapping[str, Any]) -> Playback:
        """The playback of a simulation trial: a ``DIR/trials/<name>.npz`` of ``qpretarget
        sim grasp`` (or its arrays as a mapping): ``t``, ``model_xml`` (the whole scene),
        ``qpos`` (the scene's full qpos; without it, ``q`` by ``joint_names`` and the
        object's free joint ``object_joint`` at ``object_pos``, ``object_quat`` (wxyz)),
        ``keypoints`` (world frame, NaN rows where none), and the scalars ``controller``,
        ``object``, ``seed``, ``success``, ``max_lift`` for the title."""
        label = str(trial) if isinstance(trial, (str, Path)) else "the trial"
        data = _read_npz(trial)
        missing = [key for key in ("t", "model_xml") if key not in data]
        if "qpos" not in data and not {"q", "joint_names"} <= set(data):
            missing.append("qpos (or q and joint_names)")
        if missing:
            raise InvalidInputFile(f"{label} is not a simulation trial: it lacks "
                                   f"{', '.join(missing)}.")
        model = compile_embedded_model(data["model_xml"], _assets(data, label), label)
        t = _checked_times(data["t"], label)
        if "qpos" in data:
            qpos = np.asarray(data["qpos"], dtype=float)
        else:
            qpos = _qpos_from_joints(model, data["joint_names"], np.asarray(data["q"], float))
            _place_free_joint(model, qpos, data)
        if qpos.shape != (len(t), model.nq):
            raise InvalidInputFile(f"{label}: qpos has shape {qpos.shape}, the scene needs "
                                   f"({len(t)}, {model.nq}).")
        human = np.asarray(data.get("keypoints", np.full((len(t), NUM_KEYPOINTS, 3), np.nan)),
                           dtype=float)
        if human.shape != (len(t), NUM_KEYPOINTS, 3):
            raise InvalidInputFile(f"{label}: keypoints has shape {human.shape}, expected "
                                   f"({len(t)}, {NUM_KEYPOINTS}, 3).")
        focus = (np.asarray(data["object_pos"], dtype=float)[:, None, :]
                 if "object_pos" in data else None)
        return cls(model, t, qpos, human, np.arange(len(t)), extra_focus=focus,
                   title=_trial_title(data), kind="trial")

    @classmethod
    def load(cls, path: str | Path) -> Playback:
        """The playback of a file of either kind, told apart by its keys.

        Raises:
            InvalidInputFile: The file is neither a results file nor a trial.
        """
        keys = set(_read_npz(path))
        if {"robot_points", "settings"} <= keys:
            return cls.from_result(path)
        if "model_xml" in keys and ({"qpos", "object_pos", "ctrl"} & keys):
            return cls.from_trial(path)
        raise InvalidInputFile(
            f"{path} is neither a retargeting results file (qpretarget retarget -o OUT.npz) "
            "nor a simulation trial (qpretarget sim grasp: DIR/trials/*.npz); its keys are "
            f"{', '.join(sorted(keys)) or 'none'}.")

    @property
    def duration(self) -> float:
        """The time the states span [s]."""
        return float(self.t[-1] - self.t[0]) if len(self.t) else 0.0

    def human_at(self, k: int) -> np.ndarray | None:
        """The human keypoints (21, 3) in the world shown with state ``k``, or None.

        A reading with its own frame (an OUT.npz's HPE input) is moved onto state ``k``'s
        desired points by the rigid fit of its palm (wrist and MCPs; no scale), so the
        human hand keeps its size and takes the pose the robot is asked to reach.
        """
        j = int(self.human_index[k])
        if j < 0 or not np.all(np.isfinite(self.human[j])):
            return None
        points = self.human[j]
        if self.human_frame is None:
            return points
        onto = self.human_frame[k]
        palm = list(PALM_INDICES)
        if not np.all(np.isfinite(onto[palm])):
            return None
        try:
            return umeyama(points[palm], onto[palm], with_scale=False).apply(points)
        except (DegeneratePointSet, InvalidRotation, NonFiniteInput):
            return None

    def frame_indices(self, fps: float, speed: float = 1.0) -> np.ndarray:
        """The state shown in each video frame: at ``fps`` frames per second of video,
        ``speed`` seconds of motion per second of video, the latest state at or before
        each frame's time.

        Example:
            >>> playback = Playback(mujoco.MjModel.from_xml_string("<mujoco/>"),
            ...                     np.arange(11) * 0.1, np.zeros((11, 0)),
            ...                     np.zeros((0, 21, 3)), np.full(11, -1))
            >>> playback.frame_indices(fps=5).tolist()
            [0, 2, 4, 6, 8, 10]
        """
        if not (fps > 0 and speed > 0):
            raise InvalidParameter(f"fps and speed must be > 0, got {fps} and {speed}.")
        if fps > MAX_FPS:
            raise InvalidParameter(f"{{option}} {fps:g}: videos are made at up to {MAX_FPS:g} "
                                   "frames per second; give a lower rate.", parameter="fps")
        if len(self.t) == 0:
            raise InvalidInputFile("The file holds no states to show.")
        count = math.floor(self.duration * fps / speed + 1e-9) + 1
        if count > MAX_FRAMES:
            raise InvalidParameter(
                f"{{option}} {fps:g} would make {count} frames of {self.duration:g} s of motion "
                f"at speed {speed:g}; at most {MAX_FRAMES} are made in one go: give a lower "
                "--fps or a higher --speed.", parameter="fps")
        times = self.t[0] + np.arange(count) * speed / fps
        return np.searchsorted(self.t, times + 1e-9, side="right") - 1

    def focus_points(self, data: mujoco.MjData, k: int) -> np.ndarray:
        """The points (P, 3) the automatic camera keeps in view at state ``k`` (positions
        of ``data`` already computed): the robot's keypoint sites (or every body) and the
        extra points (the object)."""
        points = (data.site_xpos[self._focus_sites] if self._focus_sites
                  else data.xpos[1:])
        if self.extra_focus is not None:
            points = np.vstack([points, self.extra_focus[k]])
        return np.asarray(points)[np.all(np.isfinite(points), axis=1)]


def _existing(path: str | Path) -> Path:
    return check_regular_file(path, "results file or trial")


def _checked_times(values: Any, label: str, key: str = "t") -> np.ndarray:
    """A file's time stamps [s] as floats, refused unless finite and in order."""
    try:
        t = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise InvalidInputFile(f"{label}: {key} is not numeric.") from None
    if t.ndim != 1 or not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
        raise InvalidInputFile(f"{label}: {key} must be one finite time [s] per step, in "
                               "order; it is not.")
    return t


def _read_npz(source: str | Path | Mapping[str, Any]) -> dict[str, Any]:
    if isinstance(source, Mapping):
        return dict(source)
    try:
        with np.load(_existing(source), allow_pickle=False) as data:
            return {key: data[key] for key in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as error:
        raise InvalidInputFile(f"{source} is not a readable .npz archive ({error}).") from None


def _assets(data: Mapping[str, Any], label: str) -> dict[str, bytes]:
    """The files a trial's ``model_xml`` names (``model_assets``, as in OUT.npz), if any."""
    return read_assets_zip(data.get("model_assets", np.zeros(0, np.uint8)), label)


def _qpos_from_joints(model: mujoco.MjModel, joint_names, q: np.ndarray) -> np.ndarray:
    """Full qpos rows from one value per named 1-dof joint (the rest at ``qpos0``)."""
    addresses = []
    for name in np.asarray(joint_names, dtype=str):
        joint = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, str(name))
        if joint < 0:
            raise InvalidInputFile(f"The joint {name!r} of the file is not in its model.")
        addresses.append(model.jnt_qposadr[joint])
    qpos = np.tile(model.qpos0, (len(q), 1))
    qpos[:, addresses] = q
    return qpos


def _place_free_joint(model: mujoco.MjModel, qpos: np.ndarray, data: Mapping[str, Any]) -> None:
    """Write a trial's object pose (``object_pos``, ``object_quat`` wxyz) into its free
    joint ``object_joint`` of ``qpos``, in place."""
    if not {"object_joint", "object_pos", "object_quat"} <= set(data):
        return
    joint = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, str(data["object_joint"]))
    if joint < 0:
        raise InvalidInputFile(f"The object joint {str(data['object_joint'])!r} is not in "
                               "the trial's scene.")
    start = model.jnt_qposadr[joint]
    qpos[:, start:start + 3] = data["object_pos"]
    qpos[:, start + 3:start + 7] = data["object_quat"]


def _trial_title(data: Mapping[str, Any]) -> str:
    def scalar(key):
        return data[key].item() if key in data else None

    # The outcome first: a small frame cuts the end of the line.
    parts = []
    if scalar("success") is not None:
        lift = scalar("max_lift")
        parts.append(("success" if bool(scalar("success")) else "failure")
                     + (f" (lift {100 * float(lift):.1f} cm)" if lift is not None else ""))
    parts += [str(value) for value in (scalar("controller"), scalar("object")) if value]
    if scalar("seed") is not None:
        parts.append(f"seed {scalar('seed')}")
    return ", ".join(parts)


@dataclass
class RenderReport:
    """What :func:`render_playback` wrote, and how long it took.

    Attributes:
        video: The video file, or None.
        frame_paths: The PNG files, in order (empty without ``frames_dir``).
        frames: The number of frames rendered.
        render_s_per_frame: Mean wall time of one frame's rendering (scene, draw, read
            back), without encoding or writing [s].
        wall_s: Wall time of the whole call, writing included [s].
    """

    video: Path | None
    frame_paths: list[Path]
    frames: int
    render_s_per_frame: float
    wall_s: float


def _parse_camera(spec: str | None) -> tuple[str, float, float] | str:
    """``auto``, ``track`` or ``AZ,EL`` (auto-framed from that direction) as (mode,
    azimuth, elevation); any other text is the name of a camera of the model."""
    spec = (spec or "auto").strip()
    if spec in ("auto", "track"):
        return spec, AUTO_AZIMUTH, AUTO_ELEVATION
    parts = spec.split(",")
    if len(parts) == 2:
        try:
            return "auto", float(parts[0]), float(parts[1])
        except ValueError:
            pass
    return spec


def _framing(points: np.ndarray, fovy: float) -> tuple[np.ndarray, float]:
    """The look-at point and distance that keep every point in view (a sphere around
    their bounding box, fitted in the vertical field of view ``fovy`` [deg])."""
    low, high = points.min(axis=0), points.max(axis=0)
    centre = 0.5 * (low + high)
    radius = max(float(np.linalg.norm(points - centre, axis=1).max()), 0.05)
    return centre, 1.2 * radius / np.sin(np.radians(fovy) / 2.0)


@dataclass
class Shot:
    """How a playback is filmed: the camera, and where the human hand is drawn.

    The human hand is moved ``human_offset`` [m] beside the robot: in the image plane,
    across the hand's own axis (wrist to middle MCP), so it does not overlap the robot's
    hand, on the side that is higher in the world (never into a table under the hand),
    or, when the two sides are level, away from the robot's arm (its jointed bodies
    beyond a hand's length). The automatic camera then frames the
    robot's keypoint sites (or bodies), the object and the moved hand over every shown
    state; ``track`` keeps that distance and moves the look-at with them.

    Attributes:
        camera: The camera of the first frame.
        human_offset: (3,) the displacement of the drawn human hand [m].
        humans: Per shown state, the drawn human hand (21, 3) [m], or None.
        lookats: (F, 3) the look-at of each frame of a tracking camera, or None.
    """

    camera: mujoco.MjvCamera
    human_offset: np.ndarray
    humans: list[np.ndarray | None]
    lookats: np.ndarray | None = None

    def aim(self, frame: int) -> None:
        """Point a tracking camera at frame ``frame``'s look-at (nothing otherwise)."""
        if self.lookats is not None:
            self.camera.lookat[:] = self.lookats[frame]


def plan_shot(playback: Playback, indices: np.ndarray, camera: str | None = "auto",
              keypoints: bool = True) -> Shot:
    """The :class:`Shot` of ``playback`` over the states ``indices`` (forward kinematics
    of each, no rendering).

    Raises:
        InvalidParameter: ``camera`` is neither ``auto``, ``track``, ``AZ,EL`` nor a camera
            of the model.

    Example:
        >>> from qpretarget import Retargeter
        >>> from qpretarget.synth import sample_hpe, slow_trajectory
        >>> result = Retargeter("shadow_hand").run(*sample_hpe(slow_trajectory(duration=0.4),
        ...                                                    rate=10.0))
        >>> playback = Playback.from_result(result)
        >>> shot = plan_shot(playback, playback.frame_indices(fps=5))
        >>> round(float(np.linalg.norm(shot.human_offset)), 2), len(shot.humans)
        (0.25, 3)
    """
    model, data = playback.model, mujoco.MjData(playback.model)
    view = _parse_camera(camera)
    focus, humans = [], []
    for k in indices:
        data.qpos[:] = playback.qpos[k]
        mujoco.mj_forward(model, data)
        focus.append(playback.focus_points(data, k))
        humans.append(playback.human_at(k) if keypoints else None)
    if isinstance(view, str):
        camera_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, view)
        if camera_id < 0:
            names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i)
                     for i in range(model.ncam)]
            raise InvalidParameter(
                f"No camera {view!r} in the model: use auto, track, AZIMUTH,ELEVATION [deg]"
                f"{' or one of ' + ', '.join(names) if names else ''}.", parameter="camera")
        data.qpos[:] = playback.qpos[indices[0]]
        mujoco.mj_forward(model, data)
        axes = data.cam_xmat[camera_id].reshape(3, 3)  # x right, y up, looking along -z
        right, up = axes[:, 0].copy(), axes[:, 1].copy()
        cam = mujoco.MjvCamera()
        cam.type, cam.fixedcamid = mujoco.mjtCamera.mjCAMERA_FIXED, camera_id
    else:
        right = camera_right(view[1], view[2])
        a, e = np.radians(view[1]), np.radians(view[2])
        forward = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
        up = np.cross(right, forward)
        cam = None
    offset = _beside(model, data, playback, indices, humans, right, up)
    humans = [None if human is None else human + offset for human in humans]
    if isinstance(view, str):  # the model's camera (cam)
        return Shot(cam, offset, humans)
    fovy = float(model.vis.global_.fovy)
    views = [points if human is None else np.vstack([points, human])
             for points, human in zip(focus, humans, strict=True)]
    lookat, distance = _framing(np.vstack(views), fovy)
    lookats = None
    if view[0] == "track":
        # One distance for the whole run (the largest spread at one moment), so the
        # picture does not zoom; the look-at follows the hand.
        framings = [_framing(points, fovy) for points in views]
        lookats = np.array([centre for centre, _ in framings])
        lookat, distance = lookats[0], max(d for _, d in framings)
    return Shot(free_camera(model, lookat, distance, view[1], view[2]), offset, humans,
                lookats)


def _beside(model: mujoco.MjModel, data: mujoco.MjData, playback: Playback,
            indices: np.ndarray, humans: list, right: np.ndarray, up: np.ndarray
            ) -> np.ndarray:
    """The offset of the drawn human hand (see :class:`Shot`), from the first state that
    has a human hand; along the image's left when there is none."""
    first = next((i for i, human in enumerate(humans) if human is not None), None)
    if first is None:
        return -HUMAN_OFFSET_M * right
    human = humans[first]
    axis = human[9] - human[0]  # wrist to middle MCP
    along = np.array([axis @ right, axis @ up])
    if np.linalg.norm(along) < 1e-9:
        return -HUMAN_OFFSET_M * right
    across = np.array([-along[1], along[0]]) / np.linalg.norm(along)
    if abs((across[0] * right + across[1] * up)[2]) > 0.2:
        # Up, never down into a table or floor under the hand.
        if (across[0] * right + across[1] * up)[2] < 0:
            across = -across
    else:
        # Level: away from the arm, the bodies on hinge or slide joints (not a free
        # object) farther from the hand than a hand's length.
        jointed = np.unique(model.jnt_bodyid[model.jnt_type != mujoco.mjtJoint.mjJNT_FREE])
        data.qpos[:] = playback.qpos[indices[first]]
        mujoco.mj_forward(model, data)
        centre = human.mean(axis=0)
        arm = [data.xpos[body] for body in jointed
               if np.linalg.norm(data.xpos[body] - centre) > HUMAN_OFFSET_M]
        if arm:
            to_arm = np.mean(arm, axis=0) - centre
            if np.array([to_arm @ right, to_arm @ up]) @ across > 0:
                across = -across
    return HUMAN_OFFSET_M * (across[0] * right + across[1] * up)


def render_playback(playback: Playback, video_path: str | Path | None = None, *,
                    frames_dir: str | Path | None = None, width: int = 320, height: int = 240,
                    fps: float = 30.0, camera: str | None = "auto", speed: float = 1.0,
                    keypoints: bool = True, overlay: bool = True,
                    shadows: bool | None = None, progress: bool | None = False
                    ) -> RenderReport:
    """Render ``playback`` offscreen into a video, PNG frames, or both.

    Args:
        playback: The motion.
        video_path: An ``.mp4`` (``.mkv``, ``.mov``) to write with H.264, or None.
        frames_dir: A folder for ``frame_00000.png``, ... , or None.
        width: Image width [px] (even, for a video).
        height: Image height [px] (even, for a video).
        fps: Video frames per second.
        camera: ``auto`` (fixed, framing the whole motion and the human hand), ``track``
            (follows the robot's hand), ``AZ,EL`` (auto from that azimuth and elevation
            [deg]) or the name of a camera of the model.
        speed: Seconds of motion per second of video (2: twice as fast).
        keypoints: Draw the human hand beside the robot and the targets on it.
        overlay: Write the time and the title in the top-left corner.
        shadows: Cast shadows (None: for a trial, whose table they fall on; not for a
            retargeting run, whose robot hangs in empty space).
        progress: A progress bar on stderr (None: when stderr is a terminal).

    Returns:
        What was written, and the time per frame.

    Raises:
        InvalidParameter: Neither output, an odd size for a video, an unknown suffix or
            camera.
        RenderingUnavailable: No OpenGL back-end starts.

    Example:
        >>> import tempfile
        >>> from qpretarget import Retargeter
        >>> from qpretarget.synth import sample_hpe, slow_trajectory
        >>> result = Retargeter("shadow_hand").run(*sample_hpe(slow_trajectory(duration=0.4),
        ...                                                    rate=10.0))
        >>> report = render_playback(Playback.from_result(result), frames_dir=tempfile.mkdtemp(),
        ...                          width=32, height=24, fps=5)
        >>> report.frames, report.frame_paths[0].name
        (3, 'frame_00000.png')
    """
    import imageio.v3 as iio

    started = time.perf_counter()
    if video_path is None and frames_dir is None:
        raise InvalidParameter("Nothing to write: give a video path (-o video.mp4) or a "
                               "folder for PNG frames (--frames DIR).")
    if video_path is not None:
        video_path = Path(video_path)
        if video_path.suffix.lower() not in VIDEO_SUFFIXES:
            raise InvalidParameter(f"{video_path}: write a video as {', '.join(VIDEO_SUFFIXES)}"
                                   " (H.264), or PNG frames with --frames DIR.")
        for name, value in (("width", width), ("height", height)):
            if value % 2:
                raise InvalidParameter(f"{{option}} {value}: H.264 video needs an even size; "
                                       "give an even one, or PNG frames (--frames DIR) for "
                                       "any size.", parameter=name)
    check_image_size(width, height)
    indices = playback.frame_indices(fps, speed)
    shot = plan_shot(playback, indices, camera, keypoints)
    if frames_dir is not None:
        frames_dir = Path(frames_dir)
        if frames_dir.exists() and not frames_dir.is_dir():
            raise InvalidParameter(f"{frames_dir} is a file: PNG frames go into a folder "
                                   "(--frames DIR, made when missing).")
        frames_dir.mkdir(parents=True, exist_ok=True)
    if video_path is not None:
        video_path.parent.mkdir(parents=True, exist_ok=True)
    frame_paths: list[Path] = []
    frames = range(len(indices))
    if progress is None or progress:
        from tqdm import tqdm

        frames = tqdm(frames, desc="render", unit="frame",
                      disable=None if progress is None else False)
    model, data = playback.model, mujoco.MjData(playback.model)
    title = (playback.title or playback.kind) + (f", {speed:g}x speed" if speed != 1 else "")
    render_time, writer = 0.0, None
    if shadows is None:
        shadows = playback.kind == "trial"
    with OffscreenRenderer(model, width, height, shadows=shadows) as renderer, \
            contextlib.ExitStack() as video:
        try:
            if video_path is not None:
                # Into a temporary file beside it, renamed when the video is complete.
                writer = _video_writer(video.enter_context(atomic_path(video_path)), fps,
                                       shown_as=video_path)
            for frame in frames:
                k = int(indices[frame])
                data.qpos[:] = playback.qpos[k]
                mujoco.mj_forward(model, data)
                shot.aim(frame)
                text = ((f"t {playback.t[k] - playback.t[0]:.2f} s", title)
                        if overlay else None)
                tick = time.perf_counter()
                image = renderer.render(data, shot.camera,
                                        _drawing(shot.humans[frame], playback, k, keypoints),
                                        text)
                render_time += time.perf_counter() - tick
                if writer is not None:
                    writer.append_data(image)
                if frames_dir is not None:
                    frame_paths.append(frames_dir / f"frame_{frame:05d}.png")
                    with atomic_path(frame_paths[-1]) as temporary:
                        iio.imwrite(temporary, image)
        finally:
            if writer is not None:
                writer.close()
    return RenderReport(video_path, frame_paths, len(indices), render_time / len(indices),
                        time.perf_counter() - started)


def _drawing(human: np.ndarray | None, playback: Playback, k: int, keypoints: bool
             ) -> Callable[[mujoco.MjvScene], None]:
    """What is drawn into the scene of state ``k``: the human hand and the targets."""
    targets = playback.targets[k] if keypoints and playback.targets is not None else None

    def draw(scene: mujoco.MjvScene) -> None:
        if human is not None:
            draw_hand(scene, human)
        if targets is not None:
            draw_points(scene, targets, TARGET_RGBA, 0.004)

    return draw


def _video_writer(path: Path, fps: float, shown_as: Path | None = None):
    """An imageio writer of H.264 video (ffmpeg from imageio-ffmpeg) at ``fps`` into
    ``path`` (named ``shown_as`` in an error)."""
    import imageio.v2 as imageio

    try:
        # macro_block_size 2: the even sizes checked above are kept as they are (the
        # default, 16, would resize the images and warn).
        return imageio.get_writer(path, format="FFMPEG", mode="I", fps=fps, codec="libx264",
                                  pixelformat="yuv420p", macro_block_size=2,
                                  ffmpeg_log_level="error")
    except (ImportError, RuntimeError) as error:
        raise RenderingUnavailable(
            f"Cannot write the video {shown_as or path}: {error}. Install imageio-ffmpeg "
            "(`pip install imageio-ffmpeg`), or write PNG frames (--frames DIR).") from None


def render_result(result: str | Path | RetargetResult, video_path: str | Path | None = None,
                  *, frames_dir: str | Path | None = None, width: int = 320,
                  height: int = 240, fps: float = 30.0, **options) -> RenderReport:
    """Render a retargeting run (an OUT.npz path or a ``RetargetResult``): the robot, the
    human hand beside it, the targets on it. ``options`` are :func:`render_playback`'s.

    Example:
        >>> import tempfile
        >>> from qpretarget import Retargeter
        >>> from qpretarget.synth import sample_hpe, slow_trajectory
        >>> result = Retargeter("shadow_hand").run(*sample_hpe(slow_trajectory(duration=0.5),
        ...                                                    rate=10.0))
        >>> folder = Path(tempfile.mkdtemp())
        >>> report = render_result(result, folder / "run.mp4", width=32, height=24, fps=4)
        >>> report.video.name, report.frames  # or render_result("out.npz", "out.mp4")
        ('run.mp4', 3)
    """
    return render_playback(Playback.from_result(result), video_path, frames_dir=frames_dir,
                           width=width, height=height, fps=fps, **options)


def render_trial(trial: str | Path | Mapping[str, Any], video_path: str | Path | None = None,
                 *, frames_dir: str | Path | None = None, width: int = 320, height: int = 240,
                 fps: float = 30.0, **options) -> RenderReport:
    """Render a simulation trial (a ``DIR/trials/<name>.npz`` path, or its arrays as a
    dict; see :meth:`Playback.from_trial`): the scene, the human hand beside the robot.
    ``options`` are :func:`render_playback`'s.

    Example:
        >>> import tempfile
        >>> scene = ('<mujoco><worldbody><light pos="0 0 2"/><body name="ball">'
        ...          '<freejoint name="ball"/><geom size="0.05"/></body></worldbody></mujoco>')
        >>> rising = [[0, 0, 0.1 + 0.05 * k, 1, 0, 0, 0] for k in range(3)]  # xyz, wxyz
        >>> trial = {"t": np.array([0.0, 0.5, 1.0]), "model_xml": scene,
        ...          "qpos": np.array(rising)}
        >>> render_trial(trial, frames_dir=tempfile.mkdtemp(), width=32, height=24,
        ...              fps=2).frames  # or render_trial("DIR/trials/NAME.npz", "trial.mp4")
        3
    """
    return render_playback(Playback.from_trial(trial), video_path, frames_dir=frames_dir,
                           width=width, height=height, fps=fps, **options)


def render_file(path: str | Path, video_path: str | Path | None = None, **options
                ) -> RenderReport:
    """Render a file of either kind (:meth:`Playback.load` tells them apart).

    Example:
        >>> # render_file("out.npz", "out.mp4", fps=15, speed=2.0)
    """
    return render_playback(Playback.load(path), video_path, **options)
