"""``render`` and ``view`` trust nothing a file says (issue 24, items 5 and 8): a results or
trial file's model is compiled from its own ``model_xml`` and ``model_assets`` only, with
sizes bounded; FIFOs and devices are refused before they are opened; a malformed file, a
bad size or rate, and a missing OpenGL library are one line with code 2."""

from __future__ import annotations

import ctypes.util
import io
import os
import struct
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from qpretarget import Retargeter, RetargetResult
from qpretarget.apps.cli import main
from qpretarget.embedded_model import (
    check_embedded_model,
    compile_embedded_model,
    read_assets_zip,
)
from qpretarget.exceptions import InvalidInputFile
from qpretarget.io import check_regular_file
from qpretarget.synth import sample_hpe, slow_trajectory

REPO_ROOT = Path(__file__).resolve().parents[1]

#: A tetrahedron, as a mesh file.
OBJ = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"


def _mesh_xml(file: str, compiler: str = "") -> str:
    return (f"<mujoco>{compiler}<asset><mesh name='m' file='{file}'/></asset><worldbody>"
            "<geom type='mesh' mesh='m'/></worldbody></mujoco>")


@pytest.fixture(scope="module")
def result() -> RetargetResult:
    hpe_t, frames = sample_hpe(slow_trajectory(duration=0.4), rate=10.0)
    return Retargeter("shadow_hand", controller="clik-single").run(hpe_t, frames)


def _rewritten(path: Path, **changes) -> Path:
    """The npz at ``path`` with some arrays replaced (or added)."""
    with np.load(path, allow_pickle=False) as data:
        arrays = {key: data[key] for key in data.files}
    arrays.update(changes)
    np.savez(path, **arrays)
    return path


@pytest.fixture
def result_file(tmp_path, result) -> Path:
    return result.save(tmp_path / "out.npz")


def _render_error(argv, capsys, *words) -> str:
    code = main(["render", *map(str, argv)])
    err = capsys.readouterr().err
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    for word in words:
        assert word in err, (word, err)
    return err


# --- a file's model comes from the file alone -----------------------------------------


@pytest.fixture
def secret(tmp_path) -> Path:
    """A file of this machine that a results file must not make us read."""
    path = tmp_path / "elsewhere" / "secret.obj"
    path.parent.mkdir()
    path.write_bytes(OBJ)
    return path


@pytest.mark.parametrize("xml", [
    "<mujoco><include file='{secret_xml}'/></mujoco>",
    "<mujoco><include file='part.xml'/></mujoco>",
    _mesh_xml("{secret}"),
    _mesh_xml("../elsewhere/secret.obj"),
    _mesh_xml("secret.obj"),  # in the working folder, not in model_assets
    _mesh_xml("secret.obj", "<compiler meshdir='{folder}'/>"),
    _mesh_xml("secret.obj", "<compiler assetdir='../elsewhere'/>"),
    "<mujoco><asset><texture name='t' type='2d' file='{secret}'/></asset></mujoco>",
    "<mujoco><asset><texture name='t' type='cube' fileright='{secret}'/></asset></mujoco>",
    "<mujoco><asset><hfield name='h' file='{secret}'/></asset></mujoco>",
    "<mujoco><asset><model name='x' file='part.xml'/></asset></mujoco>",
    "<mujoco><deformable><skin file='{secret}'/></deformable></mujoco>",
    "<!DOCTYPE m [<!ENTITY e SYSTEM '{secret}'>]><mujoco>&e;</mujoco>",
    "<robot name='r'><link name='a'><visual><geometry><mesh filename='{secret}'/>"
    "</geometry></visual></link></robot>",
])
def test_a_model_naming_a_file_outside_its_assets_is_refused(tmp_path, secret, xml,
                                                             monkeypatch):
    monkeypatch.chdir(secret.parent)  # the file is there, where MuJoCo would find it
    (secret.parent / "part.xml").write_text("<mujoco/>")
    (secret.parent / "secret.xml").write_text("<mujoco/>")
    text = xml.format(secret=secret, secret_xml=secret.with_suffix(".xml"),
                      folder=secret.parent)
    with pytest.raises(InvalidInputFile, match="out.npz"):
        compile_embedded_model(text, {}, "out.npz")


