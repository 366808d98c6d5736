"""The paper's grasp-and-lift experiment in MuJoCo, and the loop's timing table.

``qpretarget sim grasp`` runs trials of every controller on every object of a scene, with
and without the grasp assist (in the QP controllers' own QP, and on the CLIK baseline's
command, :class:`~qpretarget.sim.GraspAssist`), and writes ``DIR/results.json`` (one
entry per trial), ``DIR/report.md`` (success per controller and object, beside the
paper's "approximately 1 in 10") and ``DIR/trials/<name>.npz`` (the record of each trial,
:func:`qpretarget.sim.trial.save_trial`). ``qpretarget sim loop`` times the loop.

Example:
    >>> success_cell(3, 4)
    '3/4 (75%)'
"""

from __future__ import annotations

import json
import platform
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic_files import write_text_atomic
from ..exceptions import InvalidParameter
from ..sim import Scene
from ..sim.assist import ASSIST_MODES, GraspAssist
from ..sim.assist import assist_mode as resolve_assist_mode
from ..sim.demonstrations import GraspPlan
from ..sim.loop import LoopStats, Simulation, SimulationLoop
from ..sim.trial import TrialSpec, run_grasp_trial, save_trial, world_frame_retargeter

#: The paper's result (Sec. IV-D): "The success rate when attempting to grasp and raise a
#: prepared object in the simulation was approximately 1 in 10."
PAPER_SUCCESS = "approximately 1 in 10 (Orbik et al., Sec. IV-D, CoppeliaSim)"

#: The controllers of the experiment by default: the paper's baseline and the two QP ones.
DEFAULT_CONTROLLERS = ("clik-prioritized", "qp-weighted", "qp-hierarchy")


def success_cell(successes: int, trials: int) -> str:
    """A table cell ``k/n (p%)``."""
    if trials == 0:
        return "-"
    return f"{successes}/{trials} ({100.0 * successes / trials:.0f}%)"


#: The factor on a mounted hand's finger servos' stiffness (``--model``): the shipped
#: scene's for its own hand (``shadow_ur10_table.xml``: x2, the reasons are there).
MOUNTED_KP_SCALE = 2.0


