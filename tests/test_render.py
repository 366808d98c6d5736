"""Seeing a run: offscreen frames and videos of OUT.npz and of a simulation trial
(``qpretarget render``), and MuJoCo's viewer (``qpretarget view``) where there is no display.

The trial here is made by the test itself (the built-in ``shadow_ur10`` with a table and a
free box compiled into one scene, the fingers closing and the box rising), in the format
agreed with ``qpretarget sim grasp``, so these tests need none of the simulation code.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import mujoco
import numpy as np
import pytest

from qpretarget import Retargeter
from qpretarget.apps.cli import main
from qpretarget.exceptions import InvalidInputFile, InvalidParameter, RenderingUnavailable
from qpretarget.models import load_model
from qpretarget.synth import sample_hpe, slow_trajectory

REPO_ROOT = Path(__file__).resolve().parents[1]


def _offscreen_reason() -> str | None:
    """Why offscreen rendering cannot run here, or None when it can."""
    from qpretarget.apps.render import offscreen_context

    try:
        offscreen_context(8, 8).free()
    except RenderingUnavailable as error:
        return f"no offscreen OpenGL here: {error}"
    return None


_NO_GL = _offscreen_reason()
#: The tests that draw pictures (the viewer's tests need no OpenGL: they run everywhere).
needs_gl = pytest.mark.skipif(_NO_GL is not None, reason=str(_NO_GL))


def _no_display_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items()
           if k not in ("DISPLAY", "WAYLAND_DISPLAY", "MUJOCO_GL", "PYOPENGL_PLATFORM")}
    env["PYTHONPATH"] = os.pathsep.join([str(REPO_ROOT), *filter(None, [env.get("PYTHONPATH")])])
    return env


# --- the inputs ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def result_file(tmp_path_factory) -> Path:
    """A 1.6 s retargeting run of shadow_hand whose fingers close (an OUT.npz)."""
    hpe_t, frames = sample_hpe(slow_trajectory(duration=1.6), rate=15.0, noise_std=0.001)
    result = Retargeter("shadow_hand", controller="clik-single").run(hpe_t, frames)
    return result.save(tmp_path_factory.mktemp("result") / "out.npz")


def fake_trial(steps: int = 40, dt: float = 0.05, keypoints: bool = True) -> dict:
    """A trial of ``qpretarget sim grasp``'s format, made without the simulation: the hand
    at its home pose closes its fingers while a box under it rises 10 cm; the human
    keypoints are the robot's own keypoint sites (world frame), NaN in the first rows."""
    robot = load_model("shadow_ur10")
    home = robot.initial_q()
    data = mujoco.MjData(robot.model)
    data.qpos[:] = home
    mujoco.mj_forward(robot.model, data)
    palm = data.xpos[robot.hand_body_id].copy()
    box_home = palm + [0.1, 0.0, -0.08]
    scene = re.sub(r"<keyframe>.*?</keyframe>", "", robot.to_xml(), flags=re.S)
    scene = scene.replace("</worldbody>", f"""
    <geom name="table" type="box" size="0.4 0.4 0.02" pos="{palm[0]} {palm[1]}
          {box_home[2] - 0.05}" rgba="0.6 0.5 0.4 1"/>
    <body name="box" pos="{box_home[0]} {box_home[1]} {box_home[2]}">
      <freejoint name="box_joint"/>
      <geom type="box" size="0.03 0.03 0.03" rgba="0.8 0.2 0.2 1" mass="0.2"/>
    </body>
  </worldbody>""", 1)
    model = mujoco.MjModel.from_xml_string(scene)
    box_adr = model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT,
                                                  "box_joint")]
    fraction = np.linspace(0.0, 1.0, steps)
    q = home + fraction[:, None] * np.where(robot.model.jnt_range[:, 1] > 1.0, 0.9, 0.0)
    q[:, robot.arm_qpos] = home[robot.arm_qpos]
    q = np.clip(q, robot.model.jnt_range[:, 0], robot.model.jnt_range[:, 1])
    object_pos = box_home + np.outer(fraction, [0.0, 0.0, 0.1])
    object_quat = np.tile([1.0, 0.0, 0.0, 0.0], (steps, 1))
    qpos = np.zeros((steps, model.nq))
    human = np.full((steps, 21, 3), np.nan)
    for k in range(steps):
        qpos[k, :robot.nq] = q[k]
        qpos[k, box_adr:box_adr + 3] = object_pos[k]
        qpos[k, box_adr + 3:box_adr + 7] = object_quat[k]
        data.qpos[:] = q[k]
        mujoco.mj_forward(robot.model, data)
        if keypoints and k >= 3:
            human[k] = robot.keypoint_positions(data)
    return dict(t=np.arange(steps) * dt, q=q, joint_names=np.asarray(robot.joint_names),
                ctrl=q.copy(), object_pos=object_pos, object_quat=object_quat,
                object_joint=np.asarray("box_joint"), model_xml=np.asarray(scene), qpos=qpos,
                keypoints=human, controller=np.asarray("qp-weighted"),
                object=np.asarray("box"), seed=np.asarray(3), success=np.asarray(True),
                max_lift=np.asarray(0.1), time_held=np.asarray(0.0),
                contact_count=np.asarray(0))