def test_before_the_check_mujoco_reads_such_a_file_from_the_disk(secret):
    # Why the check is needed: MuJoCo looks a name up in the assets, then on the disk.
    import mujoco

    assert mujoco.MjModel.from_xml_string(_mesh_xml(str(secret)), {}).nmesh == 1


def test_a_model_compiles_from_its_own_assets_from_any_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert compile_embedded_model(_mesh_xml("hand.obj"), {"hand.obj": OBJ}, "x").nmesh == 1
    assert compile_embedded_model(_mesh_xml("hand.obj", "<compiler meshdir='meshes/'/>"),
                                  {"meshes/hand.obj": OBJ}, "x").nmesh == 1


def test_render_refuses_an_include_of_an_absolute_path(tmp_path, capsys, result_file,
                                                       secret):
    (secret.parent / "scene.xml").write_text("<mujoco/>")
    _rewritten(result_file, model_xml=np.asarray(
        f"<mujoco><include file='{secret.parent / 'scene.xml'}'/></mujoco>"))
    _render_error([result_file, "--frames", tmp_path / "frames"], capsys, "include")
    assert not (tmp_path / "frames").exists() or not any((tmp_path / "frames").iterdir())


def test_a_trial_file_is_held_to_the_same_rule(tmp_path, secret):
    from qpretarget.apps.render import Playback

    trial = {"t": np.array([0.0, 0.1]), "qpos": np.zeros((2, 0)),
             "model_xml": np.asarray(_mesh_xml(str(secret))), "object_pos": np.zeros((2, 3))}
    with pytest.raises(InvalidInputFile, match="not one of its model_assets"):
        Playback.from_trial(trial)


# --- sizes bounded ------------------------------------------------------------------------


def _zip(files: dict[str, bytes], compression=zipfile.ZIP_DEFLATED) -> np.ndarray:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=compression) as archive:
        for name, content in files.items():
            archive.writestr(name, content)
    return np.frombuffer(buffer.getvalue(), dtype=np.uint8)


def _lie_about_sizes(archive: np.ndarray, size: int) -> np.ndarray:
    """The archive with every member's uncompressed size set to ``size`` in its headers."""
    data = bytearray(archive.tobytes())
    for signature, offset in ((b"PK\x03\x04", 22), (b"PK\x01\x02", 24)):
        start = data.find(signature)
        while start >= 0:
            data[start + offset:start + offset + 4] = struct.pack("<I", size)
            start = data.find(signature, start + 4)
    return np.frombuffer(bytes(data), dtype=np.uint8)


def test_assets_bounded_by_their_headers(monkeypatch):
    import qpretarget.embedded_model as embedded

    monkeypatch.setattr(embedded, "MAX_ASSETS_BYTES", 1000)
    with pytest.raises(InvalidInputFile, match="unpacks to"):
        read_assets_zip(_zip({"a.obj": b"\0" * 2000}), "out.npz")
    monkeypatch.setattr(embedded, "MAX_ASSET_FILES", 3)
    with pytest.raises(InvalidInputFile, match="holds 4 files"):
        read_assets_zip(_zip({f"{i}.obj": b"" for i in range(4)}), "out.npz")


def test_a_header_that_lies_cannot_make_it_read_more():
    # 20 MB of zeros that the headers say are 100 bytes: refused after reading 101.
    archive = _lie_about_sizes(_zip({"a.obj": b"\0" * 20_000_000}), 100)
    with pytest.raises(InvalidInputFile):
        read_assets_zip(archive, "out.npz")
    # And a lie the other way, a small archive declaring 4 GiB: refused by the header.
    with pytest.raises(InvalidInputFile, match="unpacks to"):
        read_assets_zip(_lie_about_sizes(_zip({"a.obj": b"x" * 50}), 2**32 - 1), "out.npz")


@pytest.mark.parametrize("name", ["/etc/passwd", "../x.obj", "a/../../x.obj", "C:x.obj", ""])
def test_asset_names_must_be_plain_relative_names(name):
    if not name:
        return  # a zip cannot hold an empty name; the other cases cover the rule
    with pytest.raises(InvalidInputFile, match="plain relative name"):
        read_assets_zip(_zip({name: OBJ}), "out.npz")


