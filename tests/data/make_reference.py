"""Write reference_trajectories.npz: every shipped scenario through the engine of the commit this runs at.

Run once before the one-engine rewrite (at commit b99605c, the last commit with the old engines:
sim.rollout's fast path, the vmapped rollout_one that sweeps used, extensions.step), under the
test suite's JAX configuration (x64 on, strict promotion).  tests/test_engine_reference.py compares
the new engine with these arrays.  Kept to show how the file was made; it does not run against
the new engine's API.

    python tests/data/make_reference.py
"""
import pathlib

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")

import numpy as np  # noqa: E402

from jaxsync import scenario as S, sim  # noqa: E402

SEEDS = 3
MAX_POINTS = 41  # logged points kept per trajectory (evenly spaced indices)


def main():
    out = {}
    for name in S.list_scenarios():
        sc = S.build(S.load(name, [f"sim.seeds={SEEDS}"]))
        fast = jax.tree_util.tree_map(np.asarray, sim.rollout(sc.network, sc.cfg, sc.x0, sc.dist))
        gen = jax.tree_util.tree_map(np.asarray, jax.jit(jax.vmap(sim.rollout_one, in_axes=(None, None, 0, 0)))(sc.network, sc.cfg, sc.x0, sc.dist))
        T = fast.t.shape[0]
        idx = np.unique(np.linspace(0, T - 1, MAX_POINTS).round().astype(int))
        pre = f"{name}/"
        out[pre + "idx"] = idx
        out[pre + "t"] = fast.t[idx]
        for tag, tr in (("run", fast), ("sweep", gen)):
            for g in range(len(tr.q)):
                out[f"{pre}{tag}/q{g}"] = tr.q[g][:, idx]
                out[f"{pre}{tag}/qd{g}"] = tr.qd[g][:, idx]
            out[f"{pre}{tag}/sync_error"] = tr.sync_error[:, idx]
            out[f"{pre}{tag}/tracking_error"] = tr.tracking_error[:, idx]
            out[f"{pre}{tag}/diverged_at"] = tr.diverged_at
            for k, v in tr.extras.items():
                out[f"{pre}{tag}/extra/{k}"] = v[:, idx]
        print(name, T, {k: v.shape for k, v in out.items() if k.startswith(pre + "run/q0")})
    path = pathlib.Path(__file__).with_name("reference_trajectories.npz")
    np.savez_compressed(path, **out)
    print(path, path.stat().st_size)


if __name__ == "__main__":
    main()