@pytest.fixture(scope="module")
def trial_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("trial") / "trials" / "qp-weighted_box_3.npz"
    path.parent.mkdir(parents=True)
    np.savez_compressed(path, **fake_trial())
    return path


def _frames(tmp_path: Path, render, source, **options) -> list[np.ndarray]:
    """Render ``source`` into PNGs of 96x72 and read them back."""
    import imageio.v3 as iio

    options = dict(dict(width=96, height=72, fps=2.0), **options)
    report = render(source, frames_dir=tmp_path / "frames", **options)
    assert report.frames == len(report.frame_paths) > 1
    return [iio.imread(path) for path in report.frame_paths]


def _orange(image: np.ndarray) -> int:
    """How many pixels have the human hand's colour (HUMAN_RGBA, shaded)."""
    red, green, blue = (image[..., i].astype(int) for i in range(3))
    return int(np.sum((red > 120) & (red > green + 40) & (green > blue + 30)))


# --- what a frame shows -------------------------------------------------------------------


@needs_gl
@pytest.mark.parametrize("kind", ["result", "trial"])
def test_frames_show_the_robot_moving(tmp_path, kind, result_file, trial_file):
    from qpretarget.apps.render import render_result, render_trial

    render, source = ((render_result, result_file) if kind == "result"
                      else (render_trial, trial_file))
    images = _frames(tmp_path, render, source, keypoints=False, overlay=False)
    first, last = images[0].astype(int), images[-1].astype(int)
    assert images[0].shape == (72, 96, 3)
    # Not blank: the robot covers part of the picture, in more than one shade.
    assert 0.05 < np.mean(first.sum(axis=2) > 30) < 0.95 and first.std() > 10
    # The robot moved (the camera is fixed for the whole run: the fingers closed).
    assert np.mean(np.abs(first - last).sum(axis=2) > 30) > 0.005


@needs_gl
@pytest.mark.parametrize("kind", ["result", "trial"])
def test_the_human_hand_is_drawn_beside_the_robot(tmp_path, kind, result_file, trial_file):
    from qpretarget.apps.render import render_result, render_trial

    render, source = ((render_result, result_file) if kind == "result"
                      else (render_trial, trial_file))
    drawn = _frames(tmp_path / "with", render, source, overlay=False)
    plain = _frames(tmp_path / "without", render, source, keypoints=False, overlay=False)
    assert all(_orange(image) == 0 for image in plain)
    assert _orange(drawn[-1]) > 20
    if kind == "trial":  # the trial's first rows hold no keypoints: nothing drawn then
        assert _orange(drawn[0]) == 0


