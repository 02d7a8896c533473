"""Every verb's flags: the parser, and the checks of their values that need neither JAX nor the library.

Importing JAX and the library takes seconds; a flag that is refused (unknown, a bad value, a
missing argument) must not wait for them.  So this module imports only the standard library,
the errors module and ``_checks``, and a verb's implementation (``jaxsync/cli/<verb>.py``,
which imports JAX) is loaded by ``Verb`` only once its flags have parsed and passed ``check``.
tests/test_flags.py runs a refused command with ``-X importtime`` to keep it so.

One flag set across the verbs: ``--quiet`` for every verb, ``--set KEY=VALUE`` where a scenario
or sweep file is read, ``--out`` where the verb writes, ``--no-figures`` where it draws.  Every
verb has a description, every flag a help string that shows its default (``Help``).
"""
from __future__ import annotations

import argparse
import contextlib
import difflib
import importlib
import math
import os
import re
import sys

from jaxsync import __version__
from jaxsync.cli import _checks
from jaxsync.errors import JaxsyncError

# Copies of library constants, so that --help and the checks need no library import;
# tests/test_flags.py keeps each equal to its original.
GRAPH_KINDS = ("ring", "chain", "inline", "directed-ring", "complete", "edges")  # graphs.GRAPH_KINDS (tests/test_flags.py)
OBJECTIVES = ("spectral", "rollout")  # jaxsync.tune.OBJECTIVES
LEASE_S = 120.0  # jaxsync.sweep.claims.LEASE_S
JOIN_TIMEOUT_S = 300.0  # jaxsync.cli.setup.JOIN_TIMEOUT_S
LIST_WHAT = ("scenarios", "sweeps", "assets")  # jaxsync.cli.catalog.WHAT
MAX_STEPS = 1_000_000  # tune's optimizer steps: the history holds one record each

EPILOG = """first steps:
  jaxsync list                                    shipped scenarios, sweep files, MJCF assets
  jaxsync run four-robot --out runs/four-robot    the paper's four-robot experiment, with figures
  jaxsync spectrum four-robot                     D1, D2 and which of the paper's conditions hold
  jaxsync VERB --help                             the flags of one verb
docs/scenarios.md documents every scenario key, docs/running.md every output file."""


class Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, like every other bad input
        self.exit(2, f"jaxsync: error: {message} (jaxsync --help for usage)\n")

    def parse_args(self, args=None, namespace=None):
        """argparse's, with a flag it does not know answered with the one the user meant (``flag_hint``)."""
        ns, extras = self.parse_known_args(args, namespace)
        if extras:
            verb = getattr(ns, "verb", None)
            self.error(f"unrecognized arguments: {' '.join(extras)}{flag_hint(verb, extras, self._verb_flags(verb))}")
        return ns

    def _verb_flags(self, verb):
        for action in self._actions:
            if isinstance(action, argparse._SubParsersAction) and verb in action.choices:
                return list(action.choices[verb]._option_string_actions)
        return list(self._option_string_actions)


# The verbs whose input file's keys a guessed flag may name (answered with the --set of that key).
_SET_OF = ("run", "spectrum", "tune", "sweep")