def test_a_model_xml_too_long_is_refused(monkeypatch):
    import qpretarget.embedded_model as embedded

    monkeypatch.setattr(embedded, "MAX_MODEL_XML_CHARS", 100)
    with pytest.raises(InvalidInputFile, match="characters"):
        check_embedded_model("<mujoco>" + " " * 200 + "</mujoco>", {}, "out.npz")


def _png_header(width: int, height: int) -> bytes:
    return b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR" + struct.pack(
        ">II", width, height) + b"\x08\x02\0\0\0"


@pytest.mark.parametrize("xml, assets", [
    ("<mujoco><asset><texture name='t' type='2d' file='t.png'/></asset></mujoco>",
     {"t.png": _png_header(100_000, 100_000)}),
    ("<mujoco><asset><texture name='t' type='2d' builtin='checker' width='100000' "
     "height='100000'/></asset></mujoco>", {}),
    ("<mujoco><asset><hfield name='h' nrow='100000' ncol='100000' size='1 1 1 1'/>"
     "</asset></mujoco>", {}),
    ("<mujoco><size memory='100G'/></mujoco>", {}),
])
def test_what_mujoco_would_allocate_for_is_bounded(xml, assets):
    with pytest.raises(InvalidInputFile, match="at most"):
        check_embedded_model(xml, assets, "out.npz")


# --- paths that are not regular files -----------------------------------------------------


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs here")
@pytest.mark.parametrize("command", ["render", "view"])
def test_a_fifo_is_refused_at_once_not_read(tmp_path, command):
    fifo = tmp_path / "out.npz"
    os.mkfifo(fifo)
    if command == "render":
        argv = ["-m", "qpretarget", "render", str(fifo), "--frames", str(tmp_path / "f")]
    else:  # past the viewer's display check (there may be no display here), to the file
        argv = ["-c", "import sys, qpretarget.apps.view as view; "
                "view.check_viewer = lambda: None; "
                "from qpretarget.apps.cli import main; sys.exit(main(sys.argv[1:]))",
                "view", str(fifo)]
    process = subprocess.run([sys.executable, *argv], capture_output=True, text=True,
                             timeout=120, cwd=tmp_path)
    assert process.returncode == 2, process.stderr
    assert "FIFO" in process.stderr and "Traceback" not in process.stderr


def test_check_regular_file_names_what_is_there(tmp_path):
    with pytest.raises(InvalidInputFile, match="a folder"):
        check_regular_file(tmp_path)
    with pytest.raises(InvalidInputFile, match="a device"):
        check_regular_file(os.devnull)
    with pytest.raises(InvalidInputFile, match="no such file"):
        check_regular_file(tmp_path / "missing.npz")


# --- malformed files, bad values: one line, code 2 ----------------------------------------


def _steps(path: Path) -> int:
    with np.load(path) as data:
        return len(data["t"])


def _bad_assets(result_file):
    return _rewritten(result_file, model_assets=np.frombuffer(b"not a zip", np.uint8))


@pytest.mark.parametrize("change, words", [
    (lambda p: _rewritten(p, model_xml=np.asarray("<mujoco><worldbody>")), ["model_xml"]),
    (lambda p: _rewritten(p, model_xml=np.asarray("<mujoco><nonsense/></mujoco>")),
     ["does not compile"]),
    (_bad_assets, ["model_assets", "zip"]),
    (lambda p: _rewritten(p, settings=np.asarray("{not json")), ["settings", "JSON"]),
    (lambda p: _rewritten(p, settings=np.asarray("[" * 100_000)), ["settings"]),
    (lambda p: _rewritten(p, t=np.full(_steps(p), np.nan)), ["t must be"]),
    (lambda p: _rewritten(p, t=np.arange(float(_steps(p)))[::-1]), ["t must be"]),
    (lambda p: _rewritten(p, q=np.zeros((_steps(p), 3))), ["q has shape"]),
    (lambda p: p.write_bytes(b"garbage"), ["not a readable .npz"]),
])
def test_render_refuses_a_malformed_file_in_one_line(tmp_path, capsys, result_file, change,
                                                     words):
    change(result_file)
    _render_error([result_file, "--frames", tmp_path / "frames"], capsys, *words)