def test_trial_keypoints_are_placed_beside_the_robot_not_on_it(trial_file):
    from qpretarget.apps.render import Playback, plan_shot

    playback = Playback.from_trial(trial_file)
    indices = playback.frame_indices(fps=5)
    shot = plan_shot(playback, indices)
    stored = np.load(trial_file)["keypoints"][indices[-1]]
    # World-frame keypoints (here the robot's own points): drawn the offset away, above
    # the hand (not down in the table).
    np.testing.assert_allclose(shot.humans[-1] - shot.human_offset, stored, atol=1e-12)
    assert np.linalg.norm(shot.human_offset) == pytest.approx(0.25)
    assert shot.human_offset[2] > 0.05


def test_result_keypoints_keep_the_human_size_in_the_robot_pose(result_file):
    from qpretarget.apps.render import Playback
    from qpretarget.results import RetargetResult

    playback, result = Playback.from_result(result_file), RetargetResult.load(result_file)
    k = len(result.t) - 1
    human = playback.human_at(k)
    reading = result.keypoints[playback.human_index[k]]
    # A rigid motion of the reading: every distance between two keypoints is kept.
    np.testing.assert_allclose(np.linalg.norm(human[:, None] - human[None], axis=2),
                               np.linalg.norm(reading[:, None] - reading[None], axis=2),
                               atol=1e-9)
    # Placed on the robot's desired palm (wrist and MCPs), within the scale difference.
    palm = [0, 5, 9, 13, 17]
    assert np.linalg.norm(human[palm].mean(0) - result.desired[k][palm].mean(0)) < 1e-9
    assert playback.human_at(0) is not None or playback.human_index[0] < 0


def test_each_state_is_drawn_with_the_reading_in_force_at_its_time(result_file):
    """State k shows the last HPE reading taken at or before its time t[k] (the one the
    Retargeter had been given when it computed the state), found here by a plain search
    over the stored times, not through the playback's own index."""
    from qpretarget.apps.render import Playback
    from qpretarget.results import RetargetResult

    playback, result = Playback.from_result(result_file), RetargetResult.load(result_file)
    hpe_t, t = np.asarray(result.hpe_t), np.asarray(result.t)

    def distances(points):
        return np.linalg.norm(points[:, None] - points[None], axis=2)

    checked = 0
    for k in range(0, len(t), 7):
        due = [j for j in range(len(hpe_t)) if hpe_t[j] <= t[k] + 1e-9]
        human = playback.human_at(k)
        if not due:
            assert human is None
            continue
        expected = due[-1]
        # The reading drawn is the expected one moved rigidly (its distances kept), and
        # not its neighbour (the fingers close, and the noise differs per reading).
        np.testing.assert_allclose(distances(human), distances(result.keypoints[expected]),
                                   atol=1e-9)
        for other in (expected - 1, expected + 1):
            if 0 <= other < len(hpe_t):
                assert np.abs(distances(human) - distances(result.keypoints[other])).max() \
                    > 1e-4
        checked += 1
    assert checked > 15 and len(hpe_t) > 20


@needs_gl
def test_the_overlay_writes_the_title_and_time(tmp_path, result_file):
    from qpretarget.apps.render import render_result

    with_text = _frames(tmp_path / "a", render_result, result_file, keypoints=False)
    without = _frames(tmp_path / "b", render_result, result_file, keypoints=False,
                      overlay=False)
    corner = np.abs(with_text[0][:12].astype(int) - without[0][:12].astype(int))
    assert corner.max() > 100
    # Only the corner: the rest of the picture is the same.
    assert np.abs(with_text[0][30:].astype(int) - without[0][30:].astype(int)).max() == 0


@needs_gl
def test_a_progress_bar_counts_the_frames(tmp_path, capsys, result_file):
    from qpretarget.apps.render import render_result

    render_result(result_file, frames_dir=tmp_path, width=32, height=24, fps=2.0,
                  progress=True)
    bar = capsys.readouterr().err
    assert re.search(r"render: 100%.*\b4/4 \[", bar), bar
    render_result(result_file, frames_dir=tmp_path, width=32, height=24, fps=2.0)
    assert capsys.readouterr().err == ""  # the library is quiet unless asked


