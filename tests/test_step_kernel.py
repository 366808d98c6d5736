"""The compiled step kernel (qpretarget.solvers.kernel) against the pure-Python path.

The kernel and the pure path run side by side on the same stream: the same steps to 1e-9
relative, the same counters, the same failure policy. Skipped with the reason when the
extension was not built (the pure-Python install CI also runs, `.ci/run`).
"""

from __future__ import annotations

import os
import subprocess
import sys
import warnings

import mink
import numpy as np
import pytest
from conftest import REPO_ROOT, shared_file

from qpretarget.apps.bench import smooth_joint_trajectory, target_stream
from qpretarget.control import make_controller
from qpretarget.exceptions import SolverFailureWarning
from qpretarget.models import load_model
from qpretarget.solvers import IKSolver, kernel
from qpretarget.solvers.active_set import SOLVED_ON_KEPT_ACTIVE_SET
from qpretarget.targets import Targets

needs_kernel = pytest.mark.skipif(
    kernel.KERNEL is None, reason=f"the compiled step kernel is not used here: "
    f"{kernel.kernel_status()}")

DT = 0.01
#: Steps compared per model: enough for the kept active set to fail and DAQP to run.
STEPS = 150


def _pure(controller, palm: bool) -> None:
    """Make ``controller``'s solver for ``palm`` take the pure-Python path."""
    solver = controller.solver_for(palm)
    solver.use_kernel = False
    solver._build()
    assert not solver.plan.compiled and solver.plan.reason == "pure Python (asked for)"


def _guesses(controller, palm: bool) -> np.ndarray | None:
    """The kept active set's guess of the controller's solver (a copy), or None."""
    kept = controller.solver_for(palm).backend._kept
    return None if kept is None else kept._sign.copy()


def _without_kept_active_set(controller, palm: bool) -> None:
    """Make ``controller``'s DAQP back-end solve every QP itself (no kept active set)."""
    backend = controller.solver_for(palm).backend
    backend.active_set_first = False
    backend.reset()


def _side_by_side(robot, name: str = "qp-weighted", steps: int = STEPS, kept: bool = True,
                  **settings):
    """Run the kernel and the pure path on one stream; return both controllers, the largest
    relative difference of q over the run, and each path's per-step statuses. The kept
    active set's guesses (``kept``) are compared at every step; without it DAQP solves
    every QP on both paths."""
    trajectory = smooth_joint_trajectory(robot, steps, DT, seed=3, amplitude=0.35)
    stream = target_stream(robot, trajectory, robot.has_arm)
    palm = robot.has_arm
    compiled = make_controller(name, robot, **settings)
    pure = make_controller(name, robot, **settings)
    _pure(pure, palm)
    if not kept:
        for controller in (compiled, pure):
            _without_kept_active_set(controller, palm)
    q_compiled = q_pure = robot.initial_q()
    # With coupled joints eliminated, the kernel's box QP has fewer variables than the
    # pure path's QP, and its own guesses.
    guessed = kept and not compiled.solver_for(palm).plan.eliminated_couplings
    worst = 0.0
    statuses: dict[str, list[str]] = {"compiled": [], "pure": [], "guess changed": []}
    for targets in stream:
        before = _guesses(compiled, palm) if name == "qp-weighted" else None
        q_compiled = compiled.step(q_compiled, targets, DT)
        q_pure = pure.step(q_pure, targets, DT)
        statuses["compiled"].append(compiled.last_status)
        statuses["pure"].append(pure.last_status)
        if name == "qp-weighted" and guessed:
            guess = _guesses(compiled, palm)
            np.testing.assert_array_equal(guess, _guesses(pure, palm))
            statuses["guess changed"].append(
                before is not None and bool((guess != before).any()))
        scale = max(float(np.abs(q_pure).max()), 1e-12)
        worst = max(worst, float(np.abs(q_compiled - q_pure).max()) / scale)
    return compiled, pure, worst, statuses


def _counters(controller) -> dict:
    stats = controller.stats
    return {key: getattr(stats, key) for key in ("steps", "clamped_steps", "clamped_joints",
                                                 "skipped_steps", "failed_solves",
                                                 "projected_solves", "basis_retries")}


