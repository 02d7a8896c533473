"""Write reference_costs.json: tune's Monte-Carlo rollout cost of every plain shipped scenario.

Run at commit b99605c (the old engines: tune.cost_one scanned sim._step), under the test suite's
JAX configuration, with the scenario's own gains, 3 seeds and weights (1, 1, 1e-4), its chunk
of 50 steps over at most 400 steps.  tests/test_engine_reference.py compares the new engine.

    python tests/data/make_reference_cost.py
"""
import json
import pathlib

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")

import jax.numpy as jnp  # noqa: E402

from jaxsync import scenario as S, tune as T  # noqa: E402
from jaxsync._tree import replace  # noqa: E402


def main():
    out = {}
    for name in S.list_scenarios():
        sc = S.build(S.load(name, ["sim.seeds=3"]))
        if any(g.ext is not None for g in sc.network.groups) or "mjx" in name:
            continue
        steps = min(400, (sc.cfg.steps // 50) * 50)
        cfg = replace(sc.cfg, steps=steps)
        w = T.CostWeights(sync=jnp.asarray(1.0, sc.dtype), track=jnp.asarray(1.0, sc.dtype), effort=jnp.asarray(1e-4, sc.dtype))
        c = jax.jit(lambda n, x, d: T.gains_cost(n, cfg, x, d, w, chunk=50))(sc.network, sc.x0, sc.dist)
        out[name] = {"steps": steps, "cost": float(c)}
        print(name, out[name], flush=True)
    path = pathlib.Path(__file__).with_name("reference_costs.json")
    path.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
