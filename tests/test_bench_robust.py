"""The robustness harness counts what it is shown: its report's keys, the fuzz variants'
defining properties, and failures injected through a fake controller, a patched
``Retargeter.update`` / ``Retargeter.run`` and a leaking step.

It does not assert that today's library survives the fuzz (other work on issue #10 fixes
that); it asserts that the instrument reports whatever happens, exactly.
"""

from __future__ import annotations

import json
import mmap

import numpy as np
import pytest

from qpretarget import Retargeter
from qpretarget.apps import bench_robust as robust
from qpretarget.apps.bench_robust import (
    CELL_KEYS,
    FUZZ_VARIANTS,
    FUZZ_WEIGHTS,
    SOAK_KEYS,
    TIME_CASES,
    FrameFuzzer,
    bench_robust,
    bench_soak,
    clean_stream,
    corrupt,
    faults,
    format_report,
    plan_cells,
    timestamp_case,
)
from qpretarget.apps.cli import main
from qpretarget.control import CONTROLLERS
from qpretarget.control.base import Controller
from qpretarget.exceptions import QPRetargetError, SolverNotInstalled, UnknownController
from qpretarget.keypoints import PALM_INDICES

REPORT_KEYS = {"model", "frames", "seed", "fuzz_weights", "time_cases", "timestamp_frames",
               "timestamp_trials", "cells", "by_kind", "timestamps", "totals", "cpu",
               "versions", "wall_s"}
TOTAL_KEYS = {"cells", "frames", "exceptions", "non_finite_outputs", "limit_violations",
              "skipped", "cells_not_built", "timestamp_exceptions",
              "timestamp_foreign_exceptions"}


class FaultyController(Controller):
    """A controller that fails on purpose, in turn: a good q, an exception, a NaN q, a q
    past the upper limits by 0.1; it counts what it did."""

    name = "fake-faulty"

    def __init__(self, robot, **params):
        super().__init__(robot, **params)
        self.calls = {"good": 0, "raised": 0, "nan": 0, "outside": 0}

    def step(self, q, targets, dt):
        turn = sum(self.calls.values()) % 4
        if turn == 1:
            self.calls["raised"] += 1
            raise RuntimeError("injected failure")
        q = self.robot.initial_q()
        if turn == 2:
            self.calls["nan"] += 1
            q[3] = np.nan
        elif turn == 3:
            self.calls["outside"] += 1
            q = self.robot.upper + 0.1
        else:
            self.calls["good"] += 1
        return q