@needs_gl
def test_a_results_file_of_a_mesh_model_renders_from_its_own_assets(tmp_path, menagerie):
    # The Menagerie hand's meshes travel in OUT.npz (model_assets): rendered from a folder
    # without them, the hand is there.
    from qpretarget.apps.render import render_result

    hpe_t, frames = sample_hpe(slow_trajectory(duration=0.6), rate=10.0)
    result = Retargeter(menagerie, controller="clik-single").run(hpe_t, frames)
    assert result.model_assets
    images = _frames(tmp_path, render_result, result.save(tmp_path / "out.npz"),
                     keypoints=False, overlay=False)
    assert 0.02 < np.mean(images[0].sum(axis=2) > 30) < 0.95


def test_the_frames_follow_the_clock(result_file):
    from qpretarget.apps.render import Playback

    playback = Playback.from_result(result_file)
    indices = playback.frame_indices(fps=5.0)
    assert len(indices) == int(np.floor(playback.duration * 5.0 + 1e-9)) + 1
    np.testing.assert_allclose(playback.t[indices] - playback.t[0],
                               np.arange(len(indices)) / 5.0, atol=playback.t[1] - playback.t[0])
    assert len(playback.frame_indices(fps=5.0, speed=2.0)) == len(indices) // 2 + 1


# --- videos and files ---------------------------------------------------------------------


@needs_gl
def test_a_video_is_written_and_reads_back_as_the_frames(tmp_path, trial_file):
    import imageio.v2 as imageio
    import imageio.v3 as iio

    from qpretarget.apps.render import render_trial

    report = render_trial(trial_file, tmp_path / "trial.mp4", frames_dir=tmp_path / "png",
                          width=96, height=72, fps=10)
    assert report.video == tmp_path / "trial.mp4" and report.frames == 20
    with imageio.get_reader(report.video, format="FFMPEG") as reader:
        assert reader.get_meta_data()["fps"] == pytest.approx(10.0)
        decoded = [frame for frame in reader]
    assert len(decoded) == report.frames
    assert decoded[0].shape == (72, 96, 3)
    # The video holds those pictures (H.264 is lossy: close, not equal).
    for index in (0, len(decoded) - 1):
        png = iio.imread(report.frame_paths[index]).astype(int)
        assert np.abs(decoded[index].astype(int) - png).mean() < 8.0
    assert report.render_s_per_frame > 0 and report.wall_s > 0


def test_a_trial_without_qpos_is_placed_from_its_joints_and_object(trial_file):
    from qpretarget.apps.render import Playback

    arrays = fake_trial(steps=6)
    full = Playback.from_trial(arrays)
    del arrays["qpos"]
    rebuilt = Playback.from_trial(arrays)
    np.testing.assert_allclose(rebuilt.qpos, full.qpos, atol=1e-12)
    assert full.title == "success (lift 10.0 cm), qp-weighted, box, seed 3"


def test_files_that_are_not_a_run_are_refused(tmp_path, result_file):
    from qpretarget.apps.render import Playback, render_result

    other = tmp_path / "other.npz"
    np.savez(other, keypoints=np.zeros((3, 21, 3)))
    with pytest.raises(InvalidInputFile, match="neither a retargeting results file"):
        Playback.load(other)
    with pytest.raises(InvalidInputFile, match="lacks t, model_xml"):
        Playback.from_trial({"keypoints": np.zeros((3, 21, 3))})
    with pytest.raises(InvalidParameter, match="Nothing to write"):
        render_result(result_file)
    with pytest.raises(InvalidParameter, match=r"\.mp4"):
        render_result(result_file, tmp_path / "out.avi")