def flag_hint(verb, extras, flags):
    """'; did you mean --out?' or '; set a scenario key with --set sim.seeds=3' for the first unknown flag of ``extras``.

    The verb's own flags first (a close spelling), then the keys of its input: a scenario key of
    that name (run, spectrum, tune: ``--seeds 3`` → ``--set sim.seeds=3``), or a sweep file's key
    (``--seeds 3`` → ``--set seeds=3``; a scenario key there is ``set.KEY``).  The schema is read
    only here, on the way to the error: still before JAX.
    """
    i = next((j for j, x in enumerate(extras) if x.startswith("--") and len(x) > 2), None)
    if i is None:
        return ""
    name, eq, value = extras[i][2:].partition("=")
    if not eq:
        value = extras[i + 1] if i + 1 < len(extras) and not extras[i + 1].startswith("-") else "VALUE"
    near = difflib.get_close_matches("--" + name, [f for f in flags if f.startswith("--")], n=1, cutoff=0.75)
    if near:
        return f"; did you mean {near[0]}?"
    if verb not in _SET_OF:
        return ""
    schema = importlib.import_module("jaxsync.scenario.schema")
    key = name.replace("-", "_")
    paths = schema.key_paths()
    found = [p for p in paths if p == key or p.rpartition(".")[2] == key]
    if verb == "sweep":
        tops = [k for k in importlib.import_module("jaxsync.sweep.spec").TOP_KEYS if k not in ("set", "axes", "plot")]
        if key in tops:
            return f"; a sweep file's key is set with --set {key}={value}"
        found = [f"set.{p}" for p in found]
    if len(found) != 1:
        return ""
    whose = "the sweep's base scenario" if verb == "sweep" else "a scenario"
    return f"; {whose} key is set with --set {found[0]}={value}"


class Help(argparse.HelpFormatter):
    """A verb's help: a flag's help ends with its default, unless it has none or names it itself."""

    def _get_help_string(self, action):
        text, d = action.help or "", action.default
        unset = d is None or d is False or d == argparse.SUPPRESS
        if action.option_strings and not unset and "default" not in text:
            text += " (default: %(default)s)"
        return text


class Verb:
    """``args.func``: the ``main`` of module ``module`` (a verb's implementation), imported on the first call."""

    def __init__(self, module):
        self.__module__, self.__qualname__, self.__name__ = module, "main", "main"

    def __call__(self, args):
        importlib.import_module("jaxsync.cli._input").read(args)  # the input file, checked before JAX loads
        importlib.import_module("jaxsync.cli._early").start(args)  # run: the backends start while the verb imports
        return importlib.import_module(self.__module__).main(args)

    def __repr__(self):
        return f"<main of {self.__module__}, imported when called>"


class _Version(argparse.Action):
    """--version: the versions of jax, jaxlib, MuJoCo and NumPy, read from their metadata when asked."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings, dest, nargs=0, default=default, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        v = importlib.import_module("jaxsync._records").versions()
        libs = ", ".join(f"{k} {v[k]}" for k in ("jax", "jaxlib", "mujoco", "numpy") if v.get(k))
        print(f"jaxsync {__version__} ({libs}; python {sys.version.split()[0]})")
        parser.exit()


# --------------------------------------------------------------------------- the flags every verb shares


def _verb(sub, name, help, description, check=None):
    p = sub.add_parser(name, help=help, description=description, formatter_class=Help)
    p.set_defaults(func=Verb(f"jaxsync.cli.{'catalog' if name == 'list' else name}"), check=check)
    return p


def _quiet(p):
    p.add_argument("--quiet", action="store_true",
                   help="no progress lines on stderr; warnings, errors and the results are still printed")


def _set(p, what="a dotted scenario key with a TOML value", example=""):
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help=f"override {what} (repeatable{', e.g. ' + example if example else ''})")


def _no_figures(p, what):
    p.add_argument("--no-figures", action="store_true", help=f"skip {what}")


def build_parser():
    parser = Parser(prog="jaxsync", description="Synchronization of Lagrangian robot networks (Chung & Slotine 2009).",
                    epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action=_Version, help="show the versions of jaxsync, JAX, MuJoCo and NumPy and exit")
    sub = parser.add_subparsers(dest="verb", metavar="VERB", parser_class=Parser)
    for add in (_run, _spectrum, _tune, _sweep, _list):
        add(sub)
    return parser


def check(args):
    """The checks of the verb's flag values that need no library: a JaxsyncError (one line) for the first bad one."""
    if getattr(args, "check", None) is not None:
        args.check(args)


@contextlib.contextmanager
def quiet(on):
    """``--quiet``: while the verb runs, stderr lets through only jaxsync's messages and Python's warnings.

    The progress lines are the library's (``_console.Progress``); the results go to stdout and the
    files, and stay.  Filtering the stream keeps a display flag out of everything the verb computes
    (a run's program depends on nothing of it).
    """
    if not on:
        yield
        return
    real = sys.stderr
    sys.stderr = messages = _Messages(real)
    try:
        yield
    finally:
        messages.close()
        sys.stderr = real