class LeakingController(Controller):
    """A controller that keeps 0.2 MB of every step, as a leak would."""

    name = "fake-leaking"

    def __init__(self, robot, **params):
        super().__init__(robot, **params)
        self.kept = []

    def step(self, q, targets, dt):
        # Pages of a private mapping of its own, written: new anonymous resident memory
        # whatever the heap holds free (glibc serves a 0.2 MB array from freed heap once
        # earlier tests have raised its mmap threshold, and the resident size would not
        # grow: the full suite failed so).
        leak = mmap.mmap(-1, 200_000, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
        leak.write(b"\x01" * 200_000)
        self.kept.append(leak)
        return self.robot.initial_q()


@pytest.fixture
def faulty(monkeypatch):
    """The faulty controller, registered for the test; the instance the harness built."""
    built = []

    class Recorded(FaultyController):
        def __init__(self, robot, **params):
            super().__init__(robot, **params)
            built.append(self)

    Recorded.__name__ = "FaultyController"
    monkeypatch.setitem(CONTROLLERS, FaultyController.name, Recorded)
    return built


@pytest.fixture(scope="module")
def small_report():
    return bench_robust("shadow_hand", controllers=["clik-single", "qp-weighted"],
                        solvers=["daqp"], frames=120, timestamp_frames=8,
                        timestamp_trials=1)


def test_report_holds_the_documented_keys_and_adds_up(small_report):
    report = small_report
    assert REPORT_KEYS <= set(report)
    assert TOTAL_KEYS <= set(report["totals"])
    assert [(cell["controller"], cell["solver"]) for cell in report["cells"]] == [
        ("clik-single", None), ("qp-weighted", "daqp")]
    for cell in report["cells"]:
        assert set(CELL_KEYS) <= set(cell)
        assert cell["error"] is None and cell["frames"] == 120
        assert sum(kind["frames"] for kind in cell["by_kind"].values()) == 120
        raised = sum(entry["count"] for table in ("update_exceptions", "step_exceptions")
                     for entry in cell[table].values())
        assert cell["exceptions"] == raised
        assert raised == sum(kind["update_raised"] + kind["step_raised"]
                             for kind in cell["by_kind"].values())
        assert cell["skipped"] == sum(kind["skipped"] for kind in cell["by_kind"].values())
        step, cpu = cell["step_us"], cell["step_cpu_us"]
        assert 0 < step["p50"] <= step["p99"] <= step["max"]
        assert 0 < cpu["p50"] <= cpu["p99"] <= cpu["max"]
        assert cell["controller_stats"]["steps"] > 0
        assert set(cell["timestamps"]) == set(TIME_CASES)
        clean = cell["timestamps"]["clean"]
        # The reference case: every reading used, every step of the span made.
        assert clean["completed"] == clean["runs"] == 1
        assert clean["readings_used"] == clean["readings"] == 8
        assert clean["steps"] == clean["clean_steps"] > 0
        for outcome in cell["timestamps"].values():
            assert outcome["completed"] + sum(
                entry["count"] for entry in outcome["exceptions"].values()) == outcome["runs"]
    totals = report["totals"]
    assert totals["frames"] == 240 and totals["cells"] == 2
    assert totals["exceptions"] == sum(cell["exceptions"] for cell in report["cells"])
    # The same seed gives both cells the same stream.
    assert ({k: v["frames"] for k, v in report["cells"][0]["by_kind"].items()}
            == {k: v["frames"] for k, v in report["cells"][1]["by_kind"].items()})
    json.dumps(report, allow_nan=False)  # plain JSON: no NaN, no numpy types


def test_report_prints_as_markdown_tables(small_report):
    text = format_report(small_report)
    assert "| clik-single | - | 120 |" in text and "| qp-weighted | daqp | 120 |" in text
    for variant in small_report["by_kind"]:
        assert f"\n| {variant} | " in text
    for case in TIME_CASES:
        assert f"\n| {case} | " in text
    assert "Totals over 2 cells, 240 readings" in text


def test_injected_failures_are_counted_exactly(faulty, monkeypatch):
    """A step that raises, returns NaN or leaves the limits, and an update that raises or
    skips, each counted as what it is, as often as it happened."""
    original = Retargeter.update
    calls = {"n": 0, "raised": 0, "skipped": 0}

    def update(self, keypoints, t=None):
        calls["n"] += 1
        if calls["n"] % 5 == 0:
            calls["raised"] += 1
            raise ZeroDivisionError("injected in update")
        if calls["n"] % 7 == 0:
            calls["skipped"] += 1
            return False
        try:
            return original(self, keypoints, t)
        except Exception:
            return False  # the real pre-processing's own failures are not this test's

    monkeypatch.setattr(Retargeter, "update", update)
    report = bench_robust("shadow_hand", controllers=["fake-faulty"], frames=200,
                          timestamp_trials=0)
    cell = report["cells"][0]
    done = faulty[0].calls
    assert done["raised"] > 10 and done["nan"] > 10 and done["outside"] > 10
    assert cell["step_exceptions"] == {
        "RuntimeError": {"count": done["raised"], "example": "injected failure"}}
    assert cell["update_exceptions"] == {
        "ZeroDivisionError": {"count": calls["raised"], "example": "injected in update"}}
    assert cell["exceptions"] == done["raised"] + calls["raised"]
    assert cell["non_finite_outputs"] == done["nan"]
    assert cell["limit_violations"] == done["outside"]
    assert cell["limit_violation_max"] == pytest.approx(0.1)
    assert cell["skipped"] >= calls["skipped"]
    assert report["totals"]["non_finite_outputs"] == done["nan"]
    found = faults(report)
    assert any("exceptions" in line for line in found)
    assert any("non-finite" in line for line in found)
    assert any("limit violations" in line for line in found)
    text = format_report(report)
    assert "| step | RuntimeError | 1 of 1 |" in text and "injected failure" in text


def test_a_cell_that_cannot_be_built_is_reported_not_raised(monkeypatch):
    class Unbuildable(Controller):
        name = "fake-unbuildable"

        def __init__(self, robot, **params):
            raise OSError("no such device")

        def step(self, q, targets, dt):
            raise AssertionError("never built")

    monkeypatch.setitem(CONTROLLERS, Unbuildable.name, Unbuildable)
    report = bench_robust("shadow_hand", controllers=[Unbuildable.name, "clik-single"],
                          frames=5, timestamp_trials=0)
    first, second = report["cells"]
    assert first["error"] == "OSError: no such device" and first["frames"] == 0
    assert second["error"] is None and second["frames"] == 5
    assert report["totals"]["cells_not_built"] == 1
    assert "1 cells not built" in faults(report)


def test_time_stamp_exceptions_are_counted_by_type_and_origin(monkeypatch):
    def run(self, hpe_t, keypoints, hpe_rate=None, duration=None, progress=False):
        if np.isnan(hpe_t).any():
            raise QPRetargetError("a NaN time stamp")  # one of the library's own
        raise OverflowError("cannot convert float infinity to integer")

    monkeypatch.setattr(Retargeter, "run", run)
    report = bench_robust("shadow_hand", controllers=["clik-single"], frames=3,
                          timestamp_frames=6, timestamp_trials=2)
    stamps = report["cells"][0]["timestamps"]
    assert stamps["nan"]["exceptions"] == {"QPRetargetError": {
        "count": 2, "example": "a NaN time stamp", "own": True}}
    assert stamps["inf"]["exceptions"]["OverflowError"]["count"] == 2
    assert stamps["inf"]["exceptions"]["OverflowError"]["own"] is False
    assert stamps["clean"]["completed"] == 0
    own = sum(stamps[case]["runs"] for case in ("nan", "resampled_nan"))
    runs = sum(outcome["runs"] for outcome in stamps.values())
    assert report["totals"]["timestamp_exceptions"] == runs
    assert report["totals"]["timestamp_foreign_exceptions"] == runs - own
    assert "not qpretarget's own" in " ".join(faults(report))


def test_time_stamp_cases_do_what_they_say():
    rng = np.random.default_rng(3)
    clean = np.arange(10) / 30.0
    assert np.array_equal(timestamp_case("clean", clean, rng)[0], clean)
    assert np.isinf(timestamp_case("inf", clean, rng)[0]).sum() == 1
    backwards = timestamp_case("backwards", clean, rng)[0]
    assert (np.diff(backwards) < 0).sum() == 1
    assert (np.diff(timestamp_case("duplicates", clean, rng)[0]) == 0).sum() == 3
    assert np.all(np.diff(timestamp_case("reversed", clean, rng)[0]) < 0)
    assert np.array_equal(np.sort(timestamp_case("shuffled", clean, rng)[0]), clean)
    assert np.isnan(timestamp_case("nan_duration", clean, rng)[1]["duration"])
    stamps, extra = timestamp_case("resampled_nan", clean, rng)
    assert np.isnan(stamps).sum() == 1 and extra == {"hpe_rate": 30.0}
    assert np.diff(timestamp_case("long_span", clean, rng)[0]).min() == 1e6
    with pytest.raises(QPRetargetError, match="the cases are"):
        timestamp_case("no-such-case", clean, rng)


def test_a_runaway_time_stamp_case_is_bounded_not_fatal():
    """``long_span`` asks ``run`` for ~1e9 steps: under the harness's address-space bound
    it fails (or the library refuses it), and this process lives on with its limits."""
    import resource

    before = resource.getrlimit(resource.RLIMIT_AS)
    retargeter = Retargeter("shadow_hand", controller="clik-single")
    outcome = robust.timestamp_cases(retargeter, clean_stream()[1], frames=6, trials=1,
                                     cases=["long_span"])["long_span"]
    assert resource.getrlimit(resource.RLIMIT_AS) == before
    assert outcome["runs"] == 1 and outcome["completed"] == 0
    assert outcome["exceptions"]
    with robust.bounded(seconds=0.2, address_space=None), pytest.raises(
            TimeoutError, match="stopped by the robustness harness"):
        while True:
            pass


def test_fuzz_is_seeded_and_draws_every_variant():
    first = list(FrameFuzzer(seed=4).readings(3000))
    again = list(FrameFuzzer(seed=4).readings(3000))
    other = list(FrameFuzzer(seed=5).readings(50))
    assert [v for v, _ in first] == [v for v, _ in again]
    assert all(np.array_equal(a, b, equal_nan=True)
               for (_, a), (_, b) in zip(first, again, strict=True))
    assert [v for v, _ in first[:50]] != [v for v, _ in other]
    drawn = {variant for variant, _ in first}
    assert drawn == {v for variants in FUZZ_VARIANTS.values() for v in variants}
    clean_share = sum(variant == "clean" for variant, _ in first) / len(first)
    assert abs(clean_share - FUZZ_WEIGHTS["clean"]) < 0.05
    only_mirrored = {variant for variant, _ in FrameFuzzer(
        seed=0, weights={"mirrored": 1.0}).readings(20)}
    assert only_mirrored == {"mirrored"}
    with pytest.raises(QPRetargetError, match="Unknown fuzz families"):
        FrameFuzzer(weights={"nosuch": 1.0})


def _palm_orientation(points):
    """The sign of the triple product of the palm's wrist-index, wrist-little and
    wrist-middle directions: it flips under a reflection."""
    wrist = points[0]
    return np.sign(np.linalg.det(np.stack([points[5] - wrist, points[17] - wrist,
                                           points[9] - wrist])))


def test_each_variant_corrupts_as_documented():
    frame = clean_stream()[1][10]
    rng = np.random.default_rng(0)
    distances = np.linalg.norm(frame[:, None] - frame[None], axis=-1)

    mirrored = corrupt(frame, "mirrored", rng)
    assert np.allclose(np.linalg.norm(mirrored[:, None] - mirrored[None], axis=-1), distances)
    assert _palm_orientation(mirrored) == -_palm_orientation(frame)
    assert np.allclose(mirrored[0], frame[0])

    assert np.count_nonzero(np.isnan(corrupt(frame, "hole:some-nan", rng)).any(axis=1)) >= 1
    assert np.isinf(corrupt(frame, "hole:inf", rng)).sum() == 1
    swapped = corrupt(frame, "permutation:swap", rng)
    assert np.count_nonzero((swapped != frame).any(axis=1)) == 2
    shuffled = corrupt(frame, "permutation:shuffle", rng)
    assert np.allclose(np.sort(shuffled, axis=0), np.sort(frame, axis=0))
    tiny = corrupt(frame, "scale:tiny", rng)
    assert np.allclose(tiny, frame[0], atol=1e-12) and not np.array_equal(tiny, frame)
    huge = corrupt(frame, "scale:huge", rng)
    assert np.allclose(huge - huge[0], 1e3 * (frame - frame[0]))
    far = corrupt(frame, "offset:far", rng)
    assert np.allclose(np.linalg.norm(far - frame, axis=1), 1e6)
    one_point = corrupt(frame, "degenerate:one-point", rng)
    assert np.all(one_point == one_point[0])
    palm = corrupt(frame, "degenerate:collinear-palm", rng)[list(PALM_INDICES)]
    assert np.linalg.svd(palm - palm.mean(axis=0), compute_uv=False)[1] < 1e-12
    line = corrupt(frame, "degenerate:collinear", rng)
    assert np.linalg.svd(line - line.mean(axis=0), compute_uv=False)[1] < 1e-12
    assert np.array_equal(corrupt(frame, "clean", rng), frame)
    noisy = corrupt(frame, "noise", rng)
    assert 0 < np.abs(noisy - frame).max() < 0.2
    with pytest.raises(QPRetargetError, match="Unknown fuzz variant"):
        corrupt(frame, "nosuch", rng)


def test_cells_pair_qp_controllers_with_every_solver_and_refuse_unknown_names():
    from qpretarget.solvers import installed_solvers

    cells = plan_cells()
    assert [c for c, s in cells if s is None] == ["clik-single", "clik-augmented",
                                                  "clik-prioritized"]
    assert [s for c, s in cells if c == "qp-weighted"] == installed_solvers()
    assert {c for c, _ in cells} == set(CONTROLLERS)
    with pytest.raises(UnknownController):
        plan_cells(["no-such-controller"])
    with pytest.raises(SolverNotInstalled):
        plan_cells(["qp-weighted"], ["no-such-solver"])


def test_soak_reports_windows_and_sees_a_leak(monkeypatch):
    soak = bench_soak("shadow_hand", "clik-single", None, steps=90, window=30)
    assert set(SOAK_KEYS) <= set(soak)
    assert [row["steps"] for row in soak["windows"]] == [30, 60, 90]
    assert all(row["rss_mb"] > 0 and row["p50_us"] <= row["p99_us"] <= row["max_us"]
               for row in soak["windows"])
    assert soak["p99_drift"] == pytest.approx(
        soak["windows"][-1]["p99_us"] / soak["windows"][0]["p99_us"] - 1.0)
    assert soak["cpu_p99_drift"] == pytest.approx(
        soak["windows"][-1]["cpu_p99_us"] / soak["windows"][0]["cpu_p99_us"] - 1.0)
    assert all(0 < row["cpu_p50_us"] <= row["cpu_p99_us"] for row in soak["windows"])
    json.dumps(soak, allow_nan=False)

    monkeypatch.setitem(CONTROLLERS, LeakingController.name, LeakingController)
    leaking = bench_soak("shadow_hand", LeakingController.name, None, steps=150, window=50)
    # 100 steps after the first window keep 100 x 0.2 MB.
    assert leaking["rss_growth_mb"] > 10
    assert leaking["rss_anon_growth_mb"] > 10
    assert leaking["goals"]["rss_growth_under_5_mb"] is False


def test_soak_counts_faults(faulty):
    soak = bench_soak("shadow_hand", FaultyController.name, None, steps=80, window=40)
    done = faulty[0].calls
    assert soak["totals"]["exceptions"] >= done["raised"] > 0
    assert soak["exceptions"]["RuntimeError"]["count"] == done["raised"]
    assert soak["non_finite_outputs"] == done["nan"]
    assert soak["limit_violations"] == done["outside"]
    assert sum(row["limit_violations"] for row in soak["windows"]) == done["outside"]
    assert faults(soak)


def test_command_prints_the_tables_and_writes_json(tmp_path, capsys):
    out = tmp_path / "robust.json"
    assert main(["bench", "robust", "--model", "shadow_hand", "--controller", "clik-single",
                 "--frames", "20", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "| clik-single | - | 20 |" in printed and "Totals over 1 cells" in printed
    report = json.loads(out.read_text())
    assert REPORT_KEYS <= set(report) and report["frames"] == 20


def test_command_check_fails_on_injected_faults(faulty, capsys):
    assert main(["bench", "robust", "--model", "shadow_hand", "--controller", "fake-faulty",
                 "--frames", "12", "--check"]) == 1
    assert "--check:" in capsys.readouterr().err


def test_command_soak(tmp_path, capsys):
    out = tmp_path / "soak.json"
    assert main(["bench", "robust", "--model", "shadow_hand", "--controller", "clik-single",
                 "--soak", "40", "--window", "20", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "| 20 |" in printed and "| 40 |" in printed and "p99 drift" in printed
    assert [row["steps"] for row in json.loads(out.read_text())["soak"][0]["windows"]] == [
        20, 40]


@pytest.mark.parametrize("argv, words", [
    (["robust", "--soak", "10", "--frames", "5"], "--frames: options of the fuzz run"),
    (["robust", "--soak", "10", "--quick"], "--quick: options of the fuzz run"),
    # The stream benchmark's own options, given to `bench` before the subcommand.
    (["--point-frame", "world", "robust"], "--point-frame: options of `qpretarget bench "
     "stream`"),
    (["robust", "--solver", "no-such-solver"], "'no-such-solver' is not installed"),
    (["robust", "--controller", "no-such-controller"], "Unknown controller"),
])
def test_command_refuses_what_it_does_not_take(argv, words, capsys):
    assert main(["bench", *argv, "--model", "shadow_hand"]) == 2
    assert words in capsys.readouterr().err


def test_help_states_the_module_defaults(capsys):
    """The parser writes the defaults out (it loads no benchmark code): they must agree."""
    with pytest.raises(SystemExit):
        main(["bench", "robust", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert f"(default: {robust.DEFAULT_FRAMES})" in text
    assert f"{robust.QUICK_FRAMES} readings per cell" in text
    assert f"steps per soak window (default: {robust.SOAK_WINDOW})" in text


def test_skip_counters_are_read_by_reason_or_from_the_fields():
    from types import SimpleNamespace

    def retargeter(stats):
        return SimpleNamespace(preprocessor=SimpleNamespace(stats=stats))

    by_reason = retargeter(SimpleNamespace(skipped={"degenerate": 2, "wrong_hand": 0},
                                           skipped_total=2))
    assert robust._skip_counters(by_reason) == {"degenerate": 2, "wrong_hand": 0}
    fields = retargeter(SimpleNamespace(skipped_non_finite=3, used=7, skipped_flag=True))
    assert robust._skip_counters(fields) == {"skipped_non_finite": 3}
    assert robust._skip_counters(SimpleNamespace()) == {}
