"""The command's flags (issue 27, "the second hour"): one flag set for every verb, answered before JAX.

* Every verb has a description and every flag a help string that shows its default; every verb
  takes --quiet, and --set, --out and --no-figures where it reads a scenario, writes or draws.
* A refused flag is answered by the parser alone: a subprocess run with ``-X importtime`` imports
  neither JAX nor NumPy before its one-line error (the verb's module is imported only after).
* Display flags change nothing a run computes: a run with --quiet --no-figures loads the program
  that the same run without them stored (it traced a second one before).
* A rerun of a finished sweep answers from its files without planning the grid or asking JAX
  for the accelerators.
"""
from __future__ import annotations

import json
import os
import pathlib
import re
import subprocess
import sys
import time

import jax
import pytest

from jaxsync import cli
from jaxsync import sweep as jaxsync_sweep
from jaxsync.cli import _checks
from jaxsync.errors import JaxsyncError
from test_validation import TINY

ROOT = pathlib.Path(__file__).resolve().parent.parent
VERBS = ("run", "spectrum", "tune", "sweep", "list")  # no bench: the suite is python -m benchmarks, from a checkout
# Where each shared flag belongs: --set where a scenario or sweep file is read, --out where the
# verb writes, --no-figures where it draws.
SHARED = {"--quiet": set(VERBS), "--set": {"run", "spectrum", "tune", "sweep"},
          "--out": {"run", "spectrum", "tune", "sweep"}, "--no-figures": {"run", "tune", "sweep"}}


def _verbs():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "verb")
    return sub.choices


def _flag_names(p):
    return {s for a in p._actions for s in a.option_strings}


# ----------------------------------------------------------------------------- one flag set


def test_every_verb_has_a_description_and_every_flag_a_help_string():
    verbs = _verbs()
    assert set(verbs) == set(VERBS)
    for name, p in verbs.items():
        assert p.description and "``" not in p.description, name  # no docstring markup in a description
        for a in p._actions:
            if a.help != "==SUPPRESS==":  # the hidden flags a sweep passes to its workers
                assert a.help and a.help.strip(), (name, a.option_strings or a.dest)


def test_every_verb_takes_the_shared_flags():
    for name, p in _verbs().items():
        flags = _flag_names(p)
        for flag, where in SHARED.items():
            assert (flag in flags) == (name in where), (name, flag)