#: Joint equalities whose followers' boxes bind their leaders: FFJ1 = 0.1 + 1.6 FFJ2 (FFJ1's
#: upper limit holds FFJ2 under 0.92 rad), MFJ1 = 0.5 + 0.8 MFJ2 (MFJ1's, MFJ2 under 1.34
#: rad) and RFJ1 = RFJ2 - 0.3 RFJ2^2 + 0.1 (a slope that varies with q).
BINDING_EQUALITIES = ('<equality><joint joint1="FFJ1" joint2="FFJ2" polycoef="0.1 1.6 0 0 0"/>'
                      '<joint joint1="MFJ1" joint2="MFJ2" polycoef="0.5 0.8 0 0 0"/>'
                      '<joint joint1="RFJ1" joint2="RFJ2" polycoef="0.1 1 -0.3 0 0"/>'
                      '</equality>')

#: A negative slope (MFJ1 = 1.7 - 1.2 MFJ2: MFJ1's box keeps MFJ2 in [0.11, 1.42]) and one
#: of zero (RFJ1 held at 0.2). Closed loop, the middle finger's two joints then cancel at
#: the tip and the loop amplifies rounding, so these are compared step by step.
SIGNED_EQUALITIES = ('<equality><joint joint1="MFJ1" joint2="MFJ2" polycoef="1.7 -1.2 0 0 0"/>'
                     '<joint joint1="RFJ1" joint2="RFJ2" polycoef="0.2 0 0 0 0"/></equality>')


def _coupled_hand(tmp_path_factory, equalities: str = BINDING_EQUALITIES) -> object:
    """The built-in Shadow Hand with ``equalities``, from its own MJCF."""
    text = load_model("shadow_hand").to_xml().replace("</mujoco>",
                                                      equalities + "\n</mujoco>")
    path = tmp_path_factory.mktemp("coupled") / "coupled_hand.xml"
    path.write_text(text)
    return load_model(str(path))


def _models(tmp_path_factory=None) -> dict[str, object]:
    return {
        "shadow_hand": lambda: load_model("shadow_hand"),
        "shadow_hand coupled": lambda: _coupled_hand(tmp_path_factory),
        "shadow_ur10": lambda: load_model("shadow_ur10"),
        "allegro partial map": lambda: load_model(
            str(shared_file("models", "wonik_allegro", "right_hand.xml"))),
        "inspire mimic": lambda: load_model(str(shared_file(
            "peers", "dex_urdf", "robots", "hands", "inspire_hand", "inspire_hand_right.urdf"))),
        "shadow dex-urdf": lambda: load_model(str(shared_file(
            "peers", "dex_urdf", "robots", "hands", "shadow_hand", "shadow_hand_right.urdf"))),
    }


#: What of each model's solve stays in Python (the plan's summary).
EXPECTED_PLANS = {
    "shadow_hand": "compiled",
    "shadow_hand coupled": "compiled (3 coupled joints eliminated)",
    "shadow_ur10": "compiled",
    "allegro partial map": "compiled",
    "inspire mimic": "compiled (6 coupled joints eliminated)",
    "shadow dex-urdf": "compiled",
}


@needs_kernel
@pytest.mark.parametrize("kept", [True, False], ids=["kept active set", "DAQP only"])
@pytest.mark.parametrize("model", sorted(EXPECTED_PLANS))
def test_the_kernel_takes_the_pure_paths_steps(model: str, kept: bool,
                                              tmp_path_factory) -> None:
    robot = _models(tmp_path_factory)[model]()
    compiled, pure, worst, statuses = _side_by_side(robot, kept=kept)
    assert compiled.solver_for(robot.has_arm).plan.summary() == EXPECTED_PLANS[model]
    assert worst <= 1e-9
    assert _counters(compiled) == _counters(pure)
    if compiled.solver_for(robot.has_arm).plan.eliminated_couplings:
        # The kernel's box QP in the leaders against the pure path's QP with the coupling
        # rows, which DAQP solves at every step: the same steps, not the same route.
        assert set(statuses["pure"]) == {"solved"}
        assert set(statuses["compiled"]) <= {"solved", SOLVED_ON_KEPT_ACTIVE_SET}
        return
    # The same decisions: the kept active set answers the same steps, DAQP the others.
    assert statuses["compiled"] == statuses["pure"]
    if kept and _guesses(compiled, robot.has_arm) is not None:  # box QPs (no rows)
        # The guess was updated on the way (the same guesses on both paths, each step).
        assert any(statuses["guess changed"]), "the active set never changed"
    else:
        assert set(statuses["pure"]) == {"solved"}, "DAQP did not solve every step"


