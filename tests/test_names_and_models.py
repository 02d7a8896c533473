"""User text reaches every writer literally, and MJCF files that would hang or mislead are refused (issue 26).

Names: group, scenario and sweep names and axis keys that are matplotlib mathtext (``$\\foo{$``) are
drawn verbatim, never parsed; a scenario description with control characters (a newline that would
end the ``#`` comment of tuned.toml and start a table) leaves tuned.toml parsing to the same data.

MJCF: an ``<include>`` or an asset file that is a FIFO, a folder or a device is refused before MuJoCo
opens it (a FIFO blocks MuJoCo forever); a mass matrix near-singular at qpos0 is refused naming the
joint; non-finite numbers, or numbers the scenario's float dtype cannot hold, are refused.  Every
refusal happens when the robot is built, before anything is compiled.
"""
from __future__ import annotations

import os
import pathlib
import re
import threading
import tomllib
import types
import unicodedata

import jax.numpy as jnp
import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from jaxsync import cli  # noqa: E402
from jaxsync.errors import JaxsyncError  # noqa: E402
from jaxsync.robots import mjcf  # noqa: E402
from jaxsync.robots.mjx import build_robot  # noqa: E402
from test_validation import refused  # noqa: E402

# Texts matplotlib would parse as mathtext (each crashes its parser or renders as something else).
MATHTEXT = ["$\\foo{$", "$\\alpha_{$", "$$", "$x$ and $a_b^c$", "\\$x$", "a\\", "$"]


# ----------------------------------------------------------------------------- figures


def _shown(s):
    """What matplotlib draws for a text in its default (mathtext) mode, or None where it parses math."""
    from matplotlib import cbook

    return None if cbook.is_math_text(s) else s.replace("\\$", "$")


def _capture(monkeypatch, module):
    """Record the texts of every figure ``module`` saves (then save it as usual)."""
    import matplotlib.text

    texts = []
    original = module.save

    def save(fig, *args, **kwargs):
        fig.canvas.draw()  # every tick label exists once drawn: they are matplotlib's (log ticks are mathtext)
        ticks = {id(x) for ax in fig.axes for axis in (ax.xaxis, ax.yaxis)
                 for tick in axis.get_major_ticks() + axis.get_minor_ticks() for x in (tick.label1, tick.label2)}
        texts.extend(t.get_text() for t in fig.findobj(matplotlib.text.Text) if t.get_text() and id(t) not in ticks)
        return original(fig, *args, **kwargs)

    monkeypatch.setattr(module, "save", save)
    return texts


def _assert_literal(texts, names):
    shown = [_shown(t) for t in texts]
    assert None not in shown, [t for t, s in zip(texts, shown) if s is None]
    for name in names:
        assert any(name in s for s in shown), (name, shown)


TWO_GROUPS = """
name = {name}
description = {name}
[sim]
dt = 0.01
duration = 0.02
seeds = 2
log_every = 1
[reference]
q = ["sin(t)"]
[[groups]]
name = {g0}
robot = {{ model = "point-mass", count = 2, params = {{ dof = 1, m = 1.0 }} }}
graph = {{ kind = "ring" }}
gains = {{ k1 = 4.0, k2 = 1.0, lam = 5.0 }}
[[groups]]
name = {g1}
robot = {{ model = "point-mass", count = 2, params = {{ dof = 1, m = 1.0 }} }}
graph = {{ kind = "ring" }}
gains = {{ k1 = 4.0, k2 = 1.0, lam = 5.0 }}
follow = {{ group = 0, robots = [0, 1] }}
"""


