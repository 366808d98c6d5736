"""Configuration as data: one validated dataclass per controller family, and the Retargeter's.

What is held here: every check lives in the configuration (a constructor's error is the
configuration's, word for word), the constructors' defaults are the configurations', the
dict and JSON forms round-trip exactly, unknown keys are refused with the known ones, and a
configuration rebuilds the controller or the run it describes.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import math

import numpy as np
import pytest

from qpretarget import Retargeter
from qpretarget.config import (
    CLIKConfig,
    Config,
    HierarchyConfig,
    QPConfig,
    RetargeterConfig,
    coupling_law_from_dict,
)
from qpretarget.control import (
    CONTROLLERS,
    CLIKController,
    HierarchicalQP,
    QPController,
    make_controller,
)
from qpretarget.control.pseudo_inverse import DEFAULT_LIMIT_EPS
from qpretarget.exceptions import InvalidParameter, QPRetargetError, UnknownController
from qpretarget.keypoints import KEYPOINT_NAMES
from qpretarget.synth import sample_hpe, slow_trajectory
from qpretarget.tasks import LinearCouplingLaw, PolynomialCouplingLaw

#: A value of every field that is not its default, floats that print long included.
NON_DEFAULT = {
    QPConfig: dict(solver="quadprog", gain=0.1 + 0.2, iterations=3, tip_cost=1 / 3,
                   dip_cost=0.0, posture_cost=2e-4, palm_position_cost=2.5,
                   palm_orientation_cost=0.0, lm_damping=0.0, damping=1e-12,
                   limit_gain=0.5, max_velocity=(1.0, 2.5), coupling="soft",
                   coupling_law={"kind": "polynomial", "coefficients": [0.0, 0.2, 0.5]},
                   coupling_cost=0.3, collision=True,
                   solver_options={"eps_abs": 1e-7, "nested": {"a": [1, 2.5]}},
                   persistent=False, point_frame="world"),
    CLIKConfig: dict(gain=7.25, damping=0.0, palm_gain=1 / 7, palm_damping=0.2,
                     joint_limit_weighting=False, first_weighting="unit", limit_eps=1e-3,
                     prioritization="as-coded", weighting_rule="toward-middle",
                     feed_forward=True, damping_mode="adaptive", damping_threshold=1 / 3e3,
                     control_rate=20.0, pose_blend="linear"),
}
NON_DEFAULT[HierarchyConfig] = dict(NON_DEFAULT[QPConfig], rank_tolerance=1e-7)

#: (field, a value refused) for each configuration class.
BAD = {
    QPConfig: [("solver", ""), ("solver", 3), ("gain", 0.0), ("gain", 1.5), ("gain", math.nan),
               ("gain", "1"), ("gain", True), ("iterations", 0), ("iterations", 1.5),
               ("iterations", True), ("tip_cost", 0.0), ("dip_cost", -1.0),
               ("posture_cost", math.inf), ("palm_position_cost", -0.1),
               ("palm_orientation_cost", -0.1), ("lm_damping", -1e-3), ("damping", -1.0),
               ("limit_gain", 0.0), ("limit_gain", 1.01), ("max_velocity", 0.0),
               ("max_velocity", [1.0, -1.0]), ("max_velocity", "fast"), ("coupling", "tight"),
               ("coupling_law", {"kind": "cubic"}),
               ("coupling_law", {"kind": "linear", "ratio": math.nan}),
               ("coupling_law", {"kind": "linear", "slope": 1.0}), ("coupling_law", 3.0),
               ("coupling_cost", 0.0), ("collision", "false"), ("collision", 1),
               ("solver_options", {"eps": math.nan}), ("solver_options", {"f": object()}),
               ("solver_options", [1, 2]), ("persistent", None), ("point_frame", "palm")],
    CLIKConfig: [("gain", 0.0), ("gain", -1.0), ("gain", math.nan), ("damping", -1e-3),
                 ("palm_gain", 0.0), ("palm_damping", -1.0), ("joint_limit_weighting", "yes"),
                 ("first_weighting", "later"), ("limit_eps", 0.0), ("limit_eps", 0.5),
                 ("prioritization", "book"), ("weighting_rule", "growth"),
                 ("feed_forward", 1), ("damping_mode", "constant-ish"),
                 ("damping_threshold", 0.0), ("control_rate", 0.0), ("pose_blend", "cubic")],
    HierarchyConfig: [("rank_tolerance", 0.0), ("rank_tolerance", -1e-9)],
    RetargeterConfig: [("model", ""), ("keypoint_map", 3), ("keypoint_map", {"x": 1}),
                       ("controller", ""), ("alpha", 0.0), ("alpha", 1.5),
                       ("pose_alpha", 0.0), ("control_rate", 0.0), ("control_rate", -100.0),
                       ("track_palm", "no"), ("filter_params", 3)],
}


def bits(value: float) -> bytes:
    return np.float64(value).tobytes()


@pytest.mark.parametrize("cls", [QPConfig, HierarchyConfig, CLIKConfig])
def test_the_dict_and_json_forms_round_trip_exactly(cls: type[Config]) -> None:
    config = cls(**NON_DEFAULT[cls])
    for name in cls.keys():
        assert getattr(config, name) != getattr(cls(), name), name   # every field moved
    assert cls.from_dict(config.to_dict()) == config
    assert cls.from_json(config.to_json()) == config
    text = json.loads(config.to_json())
    assert text == config.to_dict()
    for name, value in config.to_dict().items():
        if isinstance(value, float):   # floats written repr-exactly, bit for bit
            assert bits(text[name]) == bits(value) == bits(getattr(config, name)), name
    assert cls.from_dict(cls().to_dict()) == cls()


def test_the_retargeter_config_round_trips_with_its_controller_config(tmp_path) -> None:
    config = RetargeterConfig(
        model="shadow_hand", keypoint_map={"hand_frame": "palm", "keypoints": {
            name: {"site": name} for name in KEYPOINT_NAMES}},
        controller="qp-hierarchy", controller_config=NON_DEFAULT[HierarchyConfig],
        alpha=0.1 + 0.2, pose_alpha=0.7, control_rate=1000 / 3, track_palm=False,
        keypoint_filter="1euro", filter_params={"min_cutoff": 0.3, "beta": 5.0})
    assert config.keypoint_filter == "one-euro"                 # the registered name
    assert isinstance(config.controller_config, HierarchyConfig)
    assert RetargeterConfig.from_dict(config.to_dict()) == config
    assert RetargeterConfig.from_json(config.to_json()) == config
    assert RetargeterConfig.load(config.save(tmp_path / "run.json")) == config
    assert json.loads(config.to_json())["controller_config"]["rank_tolerance"] == 1e-7


def test_numpy_values_become_plain_data() -> None:
    config = QPConfig(max_velocity=np.array([1.0, 2.0]), gain=np.float32(0.5),
                      iterations=np.int64(2), solver_options={"x": np.arange(3)})
    assert config.max_velocity == (1.0, 2.0) and type(config.gain) is float
    assert type(config.iterations) is int and config.solver_options == {"x": [0, 1, 2]}
    assert json.loads(config.to_json())["max_velocity"] == [1.0, 2.0]
    assert QPConfig(max_velocity=np.float64(3.0)).max_velocity == 3.0


def test_coupling_laws_as_data() -> None:
    linear = QPConfig(coupling_law={"kind": "linear", "ratio": 0.5, "offset": 0.1})
    assert linear.coupling_law == LinearCouplingLaw(0.5, 0.1)
    assert linear.to_dict()["coupling_law"] == {"kind": "linear", "ratio": 0.5, "offset": 0.1}
    per_pair = QPConfig(coupling_law=[LinearCouplingLaw(), PolynomialCouplingLaw((0, 1, 0.1))])
    assert QPConfig.from_json(per_pair.to_json()) == per_pair
    assert coupling_law_from_dict({"kind": "linear"}) == LinearCouplingLaw()

    class Custom(LinearCouplingLaw):
        pass

    custom = QPConfig(coupling_law=Custom())           # usable in memory ...
    with pytest.raises(InvalidParameter, match="no data form") as error:
        custom.to_dict()                               # ... but it is no data
    assert error.value.parameter == "coupling_law"


@pytest.mark.parametrize("cls, name, value", [(cls, name, value) for cls, cases in BAD.items()
                                               for name, value in cases])
def test_each_bad_value_is_refused_naming_its_field(cls: type[Config], name: str,
                                                    value) -> None:
    with pytest.raises(QPRetargetError) as error:   # InvalidParameter, InvalidKeypointMap
        cls(**{name: value})
    assert error.value.parameter == name
    assert name in str(error.value)
    assert error.value.message_for("--flag").startswith("--flag")


@pytest.mark.parametrize("cls", [QPConfig, HierarchyConfig, CLIKConfig, RetargeterConfig])
def test_unknown_keys_are_refused_with_the_known_ones(cls: type[Config]) -> None:
    for build in (lambda: cls.from_dict({"gian": 1.0}), lambda: cls().replace(gian=1.0),
                  lambda: cls.from_json('{"gian": 1.0}')):
        with pytest.raises(InvalidParameter, match="gian") as error:
            build()
        for key in cls.keys():
            assert key in str(error.value)
    with pytest.raises(InvalidParameter, match="not JSON"):
        cls.from_json("{gain: 1}")
    with pytest.raises(InvalidParameter, match="mapping"):
        cls.from_dict([("gain", 1.0)])


def test_configurations_are_frozen_and_replace_checks_again() -> None:
    config = QPConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.gain = 0.5
    assert config.replace(gain=0.5).gain == 0.5 and config.gain == 1.0
    with pytest.raises(InvalidParameter, match="gain"):
        config.replace(gain=2.0)


# --- the controllers take their values from their configuration ------------------------------


@pytest.mark.parametrize("cls, config_class", [(QPController, QPConfig),
                                               (HierarchicalQP, HierarchyConfig),
                                               (CLIKController, CLIKConfig)])
def test_a_setting_is_written_once_in_its_configuration(cls, config_class) -> None:
    """No constructor repeats a setting as a parameter: they take the configuration and
    overrides, and each setting reads back from the configuration as an attribute."""
    for klass in cls.__mro__:
        if "__init__" in vars(klass) and klass.__module__.startswith("qpretarget"):
            parameters = inspect.signature(klass.__init__).parameters
            assert not set(parameters) & set(config_class.keys()), klass
    assert cls.config_class is config_class
    for item in dataclasses.fields(config_class):
        assert "check" in item.metadata, item.name  # its check beside its default
    assert CLIKConfig().limit_eps == DEFAULT_LIMIT_EPS


@pytest.mark.parametrize("name", ["qp-weighted", "qp-hierarchy", "mink-ik", "clik-single"])
def test_each_setting_is_an_attribute_reading_the_configuration(name, load_robot) -> None:
    robot = load_robot("shadow_hand")
    config_class = CONTROLLERS[name].config_class
    config = config_class.build(None, {"iterations": 2} if "iterations" in config_class.keys()
                                else {"gain": 3.0})
    controller = make_controller(name, robot, config)
    for field_name in config_class.keys():
        if field_name in ("max_velocity", "point_frame"):
            continue  # the speed limit's per-dof bound; the frame as resolved
        assert getattr(controller, field_name) == getattr(controller.config, field_name)
    with pytest.raises(InvalidParameter, match="does not take colour; it takes: "):
        make_controller(name, robot, colour="red")


def test_a_live_setting_is_checked_and_a_fixed_one_refused(load_robot) -> None:
    robot = load_robot("shadow_hand")
    clik = make_controller("clik-prioritized", robot)
    clik.gain = 4.0
    assert clik.config.gain == 4.0 == clik.gain
    with pytest.raises(InvalidParameter, match="gain must be > 0"):
        clik.gain = float("nan")
    assert clik.gain == 4.0
    with pytest.raises(InvalidParameter, match="fixed once it is built"):
        clik.prioritization = "as-coded"
    qp = make_controller("qp-weighted", robot)
    qp.iterations = 3
    assert qp.config.iterations == 3
    with pytest.raises(InvalidParameter, match="fixed once it is built") as error:
        qp.solver = "osqp"
    assert error.value.parameter == "solver"


def test_every_registered_controller_has_a_configuration(load_robot) -> None:
    robot = load_robot("shadow_hand")
    expected = {"qp-weighted": QPConfig, "mink-ik": QPConfig, "qp-hierarchy": HierarchyConfig,
                "clik-single": CLIKConfig, "clik-augmented": CLIKConfig,
                "clik-prioritized": CLIKConfig}
    for name, config_class in expected.items():
        controller = make_controller(name, robot)
        assert type(controller.config) is config_class == CONTROLLERS[name].config_class
        assert controller.config == config_class()


@pytest.mark.parametrize("name, field_name, value", [
    ("qp-weighted", "gain", 1.5), ("qp-weighted", "iterations", 0),
    ("qp-weighted", "point_frame", "palm"), ("qp-weighted", "max_velocity", -1.0),
    ("qp-hierarchy", "rank_tolerance", 0.0), ("mink-ik", "coupling", "tight"),
    ("clik-prioritized", "gain", 0.0), ("clik-single", "first_weighting", "later"),
])
def test_a_constructors_error_is_the_configurations_word_for_word(name, field_name, value,
                                                                  load_robot) -> None:
    """One place for the checks: the controller raises what its configuration raises."""
    robot = load_robot("shadow_hand")
    config_class = CONTROLLERS[name].config_class
    with pytest.raises(InvalidParameter) as from_config:
        config_class(**{field_name: value})
    with pytest.raises(InvalidParameter) as from_constructor:
        CONTROLLERS[name](robot, **{field_name: value})
    with pytest.raises(InvalidParameter) as from_factory:
        make_controller(name, robot, **{field_name: value})
    assert str(from_constructor.value) == str(from_config.value) == str(from_factory.value)
    assert from_constructor.value.parameter == field_name


def test_checks_that_need_the_robot_stay_with_the_controller(load_robot) -> None:
    with pytest.raises(InvalidParameter, match="has an arm") as error:
        make_controller("qp-weighted", load_robot("shadow_ur10"), point_frame="world")
    assert error.value.parameter == "point_frame"
    with pytest.raises(InvalidParameter, match="one per dof") as error:
        make_controller("qp-weighted", load_robot("shadow_hand"), max_velocity=[1.0, 2.0])
    assert error.value.parameter == "max_velocity"


def test_make_controller_takes_a_configuration_and_keywords_over_it(load_robot,
                                                                    tmp_path) -> None:
    robot = load_robot("shadow_hand")
    config = HierarchyConfig(iterations=2, solver="quadprog", rank_tolerance=1e-8)
    controller = make_controller("qp-hierarchy", robot, config)
    assert controller.config == config and controller.iterations == 2
    assert controller.rank_tolerance == 1e-8 and controller.solver == "quadprog"
    assert make_controller("qp-hierarchy", robot, config.to_dict()).config == config
    assert make_controller("qp-hierarchy", robot, config.save(tmp_path / "c.json")).config \
        == config
    over = make_controller("qp-hierarchy", robot, config, iterations=5)
    assert over.config == config.replace(iterations=5)
    # A QPConfig for the hierarchy: its fields, the hierarchy's own at its default.
    assert make_controller("qp-hierarchy", robot, QPConfig(iterations=3)).config == \
        HierarchyConfig(iterations=3)
    with pytest.raises(InvalidParameter, match="rank_tolerance"):
        make_controller("qp-weighted", robot, config)
    with pytest.raises(InvalidParameter, match="palm_gain"):
        make_controller("qp-weighted", robot, CLIKConfig())
    with pytest.raises(InvalidParameter, match="it takes: gain, damping"):
        make_controller("clik-single", robot, gian=3.0)
    with pytest.raises(UnknownController):
        make_controller("clik-magic", robot, CLIKConfig())
    rebuilt = type(controller).from_config(robot, controller.config)
    assert rebuilt.config == controller.config


def test_the_configuration_reaches_the_tasks_and_limits(load_robot) -> None:
    robot = load_robot("shadow_hand")
    config = QPConfig(tip_cost=2.0, dip_cost=0.3, posture_cost=1e-4, gain=0.5,
                      lm_damping=0.2, limit_gain=0.8, max_velocity=1.5, coupling="soft",
                      coupling_law={"kind": "linear", "ratio": 0.5, "offset": 0.0},
                      coupling_cost=0.7)
    controller = make_controller("qp-weighted", robot, config)
    for task in controller.tip_tasks:
        assert np.all(task.cost == 2.0) and task.gain == 0.5 and task.lm_damping == 0.2
    assert all(np.all(task.cost == 0.3) for task in controller.dip_tasks)
    assert np.all(controller.posture_task.cost == 1e-4)
    assert controller.limits[0].gain == 0.8
    np.testing.assert_array_equal(controller.max_velocity, 1.5)
    coupling = controller.coupling_task
    assert np.all(coupling.cost == 0.7)
    assert all(law == LinearCouplingLaw(0.5, 0.0) for law in coupling.laws)
    clik = make_controller("clik-prioritized", robot,
                           CLIKConfig(first_weighting="unit", limit_eps=1e-3))
    assert clik.weighting.first_call == "unit" and clik.weighting.eps == 1e-3


# --- the Retargeter's configuration ---------------------------------------------------------


def test_retargeter_defaults_are_the_configurations() -> None:
    config = Retargeter().config
    assert config == RetargeterConfig()
    assert (config.model, config.controller, config.controller_config.solver) == (
        "shadow_ur10", "qp-weighted", "daqp")
    assert (config.alpha, config.control_rate, config.keypoint_filter) == (0.2, 100.0,
                                                                           "lowpass")


def test_retargeter_arguments_override_its_configuration(tmp_path) -> None:
    base = RetargeterConfig(model="shadow_hand", controller="qp-hierarchy", alpha=0.5,
                            controller_config={"iterations": 3})
    path = base.save(tmp_path / "run.json")
    for given in (base, base.to_dict(), path, str(path)):
        assert Retargeter(config=given).config == base
    retargeter = Retargeter(config=base, alpha=0.3, controller="qp-weighted",
                            solver="quadprog")
    config = retargeter.config
    assert (config.model, config.alpha, config.controller) == ("shadow_hand", 0.3,
                                                               "qp-weighted")
    assert config.controller_config == QPConfig(iterations=3, solver="quadprog")
    assert retargeter.controller.config == config.controller_config
    assert retargeter.preprocessor.alpha == 0.3 and retargeter.robot.name == "shadow_hand"
    # Another model drops the old keypoint map; another filter its parameters.
    mapped = RetargeterConfig(model="some/hand.xml", keypoint_map="shadow_hand_menagerie",
                              keypoint_filter="one-euro", filter_params={"beta": 3.0})
    moved = mapped.updated(model="shadow_hand", keypoint_filter="lowpass")
    assert moved.keypoint_map is None and moved.filter_params == {}
    assert mapped.updated(alpha=0.3).filter_params == {"beta": 3.0}


def test_a_controller_config_of_another_family_is_refused() -> None:
    with pytest.raises(InvalidParameter, match="palm_gain"):
        RetargeterConfig(controller="qp-weighted", controller_config=CLIKConfig())
    with pytest.raises(UnknownController, match="qp-weighted"):
        RetargeterConfig(controller="qp-wieghted")
    with pytest.raises(InvalidParameter, match="takes only alpha"):
        RetargeterConfig(keypoint_filter="lowpass", filter_params={"beta": 1.0})


def test_a_runs_settings_rebuild_the_run_exactly(load_robot) -> None:
    hpe_t, frames = sample_hpe(slow_trajectory(duration=1.0, wrist_motion=True), rate=10.0,
                               noise_std=0.002, seed=3)
    first = Retargeter("shadow_ur10", controller="qp-hierarchy", alpha=0.3, iterations=2,
                       solver="quadprog", coupling="hard", keypoint_filter="one-euro",
                       filter_params={"min_cutoff": 0.4, "beta": 6.0})
    result = first.run(hpe_t, frames)
    stored = json.loads(json.dumps(result.settings))["config"]    # as OUT.npz holds it
    assert result.config == first.config == RetargeterConfig.from_dict(stored)
    again = Retargeter(config=stored).run(hpe_t, frames)
    assert np.array_equal(again.q, result.q)


def test_objects_with_no_data_form_leave_the_settings_without_a_configuration(
        load_robot) -> None:
    class PassThrough:
        def update(self, x, t=None):
            return np.asarray(x, dtype=float)

        def reset(self):
            pass

    retargeter = Retargeter(load_robot("shadow_hand"), keypoint_filter=PassThrough())
    assert retargeter.config.keypoint_filter is retargeter.preprocessor.keypoint_filter
    assert retargeter.settings["config"] is None
    with pytest.raises(InvalidParameter, match="no data form"):
        retargeter.config.to_dict()
