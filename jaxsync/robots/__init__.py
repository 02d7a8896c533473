"""Robot models behind one contract (mass / coriolis / gravity)."""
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

__all__ = ["AbstractRobot", "CartDoublePendulum", "MODELS", "PointMass", "TwoLinkArm", "christoffel_coriolis", "stack"]
