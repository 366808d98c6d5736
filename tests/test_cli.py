"""The qpretarget command as a user runs it."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import numpy as np
import pytest
from conftest import out_q, out_settings

from qpretarget import Retargeter
from qpretarget.apps.cli import main
from qpretarget.io import KeypointSequence, read_keypoints, write_keypoints
from qpretarget.results import REQUIRED_KEYS, RetargetResult
from qpretarget.synth import sample_hpe, slow_trajectory


def test_demo_writes_results_plot_and_summary(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "demo"), "--duration", "2"]) == 0
    printed = capsys.readouterr().out
    assert "fingertips" in printed and "step time" in printed
    for name in ("results.npz", "finger_errors.png", "summary.json", "input.npz"):
        assert (tmp_path / "demo" / name).stat().st_size > 0
    summary = json.loads((tmp_path / "demo" / "summary.json").read_text())
    assert summary["joint_limit_violations"] == 0
    assert np.isfinite(summary["all_joints_mm"])
    # The stream it retargeted, as an input file: 2 s at 30 Hz, the readings of the run.
    stream = read_keypoints(tmp_path / "demo" / "input.npz")
    result = RetargetResult.load(tmp_path / "demo" / "results.npz")
    assert stream.keypoints.shape == (61, 21, 3)
    np.testing.assert_array_equal(stream.keypoints, result.keypoints)
    np.testing.assert_array_equal(stream.t, result.hpe_t)
    # What it printed is what it wrote: the video's frames and length, its wall time.
    video = re.search(r"\((\d+) frames at 15 fps, a (\d+\.\d) s video, rendered in "
                      r"\d+\.\d s of wall time;", printed)
    if "no video of the robot" not in printed:
        assert video and int(video.group(1)) / 15.0 == pytest.approx(float(video.group(2)),
                                                                      abs=0.05), printed
    assert re.search(r"^demo done in \d+\.\d s of wall time$", printed, flags=re.M)


def test_a_results_file_given_as_input_is_refused_saying_what_it_is(tmp_path, capsys):
    hpe_t, frames = sample_hpe(slow_trajectory(duration=0.5), rate=30.0)
    results = Retargeter("shadow_hand").run(hpe_t, frames).save(tmp_path / "out.npz")
    code = main(["retarget", str(results), "-o", str(tmp_path / "again.npz"), "--quiet"])
    error = capsys.readouterr().err.strip()
    assert code == 2 and len(error.splitlines()) == 1, error
    assert "is a results file" in error and "input.npz" in error
    assert "lengths" not in error


@pytest.mark.parametrize("controller", ["clik-single", "clik-augmented", "clik-prioritized"])
def test_retarget_a_keypoint_file(tmp_path, capsys, controller):
    hpe_t, frames = sample_hpe(slow_trajectory(duration=1.5), rate=30.0)
    source = write_keypoints(tmp_path / "input.npz", KeypointSequence(hpe_t, frames))
    out = tmp_path / "out.npz"
    code = main(["retarget", str(source), "-o", str(out), "--controller", controller,
                 "--alpha", "0.3", "--hpe-rate", "5", "--control-rate", "200",
                 "--plot", str(tmp_path / "e.png"), "--json", str(tmp_path / "s.json"),
                 "--quiet"])
    assert code == 0
    with np.load(out) as data:
        assert set(REQUIRED_KEYS) <= set(data.files)
        settings = json.loads(str(data["settings"]))
    assert settings["controller"] == controller and settings["alpha"] == 0.3
    assert settings["control_rate"] == 200.0 and settings["hpe_rate"] == 5.0
    assert (tmp_path / "e.png").exists() and (tmp_path / "s.json").exists()


def test_retarget_pickled_frames_needs_fps(tmp_path, capsys):
    import pickle

    _, frames = sample_hpe(slow_trajectory(duration=0.5), rate=30.0)
    path = tmp_path / "frames.pkl"
    path.write_bytes(pickle.dumps(list(frames)))
    assert main(["retarget", str(path), "-o", str(tmp_path / "o.npz"), "--quiet"]) == 2
    assert "fps" in capsys.readouterr().err
    assert main(["retarget", str(path), "-o", str(tmp_path / "o.npz"), "--fps", "30",
                 "--quiet"]) == 0


def test_user_errors_exit_2_with_a_message(tmp_path, capsys):
    assert main(["retarget", str(tmp_path / "missing.npz"), "-o", "x.npz"]) == 2
    assert "qpretarget: error:" in capsys.readouterr().err
    hpe_t, frames = sample_hpe(slow_trajectory(duration=0.5), rate=30.0)
    source = write_keypoints(tmp_path / "input.npz", KeypointSequence(hpe_t, frames))
    assert main(["retarget", str(source), "-o", "x.npz", "--model", "nope"]) == 2
    assert "shadow_ur10" in capsys.readouterr().err


def test_external_model_with_the_shipped_map(menagerie_shadow_path, tmp_path):
    hpe_t, frames = sample_hpe(slow_trajectory(duration=0.5), rate=30.0)
    source = write_keypoints(tmp_path / "input.npz", KeypointSequence(hpe_t, frames))
    assert main(["retarget", str(source), "-o", str(tmp_path / "o.npz"), "--model",
                 str(menagerie_shadow_path), "--keypoint-map", "shadow_hand_menagerie",
                 "--quiet"]) == 0


def test_listing_commands(capsys):
    assert main(["models"]) == 0
    assert "shadow_ur10" in capsys.readouterr().out
    assert main(["controllers"]) == 0
    listing = capsys.readouterr().out
    assert "clik-prioritized" in listing
    # Plain text for a terminal: no reStructuredText of the docstrings.
    assert "Plain mink.solve_ik on the same tasks" in listing
    assert "``" not in listing and ":class:" not in listing and "`" not in listing


def test_module_entry_point_runs():
    completed = subprocess.run([sys.executable, "-m", "qpretarget", "--version"],
                               capture_output=True, text=True, check=True)
    assert completed.stdout.startswith("qpretarget ")


def test_retarget_with_the_one_euro_filter(tmp_path):
    hpe_t, frames = sample_hpe(slow_trajectory(duration=1.0), rate=30.0, noise_std=0.002)
    source = write_keypoints(tmp_path / "input.npz", KeypointSequence(hpe_t, frames))
    out = tmp_path / "out.npz"
    assert main(["retarget", str(source), "-o", str(out), "--controller", "qp-weighted",
                 "--filter", "one-euro", "--hpe-rate", "5", "--beta", "7", "--quiet"]) == 0
    with np.load(out) as data:
        settings = json.loads(str(data["settings"]))
    assert settings["keypoint_filter"] == "OneEuroFilter"
    assert settings["filter_params"]["beta"] == 7.0
    # Set for 5 Hz: 0.3 of the cutoff that matches eq. 2's alpha 0.2 at that rate.
    assert settings["filter_params"]["min_cutoff"] == pytest.approx(0.3 * 0.2 / 0.8 / (
        2 * np.pi * 0.2))


def test_bench_options_count_before_and_after_the_subcommand(capsys):
    from qpretarget.apps.cli import build_parser

    parser = build_parser()
    before = parser.parse_args(["bench", "--quick", "--frames", "7", "stream"])
    assert before.quick and before.frames == 7
    assert parser.parse_args(["bench", "--solver", "osqp", "step"]).solver == ["osqp"]
    assert parser.parse_args(["bench", "--quick", "step"]).quick
    # Stream-only options are refused by `bench step` instead of being ignored.
    assert main(["bench", "--frames", "5", "step"]) == 2
    assert "--frames" in capsys.readouterr().err


def test_one_euro_needs_an_alpha_below_one(tmp_path, capsys):
    hpe_t, frames = sample_hpe(slow_trajectory(duration=0.5), rate=30.0)
    source = write_keypoints(tmp_path / "input.npz", KeypointSequence(hpe_t, frames))
    assert main(["retarget", str(source), "-o", str(tmp_path / "o.npz"), "--filter",
                 "one-euro", "--alpha", "1", "--quiet"]) == 2
    assert "alpha" in capsys.readouterr().err


def test_one_euro_settings_need_the_one_euro_filter(tmp_path, capsys):
    hpe_t, frames = sample_hpe(slow_trajectory(duration=0.5), rate=30.0)
    source = write_keypoints(tmp_path / "input.npz", KeypointSequence(hpe_t, frames))
    assert main(["retarget", str(source), "-o", str(tmp_path / "o.npz"), "--beta", "5",
                 "--quiet"]) == 2
    assert "--filter one-euro" in capsys.readouterr().err


# --- what a user of the command line is told ------------------------------------------------


@pytest.fixture
def keypoint_file(tmp_path):
    hpe_t, frames = sample_hpe(slow_trajectory(duration=0.5), rate=30.0)
    return write_keypoints(tmp_path / "input.npz", KeypointSequence(hpe_t, frames))


def _error_of(argv, capsys) -> str:
    """Run the command, expecting a user error (exit status 2, from our checks or from
    argparse's); return what it printed on stderr."""
    try:
        code = main(argv)
    except SystemExit as exit_:  # argparse refuses a bad value by exiting
        code = exit_.code
    err = capsys.readouterr().err
    print(err)
    assert code == 2, err
    return err


#: A model with neither keypoint-named sites nor a shipped map that fits it.
NO_MAP_MODEL = """
<mujoco>
  <worldbody>
    <body name="palm">
      <joint name="j" type="hinge" range="-1 1"/>
      <geom type="box" size="0.04 0.01 0.05"/>
    </body>
  </worldbody>
</mujoco>
"""


@pytest.mark.parametrize("name", ["o.txt", "o.NPZ", "o"])
def test_an_output_name_not_ending_in_npz_is_refused_before_the_run(name, tmp_path, capsys,
                                                                    keypoint_file):
    """numpy would write o.txt.npz while the command said it wrote o.txt."""
    out = tmp_path / name
    err = _error_of(["retarget", str(keypoint_file), "-o", str(out), "--quiet"], capsys)
    assert "-o/--output" in err and ".npz" in err
    assert sorted(path.name for path in tmp_path.iterdir()) == ["input.npz"]


def test_the_printed_output_path_is_the_file_written(tmp_path, capsys, keypoint_file):
    out = tmp_path / "o.npz"
    assert main(["retarget", str(keypoint_file), "-o", str(out), "--quiet"]) == 0
    assert f"wrote {out}\n" in capsys.readouterr().out and out.is_file()


def test_a_missing_model_file_is_reported_missing(capsys, keypoint_file, tmp_path):
    err = _error_of(["retarget", str(keypoint_file), "-o", str(tmp_path / "o.npz"),
                     "--model", "/no/such/model.xml"], capsys)
    assert "no such file" in err.lower() and "/no/such/model.xml" in err
    assert "Unknown model" not in err and "ending in .xml" not in err


def test_a_broken_model_file_shows_mujocos_message_on_one_line(capsys, keypoint_file,
                                                               tmp_path):
    broken = tmp_path / "broken.xml"
    broken.write_text("<mujoco><worldbody><body></worldbody></mujoco>")
    err = _error_of(["retarget", str(keypoint_file), "-o", str(tmp_path / "o.npz"),
                     "--model", str(broken)], capsys)
    assert "\\n" not in err and err.count("\n") == 1
    assert "XML_ERROR_MISMATCHED_ELEMENT" in err and "Unknown model" not in err


@pytest.mark.parametrize("case, flag", [
    ("pickle without a rate", "--fps"),
    ("npz without times or rate", "--fps"),
    ("landmarks without a rate", "--fps"),
    ("rate that disagrees with the file", "--fps"),
    ("model without a map", "--keypoint-map"),
    ("--alpha 2", "--alpha"),
    ("--alpha 0", "--alpha"),
    ("--filter one-euro --alpha 1", "--alpha"),
    ("--filter one-euro --min-cutoff 0", "--min-cutoff"),
    ("--filter one-euro --beta -1", "--beta"),
    ("--hpe-rate -5", "--hpe-rate"),
    ("--control-rate 0", "--control-rate"),
    ("--fps 0", "--fps"),
    ("--iterations 0", "--iterations"),
    ("--controller clik-single --iterations 3", "--iterations"),
    ("--controller clik-single --solver osqp --coupling hard", "--solver, --coupling"),
])
def test_errors_name_the_flag_not_the_python_argument(case, flag, tmp_path, capsys,
                                                      keypoint_file):
    """The command line's user is told ``--fps``, not ``read_keypoints(path, fps=...)``."""
    import pickle

    hpe_t, frames = sample_hpe(slow_trajectory(duration=0.5), rate=30.0)
    source, extra = keypoint_file, []
    if case == "pickle without a rate":
        source = tmp_path / "frames.pkl"
        source.write_bytes(pickle.dumps(list(frames)))
    elif case == "npz without times or rate":
        source = tmp_path / "bare.npz"
        np.savez(source, keypoints=frames)
    elif case == "landmarks without a rate":
        source = tmp_path / "landmarks.npz"
        np.savez(source, world_landmarks=frames)
    elif case == "rate that disagrees with the file":
        source = tmp_path / "rated.npz"
        np.savez(source, keypoints=frames, fps=30.0)
        extra = ["--fps", "25"]
    elif case == "model without a map":
        model = tmp_path / "finger.xml"
        model.write_text(NO_MAP_MODEL)
        extra = ["--model", str(model)]
    else:
        extra = case.split()
    err = _error_of(["retarget", str(source), "-o", str(tmp_path / "o.npz"), "--quiet",
                     *extra], capsys)
    assert flag in err
    # Python's spelling of an argument: fps=..., "alpha must", keypoint_map, read_keypoints.
    names = r"(fps|alpha|beta|min_cutoff|hpe_rate|control_rate|iterations|solver|coupling)"
    for python_advice in (rf"(?<!-)\b{names}=(\.\.\.|\s|$)", rf"(?<!-)\b{names} must",
                          r"keypoint_map", r"read_keypoints", r"does not take", r"\w+_\w+="):
        assert not re.search(python_advice, err), python_advice


def test_results_file_is_checked_with_mujoco_alone(tmp_path, keypoint_file):
    """A checker with numpy and MuJoCo only finds the run's limits in model_xml, bit for
    bit, and no q outside them (a checker once counted 1,971 on a clean run)."""
    out = tmp_path / "out.npz"
    assert main(["retarget", str(keypoint_file), "-o", str(out), "--quiet"]) == 0
    model, data = _compile_like_a_checker(out, tmp_path)
    limited = model.jnt_limited.astype(bool)
    np.testing.assert_array_equal(model.jnt_range[limited, 0], data["lower"][limited])
    np.testing.assert_array_equal(model.jnt_range[limited, 1], data["upper"][limited])
    q = data["q"]
    outside = (q < model.jnt_range[:, 0]) | (q > model.jnt_range[:, 1])
    assert int(np.count_nonzero(outside[:, limited])) == 0


def test_results_file_of_the_menagerie_hand_loads_outside_its_folder(menagerie_shadow_path,
                                                                    tmp_path, keypoint_file):
    out = tmp_path / "out.npz"
    assert main(["retarget", str(keypoint_file), "-o", str(out), "--model",
                 str(menagerie_shadow_path), "--quiet"]) == 0
    model, data = _compile_like_a_checker(out, tmp_path)
    assert model.nmesh > 0
    np.testing.assert_array_equal(model.jnt_range[:, 0], data["lower"])
    np.testing.assert_array_equal(model.jnt_range[:, 1], data["upper"])


def _compile_like_a_checker(out, folder):
    """What the results module's docstring tells a reader without qpretarget to do, run
    in a folder with nothing else in it."""
    import io
    import os
    import zipfile

    import mujoco

    empty = folder / "empty"
    empty.mkdir()
    here = os.getcwd()
    os.chdir(empty)
    try:
        data = dict(np.load(out))
        with zipfile.ZipFile(io.BytesIO(data["model_assets"].tobytes())) as archive:
            assets = {name: archive.read(name) for name in archive.namelist()}
        model = mujoco.MjModel.from_xml_string(str(data["model_xml"]), assets=assets)
    finally:
        os.chdir(here)
    return model, data


# --- configuration as data: --config, and what each option reaches ---------------------------


def test_a_runs_settings_fed_back_through_config_reproduce_its_q_exactly(tmp_path,
                                                                         keypoint_file):
    first = tmp_path / "first.npz"
    assert main(["retarget", str(keypoint_file), "-o", str(first), "--quiet",
                 "--controller", "qp-hierarchy", "--solver", "quadprog", "--iterations", "2",
                 "--alpha", "0.3", "--coupling", "hard"]) == 0
    config = out_settings(first)["config"]
    assert config["controller"] == "qp-hierarchy" and config["alpha"] == 0.3
    assert config["controller_config"]["solver"] == "quadprog"
    assert config["controller_config"]["iterations"] == 2
    assert config["controller_config"]["coupling"] == "hard"
    saved = tmp_path / "config.json"
    saved.write_text(json.dumps(config))
    again = tmp_path / "again.npz"
    assert main(["retarget", str(keypoint_file), "-o", str(again), "--quiet",
                 "--config", str(saved)]) == 0
    assert out_settings(again)["config"] == config
    assert np.array_equal(out_q(again), out_q(first))


def test_a_whole_settings_file_brings_its_hpe_rate_and_one_euro_settings(tmp_path,
                                                                        keypoint_file):
    first = tmp_path / "first.npz"
    assert main(["retarget", str(keypoint_file), "-o", str(first), "--quiet",
                 "--hpe-rate", "10", "--filter", "one-euro", "--beta", "7",
                 "--controller", "qp-weighted", "--iterations", "2"]) == 0
    settings = out_settings(first)
    saved = tmp_path / "settings.json"
    saved.write_text(json.dumps(settings))
    again = tmp_path / "again.npz"
    assert main(["retarget", str(keypoint_file), "-o", str(again), "--quiet",
                 "--config", str(saved)]) == 0
    repeated = out_settings(again)
    assert repeated["hpe_rate"] == 10.0 and repeated["config"] == settings["config"]
    assert repeated["config"]["filter_params"]["beta"] == 7.0
    assert np.array_equal(out_q(again), out_q(first))


def test_flags_given_override_the_config_files_values(tmp_path, keypoint_file):
    from qpretarget.config import RetargeterConfig

    saved = RetargeterConfig(model="shadow_hand", controller="qp-hierarchy", alpha=0.5,
                             controller_config={"iterations": 4, "rank_tolerance": 1e-8},
                             ).save(tmp_path / "config.json")
    out = tmp_path / "out.npz"
    assert main(["retarget", str(keypoint_file), "-o", str(out), "--quiet", "--config",
                 str(saved), "--alpha", "0.25", "--controller", "qp-weighted",
                 "--solver", "quadprog"]) == 0
    config = out_settings(out)["config"]
    assert config["model"] == "shadow_hand"                     # from the file
    assert config["alpha"] == 0.25                              # the flag's
    assert config["controller"] == "qp-weighted"                # the flag's
    # The QP settings the two controllers share stay; the hierarchy's own goes.
    assert config["controller_config"]["iterations"] == 4
    assert config["controller_config"]["solver"] == "quadprog"
    assert "rank_tolerance" not in config["controller_config"]
    # The baseline one flag away: its own defaults, not a QP gain.
    assert main(["retarget", str(keypoint_file), "-o", str(out), "--quiet", "--config",
                 str(saved), "--controller", "clik-prioritized"]) == 0
    assert out_settings(out)["config"]["controller_config"]["gain"] == 20.0


@pytest.mark.parametrize("content, words", [
    (None, ["--config", "no such file"]),
    ("{not json", ["--config", "not JSON"]),
    ('{"alhpa": 0.3}', ["--config", "alhpa", "alpha", "control_rate"]),
    ('{"controller_config": {"iterations": 0}}', ["--config", "iterations must be"]),
])
def test_a_bad_config_file_is_reported_with_its_name(content, words, tmp_path, capsys,
                                                     keypoint_file):
    path = tmp_path / "config.json"
    if content is not None:
        path.write_text(content)
    err = _error_of(["retarget", str(keypoint_file), "-o", str(tmp_path / "o.npz"),
                     "--config", str(path)], capsys)
    for word in words:
        assert word in err
    assert "Traceback" not in err


def test_demo_retarget_and_retargeter_share_their_defaults(tmp_path, capsys, keypoint_file):
    from qpretarget import Retargeter

    out = tmp_path / "out.npz"
    assert main(["retarget", str(keypoint_file), "-o", str(out), "--quiet"]) == 0
    retarget = out_settings(out)["config"]
    assert main(["demo", "--out", str(tmp_path / "demo"), "--duration", "0.5"]) == 0
    demo = out_settings(tmp_path / "demo" / "results.npz")["config"]
    library = Retargeter().config.to_dict()
    assert retarget == demo == library
    assert (library["model"], library["controller"]) == ("shadow_ur10", "qp-weighted")
    assert library["controller_config"]["solver"] == "daqp"


def test_demo_prints_the_baseline_and_the_qp_controller_side_by_side(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "demo"), "--duration", "1"]) == 0
    printed = capsys.readouterr().out
    table = printed[printed.index("side by side"):].splitlines()
    assert "fingertips" in table[1] and "step p99" in table[1] and "violations" in table[1]
    rows = {line.split()[0]: line.split()[1:] for line in table[3:5]}
    assert list(rows) == ["clik-prioritized", "qp-weighted"]
    for cells in rows.values():
        assert len(cells) == 7 and cells[-1] == "0"        # no limit violations
        assert all(np.isfinite(float(cell)) for cell in cells)
    summary = json.loads((tmp_path / "demo" / "summary.json").read_text())
    assert summary["controller"] == "qp-weighted"
    assert summary["comparison"]["controller"] == "clik-prioritized"
    # The baseline one flag away: the QP controller is then the one beside it.
    assert main(["demo", "--out", str(tmp_path / "clik"), "--duration", "1",
                 "--controller", "clik-prioritized"]) == 0
    printed = capsys.readouterr().out
    assert "clik-prioritized" in printed and "qp-weighted" in printed


