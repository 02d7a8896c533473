"""The extension protocol: what one of the paper's variants contributes to a group's closed loop.

Every variant of the synchronization law — another law (PD or velocity coupling, adaptation),
delayed coupling, fast inhibition, references from a group above — is one pytree dataclass
subclassing ``Part``, in its own module, registered once in ``control.extension``.  The engine
(jaxsync.sim.engine) and the closed loop (control.laws.group_accel) loop over a group's parts
and call these hooks; neither names a variant.  In the spirit of optax's ``init``/``update``
pairs: a part's controller state is created by ``init`` and carried by the engine in
``sim.Ctrl.states[part.key]``, either integrated with the robots (``integrated = True``: its
derivative comes from ``state_dot`` or, for a law, from ``accel``) or held through a step and
advanced by ``on_step`` at each step's start t_k.

Shapes on the engine's joint-major layout: q, q̇, s (n, p, B); a part's state leaves
(*lead, n, p, B) for a per-seed state whose user layout is (B, *lead, p, n) (sim._layout moves
it), or () for one value shared by every seed (a step counter).  Every hook has a default that
leaves the loop unchanged, so a part overrides only what it changes.
"""
from __future__ import annotations

from typing import Any, Callable, ClassVar, Optional

import jax

Array = jax.Array
Ref = tuple  # (q_d, q̇_d, q̈_d), each broadcasting against (n, p, B)


class Part:
    """One extension of a group's law (a base class: subclasses are pytree dataclasses)."""

    key: ClassVar[str] = ""  # scenario key; its slot in sim.Ctrl.states
    integrated: ClassVar[bool] = False  # its state is integrated with (q, q̇) (else held through a step)
    law: ClassVar[Optional[str]] = None  # the law's name, for a part that replaces the sync law's closed loop

    # --- layout and structure -------------------------------------------------------------

    def place(self, mask: Any, col: Callable[[Array, bool], Array]) -> "Part":
        """The part with its leaves placed for the joint-major step; ``mask`` is this part with a
        bool per leaf (True: a leading per-rollout axis), ``col`` maps a per-joint (n,) or
        per-rollout (B, n) vector to (n, 1, 1) or (n, 1, B)."""
        return self

    def per_rollout(self) -> Optional[str]:
        """Called on the part's mask (this part with a bool per leaf, True: a leading per-rollout
        axis): None if every marked leaf can be placed, else what cannot."""
        return None

    def refined(self, factor: int) -> "Part":
        """The same part for a step ``factor`` times smaller (only parts that count in steps change)."""
        return self

    # --- controller state -----------------------------------------------------------------

    def init(self, t: Array, q: Array, qd: Array, lam: Array, qs: tuple, qds: tuple) -> Any:
        """The part's controller state at time t (None: it has none); q, q̇ the group's, qs, qds every group's."""
        return None

    def on_step(self, state: Any, q: Array, qd: Array, lam: Array) -> Any:
        """The held state at the start of a step, from the group's (q, q̇) at t_k."""
        return state

    def state_dot(self, state: Any, ref: Ref) -> Any:
        """d/dt of an integrated state that is not a law's (the law's comes from ``accel``)."""
        return None

    # --- the closed loop ------------------------------------------------------------------

    def reference(self, state: Any, qs: tuple, qds: tuple, qdds: tuple, t: Array) -> Optional[Ref]:
        """The group's (q_d, q̇_d, q̈_d) when it does not track the leader's, else None; qdds holds
        the accelerations of the groups evaluated so far in this stage."""
        return None

    def coupling(self, state: Any, c: float, W: Array, s: Array, rd: Array) -> Optional[Array]:
        """Σ_j W_ij s_j as this part forms it (None: the instantaneous W @ s); c the stage's
        fraction of the step, rd = q̇_d + Λ q_d."""
        return None

    def adjust(self, u: Array, s: Array) -> Array:
        """The coupling torque after K2 P, changed by this part (added links)."""
        return u

    # --- a law (parts with ``law`` set) ---------------------------------------------------

    def lam(self, lam: Array) -> Array:
        """The Λ of the composite variable under this law."""
        return lam

    def accel(self, robots: Any, q: Array, qd: Array, qr_d: Array, qr_dd: Array, s: Array, v: Array,
              f: Array, d: Optional[Array], state: Any, want_tau: bool) -> tuple:
        """(q̈, τ or None, d/dt of the law's state or None) under this law; v = K2 P Σ W s − K1 s,
        f = v + d (the disturbance d or None)."""
        raise NotImplementedError(f"{type(self).__name__} is not a law")

    # --- logs -----------------------------------------------------------------------------

    def tracked(self, qs: tuple, t: Array) -> Optional[Array]:
        """The position the group's tracking error is taken against (n, p, B), or None for the leader's."""
        return None

    def extras(self, g: int, state: Any, rq: Array, log_states: bool) -> dict:
        """Extra logs of group g, each with the seed axis first."""
        return {}