@pytest.mark.parametrize("argv, words", [
    (["--fps", "1e9", "-o", "{d}/v.mp4"], ["--fps"]),
    (["--fps", "999", "--speed", "1e-6", "-o", "{d}/v.mp4"], ["--fps", "frames"]),
    (["--width", "100000", "-o", "{d}/v.mp4"], ["--width"]),
    (["--height", "100000", "--frames", "{d}/f"], ["--height"]),
    (["--frames", "{d}/existing.png"], ["--frames", "is a file"]),
    (["-o", "{input}"], ["-o/--output"]),
    (["-o", "{d}/missing/v.mp4"], ["-o/--output", "does not exist"]),
])
def test_render_refuses_bad_values_before_rendering(tmp_path, capsys, result_file, argv,
                                                    words):
    (tmp_path / "existing.png").write_bytes(b"a file")
    _render_error([result_file, *[a.format(d=tmp_path, input=result_file) for a in argv]],
                  capsys, *words)
    assert (tmp_path / "existing.png").read_bytes() == b"a file"


def _render_in_a_fresh_process(tmp_path: Path, result_file: Path, **env_changes):
    env = {k: v for k, v in os.environ.items()
           if k not in ("DISPLAY", "WAYLAND_DISPLAY", "MUJOCO_GL", "PYOPENGL_PLATFORM")}
    env.update(env_changes)
    return subprocess.run([sys.executable, "-m", "qpretarget", "render", str(result_file),
                           "--frames", str(tmp_path / "frames")], capture_output=True,
                          text=True, timeout=300, cwd=tmp_path, env=env)


def test_mujoco_gl_glfw_without_a_display_says_to_use_egl(tmp_path, result_file):
    process = _render_in_a_fresh_process(tmp_path, result_file, MUJOCO_GL="glfw")
    assert process.returncode == 2, process.stderr
    lines = process.stderr.strip().splitlines()
    assert len(lines) == 1 and "MUJOCO_GL=egl" in lines[0], process.stderr


@pytest.mark.skipif(ctypes.util.find_library("OSMesa") is not None,
                    reason="OSMesa is installed here")
def test_mujoco_gl_osmesa_without_osmesa_says_to_use_egl(tmp_path, result_file):
    process = _render_in_a_fresh_process(tmp_path, result_file, MUJOCO_GL="osmesa")
    assert process.returncode == 2, process.stderr
    lines = process.stderr.strip().splitlines()
    assert len(lines) == 1 and "MUJOCO_GL=egl" in lines[0] and "OSMesa" in lines[0], \
        process.stderr


# --- videos and frames are written whole --------------------------------------------------


def _gl_reason() -> str | None:
    from qpretarget.apps.render import offscreen_context
    from qpretarget.exceptions import RenderingUnavailable

    try:
        offscreen_context(8, 8).free()
    except RenderingUnavailable as error:
        return str(error)
    return None


@pytest.mark.skipif(_gl_reason() is not None, reason=f"no offscreen OpenGL: {_gl_reason()}")
def test_an_interrupted_render_keeps_the_previous_video_and_frames(tmp_path, result_file,
                                                                   monkeypatch):
    from qpretarget.apps import render

    video, frames = tmp_path / "run.mp4", tmp_path / "frames"
    report = render.render_result(result_file, video, frames_dir=frames, width=32,
                                  height=24, fps=10)
    assert report.frames > 3
    before = {path.name: path.read_bytes() for path in [video, *frames.iterdir()]}
    real, calls = render.OffscreenRenderer.render, []

    def interrupted(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(self, *args, **kwargs) // 2  # darker: a new file, if one were kept

    monkeypatch.setattr(render.OffscreenRenderer, "render", interrupted)
    with pytest.raises(KeyboardInterrupt):
        render.render_result(result_file, video, frames_dir=frames, width=32, height=24,
                             fps=10)
    assert video.read_bytes() == before["run.mp4"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["frames", "out.npz", "run.mp4"]
    after = {path.name: path.read_bytes() for path in frames.iterdir()}
    assert after.keys() == before.keys() - {"run.mp4"}  # no temporary among the frames
    # The frames before the interrupt are new and whole, the others the old ones.
    changed = [name for name in sorted(after) if after[name] != before[name]]
    assert changed == ["frame_00000.png", "frame_00001.png"]