@needs_kernel
@pytest.mark.parametrize("kept", [True, False], ids=["kept active set", "DAQP only"])
def test_eliminated_couplings_give_the_equality_qps_step_at_any_slope(kept: bool,
                                                                      tmp_path_factory) -> None:
    robot = _coupled_hand(tmp_path_factory, SIGNED_EQUALITIES)
    trajectory = smooth_joint_trajectory(robot, STEPS, DT, seed=3, amplitude=0.35)
    # then the middle finger curled and stretched at its joints' limits
    names = robot.joint_names
    curled, stretched = trajectory[-1].copy(), trajectory[-1].copy()
    curled[[names.index("MFJ1"), names.index("MFJ2")]] = np.pi / 2
    stretched[[names.index("MFJ1"), names.index("MFJ2")]] = 0.0
    trajectory = np.vstack([trajectory, [curled] * 40, [stretched] * 40])
    compiled = make_controller("qp-weighted", robot)
    pure = make_controller("qp-weighted", robot)
    _pure(pure, False)
    if not kept:
        for controller in (compiled, pure):
            _without_kept_active_set(controller, False)
    assert compiled.solver_for(False).plan.eliminated_couplings == 2
    middle, ring = names.index("MFJ2"), names.index("RFJ1")
    q = robot.initial_q()
    worst, middle_low = 0.0, np.inf
    for targets in target_stream(robot, trajectory, False):
        q_compiled = compiled.step(q, targets, DT)
        q_pure = pure.step(q, targets, DT)
        worst = max(worst, float(np.abs(q_compiled - q_pure).max()))
        assert compiled.last_status in ("solved", SOLVED_ON_KEPT_ACTIVE_SET)
        q = q_pure
        middle_low = min(middle_low, q[middle])
        assert q[ring] == pytest.approx(0.2, abs=1e-12)
    assert worst <= 1e-9 * float(np.abs(q).max())
    assert _counters(compiled) == _counters(pure)
    # The bound MFJ1's upper limit puts on MFJ2 through the negative slope was reached.
    assert middle_low == pytest.approx((1.7 - np.pi / 2) / 1.2, abs=1e-9)


@needs_kernel
def test_world_frame_targets_take_the_one_call_step(monkeypatch) -> None:
    # The hand's home frame anchors the targets (as for a free hand base): written by C.
    calls = []
    step = kernel.StepPlan.step
    monkeypatch.setattr(kernel.StepPlan, "step",
                        lambda self, *args: calls.append(args[-1]) or step(self, *args))
    robot = load_model("shadow_hand")
    compiled, pure, worst, statuses = _side_by_side(robot, point_frame="world")
    assert compiled.point_frame == "world" and compiled._anchor is not None
    assert len(calls) == STEPS and all(anchor is compiled._anchor for anchor in calls)
    assert worst <= 1e-9
    assert _counters(compiled) == _counters(pure)
    assert statuses["compiled"] == statuses["pure"]


@needs_kernel
def test_an_edited_coupling_task_is_honoured_at_the_next_step(tmp_path_factory) -> None:
    from qpretarget.tasks import LinearCouplingLaw

    robot = _coupled_hand(tmp_path_factory)
    trajectory = smooth_joint_trajectory(robot, 60, DT, seed=3, amplitude=0.35)
    compiled = make_controller("qp-weighted", robot)
    pure = make_controller("qp-weighted", robot)
    _pure(pure, False)
    plan = compiled.solver_for(False).plan
    tasks = [controller.solver_for(False).constraints[0] for controller in (compiled, pure)]
    q = robot.initial_q()
    for step, targets in enumerate(target_stream(robot, trajectory, False)):
        if step == 20:  # the gain, which the kernel reads at every solve
            for task in tasks:
                task.gain = 0.5
        if step == 40:  # a law of the task's own, which the plan was not made for
            for task in tasks:
                task.laws = [LinearCouplingLaw(ratio=0.5)] * task.k
        q_compiled, q_pure = compiled.step(q, targets, DT), pure.step(q, targets, DT)
        np.testing.assert_allclose(q_compiled, q_pure, rtol=0.0, atol=1e-12)
        assert plan.iterates == (step < 40)
        q = q_pure