@needs_gl
def test_cli_render_writes_png_frames(tmp_path, capsys, result_file):
    import imageio.v3 as iio

    frames = tmp_path / "frames"
    assert main(["render", str(result_file), "--frames", str(frames), "--width", "65",
                 "--height", "49", "--fps", "5", "--quiet"]) == 0
    written = sorted(frames.glob("frame_*.png"))
    duration = float(np.load(result_file)["t"][-1] - np.load(result_file)["t"][0])
    assert len(written) == int(np.floor(duration * 5 + 1e-9)) + 1
    assert iio.imread(written[0]).shape == (49, 65, 3)
    printed = capsys.readouterr().out
    assert f"{len(written)} PNG frames into {frames}" in printed
    assert "ms of rendering per frame" in printed


@needs_gl
def test_cli_render_writes_a_video_of_a_trial(tmp_path, capsys, trial_file):
    video = tmp_path / "trial.mp4"
    assert main(["render", str(trial_file), "-o", str(video), "--width", "64", "--height",
                 "48", "--fps", "5", "--camera", "track", "--quiet"]) == 0
    assert video.stat().st_size > 1000
    assert f"wrote {video}: 10 frames of 64x48" in capsys.readouterr().out


@pytest.mark.parametrize("argv, message", [
    (["-o", "x.mp4", "--width", "63"], "--width 63: H.264 video needs an even size"),
    (["-o", "x.mp4", "--camera", "nowhere"], "No camera 'nowhere' in the model"),
    ([], "Nothing to write: give -o video.mp4, or --frames DIR"),
])
def test_cli_render_refuses_with_the_flag_named(tmp_path, capsys, result_file, argv, message):
    assert main(["render", str(result_file), *argv]) == 2
    assert message in capsys.readouterr().err


@needs_gl
def test_render_without_display_or_mujoco_gl_picks_egl_in_a_fresh_process(tmp_path,
                                                                           result_file):
    # A new interpreter, as a user's shell starts it: MuJoCo is imported (by qpretarget)
    # before the command runs, with no MUJOCO_GL; the renderer still finds EGL.
    completed = subprocess.run(
        [sys.executable, "-m", "qpretarget", "render", str(result_file), "--frames",
         str(tmp_path / "png"), "--width", "32", "--height", "24", "--fps", "2"],
        capture_output=True, text=True, timeout=300, env=_no_display_env(), cwd=tmp_path)
    assert completed.returncode == 0, completed.stderr
    assert len(list((tmp_path / "png").glob("*.png"))) >= 3
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


def test_prefer_headless_gl(monkeypatch):
    from qpretarget.apps.render import prefer_headless_gl

    for name in ("DISPLAY", "WAYLAND_DISPLAY", "MUJOCO_GL"):
        monkeypatch.delenv(name, raising=False)
    if sys.platform.startswith("linux"):
        assert prefer_headless_gl() == "egl" and os.environ["MUJOCO_GL"] == "egl"
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    assert prefer_headless_gl() == "osmesa"
    monkeypatch.delenv("MUJOCO_GL")
    monkeypatch.setenv("DISPLAY", ":0")
    assert prefer_headless_gl() == "" and "MUJOCO_GL" not in os.environ


@needs_gl
def test_the_demo_writes_a_short_video_of_the_robot(tmp_path, capsys):
    import imageio.v2 as imageio

    assert main(["demo", "--out", str(tmp_path / "demo"), "--duration", "6"]) == 0
    printed = capsys.readouterr().out
    assert re.search(r"robot\.mp4: the robot, and the human hand beside it, at 1\.5x speed "
                     r"\(61 frames", printed), printed
    with imageio.get_reader(tmp_path / "demo" / "robot.mp4", format="FFMPEG") as reader:
        assert reader.get_meta_data()["size"] == (320, 240)
        assert sum(1 for _ in reader) == 61  # 4 s at 15 fps: the whole run, 1.5x faster