class _Messages:
    """A text stream over ``stream`` that keeps the lines of ``KEEP`` (whole lines; '\\r' ends one too)."""

    KEEP = re.compile(r"jaxsync: |\S.*:[0-9]+: \w*Warning: ")  # jaxsync: warning/error …; file.py:12: UserWarning: …

    def __init__(self, stream):
        self._stream, self._part = stream, ""

    def write(self, text):
        *lines, self._part = re.split(r"[\r\n]", self._part + text)
        for line in lines:
            if self.KEEP.match(line):
                self._stream.write(line + "\n")
        return len(text)

    def flush(self):
        self._stream.flush()

    def isatty(self):  # a progress line drawn for a terminal would be rewritten in place: there is none
        return False

    def close(self):
        if self._part and self.KEEP.match(self._part):
            self._stream.write(self._part + "\n")
        self._part = ""
        self.flush()

    def __getattr__(self, name):  # encoding, errors, fileno, …: the real stream's
        return getattr(self._stream, name)


# --------------------------------------------------------------------------- the verbs


def _run(sub):
    p = _verb(sub, "run", "simulate a scenario for all its seeds; write summary.json, trajectory.npz, figures",
              "Simulate a scenario for all its Monte-Carlo seeds, print the fitted and the theory's rates, and write "
              "summary.json, trajectory.npz and the PNG figures to --out.", check=_check_run)
    p.add_argument("scenario", help="a shipped scenario name (jaxsync list) or a .toml path")
    _set(p)
    p.add_argument("--out", required=True, help="output directory")
    _no_figures(p, "the PNG figures")
    p.add_argument("--trajectory-seeds", type=int, default=None, metavar="N",
                   help="trajectory.npz keeps q, qd of the first N seeds only (every seed's errors stay; default: every seed)")
    p.add_argument("--compress", action="store_true",
                   help="zlib-compress trajectory.npz: smaller where states repeat, at ~35 MB/s of one core "
                        "(sampled states barely shrink: docs/running.md)")
    _quiet(p)


def _check_run(args):
    _checks.integer(args.trajectory_seeds, "--trajectory-seeds", lo=0)


def _spectrum(sub):
    p = _verb(sub, "spectrum", "D1, D2 and which of the paper's conditions hold, as JSON",
              "D1 (tracking), D2 (synchronization) and which of the paper's conditions hold, printed as JSON: of a "
              "scenario's network, or of a graph given by --graph, --p, --k1 and --k2.", check=_check_spectrum)
    p.add_argument("scenario", nargs="?", help="a shipped scenario name or a .toml path")
    _set(p, "a dotted key of the SCENARIO with a TOML value")
    p.add_argument("--graph", help=f"graph kind ({', '.join(GRAPH_KINDS)}) instead of a scenario; "
                                   "computed in float64")
    p.add_argument("--p", type=int, help="number of robots")
    p.add_argument("--k1", help="K1: a number or a JSON list per joint")
    p.add_argument("--k2", help="K2: a number or a JSON list per joint")
    p.add_argument("--edges", help="JSON list of [i, j] pairs for --graph edges")
    p.add_argument("--out", help="also write the JSON to this file")
    _quiet(p)