@needs_kernel
def test_several_iterations_lm_damping_and_a_speed_limit() -> None:
    """Three iterations a step with the LM damping on; then a speed limit, whose box Python
    computes (the rest stays compiled)."""
    robot = load_model("shadow_hand")
    _, _, worst, _ = _side_by_side(robot, iterations=3, lm_damping=0.05, steps=60)
    assert worst <= 1e-9
    compiled, _, worst, _ = _side_by_side(robot, max_velocity=2.0, steps=60)
    assert worst <= 1e-9
    assert compiled.solver_for(False).plan.summary() == "compiled (box in Python)"


@needs_kernel
def test_user_tasks_without_a_compiled_form_write_their_rows_in_python() -> None:
    robot = load_model("shadow_hand")
    frame = mink.FrameTask(robot.hand_body, "body", position_cost=0.1, orientation_cost=0.1)
    frame.set_target(mink.SE3.identity())
    posture = mink.PostureTask(robot.model, cost=1e-2)
    posture.set_target(robot.initial_q())
    compiled, pure, worst, _ = _side_by_side(robot, steps=60, extra_tasks=[frame, posture])
    assert worst <= 1e-9 and _counters(compiled) == _counters(pure)
    plan = compiled.solver_for(False).plan
    assert plan.summary() == "compiled (Python rows: FrameTask)"
    assert plan.python_rows == ["FrameTask"] and plan.compiled_rows.count("PostureTask") == 2


@needs_kernel
def test_a_task_with_a_dense_objective_only_keeps_the_whole_solve_in_python() -> None:
    robot = load_model("shadow_hand")

    class Dense(mink.tasks.BaseTask):
        def compute_qp_objective(self, configuration):
            return mink.tasks.Objective(np.eye(robot.model.nv) * 1e-6, np.zeros(robot.model.nv))

    configuration = mink.Configuration(robot.model, robot.initial_q())
    plan = IKSolver(configuration, [Dense()]).plan
    assert not plan.compiled and plan.reason == "pure Python (a task gives only a dense " \
        "objective: Dense)"


@needs_kernel
@pytest.mark.parametrize("how", ["DAQP stops at its iteration limit", "the problem holds NaN"])
def test_a_failed_solve_takes_the_same_policy(how: str) -> None:
    """DAQP failing (iter_limit 1 on a far target, the kept active set failing) and a NaN in
    the problem: the same held configuration, warnings and counts on both paths."""
    robot = load_model("shadow_hand")
    q = robot.initial_q()
    far = Targets(robot.hand_frame_keypoints(np.clip(q + 0.6, robot.lower, robot.upper)))
    runs = {}
    for path in ("compiled", "pure"):
        controller = make_controller("qp-weighted", robot)
        solver = controller.solver_for(False)
        if how.startswith("DAQP"):
            # Past make_backend's trial solve, which refuses settings that fail; the cold
            # retry's settings too.
            solver.backend.options["iter_limit"] = solver.backend._fallback["iter_limit"] = 1
        solver.use_kernel = path == "compiled"
        solver._build()
        assert solver.plan.compiled == (path == "compiled")
        # DAQP itself must fail: the kept active set (and its update) would answer first.
        _without_kept_active_set(controller, False)
        if how.endswith("NaN"):
            controller.posture_task.set_target(np.full(robot.nq, np.nan))
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            q_next = controller.step(q, far, DT)
            q_next = controller.step(q_next, far, DT)
        runs[path] = (q_next, _counters(controller), controller.last_status,
                      [str(w.message) for w in caught if w.category is SolverFailureWarning])
    compiled, pure = runs["compiled"], runs["pure"]
    np.testing.assert_array_equal(compiled[0], pure[0])
    assert compiled[1:] == pure[1:]
    assert compiled[1]["failed_solves"] >= 1 and compiled[3]


@needs_kernel
def test_a_back_end_set_in_place_of_the_plans_is_called_in_python() -> None:
    robot = load_model("shadow_hand")
    controller = make_controller("qp-weighted", robot)
    solver = controller.solver_for(False)
    assert solver.plan.serves
    from qpretarget.solvers import make_backend

    solver.backend = make_backend("quadprog")
    assert not solver.plan.serves and not solver.plan.iterates
    q = controller.step(robot.initial_q(), Targets(robot.hand_frame_keypoints()), DT)
    assert controller.last_status != "solved on the last active set" and np.isfinite(q).all()