def test_the_demo_goes_on_without_opengl(tmp_path, capsys, monkeypatch):
    import qpretarget.apps.render as render

    def no_gl(width, height):
        raise RenderingUnavailable("MuJoCo cannot render offscreen with the egl OpenGL "
                                   "back-end: ImportError: no libEGL.")

    monkeypatch.setattr(render, "offscreen_context", no_gl)
    assert main(["demo", "--out", str(tmp_path / "demo"), "--duration", "0.5"]) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if "video" in line]
    assert lines == ["no video of the robot: MuJoCo cannot render offscreen with the egl "
                     "OpenGL back-end: ImportError: no libEGL."]
    assert (tmp_path / "demo" / "results.npz").exists()
    assert not (tmp_path / "demo" / "robot.mp4").exists()


# --- the viewer -----------------------------------------------------------------------------


def test_view_without_a_display_says_so_and_leaves_no_log(tmp_path, result_file):
    completed = subprocess.run(
        [sys.executable, "-m", "qpretarget", "view", str(result_file)],
        capture_output=True, text=True, timeout=300, env=_no_display_env(), cwd=tmp_path)
    assert completed.returncode == 2
    assert "No display to open MuJoCo's viewer" in completed.stderr
    assert "qpretarget render" in completed.stderr
    assert "Traceback" not in completed.stderr
    assert list(tmp_path.iterdir()) == []  # no MUJOCO_LOG.TXT, nothing else


def test_view_without_a_display_in_process(monkeypatch, capsys, result_file):
    for name in ("DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch.delenv(name, raising=False)
    if not sys.platform.startswith("linux"):
        pytest.skip("a display is always there off Linux")
    assert main(["view", str(result_file)]) == 2
    assert "No display" in capsys.readouterr().err


class FakeViewer:
    """What :func:`qpretarget.apps.view.play` uses of MuJoCo's passive viewer's handle."""

    def __init__(self, model, close_after: int | None = None):
        self.cam = mujoco.MjvCamera()
        self.user_scn = mujoco.MjvScene(model, 1000)
        self.synced, self.geoms, self.close_after = 0, [], close_after

    def is_running(self) -> bool:
        return self.close_after is None or self.synced < self.close_after

    def lock(self):
        import contextlib

        return contextlib.nullcontext()

    def sync(self) -> None:
        self.synced += 1
        self.geoms.append(self.user_scn.ngeom)


def test_playback_runs_in_real_time_and_draws_the_hand(result_file):
    from qpretarget.apps.render import Playback
    from qpretarget.apps.view import play

    playback = Playback.from_result(result_file)
    data = mujoco.MjData(playback.model)
    viewer = FakeViewer(playback.model)
    started = time.perf_counter()
    replay = play(playback, viewer, data, speed=2.0, rate=50.0)
    wall = time.perf_counter() - started
    # Real time at twice the speed: the motion's length over two, give or take a tick.
    assert playback.duration / 2 <= replay.wall_s <= wall < playback.duration / 2 + 0.5
    # Paced: about 50 ticks a second, not as many as the loop could run.
    assert 0.6 * 50 * replay.wall_s < viewer.synced == replay.ticks < 50 * replay.wall_s + 2
    assert max(viewer.geoms) >= 42  # the hand: 21 spheres and 21 bones
    np.testing.assert_allclose(data.qpos, playback.qpos[-1])  # it ended on the last state
    assert viewer.cam.distance > 0


def test_playback_stops_when_the_window_closes_and_loops_on_request(result_file):
    from qpretarget.apps.render import Playback
    from qpretarget.apps.view import play

    playback = Playback.from_result(result_file)
    data = mujoco.MjData(playback.model)
    assert play(playback, FakeViewer(playback.model, close_after=5), data).ticks == 5
    # Looping: past the end it starts over, until the window is closed.
    replay = play(playback, FakeViewer(playback.model, close_after=40), data, speed=20.0,
                  loop=True, rate=200.0)
    assert replay.ticks == 40 and replay.wall_s > playback.duration / 20
    with pytest.raises(InvalidParameter, match="speed"):
        play(playback, FakeViewer(playback.model), data, speed=0.0)
