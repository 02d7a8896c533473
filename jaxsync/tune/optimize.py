"""The optimizer both designs run: Adam after global-norm gradient clipping, one jitted step,
and a history of every iterate (objective, gradient norm, gains and spectra).

The spectral design decays the learning rate geometrically to ``LR_DECAY`` of its start and lowers
the soft minimum's temperature geometrically to ``TEMPERATURE_DECAY`` of its start over the steps
(continuation: the soft objective tends to the plain min D2 / max D1 the command reports).  Measured
against the closed-form optima with designed edge weights (rings, complete graphs, stars, p = 3 … 8;
tests/test_tune.py): within 0.28 % at the default 300 steps, where a constant rate and temperature
stopped 1.0–1.4 % below (issue 25).
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxsync.errors import JaxsyncError
from jaxsync.tune.box import gains_from_theta, project
from jaxsync.tune.spectral import separation, spectra

if TYPE_CHECKING:
    from collections.abc import Callable, Sequence

    from jaxsync._console import Progress
    from jaxsync.tune.box import GainBox, Theta


def make_step(loss_fn: Callable[..., jax.Array | float], optimizer: optax.GradientTransformation,
              project: Callable[[Any], Any] | None = None,
              value_and_grad: Callable[..., tuple[jax.Array, Any]] | None = None) -> Callable[..., tuple[Any, Any, jax.Array, jax.Array]]:
    """A jitted optimizer step (θ, opt_state, *data) → (θ', opt_state', loss, grad_norm).

    ``loss_fn(θ, *data)`` is minimized; every input is an array pytree, so a step traces once.
    ``project``: applied to θ' after the update (projected gain boxes: box.project).
    ``value_and_grad(θ, *data)`` → (loss, gradient in θ): how to differentiate it (default
    ``jax.value_and_grad(loss_fn)``; the rollout objective's forward mode: rollout.rollout_value_and_grad).
    """
    vg = jax.value_and_grad(loss_fn) if value_and_grad is None else value_and_grad

    def step(theta, opt_state, *data):
        loss, g = vg(theta, *data)
        with jax.numpy_dtype_promotion("standard"):  # optax mixes its int32 step count with floats
            updates, opt_state = optimizer.update(g, opt_state, theta)
        theta = optax.apply_updates(theta, updates)
        return (theta if project is None else project(theta)), opt_state, loss, optax.tree.norm(g)

    return jax.jit(step)


LR_DECAY = 0.01  # the spectral design's last learning rate, relative to its first
TEMPERATURE_DECAY = 0.01  # its last temperature, relative to --temperature


def temperature_schedule(temperature: float, steps: int, decay: float = TEMPERATURE_DECAY) -> np.ndarray:
    """The soft minimum's temperature at each of steps + 1 evaluations: geometric from ``temperature`` to decay × it."""
    return temperature * decay ** (np.arange(steps + 1) / max(steps, 1))


def make_optimizer(lr: float, clip: float, lr_end: float | None = None, steps: int | None = None) -> optax.GradientTransformation:
    """Adam after global-norm gradient clipping (clip ≤ 0: no clipping); with ``lr_end`` the rate decays
    geometrically from ``lr`` to ``lr_end`` over ``steps`` steps (then required)."""
    rate = lr if lr_end is None else optax.exponential_decay(lr, transition_steps=max(steps, 1), decay_rate=lr_end / lr)  # type: ignore[type-var]  # steps given with lr_end
    parts = ([optax.clip_by_global_norm(clip)] if clip and clip > 0 else []) + [optax.adam(rate)]
    return optax.chain(*parts)


def _spectra_of(theta, boxes, Ws):
    """Per group: (k1, k2, lam, D1, D2, designed edge weights or None) of an iterate."""
    out = []
    for th, box, W in zip(theta, boxes, Ws):
        k1, k2, lam, Wt = gains_from_theta(th, box, W)
        D1, D2 = spectra(Wt, k1, k2)
        w = Wt[0][tuple(np.asarray(box.edges, np.int32).T)] if box.edges else None
        out.append((k1, k2, lam, D1, D2, w))
    return out


def _record(arrays):
    out = []
    for k1, k2, lam, D1, D2, w in arrays:
        f = lambda x: np.asarray(x, np.float64).tolist()
        rec = dict(k1=f(k1), k2=f(k2), lam=f(lam), D1=f(D1), D2=f(D2), ratio=separation(D1, D2))
        if w is not None:
            rec["weights"] = f(w)
        out.append(rec)
    return out


def iterate_record(theta: Sequence[Theta], boxes: Sequence[GainBox], Ws: Sequence[jax.Array]) -> list[dict[str, Any]]:
    """Per group, an iterate's record as its history entry holds it (k1, k2, lam, D1, D2, ratio[, weights])."""
    return _record(jax.jit(lambda th: _spectra_of(th, boxes, Ws))(tuple(theta)))


def optimize(loss_fn: Callable[..., jax.Array | float], theta0: tuple[Theta, ...], data: tuple, boxes: Sequence[GainBox],
             Ws: Sequence[jax.Array], steps: int = 200, lr: float = 0.05, clip: float = 1.0, progress: Progress | None = None,
             sign: float = 1.0, lr_end: float | None = None, schedule: Sequence[float] | np.ndarray | None = None,
             value_and_grad: Callable[..., tuple[jax.Array, Any]] | None = None,
             final_value: Callable[[Any], float] | None = None) -> tuple[Any, list[dict[str, Any]]]:
    """Run ``steps`` optimizer steps of loss_fn(θ, *data); returns (θ_final, history list).

    ``theta0``: per group θ (box.gains_from_theta), θ_final alike; ``data``: loss_fn's arguments after
    θ; ``boxes``, ``Ws`` (S, p, p): per group, for the record.  Each history entry holds the iterate's
    objective (sign · loss), gradient norm, gains and spectra (D1, D2, hard ratio per group); entry 0
    is the start.  ``lr_end``: decay the rate
    to it (make_optimizer); ``schedule`` (steps + 1 values): step k evaluates loss_fn(θ, *data, schedule[k])
    (the spectral design's temperature), recorded as ``schedule`` in its history entry.
    ``value_and_grad``: make_step's.  ``final_value(θ)``: the loss of the final iterate (default
    loss_fn(θ_final, *data) jitted; the rollout design passes the program it evaluates the held-out
    seeds with, so that no further program is compiled).
    """
    opt = make_optimizer(lr, clip, lr_end, steps)
    step = make_step(loss_fn, opt, (lambda th: project(th, boxes)) if any(b.projected for b in boxes) else None, value_and_grad)
    final_loss = jax.jit(loss_fn) if final_value is None else (lambda th, *_: final_value(th))
    if schedule is not None:
        values = [jnp.asarray(v) for v in np.asarray(schedule, np.float64)]
        extra = lambda it: (values[it].astype(jax.tree_util.tree_leaves(theta0)[0].dtype),)
    else:
        extra = lambda it: ()
    describe = jax.jit(lambda th: _spectra_of(th, boxes, Ws))
    theta, opt_state = theta0, opt.init(theta0)
    history = []
    if progress is not None:
        progress.phase("compiling the optimizer step")
    for it in range(steps + 1):
        if it < steps:
            new_theta, new_state, loss, gnorm = step(theta, opt_state, *data, *extra(it))
        else:
            loss, gnorm = final_loss(theta, *data, *extra(it)), jnp.asarray(jnp.nan)
        history.append(dict(step=it, objective=float(sign * loss), grad_norm=float(gnorm), groups=_record(describe(theta)),
                            **({"schedule": float(schedule[it])} if schedule is not None else {})))
        if not np.isfinite(float(loss)):
            raise JaxsyncError(f"tune: the objective became {float(loss)} at step {it}; lower --lr or --k-max, or shorten --horizon")
        if it < steps:
            theta, opt_state = new_theta, new_state
        if progress is not None:
            ratio = min(g["ratio"] for g in history[-1]["groups"])
            what = "soft objective" if sign < 0 else "cost"
            progress.update(it, f"min D2/max D1 = {ratio:.4g}, {what} = {sign * float(loss):.5g}")
    return theta, history