def _toml_str(s):
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def test_mathtext_group_and_scenario_names_are_drawn_literally(tmp_path, monkeypatch, capsys):
    from jaxsync.figures import run as run_figs

    texts = _capture(monkeypatch, run_figs)
    name, g0, g1 = "$\\alpha_{$ run", MATHTEXT[0], MATHTEXT[2]
    path = tmp_path / "names.toml"
    path.write_text(TWO_GROUPS.format(name=_toml_str(name), g0=_toml_str(g0), g1=_toml_str(g1)))
    code = cli.main(["run", str(path), "--out", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 0, err
    pngs = sorted(p.name for p in (tmp_path / "out").glob("*.png"))
    assert {"errors.png", "tracking_errors.png", "trajectories.png", "group_errors.png",
            "concurrent_tracking_errors.png"} <= set(pngs), pngs
    _assert_literal(texts, [name, g0, g1])


def test_figure_functions_draw_every_mathtext_name_literally(tmp_path, monkeypatch):
    """Every group name and joint label of the per-robot figures, straight through the figure functions."""
    from jaxsync.figures import run as run_figs

    texts = _capture(monkeypatch, run_figs)
    T, n = 5, 2
    t = np.linspace(0.0, 1.0, T)
    names = [*MATHTEXT, "_hidden"]  # legend() drops a label that starts with "_"
    q = [np.random.default_rng(g).normal(size=(1, T, 2, n)) for g in range(len(names))]
    q_des = np.zeros((T, n))
    labels = [(MATHTEXT[0], MATHTEXT[1]), (MATHTEXT[3], "")]
    run_figs.tracking_errors(t, q, q_des, names, tmp_path / "a.png", joint_labels=labels)
    run_figs.trajectories(t, q, q_des, names, tmp_path / "b.png", joint_labels=labels)
    _assert_literal(texts, names)


def _plan(name, scenario, keys):
    xs, ys = [1.0, 2.0, 3.0], [0.5, 1.5]
    index = np.array([(i, j, 0) for j in range(len(ys)) for i in range(len(xs))])
    G = len(index)
    spec = types.SimpleNamespace(plot=(keys[0], keys[1]), axes=[(keys[0], xs), (keys[1], ys), (keys[2], [7.0])],
                                 name=name, scenario=scenario)
    plan = types.SimpleNamespace(spec=spec, n_points=G, seeds=2, index=index, D1=np.linspace(-1, 1, G),
                                 D2=np.linspace(1, -1, G), split_exact=np.ones(G, bool))
    rng = np.random.default_rng(0)
    table = {"diverged": np.zeros(G * 2, bool), "sync_rate_fit": rng.uniform(1, 2, G * 2),
             "tracking_rate_fit": rng.uniform(0.1, 0.5, G * 2)}
    return plan, table


def test_sweep_name_scenario_and_axis_keys_are_drawn_literally(monkeypatch):
    from jaxsync.figures import sweep as sweep_figs

    texts = _capture(monkeypatch, sweep_figs)
    keys = ["gains.$\\foo{$", "set.$x$", "$\\alpha_{$"]
    plan, table = _plan("$$ sweep", "$\\foo{$.toml", keys)
    png = sweep_figs.sweep_heatmap(plan, table)
    assert png[:4] == b"\x89PNG"
    _assert_literal(texts, ["$$ sweep", "$\\foo{$.toml", *keys])


# ----------------------------------------------------------------------------- tuned.toml


EVIL = ["\n[evil]\nx=1", "a\r[evil]\rx = 1", "a\r\n[evil]\r\nx = 1", "nul\x00byte", "\x1b[31mred\x1b[0m", "del\x7f",
        "\x0b\x0c\x1c\x1d\x1e", "\x85[evil]", "\u2028[evil]\u2029x = 1", "bidi \u202eevil\u202c", "bell\x07 tab\tok"]


@pytest.mark.parametrize("description", EVIL, ids=[ascii(e) for e in EVIL])
def test_tuned_toml_comment_keeps_any_description_a_comment(description):
    from jaxsync.tune import to_toml

    d = {"name": "base-tuned", "description": description, "sim": {"dt": 0.01}, "gains": {"k1": [1.0, 2.0]}}
    header = f"Written by `jaxsync tune`: the scenario 'base'.\nbase's own description: {description}"
    text = to_toml(d, header=header)
    assert tomllib.loads(text) == d
    assert "evil" not in tomllib.loads(text)
    head = text.split("\n\n", 1)[0].split("\n")
    assert len(head) >= 2 and all(x.startswith("#") for x in head), head
    for line in head:  # every character of a comment is one TOML allows and a terminal shows as itself
        assert all(c == "\t" or unicodedata.category(c) not in ("Cc", "Cf", "Cs", "Zl", "Zp") for c in line), ascii(line)
    text.encode("utf-8")


# ----------------------------------------------------------------------------- MJCF: files MuJoCo opens


ARM = """<mujoco>{pre}<option><flag contact="disable"/></option><worldbody><body>
<joint name="j" type="hinge" axis="0 1 0"/><geom type="capsule" size="0.05" fromto="0 0 0 0 0 0.5" mass="1"/></body></worldbody>
<actuator><motor name="m" joint="j"/></actuator></mujoco>"""


def _outcome(fn, fifos, wait=20.0):
    """``fn()``'s outcome ('ok' or the exception), or 'blocked' when it still waits after ``wait`` seconds
    (it is then released by opening each FIFO for writing, so that a failing test never hangs)."""
    result = {}

    def target():
        try:
            fn()
            result["out"] = "ok"
        except BaseException as err:  # noqa: BLE001 - reported to the test
            result["out"] = err

    th = threading.Thread(target=target, daemon=True)
    th.start()
    th.join(wait)
    if th.is_alive():
        for f in fifos:
            try:
                os.close(os.open(f, os.O_WRONLY | os.O_NONBLOCK))
            except OSError:
                pass
        th.join(wait)
        return "blocked"
    return result["out"]


def _refused(out, *needles):
    assert isinstance(out, JaxsyncError), out
    msg = str(out)
    assert "\n" not in msg, msg
    for needle in needles:
        assert needle.lower() in msg.lower(), (needle, msg)
    return msg


@pytest.fixture
def special(tmp_path):
    """A FIFO, a folder and a device, by kind."""
    fifo = tmp_path / "pipe.xml"
    os.mkfifo(fifo)
    folder = tmp_path / "folder.xml"
    folder.mkdir()
    return {"fifo": (fifo, "fifo"), "folder": (folder, "folder"), "device": (pathlib.Path("/dev/null"), "device")}


@pytest.mark.parametrize("kind", ["fifo", "folder", "device"])
def test_include_that_is_not_a_regular_file_is_refused_naming_it(tmp_path, special, kind):
    target, word = special[kind]
    top = tmp_path / "top.xml"
    top.write_text(ARM.format(pre=f'<include file="{target if kind == "device" else target.name}"/>'))
    out = _outcome(lambda: mjcf.load_mjmodel(str(top)), [special["fifo"][0]])
    _refused(out, str(top), "include", str(target), word, "not a regular file")


def test_nested_includes_resolve_as_mujoco_does(tmp_path):
    """A nested include is looked up in the top-level file's folder first, then in the including file's."""
    (tmp_path / "sub").mkdir()
    fifo = tmp_path / "sub" / "b.xml"
    os.mkfifo(fifo)
    (tmp_path / "sub" / "a.xml").write_text('<mujoco><include file="b.xml"/></mujoco>')
    top = tmp_path / "top.xml"
    top.write_text(ARM.format(pre='<include file="sub/a.xml"/>'))
    out = _outcome(lambda: mjcf.load_mjmodel(str(top)), [fifo])
    _refused(out, str(fifo), "include", "a.xml", "fifo")
    # a regular b.xml beside the top-level file is the one MuJoCo opens: the FIFO is never read
    (tmp_path / "b.xml").write_text('<mujoco><option timestep="0.004"/></mujoco>')
    out = _outcome(lambda: mjcf.load_mjmodel(str(top)), [fifo])
    assert out == "ok", out


def test_include_cycle_is_mujocos_error_not_a_recursion(tmp_path):
    top = tmp_path / "top.xml"
    (tmp_path / "a.xml").write_text('<mujoco><include file="a.xml"/></mujoco>')
    top.write_text(ARM.format(pre='<include file="a.xml"/>'))
    _refused(_outcome(lambda: mjcf.load_mjmodel(str(top)), []), "already included")


def test_asset_file_that_is_a_fifo_is_refused(tmp_path):
    """Mesh files are found under the compiler's meshdir; a FIFO there blocks MuJoCo like an include."""
    (tmp_path / "meshes").mkdir()
    fifo = tmp_path / "meshes" / "link.stl"
    os.mkfifo(fifo)
    top = tmp_path / "top.xml"
    top.write_text(ARM.format(pre='<compiler meshdir="meshes"/><asset><mesh name="link" file="link.stl"/></asset>'))
    _refused(_outcome(lambda: mjcf.load_mjmodel(str(top)), [fifo]), str(fifo), "mesh", "fifo")


def test_robot_file_that_is_a_fifo_is_named_as_one(tmp_path, special):
    fifo, _ = special["fifo"]
    _refused(_outcome(lambda: mjcf.load_mjmodel(str(fifo)), [fifo]), str(fifo), "fifo", "not a regular file")


def test_scenario_with_a_bad_include_is_refused_in_one_line_before_anything_is_written(tmp_path, capsys, special):
    folder, _ = special["folder"]
    (tmp_path / "arm.xml").write_text(ARM.format(pre=f'<include file="{folder.name}"/>'))
    (tmp_path / "s.toml").write_text('name = "arm"\n[sim]\nduration = 0.02\nseeds = 1\n[reference]\nq = ["0.1"]\n'
                                     '[robot]\nmodel = "mjcf"\nfile = "arm.xml"\ncount = 2\n'
                                     '[gains]\nk1 = 2.0\nk2 = 0.5\nlam = 1.0\n')
    refused(capsys, ["run", str(tmp_path / "s.toml"), "--out", str(tmp_path / "out")], "robot.file", str(folder),
            "include", "folder", where=tmp_path)


# ----------------------------------------------------------------------------- MJCF: numbers


TWO = """<mujoco><option gravity="{g}"><flag contact="disable"/></option><worldbody><body>
<joint name="j1" type="hinge" axis="0 1 0"/><geom type="capsule" size="0.05" fromto="0 0 0 0 0 0.5" mass="{m}"/>
<body pos="0 0 0.5"><joint name="j2" type="hinge" axis="0 1 0"/><inertial pos="0 0 0" mass="1" diaginertia="{i} {i} {i}"/></body>
</body></worldbody><actuator><motor joint="j1"/><motor joint="j2"/></actuator></mujoco>"""


def _two(tmp_path, g="0 0 -9.81", m="1", i="1e-3"):
    f = tmp_path / "two.xml"
    f.write_text(TWO.format(g=g, m=m, i=i))
    return str(f)


@pytest.mark.parametrize("backend", ["tree", "mjx"])
def test_near_singular_mass_matrix_is_refused_naming_the_joint(tmp_path, backend):
    """A link whose mass sits on its joint axis, with ~0 inertia about it: M(qpos0) has condition ~1e13."""
    f = _two(tmp_path, i="1e-14")
    with pytest.raises(JaxsyncError) as err:
        build_robot({"model": "mjcf", "file": f, "backend": backend}, jnp.float64, "robot")
    _refused(err.value, f, "mass matrix", "condition number", "'j2'", "armature")
    # armature on the joints (here from the scenario) makes M well conditioned: the check runs after it
    ok = build_robot({"model": "mjcf", "file": f, "backend": backend, "params": {"armature": 0.01}}, jnp.float64, "robot")
    assert ok.dof == 2


@pytest.mark.parametrize("inertia", ["1e-9", "1e-6"])
def test_moderately_conditioned_mass_matrix_passes(tmp_path, inertia):
    """Condition numbers up to ~1e9 (a light distal link) are real robots: built."""
    assert build_robot({"model": "mjcf", "file": _two(tmp_path, i=inertia)}, jnp.float64, "robot").dof == 2


@pytest.mark.parametrize("asset", mjcf.asset_names())
def test_shipped_assets_pass_every_model_check(asset):
    m = mjcf.load_mjmodel(asset)
    mjcf.check_mjmodel(m, asset, drop_damping=True)
    for dtype in (jnp.float32, jnp.float64):
        assert build_robot({"model": "mjcf", "file": asset, "params": {"drop_damping": True}}, dtype, "robot").dof == m.nv


@pytest.mark.parametrize("backend", ["tree", "mjx"])
@pytest.mark.parametrize("file_kw, needles", [
    (dict(g="nan 0 -9.81"), ["gravity", "not finite"]),
    (dict(g="inf 0 -9.81"), ["gravity", "not finite"]),
    (dict(m="1e39"), ["body_mass", "float32"]),
], ids=["nan-gravity", "inf-gravity", "mass-1e39"])
def test_non_finite_or_unrepresentable_model_numbers_are_refused(tmp_path, backend, file_kw, needles):
    f = _two(tmp_path, **file_kw)
    with pytest.raises(JaxsyncError) as err:
        build_robot({"model": "mjcf", "file": f, "backend": backend}, jnp.float32, "robot")
    _refused(err.value, f, *needles)


def test_huge_mass_is_fine_in_float64_only(tmp_path):
    f = tmp_path / "heavy.xml"
    f.write_text(ARM.format(pre="").replace('mass="1"', 'mass="1e39"'))
    assert build_robot({"model": "mjcf", "file": str(f)}, jnp.float64, "robot").dof == 1
    with pytest.raises(JaxsyncError, match="body_mass of body .* float32"):
        build_robot({"model": "mjcf", "file": str(f)}, jnp.float32, "robot")


@pytest.mark.parametrize("gravity, needle", [([float("nan"), 0.0, -9.81], "nan"), ([1e39, 0.0, 0.0], "float32")])
def test_gravity_parameter_must_be_finite_and_fit_the_dtype(gravity, needle):
    with pytest.raises(JaxsyncError, match=re.escape("robot.params.gravity")) as err:
        build_robot({"model": "mjcf", "file": "two_link.xml", "params": {"gravity": gravity}}, jnp.float32, "robot")
    _refused(err.value, needle)


def test_nan_damping_is_refused_even_when_dropped(tmp_path):
    f = tmp_path / "damped.xml"
    f.write_text(ARM.format(pre="").replace('axis="0 1 0"', 'axis="0 1 0" damping="nan"'))
    with pytest.raises(JaxsyncError) as err:
        build_robot({"model": "mjcf", "file": str(f), "params": {"drop_damping": True}}, jnp.float64, "robot")
    _refused(err.value, str(f), "dof_damping", "'j'", "not finite")