@needs_kernel
def test_a_solve_replaced_on_daqps_back_end_is_called(monkeypatch) -> None:
    """A ``DaqpBackend.solve`` patched on the class (as a test or a user's wrapper does) is
    what solves: the kernel stands in only for DaqpBackend's own."""
    from qpretarget.solvers.backend import QPResult
    from qpretarget.solvers.daqp_backend import DaqpBackend

    robot = load_model("shadow_hand")
    controller = make_controller("qp-weighted", robot)
    q = controller.step(robot.initial_q(), Targets(robot.hand_frame_keypoints()), DT)
    assert controller.solver_for(False).plan.serves
    monkeypatch.setattr(DaqpBackend, "solve", lambda self, *args, **kwargs: QPResult(
        None, False, status="failed on purpose"))
    assert not controller.solver_for(False).plan.serves
    with pytest.warns(SolverFailureWarning, match="failed on purpose"):
        controller.step(q, Targets(robot.hand_frame_keypoints()), DT)
    assert controller.stats.failed_solves == 1


def test_without_the_kernel_every_solve_is_python_and_the_plan_says_why(monkeypatch) -> None:
    monkeypatch.setattr(kernel, "KERNEL", None)
    monkeypatch.setattr(kernel, "_STATUS", "pure Python (not built)")
    robot = load_model("shadow_hand")
    controller = make_controller("qp-weighted", robot)
    q = controller.step(robot.initial_q(), Targets(robot.hand_frame_keypoints()), DT)
    plan = controller.solver_for(False).plan
    assert not plan.compiled and plan.summary() == "pure Python (not built)"
    assert np.isfinite(q).all() and controller.stats.failed_solves == 0


def _status_in_a_fresh_process(environment: dict[str, str], prelude: str = "") -> tuple[str, str]:
    code = (prelude + "from qpretarget.control import make_controller\n"
            "from qpretarget.models import load_model\n"
            "from qpretarget.solvers import kernel\n"
            "robot = load_model('shadow_hand')\n"
            "controllers = [make_controller('qp-weighted', robot) for _ in range(2)]\n"
            "print(kernel.kernel_status())\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env={**os.environ, **environment}, cwd=REPO_ROOT, timeout=120,
                          check=True)
    return done.stdout.strip(), done.stderr


def test_the_environment_switch_chooses_the_pure_path() -> None:
    status, stderr = _status_in_a_fresh_process({kernel.ENVIRONMENT_SWITCH: "1"})
    assert status == f"pure Python ({kernel.ENVIRONMENT_SWITCH}=1)"
    assert "qpretarget solves in" not in stderr  # asked for: said at the INFO level only


def test_a_missing_extension_is_said_once() -> None:
    status, stderr = _status_in_a_fresh_process(
        {kernel.ENVIRONMENT_SWITCH: ""},
        prelude="import sys; sys.modules['qpretarget.solvers._step_kernel'] = None\n")
    assert status.startswith("pure Python (the compiled step kernel was not built")
    # Once, at import: not again for each controller or solver.
    assert stderr.count("qpretarget solves in pure Python") == 1


