"""Bad input of every class is refused in one line; no output is ever half-written (issue 15).

In process, through ``jaxsync.cli.main``: every numeric scenario key with a string, a boolean, a
NaN, an infinity, a list, a table, a ragged list, a value its dtype cannot hold; ``--set`` syntax;
graph keys; values the time grid or the machine cannot hold; references non-finite on the time
grid; bad files and output paths (refused before any work); every flag of run, spectrum, tune,
sweep and bench; sweep files.  Each: exit status 2, exactly one line on stderr naming the key or
flag and its value, no traceback, no file written.  Then the numbers (theory rates only where a
theorem covers the network), the tune design (never an indefinite L), checked sweep chunks, and
faults injected into subprocesses (kill -9 and Ctrl-C during save and compile, a second writer).
"""
from __future__ import annotations

import json
import os
import pathlib
import signal
import subprocess
import sys
import textwrap
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsync import _io, analysis, cli, experiment, sim
from jaxsync import scenario as S
from jaxsync.errors import JaxsyncError
from jaxsync import sweep as jaxsync_sweep
from jaxsync.sweep import store

ROOT = pathlib.Path(__file__).resolve().parent.parent

TINY = """
name = "tiny"
[sim]
dt = 0.01
duration = 0.2
integrator = "rk4"
dtype = "float32"
seeds = 2
log_every = 2
[reference]
q = ["sin(t)", "cos(t)"]
[robot]
model = "point-mass"
count = 3
params = { dof = 2, m = 1.0 }
[graph]
kind = "ring"
[gains]
k1 = 4.0
k2 = 1.0
lam = 5.0
[initial]
q_spread = [0.5, 0.5]
[disturbance]
amplitude = [0.1, 0.1]
"""


