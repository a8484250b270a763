"""The rate-limited command ramp every backend steps its command with."""

from __future__ import annotations

import numpy as np

__all__ = ["CommandRamp"]


class CommandRamp:
    """Ranges and rate limits of a command, and how it moves toward its target.

    Each entry c moves toward its target t by at most r·dt per step of dt (s), within
    its range [low, high]. The entries are those of the command layout
    (:class:`~softproxy_bench.simulation.Simulation`): a curvature in 1/m with its rate
    in 1/(m·s), a cable stroke or the base position in m at m/s, a cavity's volume growth
    in m³ at m³/s. The commanded values and targets stay with the simulation (its state);
    this holds the rule.

    Args:
        low, high: (C,) the range of each entry.
        rate: (C,) each entry's largest speed, its unit per second.
    """

    def __init__(self, low: np.ndarray, high: np.ndarray, rate: np.ndarray) -> None:
        self.low = np.asarray(low, dtype=float)
        self.high = np.asarray(high, dtype=float)
        self.rate = np.asarray(rate, dtype=float)
        # (n, dt) -> (r·i·dt, −r·i·dt), i = 1…n: an env steps by the same n every time.
        self._reach: dict[tuple[int, float], tuple[np.ndarray, np.ndarray]] = {}

    def rest(self) -> np.ndarray:
        """(C,) the command at reset: zero, clipped to the range."""
        return np.clip(np.zeros(len(self.rate)), self.low, self.high)

    def clip(self, command: np.ndarray) -> np.ndarray:
        """``command`` (C,) as a target: clipped to the range; a wrong shape raises
        ValueError."""
        command = np.asarray(command, dtype=float)
        if command.shape != self.rate.shape:
            raise ValueError(f"command must have shape {self.rate.shape}, got {command.shape}")
        # The array method is np.clip without its Python wrapper (half the cost).
        return command.clip(self.low, self.high)

    def ramp(
        self,
        commanded: np.ndarray,
        target: np.ndarray,
        n: int,
        dt: float,
        out: np.ndarray | None = None,
    ) -> np.ndarray:
        """(n, C) commands of the next ``n`` steps of ``dt`` (s) from ``commanded`` toward
        ``target``: c_i = c_0 + clip(t − c_0, ±r·i·dt); written into ``out`` where given."""
        bounds = self._reach.get((n, dt))
        if bounds is None:
            reach = self.rate * dt * np.arange(1, n + 1)[:, None]
            bounds = self._reach[n, dt] = (reach, -reach)
        reach, minus_reach = bounds
        # np.minimum(np.maximum(·)) is clip's min(max(x, −r·i·dt), r·i·dt) without the
        # argument handling of ndarray.clip's Python wrapper, which cost more than the
        # arithmetic (10 of the 24 µs the MuJoCo proxy's controls took per env step).
        step = np.minimum(np.maximum(target - commanded, minus_reach), reach)
        return np.add(commanded, step, out=out)

    def window(self, commanded: np.ndarray, dt: float) -> np.ndarray:
        """(C, 2) the values the command of the next step of ``dt`` (s) may take from
        ``commanded``: [max(low, c − r·dt), min(high, c + r·dt)]."""
        return np.stack(
            [
                np.maximum(self.low, commanded - self.rate * dt),
                np.minimum(self.high, commanded + self.rate * dt),
            ],
            axis=1,
        )
