"""The step benchmark: its rows are complete, consistent and finite (timing is not asserted)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from qpretarget.apps.bench import SOLVE_API_ROW, bench_step, smooth_joint_trajectory
from qpretarget.apps.cli import main
from qpretarget.models import load_model

KEYS = {"model", "controller", "solver", "median_us", "p99_us", "mink_median_us", "ratio"}


def test_rows_hold_the_contract_keys_and_agree_with_each_other():
    rows = bench_step(["shadow_hand"], solvers=["daqp"], steps=80, warmup=20)
    assert [row["controller"] for row in rows] == ["mink-ik", "qp-weighted", "qp-hierarchy",
                                                   SOLVE_API_ROW]
    mink_row = rows[0]
    api_row = rows.pop()
    # qpretarget.solve_ik against mink.solve_ik on a mink user's task list: the same
    # velocities (measured 1e-12 here), timed side by side.
    assert KEYS <= set(api_row)
    assert api_row["same_solution_rel"] < 1e-9
    assert np.isclose(api_row["ratio"], api_row["median_us"] / api_row["mink_median_us"])
    for row in rows:
        assert KEYS <= set(row)
        assert row["mink_median_us"] == mink_row["median_us"]
        assert np.isclose(row["ratio"], row["median_us"] / row["mink_median_us"])
        assert row["median_us"] <= row["p99_us"]
        assert row["violations"] == 0
        assert np.isfinite(row["tip_error_mm"])
    weighted = rows[1]
    assert weighted["same_solution_rel"] < 1e-6
    # DAQP's box path answers most steps of a smooth stream on the kept active set.
    assert 0.5 < weighted["kept_active_set"] <= 1.0
    # The same QP gives the same motion, so the same tracking error.
    assert np.isclose(weighted["tip_error_mm"], mink_row["tip_error_mm"], rtol=1e-6)
    assert np.isclose(rows[2]["versus_weighted"], rows[2]["median_us"] / weighted["median_us"])


def test_trajectory_stays_inside_the_limits():
    robot = load_model("shadow_ur10")
    q = smooth_joint_trajectory(robot, 500, 0.01)
    assert np.all(q > robot.lower) and np.all(q < robot.upper)
    assert np.abs(np.diff(q, axis=0)).max() < 0.05


def test_bench_step_command_writes_json(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["bench", "step", "--model", "shadow_hand", "--solver", "quadprog",
                 "--steps", "40", "--warmup", "10", "--json", str(out)]) == 0
    assert "| qp-weighted | quadprog |" in capsys.readouterr().out
    rows = json.loads(out.read_text())
    assert isinstance(rows, list) and KEYS <= set(rows[0])


def test_bench_step_leaves_the_warnings_filters_as_it_found_them():
    """It silences qpsolvers' "Converted matrix" warning while it measures, and only then:
    the caller's filters are the same afterwards, also when it fails."""
    import warnings

    import pytest

    from qpretarget.exceptions import ModelNotFound

    with warnings.catch_warnings():
        # No controllers, so no control step (this test is about the filters alone): the
        # medians of no times are NaN, which numpy warns about.
        warnings.filterwarnings("ignore", "All-NaN slice", RuntimeWarning)
        before = list(warnings.filters)
        assert bench_step(["shadow_hand"], solvers=["daqp"], controllers=[], steps=5,
                          warmup=1, solve_api=False) == []
        added = [entry for entry in warnings.filters if entry not in before]
        print(f"filters added by bench_step and left installed: {added}")
        assert warnings.filters == before
        with pytest.raises(ModelNotFound):
            bench_step(["no_such_model"], solvers=["daqp"], steps=5, warmup=1)
        assert warnings.filters == before


def test_an_iterative_solvers_rows_compare_with_mink_on_an_exact_solver():
    """OSQP's solve_ik row: mink.solve_ik runs OSQP at qpsolvers' default tolerance (1e-3),
    whose answer is far from the minimiser, so "same as mink" is measured against mink
    with DAQP (as the qp-weighted row is) and says so; and relative to the run's largest
    velocity, not to a step's own, which is about zero at the first step (targets met):
    that gave "same as mink: 7.0e+01" for answers 1e-12 apart."""
    from qpretarget.apps.bench import bench_solve_api, format_rows, target_stream

    robot = load_model("shadow_hand")
    stream = target_stream(robot, smooth_joint_trajectory(robot, 60, 0.01), palm=False)
    row = bench_solve_api(robot, "shadow_hand", stream, "osqp", steps=50, warmup=10,
                          dt=0.01, block=30)
    assert row["same_solution_solver"] == "daqp"
    # Measured: 1e-10 (OSQP to 1e-10 with polishing, against DAQP's minimiser).
    assert row["same_solution_rel"] < 1e-6
    assert "same as mink: " in format_rows([row]) and "(mink with daqp)" in format_rows([row])
    exact = bench_solve_api(robot, "shadow_hand", stream, "daqp", steps=50, warmup=10,
                            dt=0.01, block=30)
    assert exact["same_solution_solver"] == "daqp" and exact["same_solution_rel"] < 1e-9
    assert "(mink with" not in format_rows([exact])


def test_same_as_mink_is_the_largest_difference_over_the_largest_velocity(monkeypatch):
    """With our velocity moved by a known 1e-3 rad/s on one joint, same_solution_rel is
    1e-3 over the largest velocity mink.solve_ik returned in the run."""
    import mink

    import qpretarget.apps.bench as bench

    robot = load_model("shadow_hand")
    stream = bench.target_stream(robot, smooth_joint_trajectory(robot, 40, 0.01), palm=False)
    ours, theirs, seen = bench.solve_ik, mink.solve_ik, []

    def offset(*args, **kwargs):
        velocity = ours(*args, **kwargs).copy()
        velocity[3] += 1e-3
        return velocity

    def recorded(*args, **kwargs):
        velocity = theirs(*args, **kwargs)
        seen.append(np.abs(velocity).max())
        return velocity

    monkeypatch.setattr(bench, "solve_ik", offset)
    monkeypatch.setattr(mink, "solve_ik", recorded)
    row = bench.bench_solve_api(robot, "shadow_hand", stream, "daqp", steps=10, warmup=5,
                                dt=0.01, block=20)
    assert len(seen) == 15 and 0.0 < max(seen) < 1.0, max(seen)  # measured: 0.2 rad/s
    assert row["same_solution_rel"] == pytest.approx(1e-3 / max(seen), rel=1e-5)
    # A stream at rest (the home pose, met from the start): every velocity is exactly 0,
    # and so is the difference (without the offset): 0, not 0 / 0.
    monkeypatch.setattr(bench, "solve_ik", ours)
    rest = bench.target_stream(robot, np.tile(robot.initial_q(), (15, 1)), palm=False)
    seen.clear()
    row = bench.bench_solve_api(robot, "shadow_hand", rest, "daqp", steps=10, warmup=5,
                                dt=0.01, block=20)
    assert max(seen) == 0.0 and row["same_solution_rel"] == 0.0
