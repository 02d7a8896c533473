"""Robot models behind one contract (mass / coriolis / gravity).

``__all__`` is the public surface: the closed-form models, the contract a new model implements
(``AbstractRobot``; ``christoffel_coriolis`` gives its C(q, q̇)v from M alone), and ``stack``, which
makes p robots of one class one group's robots.  MJCF robots come from a scenario's
``robot.model = "mjcf"`` (``robots.tree``, ``robots.mjx``).  ``MODELS`` maps the scenario files'
model names to classes (for the scenario builder; not public).
"""
from jaxsync.robots.base import AbstractRobot, christoffel_coriolis, stack
from jaxsync.robots.cart_pendulum import CartDoublePendulum
from jaxsync.robots.point_mass import PointMass
from jaxsync.robots.two_link import TwoLinkArm

# Names used by scenario files (`robot.model`).  Backends register more (e.g. "mjcf").
MODELS = {
    "two-link": TwoLinkArm,
    "cart-double-pendulum": CartDoublePendulum,
    "point-mass": PointMass,
}

__all__ = ["AbstractRobot", "CartDoublePendulum", "PointMass", "TwoLinkArm", "christoffel_coriolis", "stack"]
