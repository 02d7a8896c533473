"""An independent per-seed simulator of the plain law, written as the paper prints it.

Per seed and robot: τ_i = M q̈_r + C q̇_r + g − K1 s_i + K2 P Σ_j W_ij s_j (control.sync_torque, one
robot at a time) plus the disturbance, then q̈_i = M⁻¹(τ_i − C q̇_i − g) (the robot's own
forward dynamics), integrated by a hand-written RK4 or semi-implicit Euler.  No joint-major
layout, no closed-loop shortcut, no shared integrator: tests compare the engine with it.
"""
import jax
import jax.numpy as jnp

from jaxsync.control import composite, sync_torque


def _accel(network, t, q, qd, dist):
    q_des, qd_des, qdd_des = network.reference(t)
    out = []
    for g, group in enumerate(network.groups):
        p = group.p
        W = group.graph.at(t)
        qr_d, qr_dd, s = composite(q[g], qd[g], q_des, qd_des, qdd_des, group.gains.lam)
        rows = []
        for i in range(p):
            robot = jax.tree_util.tree_map(lambda a: a[i], group.robots)
            u = group.gains.k2 * group.gains.mask * sum(W[i, j] * s[j] for j in range(p))
            tau = sync_torque(robot, group.gains, q[g][i], qd[g][i], qr_d[i], qr_dd[i], s[i], u)
            if dist is not None and dist[g] is not None:
                tau = tau + dist[g](t)[i]
            rows.append(robot.forward_dynamics(q[g][i], qd[g][i], tau))
        out.append(jnp.stack(rows))
    return tuple(out)


def rollout(network, cfg, x0, dist=None):
    """States (B, steps + 1, p, n) per group, every step logged."""
    dt = cfg.dt

    def one(q0, qd0, d):
        def body(carry, k):
            q, qd = carry
            t = k.astype(dt.dtype) * dt
            if cfg.integrator == "semi-implicit-euler":
                a = _accel(network, t, q, qd, d)
                qd = tuple(v + dt * x for v, x in zip(qd, a))
                q = tuple(x + dt * v for x, v in zip(q, qd))
            else:
                f = lambda tt, qq, vv: (vv, _accel(network, tt, qq, vv, d))
                add = lambda a, h, b: tuple(x + h * y for x, y in zip(a, b))
                k1 = f(t, q, qd)
                k2 = f(t + dt / 2, add(q, dt / 2, k1[0]), add(qd, dt / 2, k1[1]))
                k3 = f(t + dt / 2, add(q, dt / 2, k2[0]), add(qd, dt / 2, k2[1]))
                k4 = f(t + dt, add(q, dt, k3[0]), add(qd, dt, k3[1]))
                w = lambda i: tuple((a + 2 * b + 2 * c + e) * (dt / 6) for a, b, c, e in zip(k1[i], k2[i], k3[i], k4[i]))
                q, qd = add(q, 1.0, w(0)), add(qd, 1.0, w(1))
            return (q, qd), (q, qd)

        _, (qs, qds) = jax.lax.scan(body, (q0, qd0), jnp.arange(cfg.steps, dtype=jnp.int32))
        cat = lambda a, b: jnp.concatenate([a[None], b])
        return tuple(cat(a, b) for a, b in zip(q0, qs)), tuple(cat(a, b) for a, b in zip(qd0, qds))

    return jax.jit(jax.vmap(one))(x0.q, x0.qd, dist)