def _help_texts(parser):
    """(command, option, help as shown) of every option of every (sub)command."""
    import argparse

    stack = [("qpretarget", parser)]
    while stack:
        name, current = stack.pop()
        formatter = current._get_formatter()
        for action in current._actions:
            if isinstance(action, argparse._SubParsersAction):
                stack.extend((f"{name} {key}", sub) for key, sub in action.choices.items())
                continue
            yield name, action, formatter._get_help_string(action) % dict(
                vars(action), prog=current.prog)


def test_help_shows_every_default():
    import argparse

    from qpretarget.apps.cli import build_parser

    parser = build_parser()
    checked = 0
    for command, action, text in _help_texts(parser):
        if (not action.option_strings or action.required
                or isinstance(action, (argparse._HelpAction, argparse._VersionAction,
                                       argparse._StoreTrueAction))):
            continue
        checked += 1
        assert "default" in text, f"{command} {action.option_strings[0]}: {text!r}"
    assert checked > 40
    texts = {(command, action.dest): text for command, action, text in _help_texts(parser)}
    assert "(default: shadow_ur10)" in texts[("qpretarget retarget", "model")]
    assert "(default: shadow_ur10)" in texts[("qpretarget demo", "model")]
    assert "(default: qp-weighted" in texts[("qpretarget retarget", "controller")]
    assert "(default: daqp)" in texts[("qpretarget demo", "solver")]