def run_grasp_experiment(out: str | Path, trials: int = 20,
                         controllers: Sequence[str] = DEFAULT_CONTROLLERS,
                         scene: str | Path = "shadow_ur10_table",
                         assist: str = "both", hpe_rate: float = 30.0, seed: int = 0,
                         quick: bool = False, objects: Sequence[str] | None = None,
                         progress: bool = True, assist_mode: str = "auto",
                         generate: int | None = None,
                         scale_jitter: float | None = None,
                         filter_rate: float | None = 30.0,
                         model: str | Path | None = None,
                         keypoint_map: Any = None,
                         kp_scale: float = MOUNTED_KP_SCALE) -> dict[str, Any]:
    """Run the experiment and write its files; return the results.

    Args:
        out: The output folder.
        trials: Trials per controller, object and assist setting.
        controllers: Registered controller names.
        scene: A shipped scene's name or a scene file.
        assist: ``"on"``, ``"off"`` or ``"both"``.
        hpe_rate: HPE rate of the demonstrations [Hz] (30 a webcam, 5 the paper's).
        seed: Seed of the first trial; trial ``i`` uses ``seed + i`` for every controller,
            so each controller meets the same placements, sizes, hands and HPE noise.
        quick: One trial each (for CI).
        objects: The scene's objects to grasp (default: all).
        progress: Print a line per trial.
        assist_mode: Where the assist goes (:data:`~qpretarget.sim.assist.ASSIST_MODES`):
            ``"auto"`` in the QP controllers' own QP and on the baseline's command,
            ``"post"`` on every controller's command (the assist before the QP
            controllers took it in).
        generate: Instead of the scene's objects, a generated set of this many
            (:func:`~qpretarget.sim.objects.generate_objects`, seeded by ``seed``) on the
            scene's table; it is written as ``DIR/scene.xml``, a scene file of its own.
        scale_jitter: The largest relative change of an object's size per trial (default:
            :class:`~qpretarget.sim.trial.TrialSpec`'s 10 %, none for a generated set,
            whose sizes and masses are drawn within their ranges already).
        filter_rate: The HPE rate the keypoint low-pass's factor is meant for
            (:attr:`~qpretarget.sim.trial.TrialSpec.filter_rate`; None: per reading as
            configured, whatever the rate).
        model: Another hand (a built-in name, an MJCF or a URDF file, with
            ``keypoint_map`` as :func:`~qpretarget.models.load_model` takes it) in place of
            the scene's robot: on a six-dof actuated mount before the scene's table and
            objects (:func:`~qpretarget.sim.mount.mounted_hand_scene`), written as
            ``DIR/<hand>_mounted_table.xml``.
        kp_scale: With ``model``, the factor on its finger servos' stiffness in the
            scene's copy (default :data:`MOUNTED_KP_SCALE`, the shipped scene's).
    """
    if assist_mode not in ASSIST_MODES:
        raise InvalidParameter(f"{{option}} must be one of {', '.join(ASSIST_MODES)}, got "
                               f"{assist_mode!r}.", parameter="assist_mode")
    if assist not in ("on", "off", "both"):
        raise InvalidParameter(f"{{option}} must be on, off or both, got {assist!r}.",
                               parameter="assist")
    if trials < 1:
        raise InvalidParameter(f"{{option}} must be at least 1, got {trials}.",
                               parameter="trials")
    out = Path(out)
    (out / "trials").mkdir(parents=True, exist_ok=True)
    generated: list[dict[str, Any]] | None = None
    if generate is not None:
        from ..sim.objects import generate_objects, generated_scene_xml

        made = generate_objects(generate, seed=seed, base=scene)
        generated = [obj.as_dict() for obj in made]
        write_text_atomic(out / "scene.xml", generated_scene_xml(made, scene))
        world = Scene(out / "scene.xml")
        if scale_jitter is None:
            scale_jitter = 0.0
    else:
        world = Scene.load(scene)
    mounted: Path | None = None
    if model is not None:
        from ..models import load_model
        from ..sim.mount import mounted_hand_scene

        hand = load_model(model, keypoint_map)
        mounted = mounted_hand_scene(hand, out, like=world.path, kp_scale=kp_scale)
        world = Scene(mounted, keypoint_map=hand.keypoint_map)
    jitter = TrialSpec.scale_jitter if scale_jitter is None else float(scale_jitter)
    names = sorted(world.objects) if objects is None else list(objects)
    count = 1 if quick else trials
    settings_list = {"on": [True], "off": [False], "both": [False, True]}[assist]
    entries: list[dict[str, Any]] = []
    plan = GraspPlan()
    started = time.perf_counter()
    for with_assist in settings_list:
        for controller in controllers:
            for name in names:
                for index in range(count):
                    spec = TrialSpec(name, controller, seed=seed + index, assist=with_assist,
                                     hpe_rate=hpe_rate, assist_mode=assist_mode,
                                     scale_jitter=jitter, filter_rate=filter_rate)
                    result = run_grasp_trial(world, spec, plan)
                    path = save_trial(result, out / "trials" / f"{spec.name}.npz")
                    entry = result.summary()
                    entry["file"] = str(path.relative_to(out))
                    entries.append(entry)
                    if progress:
                        print(f"{spec.name:48s} {'success' if result.success else 'failure':8s}"
                              f" lift {result.max_lift * 100:5.1f} cm, held "
                              f"{result.time_held:4.2f} s, {result.contact_count} contacts",
                              flush=True)
    wall = time.perf_counter() - started
    results = {
        "settings": {"scene": str(scene) if generate is None else str(out / "scene.xml"),
                     "model": None if model is None else str(model),
                     "mounted_scene": None if mounted is None else str(mounted),
                     "kp_scale": None if model is None else float(kp_scale),
                     "objects": names, "controllers": list(controllers),
                     "generated": None if generated is None else {
                         "count": generate, "seed": seed, "base": str(scene),
                         "objects": generated},
                     "scale_jitter": jitter, "filter_rate": filter_rate,
                     "trials": count, "assist": assist, "assist_mode": assist_mode,
                     "hpe_rate": hpe_rate, "seed": seed,
                     "quick": quick, "plan": plan.__dict__,
                     "success_rule": "the object rises >= 5 cm above its resting height and "
                                     "stays up and held >= 2 s without a break (physics "
                                     "state; held: two hand geoms touch it, or it is "
                                     "within the hand's reach of the palm); an object "
                                     "that starts in collision, is thrown or drops "
                                     "fails (failure_reason)",
                     "machine": {"python": platform.python_version(),
                                 "processor": platform.processor() or platform.machine()}},
        "wall_time": wall,
        "trials": entries,
    }
    results["table"] = success_table(entries)
    write_text_atomic(out / "results.json", json.dumps(results, indent=2) + "\n")
    write_text_atomic(out / "report.md", report_markdown(results))
    return results