def _check_spectrum(args):
    graph_flags = [f"--{n}" for n in ("graph", "p", "k1", "k2", "edges") if getattr(args, n) is not None]
    if args.scenario:
        if graph_flags:
            raise JaxsyncError(f"spectrum takes a SCENARIO or --graph/--p/--k1/--k2, not both; got {args.scenario!r} "
                               f"and {', '.join(graph_flags)}")
        return
    if args.set:
        raise JaxsyncError("--set changes a SCENARIO's keys; give a SCENARIO, or use --graph/--p/--k1/--k2")
    if args.graph is None or args.p is None or args.k1 is None or args.k2 is None:
        raise JaxsyncError("spectrum needs a SCENARIO, or all of --graph, --p, --k1, --k2")
    if args.graph not in GRAPH_KINDS:
        raise JaxsyncError(f"--graph {args.graph!r}{_near(args.graph, GRAPH_KINDS)}: expected one of {', '.join(GRAPH_KINDS)}")
    _checks.integer(args.p, "--p", lo=1 if args.graph == "edges" else 2)
    k1 = _checks.numbers(args.k1, "--k1")
    k2 = _checks.numbers(args.k2, "--k2", allow_zero=True)
    n1, n2 = (len(k) if isinstance(k, list) else 1 for k in (k1, k2))
    if n1 != n2 and n1 != 1 and n2 != 1:
        raise JaxsyncError(f"--k1 and --k2 must have the same number of joints; got {n1} and {n2}")
    if args.edges is not None and args.graph != "edges":
        raise JaxsyncError(f"--edges is for --graph edges; got --graph {args.graph}")
    if args.graph == "edges" and args.edges is None:
        raise JaxsyncError("--graph edges needs --edges, a JSON list of [i, j] pairs")
    if args.edges is not None:
        _checks.edge_pairs(args.edges, "--edges")


def _near(word, choices):
    """' (did you mean 'ring'?)' for a mistyped choice, or ''."""
    found = difflib.get_close_matches(str(word), list(choices), n=1, cutoff=0.6)
    return f" (did you mean {found[0]!r}?)" if found else ""


def _tune(sub):
    p = _verb(sub, "tune", "design gains by gradient (spectral separation or Monte-Carlo rollout cost)",
              "Design a scenario's gains (and optionally its edge weights) by gradient: 'spectral' maximizes the "
              "separation min D2 / max D1, 'rollout' minimizes the Monte-Carlo cost of simulated runs. Writes "
              "tuned.toml, history.json and tune.png to --out and prints the summary as JSON.", check=_check_tune)
    p.add_argument("scenario", help="a shipped scenario name (e.g. four-robot) or a .toml path")
    p.add_argument("--objective", default="spectral", metavar="|".join(OBJECTIVES),
                   help="spectral (maximize min D2 / max D1) or rollout (minimize the Monte-Carlo cost)")
    _set(p, "a dotted scenario key first")
    p.add_argument("--out", required=True, help="output directory: tuned.toml, history.json, tune.png")
    p.add_argument("--steps", type=int, default=None, help="optimizer steps (default: spectral 300, 1000 with --tune-edges; rollout 60)")
    p.add_argument("--lr", type=float, default=None, help="Adam learning rate (default 0.3 spectral, on the box's projected coordinates, decaying geometrically to 1 %% of it over the steps; 0.1 rollout, on the logits)")
    p.add_argument("--d1-min", type=float, default=1.0, help="required minimum tracking gain D1 = K1 − c K2 (default 1)")
    p.add_argument("--k-max", default="10", help="upper bound on K1 and K2: a number or a JSON list per joint (default 10)")
    p.add_argument("--lam-max", default="10", help="upper bound on Λ (rollout design): a number or a JSON list per joint (default 10)")
    p.add_argument("--tune-edges", action="store_true", help="also design the weight of every edge of the graph (0 < w ≤ --w-max)")
    p.add_argument("--w-max", type=float, default=2.0, help="upper bound on designed edge weights (default 2)")
    p.add_argument("--temperature", type=float, default=0.01, help="spectral soft-min temperature, relative to k-max and d1-min (default 0.01)")
    p.add_argument("--seeds", type=int, default=8, help="rollout: training seeds (default 8)")
    p.add_argument("--held-out", type=int, default=16, help="rollout: held-out seeds for the final comparison (default 16)")
    p.add_argument("--horizon", type=float, default=None, help="rollout horizon in seconds (default: the scenario's duration)")
    p.add_argument("--chunk", type=int, default=50, help="rollout: steps per checkpointed chunk (default 50)")
    p.add_argument("--truncate", type=int, default=0, help="rollout: truncated back-propagation window in steps, a multiple of --chunk (default 0: full)")
    p.add_argument("--clip", type=float, default=1.0, help="rollout: clip the global gradient norm (default 1; 0: off)")
    p.add_argument("--w-sync", type=float, default=1.0, help="rollout cost weight on ‖V_syncᵀ q‖² (default 1)")
    p.add_argument("--w-track", type=float, default=1.0, help="rollout cost weight on ‖q − q_d‖² (default 1)")
    p.add_argument("--w-effort", type=float, default=1e-4, help="rollout cost weight on ‖τ‖² (default 1e-4)")
    p.add_argument("--w-saturation", type=float, default=1.0,
                   help="rollout, with torque limits: weight of the torque-margin penalty Σ e², e the law's τ beyond "
                        "--torque-margin × its limit as a fraction of the limit (default 1; docs/tune.md)")
    p.add_argument("--torque-budget", type=float, default=None,
                   help="spectral, with torque limits: the fraction of each joint's limit the feedback torque may use at the "
                        "start; bounds K per joint by a conservative estimate over the initial spread (docs/tune.md)")
    p.add_argument("--torque-margin", type=float, default=1.0,
                   help="rollout, with torque limits: the fraction of each limit the law's τ may use before the penalty (default 1)")
    _no_figures(p, "tune.png")
    _quiet(p)


