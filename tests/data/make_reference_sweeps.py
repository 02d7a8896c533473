"""Write reference_sweeps.npz: the results.npz of the reference sweeps, computed by the tree before issue 24.

Run with the tree of commit 3d6e827 (the last commit whose planner built every grid point, whose
chunks gathered their rows in Python and whose metrics were fitted row by row on the host):

    git worktree add /tmp/old 3d6e827
    python tests/data/make_reference_sweeps.py /tmp/old

Each sweep runs as ``jaxsync sweep FILE --processes 1`` of that tree; the file keeps each
results.npz column as ``<sweep>/<column>``.  tests/test_sweep_plan.py runs the same sweeps with
this tree and compares.
"""
import os
import pathlib
import subprocess
import sys
import tempfile

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
# (name, sweep file or shipped name, --set items): the shipped sweep shortened, and sweeps over every
# kind of axis the planner treats differently (gains; initial spread and disturbance; seeds per point;
# a structural axis).
SWEEPS = [
    ("four-robot-k1k2", "four-robot-k1k2", ["seeds=3", "set.sim.duration=3.0"]),
    ("ring-k1k2", str(HERE / "sweeps" / "ring-k1k2.toml"), []),
    ("ring-nocommon", str(HERE / "sweeps" / "ring-nocommon.toml"), []),
    ("ring-spread", str(HERE / "sweeps" / "ring-spread.toml"), []),
    ("ring-count", str(HERE / "sweeps" / "ring-count.toml"), []),
]


def main(tree):
    out = {}
    tmp = pathlib.Path(tempfile.mkdtemp())
    env = dict(os.environ, PYTHONPATH=str(tree), JAXSYNC_CACHE_DIR="off")
    for name, f, sets in SWEEPS:
        cmd = [sys.executable, "-m", "jaxsync.cli", "sweep", f, "--out", str(tmp / name), "--processes", "1", "--no-figures"]
        subprocess.run(cmd + [f"--set={s}" for s in sets], env=env, check=True)
        z = np.load(tmp / name / "results.npz")
        out.update({f"{name}/{k}": z[k] for k in z.files})
    np.savez_compressed(HERE / "reference_sweeps.npz", **out)


if __name__ == "__main__":
    main(sys.argv[1])