@needs_kernel
def test_the_kernels_daqp_structs_give_daqps_own_answer() -> None:
    """The check made at import, on a problem with both bounds active."""
    daqp = pytest.importorskip("daqp")
    rng = np.random.default_rng(0)
    n = 7
    root = rng.normal(size=(n, n))
    H = root @ root.T + n * np.eye(n)
    f = rng.normal(size=n) * 10
    upper, lower = np.full(n, 0.3), np.full(n, -0.2)
    x, lam = np.zeros(n), np.zeros(n)
    flag = kernel.KERNEL.daqp_solve_box(kernel._FUNCTIONS[2:4], (), H.copy(), f.copy(),
                                        upper.copy(), lower.copy(), x, lam)
    expected, _, expected_flag, info = daqp.solve(H, f, np.zeros((0, n)), upper, lower)
    assert flag == expected_flag == 1
    np.testing.assert_allclose(x, expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(lam, info["lam"], rtol=0, atol=1e-12)
    assert np.count_nonzero(lam) >= 2


def _one_call_steps(controller, monkeypatch) -> list[bool]:
    """Record, per step of ``controller``, whether the kernel's one-call step served it."""
    served: list[bool] = []
    original = kernel.StepPlan.step

    def step(plan, *args, **kwargs):
        answer = original(plan, *args, **kwargs)
        served.append(answer is not None)
        return answer

    monkeypatch.setattr(kernel.StepPlan, "step", step)
    return served


@needs_kernel
def test_tasks_edited_between_steps_are_honoured_at_the_next_step(monkeypatch) -> None:
    """The one-call step keeps what it read of the keypoint tasks until their block's
    version changes: every setter (cost, gain, LM damping, target), the posture task's and
    the limit's parameters, and a task bound into another block, between steps, give the
    pure path's next step."""
    robot = load_model("shadow_hand")
    trajectory = smooth_joint_trajectory(robot, 12, DT, seed=5, amplitude=0.35)
    stream = target_stream(robot, trajectory, False)
    compiled, pure = make_controller("qp-weighted", robot), make_controller("qp-weighted", robot)
    _pure(pure, False)
    served = _one_call_steps(compiled, monkeypatch)

    def edit_tip_cost(controller):
        controller.tip_tasks[1].set_cost(np.array([2.0, 0.5, 1.0]))

    def edit_gain(controller):
        controller.dip_tasks[0].gain = 0.5

    def edit_lm_damping(controller):
        controller.tip_tasks[0].lm_damping = 0.3

    def edit_posture(controller):
        controller.posture_task.set_cost(5e-3)
        controller.posture_task.set_target(robot.initial_q() + 0.05)
        controller.posture_task.gain = 0.7

    def edit_limit(controller):
        controller.limits[0].gain = 0.5

    def bind_elsewhere(controller):
        # Another block takes two of the tasks (their records move there).
        from qpretarget.tasks.keypoint_position_task import KeypointTaskBlock

        KeypointTaskBlock.of(controller.tip_tasks[:2])

    edits = [edit_tip_cost, edit_gain, edit_lm_damping, edit_posture, edit_limit,
             bind_elsewhere]
    q_compiled = q_pure = robot.initial_q()
    for k, targets in enumerate(stream):
        if 2 <= k < 2 + len(edits):
            edits[k - 2](compiled)
            edits[k - 2](pure)
        q_compiled = compiled.step(q_compiled, targets, DT)
        q_pure = pure.step(q_pure, targets, DT)
        scale = float(np.abs(q_pure).max())
        assert float(np.abs(q_compiled - q_pure).max()) <= 1e-9 * scale, k
        assert compiled.last_status == pure.last_status
    assert _counters(compiled) == _counters(pure)
    # The first step builds the solver in Python; every other one is one call.
    assert served[1:] and all(served[1:])
    # The last targets are in every task, on both paths (also in those bound elsewhere).
    wanted = stream[-1].hand_points[list(compiled.tracked_points)]
    for controller in (compiled, pure):
        np.testing.assert_array_equal([task.target for task in controller.point_tasks],
                                      wanted)


@needs_kernel
@pytest.mark.parametrize("inputs", ["a NaN target", "an infinite q", "q as a list",
                                    "q of ints", "dt of 0", "dt as an int"])
def test_inputs_to_check_leave_the_one_call_step_to_the_checks(inputs: str,
                                                               monkeypatch) -> None:
    """What the one-call step does not take goes, unchanged, to the step's own checks: the
    same answer, counts and errors as the pure path."""
    robot = load_model("shadow_hand")
    good = Targets(robot.hand_frame_keypoints())
    q, targets, dt = robot.initial_q(), good, DT
    if inputs == "a NaN target":
        points = good.hand_points.copy()
        points[8, 1] = np.nan
        targets = Targets(points)
    elif inputs == "an infinite q":
        q = q.copy()
        q[3] = np.inf
    elif inputs == "q as a list":
        q = q.tolist()
    elif inputs == "q of ints":
        q = np.zeros(robot.nq, dtype=int)
    elif inputs == "dt of 0":
        dt = 0.0
    else:
        dt = 1
    answers = {}
    for path in ("compiled", "pure"):
        controller = make_controller("qp-weighted", robot)
        if path == "pure":
            _pure(controller, False)
        served = _one_call_steps(controller, monkeypatch) if path == "compiled" else []
        controller.step(robot.initial_q(), good, DT)  # the solver is built
        try:
            answer: object = controller.step(q, targets, dt)
        except Exception as error:  # noqa: BLE001 - the error is what is compared
            answer = f"{type(error).__name__}: {error}"
        answers[path] = (answer, _counters(controller))
        if path == "compiled":
            assert served == [False], served
    compiled, pure = answers["compiled"], answers["pure"]
    if isinstance(pure[0], np.ndarray):
        np.testing.assert_allclose(compiled[0], pure[0], rtol=1e-9, atol=0.0)
    else:
        assert compiled[0] == pure[0]
    assert compiled[1] == pure[1]


@needs_kernel
def test_palm_rows_in_the_kernel_follow_edits_and_any_target_layout() -> None:
    """The palm pose task's rows are the kernel's (shadow_ur10's plan is all compiled): its
    cost, gain, LM damping and target read at every solve, a target rotation of any
    memory layout (a transposed view) taken as it is, the same steps as the pure path."""
    robot = load_model("shadow_ur10")
    trajectory = smooth_joint_trajectory(robot, 14, DT, seed=7, amplitude=0.35)
    stream = target_stream(robot, trajectory, True)
    compiled, pure = make_controller("qp-weighted", robot), make_controller("qp-weighted", robot)
    _pure(pure, True)
    assert compiled.solver_for(True).plan.compiled_rows.count("PalmPoseTask") == 1

    def edit(controller, k):
        palm = controller.palm_task
        if k == 3:
            palm.set_position_cost([2.0, 1.0, 0.5])
            palm.set_orientation_cost(0.3)
        elif k == 5:
            palm.gain = 0.6
        elif k == 7:
            palm.lm_damping = 0.2

    q_compiled = q_pure = robot.initial_q()
    for k, targets in enumerate(stream):
        if k >= 9:  # a rotation held as a transposed view (not C-contiguous)
            rotation = np.ascontiguousarray(targets.palm_rotation.T).T
            targets = Targets(targets.hand_points, targets.palm_position, rotation)
            assert not targets.palm_rotation.flags.c_contiguous
        edit(compiled, k)
        edit(pure, k)
        q_compiled = compiled.step(q_compiled, targets, DT)
        q_pure = pure.step(q_pure, targets, DT)
        scale = float(np.abs(q_pure).max())
        assert float(np.abs(q_compiled - q_pure).max()) <= 1e-9 * scale, k
        assert compiled.last_status == pure.last_status
    assert _counters(compiled) == _counters(pure)


@needs_kernel
def test_a_users_palm_task_in_the_one_call_step_keeps_its_rows() -> None:
    """A palm pose task of the user's own in the solve without a palm target: its rows stay
    the kernel's across the one-call step's binding (which once let them go)."""
    from qpretarget.tasks import PalmPoseTask

    robot = load_model("shadow_ur10")
    trajectory = smooth_joint_trajectory(robot, 30, DT, seed=7, amplitude=0.35)
    controllers = make_controller("qp-weighted", robot), make_controller("qp-weighted", robot)
    for controller in controllers:
        palm = PalmPoseTask(robot, position_cost=1.0, orientation_cost=0.2)
        palm.set_target(*robot.home_hand_pose())
        controller.tasks.append(palm)
    compiled, pure = controllers
    _pure(pure, False)
    assert compiled.solver_for(False).plan.compiled_rows.count("PalmPoseTask") == 1
    assert compiled.solver_for(False).plan.iterates
    q_compiled = q_pure = robot.initial_q()
    for targets in target_stream(robot, trajectory, False):
        q_compiled = compiled.step(q_compiled, targets, DT)
        q_pure = pure.step(q_pure, targets, DT)
        scale = float(np.abs(q_pure).max())
        assert float(np.abs(q_compiled - q_pure).max()) <= 1e-9 * scale
    assert _counters(compiled) == _counters(pure)


@needs_kernel
@pytest.mark.parametrize("law", [None, {"kind": "linear", "ratio": 0.7, "offset": 0.05},
                                 {"kind": "polynomial", "coefficients": [0.0, 0.6, 0.2]}],
                         ids=["the default law", "linear", "polynomial"])
def test_a_hard_coupling_task_is_eliminated_with_the_pure_paths_steps(law) -> None:
    """The tendon coupling as hard rows (coupling="hard"), of each law with a quartic form:
    the kernel's box QP in the leaders, the pure path's QP with the rows."""
    from qpretarget.control.qp_controller import coupling_law_from_dict

    robot = load_model("shadow_hand")
    settings = {"coupling": "hard"}
    if law is not None:
        settings["coupling_law"] = coupling_law_from_dict(law)
    compiled, pure, worst, statuses = _side_by_side(robot, **settings)
    plan = compiled.solver_for(False).plan
    assert plan.eliminated_couplings == 4
    assert worst <= 1e-9
    assert _counters(compiled) == _counters(pure)
    assert set(statuses["pure"]) == {"solved"}