@pytest.fixture(scope="module")
def qp_option_runs(tmp_path_factory):
    """One retarget run on shadow_hand per QP option, and one without: (q, config, summary)."""
    folder = tmp_path_factory.mktemp("qp-options")
    hpe_t, frames = sample_hpe(slow_trajectory(duration=1.5), rate=30.0)
    source = write_keypoints(folder / "input.npz", KeypointSequence(hpe_t, frames))
    runs = {}
    for name, extra in (("default", []), ("coupling", ["--coupling", "hard"]),
                        ("iterations", ["--iterations", "3"]), ("solver", ["--solver", "osqp"]),
                        ("point_frame", ["--point-frame", "world"])):
        out, summary = folder / f"{name}.npz", folder / f"{name}.json"
        assert main(["retarget", str(source), "-o", str(out), "--model", "shadow_hand",
                     "--quiet", "--json", str(summary), *extra]) == 0
        runs[name] = (out_q(out), out_settings(out)["config"]["controller_config"],
                      json.loads(summary.read_text()))
    return runs


def test_each_qp_option_of_retarget_reaches_the_controller(qp_option_runs, load_robot):
    """--coupling, --iterations, --solver and --point-frame each change the recorded
    configuration and the motion. Measured (1.5 s, 30 Hz, shadow_hand): |J1 - J2| 0.61 rad
    free, 2e-16 hard; tips 0.50 mm at one iteration, 0.11 mm at three; OSQP 2.4e-8 rad
    from DAQP; the wrist still in the hand frame, 0.097 rad turned in the world frame."""
    from qpretarget.tasks import fixed_tendon_pairs

    robot = load_robot("shadow_hand")
    q0, config0, summary0 = qp_option_runs["default"]
    assert (config0["solver"], config0["iterations"], config0["coupling"],
            config0["point_frame"]) == ("daqp", 1, None, "hand")
    names = list(robot.joint_names)
    pairs = [(names.index(j1), names.index(j2)) for _, j1, j2 in fixed_tendon_pairs(robot.model)]

    def coupling_gap(q):
        return max(float(np.abs(q[:, j1] - q[:, j2]).max()) for j1, j2 in pairs)

    q, config, _ = qp_option_runs["coupling"]
    assert config["coupling"] == "hard"
    assert coupling_gap(q) <= 1e-6 < 0.1 < coupling_gap(q0)
    q, config, summary = qp_option_runs["iterations"]
    assert config["iterations"] == 3
    assert summary["fingertips_mm"] < 0.5 * summary0["fingertips_mm"]
    q, config, _ = qp_option_runs["solver"]
    assert config["solver"] == "osqp"
    assert 0.0 < float(np.abs(q - q0).max()) < 1e-4      # the same QP, another solver
    q, config, _ = qp_option_runs["point_frame"]
    assert config["point_frame"] == "world"
    wrist = robot.arm_qpos
    home = robot.initial_q()[wrist]
    assert float(np.abs(q0[:, wrist] - home).max()) == 0.0     # hand frame: the wrist rests
    assert float(np.abs(q[:, wrist] - home).max()) > 0.02      # world frame: it helps
