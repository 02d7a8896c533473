"""Write digraph_optima.json: the optimum of the spectral design with designed edge weights on random digraphs,
found by a global search (scipy's differential evolution, polished by Nelder-Mead) that shares no code with jaxsync.

    python tests/data/make_digraph_optima.py        # minutes: p = 8 takes the longest

The feasible set is the one ``jaxsync tune --objective spectral --tune-edges`` designs in (jaxsync/tune/box.py,
written out here from its definition): edge weights w ≥ 0 on the graph's edges, self-loops r_max − r_i that give
every row of W the sum r_max, 0 < K2 and K1 ≤ k_max, K1 − c K2 ≥ d1_min with c the largest absolute row sum of
W_sym = (W + Wᵀ)/2.  For fixed weights the ratio min D2 / max D1 = (K1 − μ K2) / (K1 − r K2), with μ the largest
eigenvalue of W_sym on the complement of [1] and r the common row sum, depends on K2 / K1 alone and grows with it
when μ < r: its maximum is at K1 = k_max, K2 = min(k_max, (k_max − d1_min) / c) (else 1, as K2 → 0).  What remains
is a search over the weights (scale-free: log-weights in [−6, 0]).
"""
import json
import pathlib

import numpy as np
import scipy.optimize as so

HERE = pathlib.Path(__file__).resolve().parent
K_MAX, D1_MIN = 10.0, 1.0


def random_digraph(p, seed):
    """Edges i → j with probability 0.4 plus the cycle i → i + 1 (strongly connected)."""
    rng = np.random.default_rng(seed)
    A = (rng.random((p, p)) < 0.4).astype(float)
    np.fill_diagonal(A, 0.0)
    A[np.arange(p), (np.arange(p) + 1) % p] = 1.0
    return A


def ratio(A, w):
    """min D2 / max D1 at the best gains of the box for edge weights w (A's nonzero entries, row-major order)."""
    p = A.shape[0]
    W = np.zeros((p, p))
    W[A != 0] = w
    r = W.sum(axis=1)
    W = W + np.diag(r.max() - r)
    Ws = 0.5 * (W + W.T)
    c = np.abs(Ws).sum(axis=1).max()
    Q = np.linalg.qr(np.column_stack([np.ones(p), np.eye(p)[:, : p - 1]]))[0][:, 1:]  # a basis of [1]'s complement
    mu = np.linalg.eigvalsh(Q.T @ Ws @ Q).max()
    k2 = min(K_MAX, (K_MAX - D1_MIN) / c)
    return max((K_MAX - k2 * mu) / (K_MAX - k2 * r.max()), 1.0)


def optimum(A):
    E = int((A != 0).sum())
    f = lambda z: -ratio(A, np.exp(z))
    best = None
    for seed in (0, 1):
        z = so.differential_evolution(f, [(-6.0, 0.0)] * E, seed=seed, tol=1e-12, maxiter=2000, popsize=20, polish=False).x
        for _ in range(3):
            z = so.minimize(f, z, method="Nelder-Mead", options=dict(maxiter=40000, xatol=1e-11, fatol=1e-14, adaptive=True)).x
        if best is None or f(z) < f(best):
            best = z
    return -f(best), np.exp(best - best.max())


if __name__ == "__main__":
    out = []
    for p in range(3, 9):
        for seed in (0, 1):
            A = random_digraph(p, seed)
            value, w = optimum(A)
            out.append(dict(p=p, seed=seed, adjacency=A.astype(int).tolist(), optimum=value, weights=w.tolist()))
            print(p, seed, value, flush=True)
    (HERE / "digraph_optima.json").write_text(json.dumps(out, indent=1) + "\n")