def _check_tune(args):
    if args.objective not in OBJECTIVES:
        raise JaxsyncError(f"--objective {args.objective!r}{_near(args.objective, OBJECTIVES)}: expected one of {', '.join(OBJECTIVES)}")
    _checks.integer(args.steps, "--steps", hi=MAX_STEPS)
    for name in ("seeds", "held_out", "chunk"):
        _checks.integer(getattr(args, name), _checks.flag_name(name))
    if args.truncate < 0 or (args.truncate and args.truncate % args.chunk):
        raise JaxsyncError(f"--truncate must be 0 or a positive multiple of --chunk = {args.chunk}; got {args.truncate}")
    for name in ("lr", "temperature", "horizon", "w_max"):
        v = getattr(args, name)
        if v is not None and (not math.isfinite(v) or v <= 0):
            raise JaxsyncError(f"{_checks.flag_name(name)} must be a positive number; got {v}")
    if args.torque_budget is not None and (not math.isfinite(args.torque_budget) or args.torque_budget <= 0):
        raise JaxsyncError(f"--torque-budget must be a positive number (a fraction of each torque limit); got {args.torque_budget}")
    if not math.isfinite(args.torque_margin) or args.torque_margin <= 0:
        raise JaxsyncError(f"--torque-margin must be a positive number (a fraction of each torque limit); got {args.torque_margin}")
    for name in ("w_sync", "w_track", "w_effort", "w_saturation", "clip"):
        v = getattr(args, name)
        if not math.isfinite(v) or v < 0:
            raise JaxsyncError(f"{_checks.flag_name(name)} must be a non-negative number; got {v}")
    if not math.isfinite(args.d1_min) or args.d1_min <= 0:
        raise JaxsyncError(f"--d1-min must be a positive number (the required tracking gain D1); got {args.d1_min}")
    _checks.numbers(args.k_max, "--k-max")
    _checks.numbers(args.lam_max, "--lam-max")


