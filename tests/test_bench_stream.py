"""The stream benchmark: one consistent row per controller × solver, peers plugged in, the CLI.

Timing is not asserted (beyond being positive and finite); the rows' structure, their
agreement with each other and the error measures are.
"""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import shared_dir

from qpretarget.apps import bench_stream as bs
from qpretarget.apps.cli import main
from qpretarget.control import CONTROLLERS, QPController
from qpretarget.exceptions import SolverNotInstalled, UnknownController
from qpretarget.metrics import joint_smoothness
from qpretarget.solvers import installed_solvers

SOLVERS = [s for s in bs.BENCH_SOLVERS if s in installed_solvers()]
NUMERIC = ("median_us", "p90_us", "p99_us", "sgm_us", "step_median_us", "step_p99_us", "ratio",
           "p99_ratio", "tip_error_mm", "all_joints_error_mm", "points_error_mm", "smoothness",
           "max_violation_rad")


@pytest.fixture(scope="module")
def stream() -> bs.RecordedStream:
    """The real stream when ../shared is there (its first 30 frames), else the synthetic one."""
    return bs.record_stream(frames=30, shared=shared_dir())


@pytest.fixture(scope="module")
def report(stream) -> bs.StreamReport:
    return bs.bench_stream(stream, iterations=3, peers=False)


def test_one_row_per_controller_and_solver(report):
    expected = {(name, solver) for name, cls in CONTROLLERS.items()
                if issubclass(cls, QPController) for solver in SOLVERS}
    expected |= {(name, "-") for name, cls in CONTROLLERS.items()
                 if not issubclass(cls, QPController)}
    keys = [(row["controller"], row["solver"]) for row in report.rows]
    assert len(keys) == len(set(keys)) and set(keys) == expected


def test_rows_are_finite_and_consistent(report, stream):
    base = next(row for row in report.rows
                if (row["controller"], row["solver"]) == ("mink-ik", "daqp"))
    assert report.baseline == "mink-ik/daqp"
    assert base["ratio"] == 1.0 and base["p99_ratio"] == 1.0
    for row in report.rows:
        for key in NUMERIC:
            assert np.isfinite(row[key]), (row["controller"], row["solver"], key)
        assert 0.0 <= row["success_rate"] <= 1.0
        assert np.isclose(row["ratio"], row["median_us"] / base["median_us"])
        # A frame is several steps: its median cannot be below one step's.
        assert row["median_us"] >= row["step_median_us"] > 0
        assert row["p90_us"] <= row["p99_us"]
        assert row["steps"] == 3 * len(stream) and row["frames"] == len(stream)
        # One untimed (cold) frame per block: 30 frames are two blocks of 20.
        assert row["timed_frames"] == len(stream) - 2
        if row["solver"] != "-":
            assert row["violations"] == 0 and row["max_violation_rad"] == 0.0
        else:
            assert row["iterations"] is None
    # qp-weighted and mink-ik solve the same QP with DAQP: the same motion, the same errors.
    weighted = next(row for row in report.rows
                    if (row["controller"], row["solver"]) == ("qp-weighted", "daqp"))
    assert np.isclose(weighted["tip_error_mm"], base["tip_error_mm"], rtol=1e-6)
    assert weighted["iterations"] > 0 and base["iterations"] is None
    # The errors are the robot's: the CLIK baseline tracks the tips worse than the QP.
    clik = next(row for row in report.rows if row["controller"] == "clik-single")
    assert clik["tip_error_mm"] > weighted["tip_error_mm"]


def test_table_has_one_line_per_row_and_the_report_its_notes(report):
    table = bs.format_stream_rows(report.rows).splitlines()
    assert len(table) == len(report.rows) + 2
    for line, row in zip(table[2:], report.rows, strict=True):
        assert line.startswith(f"| {row['controller']} | {row['solver']} |")
    text = bs.format_report(report)
    assert text.splitlines()[1].startswith("cpu: ") and "versions: " in text
    assert all(f"note: {note}" in text for note in report.notes)