def success_table(entries: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Successes per (assist, controller, object), in the order first met."""
    table: dict[tuple[bool, str, str], list[int]] = {}
    shapes: dict[str, str | None] = {}
    for entry in entries:
        key = (bool(entry["assist"]), entry["controller"], entry["object"])
        cell = table.setdefault(key, [0, 0])
        cell[0] += int(bool(entry["success"]))
        cell[1] += 1
        shapes[entry["object"]] = entry.get("shape")
    return [{"assist": key[0], "controller": key[1], "object": key[2],
             "shape": shapes[key[2]], "successes": cell[0], "trials": cell[1]}
            for key, cell in table.items()]


#: Above this many objects the report's columns are shape classes, not objects.
REPORT_OBJECT_COLUMNS = 6


def report_markdown(results: dict[str, Any]) -> str:
    """The report: success per controller x object, with and without the assist."""
    settings = results["settings"]
    rows = results["table"]
    objects = list(settings["objects"])
    column = "object"
    if len(objects) > REPORT_OBJECT_COLUMNS and all(row.get("shape") for row in rows):
        # A generated set: one column per shape class, in the order first met.
        column = "shape"
        objects = list(dict.fromkeys(row["shape"] for row in rows))
    lines = [
        "# Grasp and lift in MuJoCo",
        "",
        *([f"A generated set of {settings['generated']['count']} objects (seed "
           f"{settings['generated']['seed']}) on the table of "
           f"`{settings['generated']['base']}`; columns per shape class.", ""]
          if settings.get("generated") and column == "shape" else []),
        *([f"Hand `{settings['model']}` on a six-dof actuated mount in place of the scene's "
           f"robot (`{settings['mounted_scene']}`; finger servos' kp x"
           f"{settings['kp_scale']:g}).", ""] if settings.get("model") else []),
        f"Scene `{settings['scene']}`; {settings['trials']} trial(s) per controller, object "
        f"and assist setting; HPE at {settings['hpe_rate']:g} Hz with 2 mm noise and 5 % "
        f"dropouts; seeds {settings['seed']}..{settings['seed'] + settings['trials'] - 1} "
        "(the same placements, sizes, hands and noise for every controller).",
        "",
        f"Success: {settings['success_rule']}. Paper: {PAPER_SUCCESS}.",
        "",
    ]
    for with_assist in (False, True):
        chosen = [row for row in rows if row["assist"] == with_assist]
        if not chosen:
            continue
        lines += [f"## {'With' if with_assist else 'Without'} the grasp assist", "",
                  "| controller | " + " | ".join(objects) + " | all | paper |",
                  "|---|" + "---|" * (len(objects) + 2)]
        for controller in settings["controllers"]:
            cells = []
            total = [0, 0]
            for name in objects:
                match = [row for row in chosen if row["controller"] == controller
                         and row[column] == name]
                if match:
                    cell = [sum(row["successes"] for row in match),
                            sum(row["trials"] for row in match)]
                    cells.append(success_cell(*cell))
                    total[0] += cell[0]
                    total[1] += cell[1]
                else:
                    cells.append("-")
            lines.append(f"| {controller} | " + " | ".join(cells)
                         + f" | {success_cell(*total)} | ~1/10 |")
        lines.append("")
    trials = results["trials"]
    if trials:
        lifts = np.array([entry["max_lift"] for entry in trials])
        reasons: dict[str, int] = {}
        for entry in trials:
            if entry.get("failure_reason"):
                reasons[entry["failure_reason"]] = reasons.get(entry["failure_reason"], 0) + 1
        failures = ", ".join(f"{reason} {count}" for reason, count in sorted(reasons.items()))
        lines += ["## Per trial", "",
                  f"{len(trials)} trials in {results['wall_time']:.0f} s of wall time; "
                  f"largest lift {lifts.max() * 100:.1f} cm; failures by reason: "
                  f"{failures or 'none'}. Each trial's record is "
                  "`trials/<controller>_<object>_<plain|assist>_seed<N>.npz` "
                  "(render one with `qpretarget render FILE -o video.mp4`).", ""]
    return "\n".join(lines) + "\n"


def measure_loop(scene: str | Path = "shadow_ur10_table", physics_rate: float = 500.0,
                 control_rate: float = 100.0, duration: float = 10.0,
                 controller: str = "qp-weighted", realtime: bool = True,
                 assist: bool = False, seed: int = 0, spin: bool = False) -> LoopStats:
    """Time the loop on a grasp demonstration of the scene's first object.

    Args:
        scene: A shipped scene's name or a scene file.
        physics_rate: Physics steps per second [Hz] (the time step is its inverse).
        control_rate: Control cycles per second [Hz].
        duration: Simulated time [s] (the demonstration is cut or held to it).
        controller: The controller.
        realtime: Pace to the wall clock (else: as fast as possible).
        assist: With the grasp assist (in a QP controller's own QP, on the baseline's
            command).
        seed: Seed of the demonstration.
        spin: Paced, spin on the clock between cycles instead of sleeping
            (:class:`~qpretarget.sim.SimulationLoop`).
    """
    from ..sim.demonstrations import grasp_demonstration

    world = Scene.load(scene)
    name = sorted(world.objects)[0]
    trial = world.trial_model(name)
    robot = world.robot_model()
    demo = grasp_demonstration(robot, trial.obj, trial.obj.position, trial.obj.quat,
                               seed=seed)
    hpe_t, frames = demo.hpe(rate=30.0, seed=seed)
    simulation = Simulation(trial, timestep=1.0 / physics_rate)
    retargeter = world_frame_retargeter(robot, controller)
    helper = None
    if assist:
        helper = GraspAssist(robot, trial.model, trial.obj.geom)
        if resolve_assist_mode("auto", retargeter.controller) == "qp":
            helper.attach(retargeter.controller)
    loop = SimulationLoop(simulation, retargeter, control_rate, assist=helper,
                          realtime=realtime, spin=spin)
    stats, _ = loop.run(hpe_t, frames, duration=duration, record=False)
    stats.extra.update({"controller": controller, "scene": str(scene), "object": name,
                        "assist": assist, "spin": spin})
    return stats
