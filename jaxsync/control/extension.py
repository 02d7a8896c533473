"""The paper's variants of the synchronization law: one per-group ``Extension`` of ``Part`` s.

A group whose ``ext`` is None runs the plain law.  A group with an Extension holds a tuple of
parts (control._part), each one variant in its own module:
  - a law other than "sync" (``law``):
      "pd"       eq. (tracking_controllerpd): τ = g(q) − K1 s + K2 P Σ W s (control.pd),
      "velocity" eq. (tracking_controllerpd_simple): the same with Λ = 0 (control.pd),
      "adaptive" eq. (adaptive_sync_law): τ = Y â − K1 s + K2 P Σ W s, â̇ = −Γ Yᵀ s (control.adaptive);
  - ``inhibition``: a fast-inhibition link (Remark "Fast Inhibition"; control.inhibition),
  - ``delay``: delayed coupling (Sec. "Synchronization with Time-Delays"; control.delay),
  - ``follow``: references from a group above (concurrent synchronization; control.concurrent).
The engine and control.laws loop over the parts and call their hooks; a new variant is one new
module with a Part and one line in ``LAWS`` or ``KEYS`` below.
"""
from __future__ import annotations

from typing import Any, NamedTuple, Optional, Sequence

from jaxsync._tree import pytree_dataclass
from jaxsync.control import adaptive as _adaptive
from jaxsync.control import concurrent as _concurrent
from jaxsync.control import delay as _delay
from jaxsync.control import inhibition as _inhibition
from jaxsync.control import pd as _pd
from jaxsync.control._part import Part
from jaxsync.errors import JaxsyncError


class SpecContext(NamedTuple):
    """What a part's scenario builder may read: the group being built and the run."""

    where: str  # the group's scenario table ("" for a one-group scenario, "groups.1", …)
    g: int  # the group's index
    robots: Any  # its stacked robots
    p: int
    n: int
    groups: tuple  # the groups built so far (the ones above this one)
    dt: float
    duration: float
    dtype: Any

    def key(self, name: str) -> str:
        return f"{self.where}.{name}" if self.where else name


# The registrations.  LAWS: law name → builder of its part (None: the sync law, no part).
# KEYS: scenario key of a group → builder of its part, in the order the parts are held.
LAWS: dict = {
    "sync": None,
    "pd": lambda spec, ctx: _pd.from_spec("pd"),
    "velocity": lambda spec, ctx: _pd.from_spec("velocity"),
    "adaptive": lambda spec, ctx: _adaptive.from_spec(spec.get("adaptive"), ctx.where, ctx.robots, ctx.p, ctx.dtype),
}
KEYS: dict = {
    "inhibition": lambda v, ctx: _inhibition.from_spec(v, ctx.key("inhibition"), ctx.p, ctx.n, ctx.dtype),
    "delay": lambda v, ctx: _delay.from_spec(v, ctx.where, ctx.p, ctx.dt, ctx.duration, ctx.dtype),
    "follow": lambda v, ctx: _concurrent.from_spec(v, ctx.where, ctx.g, ctx.p, ctx.n, ctx.groups, ctx.dtype),
}
# Parts looked up by name on an Extension (``ext.delay``): every part's key.
_NAMES = frozenset(KEYS) | {"adaptive", "pd"}


@pytree_dataclass
class Extension:
    """The parts of one group (a tuple of Part, the law's first); ``ext.<key>`` is the part with that key or None."""

    parts: tuple = ()

    def part(self, key: str) -> Optional[Part]:
        for p in self.parts:
            if p.key == key:
                return p
        return None

    def __getattr__(self, name: str) -> Any:
        if name in _NAMES:
            return self.part(name)
        raise AttributeError(f"{type(self).__name__!s} has no attribute {name!r}")

    @property
    def law(self) -> str:
        """The name of the group's law ("sync" unless a part is a law)."""
        for p in self.parts:
            if p.law is not None:
                return p.law
        return "sync"

    def with_part(self, part: Part) -> "Extension":
        """The same Extension with the part of ``part.key`` replaced by ``part``."""
        return Extension(parts=tuple(part if p.key == part.key else p for p in self.parts))


def active(network: Any) -> bool:
    """True when any group of the network carries an Extension (structure: a Python bool)."""
    return any(getattr(g, "ext", None) is not None for g in network.groups)


def from_spec(spec: dict, where: str, g: int, robots: Any, graph: Any, gains: Any, groups: Sequence[Any], dt: float,
              duration: float, dtype: Any) -> Optional[Extension]:
    """The Extension of one group from its scenario table, or None for the plain law."""
    ctx = SpecContext(where=where, g=g, robots=robots, p=graph.p, n=robots.dof, groups=tuple(groups), dt=dt,
                      duration=duration, dtype=dtype)
    law = spec.get("law", "sync")
    if law not in LAWS:
        raise JaxsyncError(f"scenario key '{ctx.key('law')}' = {law!r}; expected one of {', '.join(LAWS)}")
    if law != "adaptive" and "adaptive" in spec:
        raise JaxsyncError(f"scenario key '{ctx.key('adaptive')}' is used only with {ctx.key('law')} = 'adaptive' (got law = {law!r})")
    parts = [] if LAWS[law] is None else [LAWS[law](spec, ctx)]
    parts += [build(spec[key], ctx) for key, build in KEYS.items() if key in spec]
    return Extension(parts=tuple(parts)) if parts else None