@pytest.mark.parametrize("verb", VERBS)
def test_help_shows_the_defaults_and_no_markup(capsys, verb):
    from jaxsync.cli import _flags

    assert cli.main([verb, "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "``" not in text
    shown = _flags.Help("jaxsync")._get_help_string  # the help text argparse formats for a flag
    for a in _verbs()[verb]._actions:
        if a.option_strings and a.help != "==SUPPRESS==" and a.default not in (None, False, "==SUPPRESS=="):
            assert "default" in shown(a), (verb, a.option_strings)  # in its own words or as (default: …)
    if verb == "tune":
        assert "(default: spectral)" in text


def test_the_copies_of_library_constants_match_them():
    from jaxsync.cli import _flags
    from jaxsync import tune
    from jaxsync.cli import catalog
    from jaxsync.sweep import claims, launch

    assert _flags.OBJECTIVES == tuple(tune.OBJECTIVES)
    assert _flags.LEASE_S == claims.LEASE_S
    assert _flags.LIST_WHAT == catalog.WHAT
    from jaxsync.graphs import GRAPH_KINDS
    assert _flags.GRAPH_KINDS == GRAPH_KINDS
    for text in ("1", "16", "0", "-1", "zero", "２", " 2", "2_0", "1.5", "", "9" * 10):
        try:
            want = launch.parse_processes(text)
        except JaxsyncError as err:
            with pytest.raises(JaxsyncError) as got:
                _checks.processes(text)
            assert str(got.value) == str(err), text
        else:
            assert _checks.processes(text) == want, text


# ----------------------------------------------------------------------------- refused before JAX

REFUSED = [
    (["sweep", "x.toml", "--processes", "zero"], "--out"),  # the example: a required flag missing
    (["sweep", "x.toml", "--out", "o", "--processes", "zero"], "--processes"),
    (["sweep", "x.toml", "--out", "o", "--lease", "0"], "--lease"),
    (["sweep", "x.toml", "--out", "o", "--num-processes", "2"], "--coordinator"),
    (["run", "four-robot", "--out", "o", "--bogus"], "--bogus"),
    (["run"], "scenario"),
    (["tune", "four-robot", "--out", "o", "--steps", "0"], "--steps"),
    (["tune", "four-robot", "--out", "o", "--objective", "best"], "--objective"),
    (["spectrum", "--graph", "ring", "--p", "1", "--k1", "5", "--k2", "2"], "--p"),
    (["spectrum", "--graph", "ring", "--p", "4", "--k1", "[1, 2]", "--k2", "[1, 2, 3]"], "--k2"),
    (["list", "everything"], "everything"),
    (["bench", "--quick"], "'bench'"),  # no such verb (the benchmark suite is python -m benchmarks, from a checkout)
]


def _import_lines(stderr):
    """The modules a ``-X importtime`` run imported (its lines name one each, indented by depth)."""
    return [m.group(1) for m in re.finditer(r"^import time:\s+\d+ \|\s+\d+ \|\s*(\S+)$", stderr, re.M)]


def _refused(tmp_path, argv):
    """(the one error line, the modules imported before it) of a command that must refuse its input."""
    res = subprocess.run([sys.executable, "-X", "importtime", "-m", "jaxsync.cli", *argv], cwd=tmp_path,
                         env=dict(os.environ, PYTHONPATH=str(ROOT)), capture_output=True, text=True, timeout=120)
    errors = [x for x in res.stderr.splitlines() if x.startswith("jaxsync: ")]
    assert res.returncode == 2 and len(errors) == 1 and errors[0].startswith("jaxsync: error: "), res.stderr[-3000:]
    assert "Traceback" not in res.stderr
    return errors[0], _import_lines(res.stderr)


# The speed of these answers is measured in benchmarks/cli_errors.py, not bounded here: a bound on
# wall-clock time fails on a busy machine.  What makes them fast is checked: no JAX before the error.
@pytest.mark.parametrize("argv,needle", REFUSED)
def test_a_refused_flag_is_answered_before_jax_is_imported(tmp_path, argv, needle):
    error, imported = _refused(tmp_path, argv)
    assert needle in error
    # NumPy comes only with the scenario schema, read for an unknown flag (the --set form of a flag a user guessed).
    heavy = [m for m in imported if m.split(".")[0] in ("jax", "jaxlib")
             or (m.split(".")[0] == "numpy" and "unrecognized arguments" not in error)]
    assert not heavy, f"imported before the error: {heavy[:5]}"
    assert "jaxsync.cli.sweep" not in imported


# Input errors of every verb that reads a scenario or a sweep file (issue 40, "the third hour"): a
# name, a key, a value, a --set item, a sweep file and its keys, a flag that is a scenario key.
# Each answers in one line before JAX is imported, with the fix where one is close.
REFUSED_INPUT = [
    (["run", "four-robto", "--out", "o"], "unknown scenario 'four-robto' (did you mean 'four-robot'?)"),
    (["spectrum", "four-robto"], "did you mean 'four-robot'?"),
    (["tune", "four-robto", "--out", "o"], "did you mean 'four-robot'?"),
    (["run", "four-robot", "--out", "o", "--set", "gains.lamda=2"], "unknown scenario key 'gains.lamda'; did you mean 'gains.lam'?"),
    (["run", "four-robot", "--out", "o", "--set", "seeds=3"], "unknown scenario key 'seeds'; did you mean 'sim.seeds'?"),
    (["spectrum", "four-robot", "--set", "graph.knid=ring"], "did you mean 'graph.kind'?"),
    (["run", "four-robot", "--out", "o", "--set", "sim.dt=abc"], "scenario key 'sim.dt' must be a positive number"),
    (["run", "four-robot", "--out", "o", "--set", "graph.kind=rign"], "'rign' (did you mean 'ring'?); expected one of ring,"),
    (["run", "four-robot", "--out", "o", "--set", "sim.integrator=rk5"], "(did you mean 'rk4'?)"),
    (["run", "four-robot", "--out", "o", "--set", "gains.k1"], "--set expects KEY=VALUE"),
    (["run", "four-robot", "--out", "o", "--set", "sim.dt=100"], "is longer than the run"),
    (["tune", "four-robot", "--out", "o", "--objective", "rollout", "--horizon", "1e9"], "--horizon"),
    (["run", "four-robot", "--out", "o", "--seeds", "3"], "--set sim.seeds=3"),
    (["run", "four-robot", "--out", "o", "--dt=0.001"], "--set sim.dt=0.001"),
    (["tune", "four-robot", "--out", "o", "--sedes", "3"], "did you mean --seeds?"),
    (["tune", "four-robot", "--out", "o", "--objective", "rolout"], "--objective 'rolout' (did you mean 'rollout'?)"),
    (["spectrum", "--graph", "rign", "--p", "4", "--k1", "5", "--k2", "2"], "--graph 'rign' (did you mean 'ring'?)"),
    (["sweep", "four-robot-k1k3", "--out", "o"], "did you mean 'four-robot-k1k2'?"),
    (["sweep", "four-robot-k1k2", "--out", "o", "--seeds", "3"], "--set seeds=3"),
    (["sweep", "four-robot-k1k2", "--out", "o", "--duration", "3"], "--set set.sim.duration=3"),
    (["sweep", "four-robot-k1k2", "--out", "o", "--set", "seeds=0"], "'seeds' must be a positive integer"),
    (["sweep", "bad-key.toml", "--out", "o"], "unknown key(s) ['seed'] (did you mean 'seeds'?)"),
    (["sweep", "bad-axis.toml", "--out", "o"], "axis 'gains.k11': unknown scenario key 'gains.k11'; did you mean 'gains.k1'?"),
    (["sweep", "bad-base.toml", "--out", "o"], "unknown scenario 'four-robto' (did you mean 'four-robot'?)"),
    (["sweep", "bad-value.toml", "--out", "o"], "grid point (gains.k1 = 3.0, gains.k2 = -1.0): scenario key 'gains.k2' must be"),
]


@pytest.mark.parametrize("argv,needle", REFUSED_INPUT)
def test_an_input_error_is_answered_before_jax_with_the_fix(tmp_path, argv, needle):
    for name, body in (("bad-key", 'seed = 3\n[axes]\n"gains.k1" = [1.0]'), ("bad-axis", '[axes]\n"gains.k11" = [1.0]')):
        (tmp_path / f"{name}.toml").write_text(f'scenario = "four-robot"\n{body}\n')
    (tmp_path / "bad-base.toml").write_text('scenario = "four-robto"\n[axes]\n"gains.k1" = [1.0]\n')
    (tmp_path / "bad-value.toml").write_text('scenario = "four-robot"\n[axes]\n"gains.k1" = [3.0, 6.0]\n'
                                             '"gains.k2" = [0.5, -1.0, 1.0, -2.0]\n')
    error, imported = _refused(tmp_path, argv)
    assert needle in error, error
    heavy = [m for m in imported if m.split(".")[0] in ("jax", "jaxlib")]
    assert not heavy, f"imported before the error: {heavy[:5]}"


# ----------------------------------------------------------------------------- --quiet


@pytest.fixture
def tiny(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    return path


@pytest.fixture
def tiny_sweep(tiny):
    path = tiny.parent / "tiny-sweep.toml"
    path.write_text('name = "tiny-sweep"\nscenario = "tiny.toml"\nseeds = 2\nchunk = 4\n'
                    '[axes]\n"gains.k1" = [3.0, 4.0]\n"gains.k2" = [0.5, 1.0]\n[plot]\nx = "gains.k2"\ny = "gains.k1"\n')
    return path


def _progress_lines(err):
    """stderr lines that are not jaxsync's messages (warnings, errors)."""
    return [x for x in err.splitlines() if x.strip() and not x.startswith("jaxsync: ")]


def test_quiet_keeps_the_results_and_drops_the_progress(capsys, tiny, tmp_path):
    assert cli.main(["run", str(tiny), "--out", str(tmp_path / "loud"), "--no-figures"]) == 0
    loud = capsys.readouterr()
    assert _progress_lines(loud.err)  # a run says what it does …
    assert cli.main(["run", str(tiny), "--out", str(tmp_path / "quiet"), "--no-figures", "--quiet"]) == 0
    quiet = capsys.readouterr()
    assert not _progress_lines(quiet.err), quiet.err  # … and with --quiet not
    assert quiet.out.splitlines()[1:] == [x.replace("loud", "quiet") for x in loud.out.splitlines()[1:]]  # (line 0: timings)
    assert cli.main(["list", "--quiet"]) == 0
    assert "four-robot" in capsys.readouterr().out
    assert cli.main(["spectrum", "--graph", "ring", "--p", "4", "--k1", "5", "--k2", "2", "--quiet"]) == 0
    assert json.loads(capsys.readouterr().out)["D1"] == [1.0]


def test_sweep_quiet_prints_the_results_only(capsys, tiny_sweep, tmp_path):
    assert cli.main(["sweep", str(tiny_sweep), "--out", str(tmp_path / "s"), "--processes", "1", "--no-figures", "--quiet"]) == 0
    out = capsys.readouterr()
    assert not _progress_lines(out.err), out.err  # "sweep tiny-sweep: [####…] 2/2 chunks …"
    assert out.out.startswith("sweep tiny-sweep: 8 rows")


# ----------------------------------------------------------------------------- caches and display flags


@pytest.fixture
def private_cache(tmp_path, monkeypatch):
    """JAXSYNC_CACHE_DIR in tmp_path for the in-process command (the session's cache may hold either program);
    the XLA cache setting the command moves is put back afterwards."""
    keys = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs")
    before = {k: getattr(jax.config, k) for k in keys}
    monkeypatch.setenv("JAXSYNC_CACHE_DIR", str(tmp_path / "cache"))
    yield tmp_path / "cache"
    for k, v in before.items():
        jax.config.update(k, v)


def test_display_flags_do_not_change_the_program(capsys, tiny, tmp_path, private_cache):
    summaries = []
    for name, flags in (("a", []), ("b", ["--quiet", "--no-figures"]), ("c", [])):
        assert cli.main(["run", str(tiny), "--out", str(tmp_path / name), *flags]) == 0
        summaries.append(json.loads((tmp_path / name / "summary.json").read_text()))
    capsys.readouterr()
    assert [s["program"] for s in summaries] == ["traced", "loaded", "loaded"]
    assert summaries[0]["sync_error_final"] == summaries[1]["sync_error_final"]


# ----------------------------------------------------------------------------- a finished sweep


def test_a_finished_sweep_answers_without_planning(capsys, tiny_sweep, tmp_path, monkeypatch):
    out = tmp_path / "out"
    argv = ["sweep", str(tiny_sweep), "--out", str(out)]
    assert cli.main(argv + ["--processes", "1"]) == 0
    first = capsys.readouterr().out.splitlines()

    def refuse(*args, **kwargs):
        raise AssertionError("the finished sweep was planned or its processes resolved")

    monkeypatch.setattr(jaxsync_sweep.grid, "plan", refuse)
    monkeypatch.setattr(jaxsync_sweep, "resolve_processes", refuse)  # --processes auto: a device probe on accelerators
    assert cli.main(argv) == 0
    again = capsys.readouterr().out.splitlines()
    assert again[0].startswith("sweep tiny-sweep: nothing left to compute") and "all 2 chunks" in again[0]
    assert again[1:] == first[-1:]  # the finished sweep's line, as its run printed it


def test_the_finished_check_uses_the_plans_hash(tiny_sweep):
    from jaxsync.cli import sweep as sweep_verb

    no_seeds = tiny_sweep.parent / "no-seeds.toml"  # the seeds from the scenario
    no_seeds.write_text('scenario = "tiny.toml"\n[axes]\n"gains.lam" = [2.0, 5.0]\n')
    for path, sets in ((tiny_sweep, []), (tiny_sweep, ["seeds=3", "chunk=2", "set.sim.duration=0.1"]), (no_seeds, []),
                       ("four-robot-k1k2", ["set.sim.duration=0.1"]),
                       (ROOT / "tests" / "data" / "sweeps" / "ring-count.toml", [])):  # a plan by grid point
        spec = jaxsync_sweep.load(str(path), sets)
        plan = jaxsync_sweep.plan(spec)
        light = sweep_verb._Finished(spec)
        assert (light.hash, light.seeds, light.n_points, light.n_rows) == (plan.hash, plan.seeds, plan.n_points, plan.n_rows)


def test_an_interrupt_swallowed_by_a_gc_callback_ends_the_command_without_a_traceback(tmp_path):
    """Ctrl-C landing inside a garbage-collector callback (JAX registers one) is 'ignored' by Python, which prints
    "Exception ignored … Traceback"; the command's unraisable hook ends the process at once instead (exit 130)."""
    script = tmp_path / "gc_interrupt.py"
    script.write_text(
        "import gc, os, signal, time\n"
        "from jaxsync.cli._signals import Interrupts\n"
        "def cb(phase, info):\n"
        "    if phase == 'start':\n"
        "        os.kill(os.getpid(), signal.SIGINT)\n"
        "        time.sleep(0.01)\n"
        "with Interrupts(grace_s=3600):\n"
        "    gc.callbacks.append(cb)\n"
        "    gc.collect()\n"
        "    gc.callbacks.remove(cb)\n"
        "    time.sleep(30)\n"
        "print('not reached')\n")
    p = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 130, p.stderr
    assert "Traceback" not in p.stderr and "Exception ignored" not in p.stderr, p.stderr
    # Ended by the hook: the watchdog waits an hour here, and without the hook the script sleeps 30 s and prints.
    assert p.stderr.strip().splitlines()[-1] == "jaxsync: interrupted" and "not reached" not in p.stdout


def test_a_sweeps_bar_says_it_is_compiling_before_its_first_chunk(capsys, tiny_sweep, tmp_path):
    """The bar cannot move while the chunk program compiles (a minute for some networks): it says so."""
    assert cli.main(["sweep", str(tiny_sweep), "--out", str(tmp_path / "o"), "--processes", "1", "--no-figures"]) == 0
    err = capsys.readouterr().err.splitlines()
    bars = [i for i, x in enumerate(err) if x.startswith("sweep tiny-sweep: [")]
    phase = [i for i, x in enumerate(err) if x == "sweep tiny-sweep: compiling the chunk program…"]
    assert bars and phase and phase[0] < bars[1], err  # after the bar's 0 % line, before the first chunk's
    assert err[bars[0]].split("]")[1].startswith(" 0/")


def test_run_starts_the_backends_beside_its_imports_only_where_nothing_must_precede_them():
    """cli/_early.start: ``run`` of a scenario without MJCF robots starts JAX's backends in a thread; an MJCF
    scenario (its CPU-only XLA flag is read when the clients start) and the other verbs start nothing."""
    import argparse

    from jaxsync import scenario
    from jaxsync.cli import _early

    plain = argparse.Namespace(verb="run", spec=scenario.load("four-robot"))
    th = _early.start(plain)
    assert th is not None and th.name == "jaxsync-backends"
    th.join(timeout=120)
    assert not th.is_alive()
    assert _early.start(argparse.Namespace(verb="run", spec=scenario.load("four-arm-mjx"))) is None
    assert _early.start(argparse.Namespace(verb="sweep", spec=plain.spec)) is None
    assert _early.start(argparse.Namespace(verb="tune", spec=plain.spec)) is None
