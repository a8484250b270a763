"""pybullet proxy backend: the beam skeleton as a multibody built with ``createMultiBody``."""

from softproxy_bench.backends.pybullet.simulation import (
    PybulletProxy,
    PybulletSettings,
    build,
    time_step_limit,
)

__all__ = ["PybulletProxy", "PybulletSettings", "build", "time_step_limit"]
