"""pybullet proxy backend: the beam skeleton as a multibody built with ``createMultiBody``."""

from softproxy_bench.backends.pybullet.simulation import (
    PybulletParams,
    PybulletProxy,
    build,
    time_step_limit,
)

__all__ = ["PybulletParams", "PybulletProxy", "build", "time_step_limit"]