@pytest.fixture
def tiny(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    return path


def _files(root):
    return sorted(str(p.relative_to(root)) for p in pathlib.Path(root).rglob("*"))


def refused(capsys, argv, *needles, where=None):
    """Run the command in process; assert exit 2, one stderr line naming every needle, nothing written in ``where``."""
    before = _files(where) if where is not None else None
    code = cli.main(argv)
    err = capsys.readouterr().err
    # Messages start with "jaxsync: "; status lines of a stage in progress ("jaxsync run: building …")
    # do not, and are not messages.
    lines = [x for x in err.splitlines() if x.startswith("jaxsync: ") and not x.startswith("jaxsync: warning:")]
    assert code == 2, (argv, code, err)
    assert len(lines) == 1 and lines[0].startswith("jaxsync: error: "), err
    assert "Traceback" not in err
    for needle in needles:
        assert needle.lower() in lines[0].lower(), (needle, lines[0])
    if where is not None:
        assert _files(where) == before, "files were written"
    return lines[0]


# ----------------------------------------------------------------------------- scenario types

NUMERIC_KEYS = ["sim.dt", "sim.duration", "sim.seeds", "sim.seed", "sim.log_every", "robot.count", "gains.k1", "gains.k2",
                "gains.lam", "initial.q_spread", "initial.qd_spread", "initial.q", "disturbance.amplitude",
                "disturbance.omega_min", "disturbance.omega_max", "robot.scale", "robot.params.m"]
# (TOML text, what the message shows of it)
BAD_VALUES = [("'abc'", "'abc'"), ("'5'", "'5'"), ("true", "true"), ("nan", "nan"), ("inf", "inf"), ("-inf", "-inf"),
              ("[1.0, [2.0]]", "[1.0, [2.0]]"), ("{a = 1}", "'a': 1"), ("[[1.0, 2.0], [3.0]]", "[3.0]"), ("[]", "[]")]


@pytest.mark.parametrize("key", NUMERIC_KEYS)
@pytest.mark.parametrize("text,shown", BAD_VALUES, ids=[v for v, _ in BAD_VALUES])
def test_every_numeric_key_refuses_every_bad_type(capsys, tiny, tmp_path, key, text, shown):
    if key in ("initial.q",) and text == "[]":
        pytest.skip("an empty initial.q is refused by shape, covered below")
    refused(capsys, ["run", str(tiny), "--set", f"{key}={text}", "--out", str(tmp_path / "out")], key, shown, where=tmp_path)


@pytest.mark.parametrize("key", ["gains.k1", "gains.lam", "sim.dt", "disturbance.omega_max", "robot.params.m"])
def test_a_number_the_dtype_cannot_hold_is_refused(capsys, tiny, tmp_path, key):
    out = str(tmp_path / "out")
    refused(capsys, ["run", str(tiny), "--set", f"{key}=1e308", "--out", out], key, "float32", where=tmp_path)
    refused(capsys, ["run", str(tiny), "--set", f"{key}=1e-50", "--out", out], key, "float32", where=tmp_path)


@pytest.mark.parametrize("key", ["sim.seeds", "sim.log_every", "robot.count", "sim.seed", "inhibition.a"])
def test_an_integer_key_refuses_a_fraction(capsys, tiny, tmp_path, key):
    refused(capsys, ["run", str(tiny), "--set", f"{key}=2.5", "--out", str(tmp_path / "o")], key, "2.5", where=tmp_path)


@pytest.mark.parametrize("sets,needles", [
    (["graph.directed='yes'"], ["graph.directed", "'yes'"]),
    (["graph.directed=1"], ["graph.directed", "1"]),
    (["graph.kind='edges'", "graph.edges=[[0, 1.5], [1, 2]]"], ["graph.edges", "1.5"]),
    (["graph.kind='edges'", "graph.edges=[[0, -1]]"], ["graph.edges", "-1"]),
    (["graph.kind='edges'", "graph.edges=[[0, 1, 2]]"], ["graph.edges", "[0, 1, 2]"]),
    (["graph.kind='edges'", "graph.edges=[[0, 7]]"], ["graph", "[0, 7]"]),
    (["graph.kind='edges'", "graph.edges=[[0, 1], [1, 2]]", "graph.weights=[nan, 1.0]"], ["graph.weights", "nan"]),
    (["graph.kind='edges'", "graph.edges=[[0, 1], [1, 2]]", "graph.weights=[1.0, 'a']"], ["graph.weights", "'a'"]),
    (["graph.kind='edges'", "graph.edges='all'"], ["graph.edges", "'all'"]),
    (["graph.kind=5"], ["graph.kind", "5"]),
    (["graph.kind='petersen'"], ["graph.kind", "petersen"]),
    (["sim.integrator='euler'"], ["sim.integrator", "euler"]),
    (["sim.dtype='float16'"], ["sim.dtype", "float16"]),
    (["reference.q='sin(t)'"], ["reference.q", "sin(t)"]),
    (["reference.q=['sin(t)', true]"], ["reference.q", "True"]),
    (["reference.q=['import os', '0']"], ["reference.q", "import os"]),
    (["robot.model='hexapod'"], ["robot.model", "hexapod"]),
    (["robot.params.wheels=4.0"], ["robot.params", "wheels"]),
    (["gains.mask=[0.5, 1.0]"], ["gains.mask", "0.5"]),
    (["gains.k1=[1.0, 2.0, 3.0]"], ["gains.k1", "[1.0, 2.0, 3.0]"]),
    (["law='magic'"], ["law", "magic"]),
    (["sim={dt = 0.01, colour = 1}"], ["sim.colour"]),
    (["sim=5"], ["sim", "5"]),
    (["groups=[]"], ["groups", "[]"]),
    (["bogus.key=1"], ["bogus"]),
])
def test_structural_keys_are_typed(capsys, tiny, tmp_path, sets, needles):
    argv = ["run", str(tiny)] + [x for kv in sets for x in ("--set", kv)] + ["--out", str(tmp_path / "o")]
    refused(capsys, argv, *needles, where=tmp_path)


@pytest.mark.parametrize("item,needles", [
    ("gains.k1=5=6", ["gains.k1=5=6", "'5=6'"]),
    ("gains.k1=", ["gains.k1=", "empty"]),
    ("=5", ["'=5'"]),
    ("gains..k1=5", ["gains..k1"]),
    ("sim.dt.x=1", ["sim.dt", "0.01"]),
    ("gains.k1.0=1", ["gains.k1", "4.0"]),
    ("groups.3.gains.k1=1", ["groups"]),
    ("noequals", ["noequals"]),
    ("name=two words", ["two words"]),
    ("gains.k1=[1.0, 2.0", ["[1.0, 2.0"]),
])
def test_set_syntax(capsys, tiny, tmp_path, item, needles):
    refused(capsys, ["run", str(tiny), "--set", item, "--out", str(tmp_path / "o")], *needles, where=tmp_path)


def _leaf_keys(d, pre=""):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _leaf_keys(v, pre + k + ".")
        elif v != "groups":
            yield pre + k


@pytest.mark.parametrize("key", sorted(_leaf_keys(S.SCHEMA)))
@pytest.mark.parametrize("text", ["{a = 1}", "[[1.0], [2.0, 3.0]]", "1979-05-27"])
def test_every_schema_key_refuses_nonsense(tiny, key, text):
    """Every key the README documents, with a table, a ragged list or a date: one line naming it (build never runs)."""
    with pytest.raises(JaxsyncError) as err:
        S.build(S.load(str(tiny), [f"{key}={text}"]), draw=False)
    msg = str(err.value)
    assert "\n" not in msg and key.rsplit(".", 1)[0] in msg, msg


def test_set_into_a_list_still_works(tiny):
    d = S.load(str(tiny), ["gains.k1=[4.0, 4.0]", "gains.k1.1=5.0", "sim.dtype=float64"])
    assert d["gains"]["k1"] == [4.0, 5.0] and d["sim"]["dtype"] == "float64"


# ----------------------------------------------------------------------------- values and resources


@pytest.mark.parametrize("sets,needles", [
    (["sim.dt=1.0"], ["sim.dt", "1.0", "longer than the run"]),
    (["sim.log_every=50"], ["sim.log_every", "50"]),
    (["sim.duration=1e30", "sim.dt=1e-10"], ["sim.duration", "sim.dt", "steps"]),
    (["sim.seeds=1e12"], ["sim.seeds", "1000000000000"]),
    (["sim.seeds=1000000000"], ["sim.seeds", "1000000000"]),
    (["robot.count=1000000"], ["robot.count", "1000000"]),
    (["reference.q=['1/t', '0']"], ["reference.q[0]", "1/t", "t = 0"]),
    (["reference.q=['0', 'log(t)']"], ["reference.q[1]", "log(t)"]),
    (["reference.q=['sqrt(t)', '0']"], ["reference.q[0]", "sqrt(t)"]),
    (["reference.q=['1/(t - 0.1)', '0']"], ["reference.q[0]", "t = 0.1"]),
    (["reference.q=['exp(100*t)', '0']"], ["reference.q[0]", "exp(100*t)"]),
    (["gains.k2=1e301", "sim.dtype='float64'"], ["gains.k2", "1e+301"]),
    (["reference.q=['" + "-" * 500 + "t', '0']"], ["reference.q", "nests"]),
    (["robot.model='mjcf'", "robot.params={}", "robot.file='no-such.xml'"], ["robot.file", "no-such.xml"]),
])
def test_values_the_run_cannot_hold(capsys, tiny, tmp_path, sets, needles, monkeypatch):
    monkeypatch.setattr(sim, "rollout_fn", _no_rollout)  # refused up front, not after simulating
    argv = ["run", str(tiny)] + [x for kv in sets for x in ("--set", kv)] + ["--out", str(tmp_path / "o")]
    refused(capsys, argv, *needles, where=tmp_path)


def test_memory_limit_names_the_key(capsys, tiny, tmp_path, monkeypatch):
    monkeypatch.setenv("JAXSYNC_MEMORY_LIMIT", "1M")
    refused(capsys, ["run", str(tiny), "--set", "sim.seeds=4096", "--out", str(tmp_path / "o")], "sim.seeds", "4096", "1 MB",
            where=tmp_path)
    monkeypatch.setenv("JAXSYNC_MEMORY_LIMIT", "lots")
    refused(capsys, ["run", str(tiny), "--out", str(tmp_path / "o")], "JAXSYNC_MEMORY_LIMIT", "lots", where=tmp_path)


# ----------------------------------------------------------------------------- files


def test_scenario_paths(capsys, tmp_path):
    out = str(tmp_path / "o")
    (tmp_path / "adir.toml").mkdir()
    refused(capsys, ["run", str(tmp_path / "adir.toml"), "--out", out], "adir.toml", "folder", where=tmp_path)
    (tmp_path / "bin.toml").write_bytes(b"\x00\x01\xff\xfe" * 64)
    refused(capsys, ["run", str(tmp_path / "bin.toml"), "--out", out], "bin.toml", "binary", where=tmp_path)
    (tmp_path / "latin.toml").write_bytes("name = 'caf\xe9'".encode("latin-1"))
    refused(capsys, ["run", str(tmp_path / "latin.toml"), "--out", out], "latin.toml", "utf-8", where=tmp_path)
    (tmp_path / "bad.toml").write_text("[sim\ndt = ")
    refused(capsys, ["run", str(tmp_path / "bad.toml"), "--out", out], "bad.toml", "toml", where=tmp_path)
    (tmp_path / "deep.toml").write_text("a = " + "[" * 5000 + "]" * 5000)
    refused(capsys, ["run", str(tmp_path / "deep.toml"), "--out", out], "deep.toml", where=tmp_path)
    refused(capsys, ["run", str(tmp_path / "missing.toml"), "--out", out], "missing.toml", "does not exist", where=tmp_path)
    refused(capsys, ["run", "/dev/null", "--out", out], "/dev/null", "regular file", where=tmp_path)
    refused(capsys, ["run", "", "--out", out], "scenario", where=tmp_path)
    refused(capsys, ["run", "no-such-scenario", "--out", out], "no-such-scenario", where=tmp_path)


LONG = ["--set", "sim.duration=1e5", "--set", "sim.seeds=64"]  # minutes of work if it ever started


def _no_rollout(*args, **kwargs):
    raise AssertionError("simulated before the input was refused")


def _not_read(*args, **kwargs):
    raise AssertionError("the input was read before --out was refused")


@pytest.mark.parametrize("verb", ["run", "tune", "sweep"])
def test_out_paths_are_checked_before_any_work(capsys, tiny, tmp_path, verb, monkeypatch):
    (tmp_path / "afile").write_text("keep me")
    sweep_file = tmp_path / "sw.toml"
    sweep_file.write_text(f'scenario = "{tiny}"\n[axes]\n"gains.k1" = [4.0, 5.0]\n')
    target = {"run": ["run", str(tiny), *LONG], "tune": ["tune", str(tiny), *LONG, "--objective", "rollout"],
              "sweep": ["sweep", str(sweep_file), "--processes", "1"]}[verb]
    monkeypatch.setattr(S, "load", _not_read)  # --out is refused before the scenario or the sweep file is read
    monkeypatch.setattr(jaxsync_sweep, "load", _not_read)
    for out, needles in ((str(tmp_path / "afile"), ["afile", "file"]), (str(tmp_path / "afile" / "sub"), ["afile", "under a file"]),
                         ("", ["--out", "empty"]), ("/sys/jaxsync-test-out", ["/sys/jaxsync-test-out", "cannot write"])):
        refused(capsys, target + ["--out", out], *needles, where=tmp_path)
    assert (tmp_path / "afile").read_text() == "keep me"


# ----------------------------------------------------------------------------- flags


@pytest.mark.parametrize("flags,needles", [
    (["--p", "0"], ["--p", "0"]),
    (["--p", "1.5"], ["--p", "1.5"]),
    (["--p", "1000000"], ["--p", "1000000"]),
    (["--k1", "abc"], ["--k1", "abc"]),
    (["--k1", '[1, "a"]'], ["--k1"]),
    (["--k1", "nan"], ["--k1"]),
    (["--k1", "[]"], ["--k1", "[]"]),
    (["--k2", "-1"], ["--k2", "-1"]),
    (["--graph", "bogus"], ["--graph", "bogus"]),
    (["--graph", "edges", "--edges", "[[0, 1.5]]"], ["--edges", "1.5"]),
    (["--graph", "edges", "--edges", "[[0, 9]]"], ["[0, 9]"]),
    (["--graph", "edges"], ["--edges"]),
])
def test_spectrum_flags(capsys, tmp_path, flags, needles):
    base = {"--graph": "ring", "--p": "4", "--k1": "5", "--k2": "2"}
    argv = ["spectrum"]
    for k, v in base.items():
        if k not in flags:
            argv += [k, v]
    refused(capsys, argv + flags, *needles, where=tmp_path)


def test_spectrum_out_file(capsys, tmp_path):
    args = ["spectrum", "--graph", "ring", "--p", "4", "--k1", "5", "--k2", "2", "--out"]
    refused(capsys, args + [str(tmp_path)], str(tmp_path), "folder", where=tmp_path)
    (tmp_path / "f").write_text("x")
    refused(capsys, args + [str(tmp_path / "f" / "s.json")], "under a file", where=tmp_path)
    assert cli.main(args + [str(tmp_path / "s.json")]) == 0
    assert json.loads((tmp_path / "s.json").read_text())["D1"] == [1.0]


@pytest.mark.parametrize("flags,needles", [
    (["--steps", "0"], ["--steps", "0"]), (["--steps", "-1"], ["--steps", "-1"]), (["--steps", "10000000000"], ["--steps"]),
    (["--lr", "nan"], ["--lr", "nan"]), (["--lr", "-0.1"], ["--lr"]), (["--k-max", "abc"], ["--k-max", "abc"]),
    (["--k-max", "[]"], ["--k-max", "[]"]), (["--k-max", "[1, true]"], ["--k-max"]), (["--lam-max", "inf"], ["--lam-max"]),
    (["--w-max", "inf"], ["--w-max", "inf"]), (["--truncate", "7"], ["--truncate", "7"]), (["--objective", "bogus"], ["--objective", "bogus"]),
    (["--seeds", "0"], ["--seeds", "0"]), (["--held-out", "-3"], ["--held-out", "-3"]), (["--d1-min", "0"], ["--d1-min", "0"]),
    (["--clip", "-1"], ["--clip", "-1"]), (["--w-effort", "nan"], ["--w-effort"]), (["--horizon", "0"], ["--horizon", "0"]),
    (["--temperature", "abc"], ["--temperature", "abc"]),
    (["--objective", "rollout", "--horizon", "1e9"], ["--horizon", "1000000000.0"]),
    (["--objective", "rollout", "--seeds", "1000000000"], ["--seeds", "1000000000"]),
])
def test_tune_flags(capsys, tiny, tmp_path, flags, needles):
    refused(capsys, ["tune", str(tiny), "--out", str(tmp_path / "o")] + flags, *needles, where=tmp_path)


@pytest.mark.parametrize("flags,needles", [
    (["--processes", "0"], ["--processes", "0"]), (["--processes", "abc"], ["--processes", "abc"]),
    (["--processes", "100000"], ["--processes", "100000"]), (["--coordinator", "127.0.0.1:1"], ["--coordinator"]),
    (["--process-id", "-1", "--processes", "2", "--coordinator", "127.0.0.1:5"], ["--process-id", "-1"]),
    (["--process-id", "0", "--processes", "2", "--coordinator", "nohost"], ["--coordinator", "nohost"]),
    (["--set", "seeds=abc"], ["seeds", "abc"]), (["--set", "chunk=0"], ["chunk", "0"]),
])
def test_sweep_flags(capsys, tiny, tmp_path, flags, needles):
    sweep_file = tmp_path / "sw.toml"
    sweep_file.write_text(f'scenario = "{tiny}"\n[axes]\n"gains.k1" = [4.0, 5.0]\n')
    refused(capsys, ["sweep", str(sweep_file), "--out", str(tmp_path / "o")] + flags, *needles, where=tmp_path)


# ----------------------------------------------------------------------------- sweep files

SWEEP = """scenario = "{tiny}"
chunk = 2
{extra}
[axes]
{axes}
"""


@pytest.mark.parametrize("axes,extra,needles", [
    ('"gains.k1" = {{ start = 1.0, stop = 2.0, num = 1000000000000 }}', "", ["gains.k1", "1000000000000"]),
    ('"gains.k1" = {{ start = 1.0, stop = 2.0, step = 1e-300 }}', "", ["gains.k1", "step"]),
    ('"gains.k1" = {{ start = 1.0, stop = inf, num = 3 }}', "", ["gains.k1", "stop"]),
    ('"gains.k1" = {{ start = 1.0, stop = 1e300, num = 3, log = true }}\n"gains.k2" = {{ start = 1e-300, stop = 1.0, num = 3, log = true }}', "",
     ["gains."]),
    ('"gains.k1" = {{ start = -1.0, stop = 2.0, num = 3, log = true }}', "", ["gains.k1", "log"]),
    ('"gains.k1" = []', "", ["gains.k1", "empty"]),
    ('"gains.k1" = [1.0, "a"]', "", ["gains.k1", "'a'"]),
    ('"gains.k1" = [1.0, nan]', "", ["gains.k1", "nan"]),
    ('"gains.k1" = [1.0, {{ x = 1 }}]', "", ["gains.k1"]),
    ('"gains.kk" = [1.0, 2.0]', "", ["gains.kk"]),
    ('"sim.dt.x" = [1.0, 2.0]', "", ["sim.dt"]),
    ('"robot.count" = [3, 1000000]', "", ["robot.count", "1000000"]),
    ('"sim.duration" = [0.2, 1e9]', "", ["sim.duration"]),
    ('"gains.k1" = [1.0, 2.0]', "seeds = 0", ["seeds", "0"]),
    ('"gains.k1" = [1.0, 2.0]', "seeds = 2000000000", ["seeds"]),
    ('"gains.k1" = [1.0, 2.0]', "colour = 1", ["colour"]),
    ('"gains.k1" = [1.0, 2.0]', "common_seeds = 'yes'", ["common_seeds", "yes"]),
    ('"gains.k1" = [1.0, 2.0]', "[plot]\nx = 'gains.k1'\ny = 'gains.zz'", ["plot", "gains.zz"]),
    ('"gains.k1" = [1.0, 1979-05-27]', "", ["gains.k1", "datetime"]),
    ('"gains.k1" = [1.0, 2.0]', "[set]\n'sim.dt' = 1979-05-27", ["sim.dt", "datetime"]),
])
def test_sweep_schema(capsys, tiny, tmp_path, axes, extra, needles):
    seeds = "" if "seeds" in extra else "seeds = 2"
    if extra.startswith("[plot]"):
        text = SWEEP.format(tiny=tiny, extra=seeds, axes=axes.format()) + '"gains.k2" = [1.0]\n' + extra + "\n"
    else:
        text = SWEEP.format(tiny=tiny, extra=seeds + "\n" + extra, axes=axes.format())
    (tmp_path / "sw.toml").write_text(text)
    refused(capsys, ["sweep", str(tmp_path / "sw.toml"), "--out", str(tmp_path / "o"), "--processes", "1"], *needles, where=tmp_path)


# ----------------------------------------------------------------------------- numbers


def _network(tmp_path, sets=()):
    path = tmp_path / "net.toml"
    path.write_text(TINY)
    return S.build(S.load(str(path), list(sets)))


def test_theory_rates_only_where_a_theorem_covers(tmp_path):
    ok = analysis.theory_rates(_network(tmp_path).network)
    assert np.isfinite(ok["tracking_rate_theory"]) and np.isfinite(ok["sync_rate_theory"]) and "theory_note" not in ok
    indefinite = analysis.theory_rates(_network(tmp_path, ["gains.k2=3.0"]).network)  # D1 = K1 − 2 K2 < 0
    assert np.isnan(indefinite["tracking_rate_theory"]) and np.isnan(indefinite["sync_rate_theory"])
    assert "not positive definite" in indefinite["theory_note"]
    indifferent = analysis.theory_rates(_network(tmp_path, ["gains.k2=2.0"]).network)  # D1 = 0: sync still covered
    assert np.isnan(indifferent["tracking_rate_theory"]) and np.isfinite(indifferent["sync_rate_theory"])
    irregular = _network(tmp_path, ["graph.kind='edges'", "graph.edges=[[0, 1], [1, 0], [1, 2], [2, 1]]",
                                    "graph.weights=[1.0, 1.0, 1.0, 1.0]"])  # row sums 1, 2, 1
    th = analysis.theory_rates(irregular.network)
    assert np.isnan(th["sync_rate_theory"]) and "not regular" in th["theory_note"]


def test_theory_rates_are_null_when_every_seed_diverges(tmp_path):
    sc = _network(tmp_path, ["initial.q=[2e6, 2e6]", "sim.seeds=2"])
    res = experiment.simulate(sc)
    s = res.summary
    assert s["diverged_seeds"] == 2
    for k in ("tracking_rate_theory", "sync_rate_theory", "tracking_rate_theory_upper", "sync_rate_theory_upper"):
        assert np.isnan(s[k]), (k, s[k])
    assert "diverged" in s["theory_note"]
    # and for a model whose rates need inertia bounds from the visited states
    th = analysis.theory_rates(sc.network, (float("nan"), float("nan")))
    assert np.isfinite(th["sync_rate_theory"])  # point masses: M is known without states
    sc2 = S.build(S.load("four-robot", ["sim.duration=0.1", "sim.seeds=1", "sim.dtype='float64'"]))
    th2 = analysis.theory_rates(sc2.network, (float("nan"), float("nan")))
    assert np.isnan(th2["sync_rate_theory"]) and "M(q)" in th2["theory_note"]


# ----------------------------------------------------------------------------- tune


def test_tune_edges_stays_regular_and_positive(capsys, tmp_path):
    """On the inline chain the Rayleigh quotient [1]ᵀL[1]/p of an irregular design reported 6.97 against a true 2.7."""
    out = tmp_path / "t"
    assert cli.main(["tune", "inline-chain", "--tune-edges", "--steps", "40", "--out", str(out), "--no-figures", "--quiet"]) == 0
    reported = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["ratio_final"][0]
    spec = cli.main(["spectrum", str(out / "tuned.toml")])
    a = json.loads(capsys.readouterr().out)
    assert spec == 0 and a["regular"] and a["theorem"] == "tracking_sync"
    assert min(map(min, a["eig_L_sym"])) > 0
    true_ratio = min(map(min, a["D2"])) / max(a["D1"])  # the separation the written network really has
    assert abs(reported - true_ratio) < 1e-3 * true_ratio, (reported, true_ratio)
    assert _io.verify_set(out, "history.json") == []


def test_tune_refuses_a_spectral_design_on_an_irregular_graph(capsys, tiny, tmp_path):
    # a path of 3 with unit weights: row sums 1, 2, 1, so L 1 ≠ D1 1
    refused(capsys, ["tune", str(tiny), "--set", "graph.kind='edges'", "--set", "graph.edges=[[0, 1], [1, 0], [1, 2], [2, 1]]",
                     "--set", "graph.weights=[1.0, 1.0, 1.0, 1.0]", "--out", str(tmp_path / "o")], "not regular", where=tmp_path)


def test_tune_never_writes_a_design_outside_the_theorems(capsys, tiny, tmp_path, monkeypatch):
    from jaxsync.tune import design

    real = design.tuned_spec

    def indefinite(*a, **k):  # as if the optimizer had left the box: K1 − 2 K2 < 0 on the ring
        spec = real(*a, **k)
        spec["gains"] = dict(spec["gains"], k1=[1.0, 1.0], k2=[2.0, 2.0])
        return spec

    monkeypatch.setattr(design, "tuned_spec", indefinite)
    refused(capsys, ["tune", str(tiny), "--steps", "3", "--out", str(tmp_path / "o"), "--no-figures", "--quiet"],
            "not positive definite", "nothing was written", where=tmp_path)


# ----------------------------------------------------------------------------- sweep chunks


def test_corrupt_chunks_are_named_and_recomputed(capsys, tiny, tmp_path):
    sw = tmp_path / "sw.toml"
    sw.write_text(SWEEP.format(tiny=tiny, extra="seeds = 2", axes='"gains.k1" = [4.0, 5.0, 6.0]'))
    out = tmp_path / "o"
    argv = ["sweep", str(sw), "--out", str(out), "--processes", "1", "--no-figures"]
    assert cli.main(argv) == 0
    first = dict(np.load(out / "results.npz"))
    c0, c1 = store.chunk_path(out, 0), store.chunk_path(out, 1)
    c0.write_bytes(c0.read_bytes()[: c0.stat().st_size // 2])  # truncated
    c1.write_bytes(os.urandom(300))  # garbage
    (out / "run.json").unlink()  # the sweep did not get to its results (a finished one answers from run.json)
    capsys.readouterr()
    assert cli.main(argv) == 0
    err = capsys.readouterr().err
    warned = [x for x in err.splitlines() if "chunk-00000" in x]
    assert len(warned) == 2 and all(x.startswith("jaxsync: warning: ") for x in warned), err
    assert "Traceback" not in err
    again = dict(np.load(out / "results.npz"))
    for k in first:
        np.testing.assert_array_equal(first[k], again[k])
    assert _io.verify_set(out, "run.json") == []
    # a chunk that goes bad after the resume check is refused in one line (and removed for the next run)
    z = dict(np.load(c0))
    z["diverged_step"] = z["diverged_step"] + 1  # a value changed, the file still a valid .npz
    np.savez(c0, **z)
    with pytest.raises(JaxsyncError, match="checksum"):
        store.read_chunk(out, 0)
    assert not c0.exists()


# ----------------------------------------------------------------------------- the one writer


def test_output_set_commits_marker_last_and_refuses_a_second_writer(tmp_path):
    out = tmp_path / "o"
    with _io.Output(out) as w:
        w.write_bytes("a.bin", b"1" * 100)
        with pytest.raises(JaxsyncError, match="being written by another jaxsync"):
            _io.Output(out).open()
        assert not (out / "a.bin").exists()  # staged, not in place
        w.write_json("summary.json", {"x": 1})
    assert sorted(os.listdir(out)) == [_io.HOLDS_NAME, "a.bin", "summary.json"]  # and the record of what it holds
    assert json.loads((out / "summary.json").read_text())["files"]["a.bin"]["bytes"] == 100
    assert _io.verify_set(out) == []
    (out / "a.bin").write_bytes(b"2")
    assert _io.verify_set(out) == ["a.bin: differs from the record in summary.json"]
    fresh = tmp_path / "new" / "deeper"
    with pytest.raises(RuntimeError):
        with _io.Output(fresh) as w:
            w.write_bytes("a.bin", b"1")
            raise RuntimeError("failed mid-way")
    assert not (tmp_path / "new").exists()  # nothing left behind, not even the folders it created


# ----------------------------------------------------------------------------- faults in subprocesses

FAULT = """
import os, signal, sys, time
sys.argv = ["jaxsync"] + {argv!r}
import numpy as np
import jaxsync.cli
from jaxsync import _program_cache
mode = {mode!r}
real_savez = {{"savez": np.savez, "savez_compressed": np.savez_compressed}}
def savez(path, _which="savez_compressed", **arrays):
    real_savez[_which](path, **arrays)
    with open(path, "r+b") as f:  # the write is half done ...
        f.truncate(os.path.getsize(path) // 2)
    if mode == "kill-save":
        os.kill(os.getpid(), signal.SIGKILL)
    if mode == "int-save":
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(5)
np.savez_compressed = savez
np.savez = lambda path, **arrays: savez(path, "savez", **arrays)  # trajectory.npz is stored uncompressed (issue 36)
real_program = _program_cache.program
def program(*a, **k):
    if mode == "int-compile":
        os.kill(os.getpid(), signal.SIGINT)
    if mode == "int-broken":  # the interrupt lands inside an import, which it leaves half done: a later use fails otherwise
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(5)
        except KeyboardInterrupt:
            raise RecursionError("maximum recursion depth exceeded")  # numpy's __getattr__ did, half imported
    if mode == "stuck-compile" and not os.environ.get("STUCK_ONCE"):  # the interrupt is swallowed (as in a gc callback)
        os.environ["STUCK_ONCE"] = "1"
        sent = False
        while True:  # stuck for good: only the command's watchdog ends the process
            try:
                if not sent:
                    sent = True
                    os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.05)
            except KeyboardInterrupt:
                pass
    if mode == "slow":
        time.sleep(float(os.environ.get("JAXSYNC_TEST_SLOW", "8")))
    return real_program(*a, **k)
_program_cache.program = program
sys.exit(jaxsync.cli.main())
"""


def _fault(tmp_path, mode, argv, wait=True, env=None):
    script = tmp_path / f"fault_{mode}.py"
    script.write_text(FAULT.format(argv=argv, mode=mode))
    e = dict(os.environ, JAXSYNC_CACHE_DIR="off", **(env or {}))
    p = subprocess.Popen([sys.executable, str(script)], cwd=ROOT, env=e, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    if not wait:
        return p
    out, err = p.communicate(timeout=300)
    return p.returncode, out, err


def _visible(folder):
    return sorted(x for x in os.listdir(folder) if not x.startswith(".")) if os.path.isdir(folder) else None


def _previous_set(tiny, out):
    assert cli.main(["run", str(tiny), "--out", str(out), "--no-figures", "--quiet"]) == 0
    return {n: (out / n).read_bytes() for n in _visible(out)}


@pytest.mark.parametrize("mode,code", [("kill-save", -signal.SIGKILL), ("int-save", 130)])
def test_a_fault_during_save_leaves_the_previous_set(tiny, tmp_path, capsys, mode, code):
    out = tmp_path / "o"
    before = _previous_set(tiny, out)
    capsys.readouterr()
    rc, _, err = _fault(tmp_path, mode, ["run", str(tiny), "--out", str(out), "--no-figures", "--quiet", "--set", "sim.seed=7"])
    assert rc == code, err
    assert "Traceback" not in err
    assert {n: (out / n).read_bytes() for n in _visible(out)} == before  # the previous complete set, untouched
    assert _io.verify_set(out) == []
    np.load(out / "trajectory.npz")["q"]  # never a truncated npz beside the summary
    if mode == "int-save":
        assert err.strip().splitlines()[-1] == "jaxsync: interrupted"
        assert sorted(x for x in os.listdir(out) if x != _io.HOLDS_NAME) == _visible(out)  # no staging folder, no lock left


def test_the_command_skips_the_interpreters_teardown(tmp_path):
    """As a command, jaxsync ends with os._exit once its outputs are committed: the interpreter's
    teardown first resets signal handlers to the system's default, so a Ctrl-C in its last moments
    ended a complete run by the signal (status −2; seen in test_ctrl_c_at_any_moment_of_a_real_run)."""
    code = textwrap.dedent("""
        import sys
        sys.argv = ["jaxsync", "--version"]
        from jaxsync import cli
        rc = cli.main()
        print("the interpreter went on", rc)
    """)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and p.stdout.startswith("jaxsync ") and "went on" not in p.stdout, (p.returncode, p.stdout, p.stderr)
    p = subprocess.run([sys.executable, "-c", code.replace('"jaxsync", "--version"', '"jaxsync", "run", "no-such-scenario"')],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "went on" not in p.stdout and p.stderr.count("jaxsync: error") == 1, (p.returncode, p.stderr)


@pytest.mark.parametrize("mode", ["int-compile", "int-broken", pytest.param("stuck-compile", marks=pytest.mark.slow)])
def test_ctrl_c_during_compile_exits_130_and_writes_nothing(tiny, tmp_path, mode):
    """int-broken: the interrupt surfaces as another error (a Ctrl-C 0.3 s into a loaded start left numpy half imported:
    RecursionError, exit 1 as an internal error): after a signal, every error is the interrupt."""
    out = tmp_path / "o"
    rc, _, err = _fault(tmp_path, mode, ["run", str(tiny), "--out", str(out), "--no-figures", "--quiet"])
    assert rc == 130, err  # not a segmentation fault (-11)
    assert err.strip().splitlines()[-1] == "jaxsync: interrupted" and "Traceback" not in err
    assert not out.exists()  # the folder it created is gone again (stuck-compile: the compile never returns, so the
    # watchdog ended it, GRACE_S after the interrupt)


def test_a_second_writer_of_the_same_out_is_refused(tiny, tmp_path, capsys):
    out = tmp_path / "o"
    first = _fault(tmp_path, "slow", ["run", str(tiny), "--out", str(out), "--no-figures", "--quiet"], wait=False,
                   env={"JAXSYNC_TEST_SLOW": "600"})  # holds the lock until the SIGTERM below, however busy the machine
    deadline = time.time() + 120
    while not (out / _io.LOCK_NAME).exists() and time.time() < deadline:
        time.sleep(0.2)
    assert (out / _io.LOCK_NAME).exists(), first.stderr.read() if first.poll() is not None else "no lock"
    refused(capsys, ["run", str(tiny), "--out", str(out), "--no-figures", "--quiet"], "being written by another", str(out))
    first.send_signal(signal.SIGTERM)  # and a SIGTERM ends it cleanly too
    _, err = first.communicate(timeout=120)
    assert first.returncode == 128 + signal.SIGTERM, err
    assert not out.exists()


@pytest.mark.slow
@pytest.mark.parametrize("delay", [0.5, 2.0, 4.0, 6.0, 8.0])
def test_ctrl_c_at_any_moment_of_a_real_run(tiny, tmp_path, delay):
    """The console script, interrupted at a spread of moments (imports, tracing, compiling, running, saving)."""
    out = tmp_path / "o"
    env = dict(os.environ, JAXSYNC_CACHE_DIR=str(tmp_path / "cache"))
    p = subprocess.Popen([str(pathlib.Path(sys.executable).parent / "jaxsync"), "run", str(tiny), "--out", str(out)],
                         cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(delay)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode in (0, 130), err
    assert "Traceback" not in err
    if p.returncode == 0:
        assert (out / "summary.json").exists()
    if out.exists():  # interrupted after (or during) the commit: a complete, consistent set; never a part of one
        assert _io.verify_set(out) == []
        assert (out / "summary.json").exists() and not [x for x in os.listdir(out) if x.startswith(".jaxsync") and x != _io.HOLDS_NAME]


def test_duplicate_edges_and_group_names_are_refused(capsys, tmp_path):
    """One line each (issue 26): an edge given twice (it would double its weight silently), and two groups of one
    name (their q_<name> arrays would share one key of trajectory.npz: a group's data lost)."""
    refused(capsys, ["run", "four-robot", "--set", "graph.kind='edges'", "--set", "graph.edges=[[0, 1], [1, 2], [2, 3], [3, 0], [1, 0]]",
                     "--set", "graph.directed=false", "--out", str(tmp_path / "a")], "graph edge [1, 0] is given twice", where=tmp_path)
    refused(capsys, ["run", "ten-robot-concurrent", "--set", "groups.1.name='robots 1-4'", "--out", str(tmp_path / "b")],
            "already the name of groups.0", where=tmp_path)


def test_the_schemas_copies_of_the_builders_names_are_equal():
    """schema.GRAPH_KINDS and schema.INTEGRATORS (so that graph.kind and sim.integrator are checked before JAX)."""
    from jaxsync import graphs
    from jaxsync.scenario import schema

    assert schema.GRAPH_KINDS == tuple(graphs.GRAPH_KINDS) and schema.INTEGRATORS == tuple(sim.INTEGRATORS)