def test_out_writes_markdown_json_and_chart(report, tmp_path):
    paths = bs.write_outputs(report, tmp_path / "out")
    assert [p.name for p in paths] == ["bench.md", "bench.json", "bench.png"]
    document = json.loads((tmp_path / "out" / "bench.json").read_text())
    assert len(document["rows"]) == len(report.rows)
    assert document["baseline"] == "mink-ik/daqp" and isinstance(document["notes"], list)
    assert document["rows"][0]["versions"] == report.versions
    assert (tmp_path / "out" / "bench.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert bs.format_stream_rows(report.rows) in (tmp_path / "out" / "bench.md").read_text()


def test_synthetic_fallback_says_so_and_keeps_the_palm_for_an_arm(tmp_path):
    stream = bs.record_stream("shadow_ur10", frames=6, shared=tmp_path)
    assert stream.synthetic and len(stream) == 6 and stream.hand_points.shape == (6, 21, 3)
    assert all(t.has_palm_pose for t in stream.targets)
    assert any("synthetic" in note for note in stream.notes)
    hand = bs.record_stream("shadow_hand", frames=3, shared=tmp_path)
    assert not any(t.has_palm_pose for t in hand.targets)


def test_bad_names_raise_our_errors_listing_the_valid_ones():
    stream = bs.synthetic_stream(frames=2)
    with pytest.raises(UnknownController, match="qp-weighted"):
        bs.bench_stream(stream, controllers=["qp-wieghted"], peers=False)
    with pytest.raises(SolverNotInstalled, match="installed: "):
        bs.bench_stream(stream, solvers=["no-such-solver"], peers=False)


def test_shifted_geometric_mean():
    assert np.isclose(bs.shifted_geometric_mean(np.full(4, 7.0)), 7.0)
    # (10 + 10) (40 + 10) = 1000 -> sqrt = 31.62..., minus the shift.
    assert np.isclose(bs.shifted_geometric_mean(np.array([10.0, 40.0])), np.sqrt(1000) - 10)
    assert np.isnan(bs.shifted_geometric_mean(np.array([np.nan])))


def test_joint_smoothness_of_known_sequences():
    k = np.arange(10.0)[:, None]
    line = np.hstack([0.3 * k, -2.0 * k + 1.0])
    assert joint_smoothness(line) == pytest.approx(0.0, abs=1e-12)
    # q = c k^2 / 2 has second difference c; a still joint has 0: the mean is c / 2.
    parabola = np.hstack([0.5 * 0.04 * k**2, np.zeros_like(k)])
    assert joint_smoothness(parabola) == pytest.approx(0.02)
    assert np.isnan(joint_smoothness(line[:2]))


def _fake_peer_run(method: str, robot, hand_points, warmup: int = 3):
    """A PeerRun-like result: the initial configuration held, one joint over its limit."""
    count = len(hand_points)
    q = np.repeat(robot.initial_q()[None], count, axis=0)
    q[-1, 0] = robot.upper[0] + 0.25
    frame_time = np.full(count, 1e-3 if method == "dex-position" else 4e-3)
    frame_time[:warmup] = np.nan
    return SimpleNamespace(method=method, frame_time_s=frame_time, q=q,
                           tip_error_mm=np.full(count, 9.0),
                           points_error_mm=np.full(count, 8.0), violations=1,
                           max_violation_rad=0.25, urdf_violations=0, smoothness=0.5,
                           settings={"fake": True})


def test_peer_row_recomputes_errors_from_the_peers_q():
    stream = bs.synthetic_stream(frames=5)
    run = _fake_peer_run("dex-vector", stream.robot, stream.hand_points)
    row = bs.peer_row(stream, run)
    # Joint 0 is a wrist joint: over its limit it moves nothing in the palm frame.
    reached = stream.robot.hand_frame_keypoints(stream.robot.initial_q())
    distances = np.linalg.norm(reached - stream.hand_points, axis=-1)
    assert row["controller"] == "dex-vector" and row["solver"] == "-"
    assert row["median_us"] == pytest.approx(4000.0) and row["timed_frames"] == 2
    assert row["violations"] == 1 and row["max_violation_rad"] == pytest.approx(0.25)
    # The errors are measured from the peer's q, not copied from its own report (9 mm).
    assert "peer_tip_error_mm" not in row and row["tip_error_mm"] != 9.0
    assert row["all_joints_error_mm"] == pytest.approx(distances[:, 1:21].mean() * 1e3)
    assert row["tip_error_mm"] == pytest.approx(distances[:, [4, 8, 12, 16, 20]].mean() * 1e3)
    assert row["smoothness"] == pytest.approx(
        joint_smoothness(run.q, stream.robot.finger_joint_columns))
    assert row["step_median_us"] is None and row["success_rate"] is None


def test_peers_plug_into_the_report_with_ratios_to_the_baseline(monkeypatch):
    api = SimpleNamespace(DEX_RETARGETING_METHODS=("position", "vector"),
                          dex_retargeting_available=lambda: None,
                          run_dex_retargeting=lambda method, robot, points, warmup=3:
                          _fake_peer_run(f"dex-{method}", robot, points, warmup))
    monkeypatch.setattr(bs, "load_peer_api", lambda: (api, None))
    monkeypatch.setattr(bs.RecordedStream, "is_menagerie_hand", property(lambda self: True))
    report = bs.bench_stream(bs.synthetic_stream(frames=8), controllers=["mink-ik"],
                             solvers=["daqp"], iterations=1)
    base, position, vector = report.rows
    assert [position["controller"], vector["controller"]] == ["dex-position", "dex-vector"]
    assert position["ratio"] == pytest.approx(1000.0 / base["median_us"])
    assert vector["ratio"] == pytest.approx(4.0 * position["ratio"])
    assert any("peers timed by their own loop" in note for note in report.notes)
    assert len(bs.format_stream_rows(report.rows).splitlines()) == 5


def test_missing_peers_are_noted_with_the_install_command(monkeypatch):
    from qpretarget.apps.peers import dex_retargeting

    monkeypatch.setattr(dex_retargeting, "dex_retargeting_available",
                        lambda: "dex-retargeting cannot be imported (No module named 'torch')")
    monkeypatch.setattr(bs.RecordedStream, "is_menagerie_hand", property(lambda self: True))
    report = bs.bench_stream(bs.synthetic_stream(frames=4), controllers=["mink-ik"],
                             solvers=["daqp"], iterations=1)
    assert len(report.rows) == 1
    assert any("peers skipped" in note and "torch" in note and bs.PEERS_INSTALL in note
               for note in report.notes)


def test_the_peers_install_hint_names_the_checkouts_extra():
    """qpretarget is installed from a checkout (the README's set-up), not from an index:
    the hint installs the checkout's `peers` extra, which pyproject.toml declares."""
    tomllib = pytest.importorskip("tomllib", reason="tomllib is in the standard library "
                                  "from 3.11")
    from pathlib import Path

    pyproject = Path(__file__).resolve().parents[1] / "pyproject.toml"
    extras = tomllib.loads(pyproject.read_text(encoding="utf-8"))["project"][
        "optional-dependencies"]
    assert 'pip install ".[peers]"' in bs.PEERS_INSTALL and "peers" in extras
    assert "qpretarget[" not in bs.PEERS_INSTALL


def test_peers_need_the_menagerie_hand():
    report = bs.bench_stream(bs.synthetic_stream(frames=4), controllers=["mink-ik"],
                             solvers=["daqp"], iterations=1)
    assert any(note.startswith("peers skipped") for note in report.notes)


def test_bench_command_runs_the_stream_benchmark(tmp_path, capsys):
    out = tmp_path / "report"
    assert main(["bench", "--frames", "6", "--iterations", "2", "--solver", "daqp",
                 "--controller", "qp-weighted", "--controller", "clik-single",
                 "--json", str(tmp_path / "b.json"), "--out", str(out), "--no-peers"]) == 0
    printed = capsys.readouterr().out
    assert "| qp-weighted | daqp |" in printed and "| clik-single | - |" in printed
    assert "| mink-ik | daqp |" in printed  # the baseline is always measured
    assert "wall time" in printed and "cpu: " in printed
    document = json.loads((tmp_path / "b.json").read_text())
    assert document["stream"]["frames"] == 6 and len(document["rows"]) == 3
    assert {p.name for p in out.iterdir()} == {"bench.md", "bench.json", "bench.png"}


def test_bench_stream_subcommand_quick(tmp_path, capsys):
    path = tmp_path / "quick.json"
    assert main(["bench", "stream", "--quick", "--iterations", "1", "--solver", "daqp",
                 "--controller", "mink-ik", "--json", str(path)]) == 0
    capsys.readouterr()
    document = json.loads(path.read_text())
    assert document["stream"]["frames"] == bs.QUICK_FRAMES
    assert [row["controller"] for row in document["rows"]][0] == "mink-ik"


def test_bench_command_reports_bad_names(capsys):
    assert main(["bench", "--frames", "2", "--controller", "nope"]) == 2
    assert "clik-single" in capsys.readouterr().err
    assert main(["bench", "--frames", "0"]) == 2
    assert "frames must be >= 1" in capsys.readouterr().err


def test_a_peer_without_its_urdf_leaves_the_measured_rows(monkeypatch):
    from qpretarget.exceptions import PeerAssetsNotFound

    def missing(method, robot, points, warmup=3):
        raise PeerAssetsNotFound("the dex-urdf Shadow Hand is not in the shared folder")

    api = SimpleNamespace(DEX_RETARGETING_METHODS=("position",),
                          dex_retargeting_available=lambda: None, run_dex_retargeting=missing)
    monkeypatch.setattr(bs, "load_peer_api", lambda: (api, None))
    monkeypatch.setattr(bs.RecordedStream, "is_menagerie_hand", property(lambda self: True))
    report = bs.bench_stream(bs.synthetic_stream(frames=4), controllers=["mink-ik"],
                             solvers=["daqp"], iterations=1)
    assert [row["controller"] for row in report.rows] == ["mink-ik"]
    assert any("dex-urdf" in note for note in report.notes)


def test_point_frame_world_reaches_the_qp_rows_and_their_errors(tmp_path, capsys):
    """With --point-frame world the QP rows turn the wrist and are measured in the palm's
    home frame; the CLIK row keeps the palm frame, and its wrist does not move."""
    path = tmp_path / "world.json"
    assert main(["bench", "--frames", "20", "--iterations", "3", "--solver", "daqp",
                 "--controller", "qp-weighted", "--controller", "clik-single", "--no-peers",
                 "--point-frame", "world", "--json", str(path)]) == 0
    printed = capsys.readouterr().out
    assert "palm's home frame for the QP rows" in printed
    document = json.loads(path.read_text())
    frames = {row["controller"]: row["point_frame"] for row in document["rows"]}
    assert frames == {"qp-weighted": "world", "mink-ik": "world", "clik-single": "hand"}
    assert document["stream"]["point_frame"] == "world"
    with pytest.raises(SystemExit):
        main(["bench", "--point-frame", "palm"])


def test_bench_step_refuses_the_point_frame(capsys):
    assert main(["bench", "--point-frame", "world", "step", "--quick"]) == 2
    assert "--point-frame: options of `qpretarget bench stream`" in capsys.readouterr().err


# --- the per-hand comparison with dex-retargeting (`bench --model CONFIG.yml`) ------------

def _dex_missing() -> str | None:
    from qpretarget.apps.peers import dex_retargeting_available

    return dex_retargeting_available()


def _allegro_config():
    from conftest import shared_file

    return shared_file("peers", "dex_retargeting_configs", "offline_allegro_hand_right.yml")


def test_bench_takes_a_dex_config_and_runs_the_hand_comparison(tmp_path, capsys,
                                                               monkeypatch):
    """Without the peer (--no-peers, or dex-retargeting absent) our rows still run."""
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "hand.json"
    assert main(["bench", "--model", str(_allegro_config()), "--frames", "12", "--no-peers",
                 "--iterations", "2", "--json", str(path), "--out", str(tmp_path / "o")]) == 0
    printed = capsys.readouterr().out
    assert "allegro_hand_right: 12 frames" in printed and "summary" in printed
    document = json.loads(path.read_text())
    assert document["benchmark"] == "dex-hands" and len(document["hands"]) == 1
    rows = document["hands"][0]["rows"]
    assert [(row["controller"], row["steps_per_frame"], row["defaults"]) for row in rows][0] \
        == ("qp-weighted", 2.0, False)
    assert rows[1]["defaults"] and rows[0]["input_max_diff_m"] == 0.0
    assert {p.name for p in (tmp_path / "o").iterdir()} == {"bench.md", "bench.json"}
    # The stream benchmark's options that do not apply are refused.
    assert main(["bench", "--model", str(_allegro_config()), "--point-frame", "world"]) == 2
    assert "per-hand comparison" in capsys.readouterr().err


@pytest.mark.skipif(_dex_missing() is not None,
                    reason=f"dex-retargeting is not installed: {_dex_missing()} (or "
                    "`pip install -e .[peers]`)")
def test_bench_compares_with_dex_on_the_hand_of_a_urdf(tmp_path, capsys, monkeypatch):
    from conftest import shared_file

    monkeypatch.chdir(tmp_path)
    urdf = shared_file("peers", "dex_urdf", "robots", "hands", "inspire_hand",
                       "inspire_hand_right.urdf")
    # The configs are looked up in the shared folder: $QPRETARGET_SHARED, ../shared, shared.
    monkeypatch.setenv("QPRETARGET_SHARED", str(shared_dir()))
    path = tmp_path / "inspire.json"
    # The URDF's config is found by its file name (--dex-config would name it).
    assert main(["bench", "--model", str(urdf), "--frames", "21", "--json", str(path)]) == 0
    assert "goal " in capsys.readouterr().out
    assert main(["bench", "--model", str(urdf), "--dex-config", str(_allegro_config()),
                 "--dex-config", str(_allegro_config())]) == 2
    assert "--model goes with one --dex-config" in capsys.readouterr().err
    hand = json.loads(path.read_text())["hands"][0]
    rows = {row["label"]: row for row in hand["rows"]}
    ours, dex = rows["qp-weighted/daqp, 1 step/frame"], rows["dex-position"]
    assert ours["steps_per_frame"] == 1.0 and dex["steps_per_frame"] is None
    assert dex["speedup"] == 1.0 and ours["speedup"] > 0
    assert ours["coupling_residual"] < 1e-6 and ours["violations"] == 0
    assert all(row["input_max_diff_m"] == 0.0 for row in hand["rows"])
    assert [goal["goal"] for goal in hand["goals"]][0].startswith(">= 10x")
