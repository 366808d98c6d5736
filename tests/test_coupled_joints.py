"""Coupled joints (MJCF joint equalities, URDF mimic joints) under every controller: hard
equality rows in the QP controllers, reduced coordinates in the CLIK baseline, and the
residual reported in the summary and the results file."""

from __future__ import annotations

import numpy as np
import pytest

from qpretarget import Retargeter
from qpretarget.metrics import summarize
from qpretarget.models import JointCoupling, load_model
from qpretarget.synth import sample_hpe, slow_trajectory

CONTROLLERS = ["qp-weighted", "qp-hierarchy", "mink-ik", "clik-single", "clik-augmented",
               "clik-prioritized"]

#: Two laws on the built-in hand: FFJ1 = 0.8 FFJ2 (linear) and MFJ1 = MFJ2 - 0.3 (MFJ2 -
#: 0.3)^2 + 0.1 (quadratic), so that a slope that varies with q is exercised too.
EQUALITIES = ('<equality><joint joint1="FFJ1" joint2="FFJ2" polycoef="0 0.8 0 0 0"/>'
              '<joint joint1="MFJ1" joint2="MFJ2" polycoef="0.1 1 -0.3 0 0"/></equality>')


@pytest.fixture(scope="module")
def coupled(tmp_path_factory):
    """The built-in Shadow Hand with two joint equalities, loaded from its own MJCF."""
    text = load_model("shadow_hand").to_xml().replace("</mujoco>", EQUALITIES + "\n</mujoco>")
    path = tmp_path_factory.mktemp("coupled") / "coupled_hand.xml"
    path.write_text(text)
    return load_model(str(path))


def test_the_laws_are_read_from_the_model_and_the_start_is_on_them(coupled) -> None:
    assert len(coupled.joint_couplings) == 2
    index_law = coupled.joint_couplings[0]
    assert coupled.joint_names[index_law.follower] == "FFJ1"
    assert coupled.joint_names[index_law.leader] == "FFJ2"
    assert float(coupled.coupling_residual(coupled.initial_q())) == 0.0


def test_a_laws_slope_is_its_derivative() -> None:
    law = JointCoupling(1, 0, (0.1, 1.0, -0.3, 0.2, 0.05))
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.uniform(-1.5, 1.5, 2)
        step = np.array([1e-6, 0.0])
        numeric = (law.target(q + step) - law.target(q - step)) / 2e-6
        assert float(law.slope(q)) == pytest.approx(float(numeric), rel=1e-7, abs=1e-9)


@pytest.mark.parametrize("name", CONTROLLERS)
def test_every_controller_keeps_the_coupled_joints_on_their_law(name, coupled) -> None:
    hpe_t, frames = sample_hpe(slow_trajectory(duration=2.0), rate=30.0)
    retargeter = Retargeter(coupled, controller=name)
    result = retargeter.run(hpe_t, frames)
    residual = coupled.coupling_residual(result.q)
    assert residual.max() < 1e-9
    # The followers really move (the law is not met by holding everything still).
    follower = coupled.joint_couplings[0].follower
    assert np.ptp(result.q[:, follower]) > 0.1
    assert retargeter.tracking_error() < 5e-3
    np.testing.assert_array_equal(result.extra["coupling_residual"], residual)
    assert summarize(result).coupling_residual_rad == float(residual.max())


def test_the_results_file_holds_every_joints_column_and_the_residual(coupled, tmp_path) -> None:
    hpe_t, frames = sample_hpe(slow_trajectory(duration=1.0), rate=30.0)
    result = Retargeter(coupled).run(hpe_t, frames)
    result.save(tmp_path / "out.npz")
    with np.load(tmp_path / "out.npz") as out:
        q = out["q"]
        assert q.shape[1] == coupled.nq
        law = coupled.joint_couplings[1]
        np.testing.assert_allclose(q[:, law.follower], law.target(q), atol=1e-9)
        assert out["coupling_residual"].shape == (len(q),)


def test_the_joint_equality_rows_are_minks_equality_rows(coupled) -> None:
    """The QP controllers state joint equalities from q (JointEqualityLaws in a
    TendonCouplingTask); mink's EqualityConstraintTask reads the same rows from MuJoCo's
    constraint arrays. Same errors and Jacobians at random configurations."""
    import mink

    from qpretarget.control.qp_controller import equality_task
    from qpretarget.tasks import TendonCouplingTask

    ours = equality_task(coupled)
    assert isinstance(ours, TendonCouplingTask)
    minks = mink.EqualityConstraintTask(coupled.model, cost=1.0, gain=1.0)
    configuration = mink.Configuration(coupled.model)
    rng = np.random.default_rng(1)
    for _ in range(10):
        configuration.update(rng.uniform(coupled.lower, coupled.upper))
        np.testing.assert_allclose(ours.compute_error(configuration),
                                   minks.compute_error(configuration), atol=1e-12)
        np.testing.assert_allclose(ours.compute_jacobian(configuration),
                                   minks.compute_jacobian(configuration), atol=1e-12)


def test_a_model_with_other_equalities_keeps_minks_task(tmp_path) -> None:
    """A weld or connect equality has no law in q: mink's task states every equality."""
    import mink

    from qpretarget.control.qp_controller import equality_task

    text = load_model("shadow_hand").to_xml().replace(
        "</mujoco>", EQUALITIES.replace("</equality>", '<connect body1="ffdistal" '
                                        'body2="mfdistal" anchor="0 0 0"/></equality>')
        + "\n</mujoco>")
    path = tmp_path / "welded.xml"
    path.write_text(text)
    assert isinstance(equality_task(load_model(str(path))), mink.EqualityConstraintTask)


def test_the_summary_names_the_coupled_joints_even_at_a_zero_residual(coupled) -> None:
    from qpretarget.metrics import format_summary

    hpe_t, frames = sample_hpe(slow_trajectory(duration=1.0), rate=30.0)
    summary = summarize(Retargeter(coupled).run(hpe_t, frames))
    assert summary.coupled_joints == 2
    assert summary.coupling_residual_rad < 1e-6
    assert "coupled joints 2" in format_summary(summary)
    plain = summarize(Retargeter(load_model("shadow_hand")).run(hpe_t, frames))
    assert plain.coupled_joints == 0 and "coupled joints" not in format_summary(plain)