def _sweep(sub):
    p = _verb(sub, "sweep", "grid of scenario keys × seeds, chunked, resumable, on every core/device, across hosts",
              "Run a sweep file: a grid over scenario keys × Monte-Carlo seeds. Results go to DIR in chunks written "
              "atomically; rerunning the same command resumes. Workers claim chunks from DIR, so several hosts sharing "
              "DIR on a network file system run one sweep together.", check=_check_sweep)
    p.add_argument("sweep_file", help="a sweep TOML file or a shipped sweep's name (jaxsync list sweeps); the keys: README: 'Sweep files'")
    p.add_argument("--out", required=True, help="output folder (chunks, results.npz/.csv, summary, heat maps)")
    p.add_argument("--processes", default="auto",
                   help="worker processes of this command: 'auto' (default) = one per CPU core, or one per accelerator; "
                        "1 = compute in this process")
    _set(p, "a key of the sweep file with a TOML value", "--set seeds=1024 --set chunk=4096")
    _no_figures(p, "the heat-map PNGs")
    _quiet(p)
    g = p.add_argument_group(
        "sweeps across hosts",
        "Start the same command on every host, with one --out folder on a shared file system. By hand, give each "
        "host the three flags below; under SLURM (srun) or Open MPI (mpirun) leave them out: jax.distributed "
        "detects the job. Each host uses all its local cores or accelerators (--processes auto); chunks are claimed "
        "from DIR, so fast hosts take more, a lost host's chunk is taken over, and one process writes the results.")
    g.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                   help="address of process 0's host and a free port there, the same on every host "
                        "(jax.distributed's coordination service, used while the processes join)")
    g.add_argument("--num-processes", default=None, metavar="N",
                   help=f"processes in the job (one per host), at most {_checks.MAX_JOB_PROCESSES}")
    g.add_argument("--process-id", default=None, metavar="I", help="this process's index, 0 … N-1")
    g.add_argument("--cluster", default="auto", metavar="METHOD",
                   help="'auto' (default): join the SLURM or Open MPI job jax.distributed detects; 'none': ignore it "
                        "and run on this host alone; or a jax.distributed cluster_detection_method (e.g. mpi4py, k8s)")
    g.add_argument("--lease", default=LEASE_S, metavar="SECONDS",
                   help=f"a worker on another host whose heartbeat is older than this counts as lost, and its chunk "
                        f"is computed by another ({_checks.LEASE_MIN_S:g} … {_checks.LEASE_MAX_S:g}, default "
                        f"{LEASE_S:g}; keep it above the NFS attribute cache time)")
    g.add_argument("--join-timeout", default=JOIN_TIMEOUT_S, metavar="SECONDS",
                   help=f"how long a process waits for the others to join before it gives up, with one line naming the "
                        f"likely cause (a process not started, a wrong address, process counts that differ; "
                        f"{_checks.LEASE_MIN_S:g} … {_checks.LEASE_MAX_S:g}, default {JOIN_TIMEOUT_S:g})")
    # Set by a sweep's process for the workers it starts; --schedule stripe is kept to measure against.
    p.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    p.add_argument("--local-devices", default=None, help=argparse.SUPPRESS)
    p.add_argument("--schedule", default="claims", help=argparse.SUPPRESS)


def _check_sweep(args):
    """The flags' values; the scheduler's variables and --cluster are read by the verb (jax.distributed knows them)."""
    if args.worker is not None:  # set by a sweep's process for the workers it starts, with the lease it runs
        args.lease = _checks.seconds(args.lease, "--lease", lo=0.0, hi=math.inf)  # (sweep.run's, a library's too)
        return
    args.lease = _checks.seconds(args.lease, "--lease")
    args.join_timeout = _checks.seconds(args.join_timeout, "--join-timeout")
    if args.processes != "auto":
        n = _checks.processes(args.processes)
        most = max(64, 4 * (os.cpu_count() or 1))
        if n > most:
            raise JaxsyncError(f"--processes {n}: this machine would start {n} workers; at most {most} here "
                               "(one per CPU core or accelerator is what helps)")
    _checks.job_flags(args.coordinator, args.num_processes, args.process_id)


def _list(sub):
    p = _verb(sub, "list", "the shipped scenarios, sweep files and MJCF assets, one line each",
              "List what ships with jaxsync: scenarios (jaxsync run NAME), sweep files (jaxsync sweep NAME) and MJCF "
              "assets (robot.file = \"NAME\").")
    p.add_argument("what", nargs="?", choices=LIST_WHAT, help="only this kind (default: all three)")
    p.add_argument("--markdown", action="store_true", help="as Markdown tables (the README's table of scenarios: list scenarios --markdown)")
    _quiet(p)
