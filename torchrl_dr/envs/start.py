"""Explicit start distributions s_0 ~ mu_0 for a simulator's episodes.

A simulator draws its episodes' initial states from its own start distribution (Pendulum
theta ~ U[-pi, pi]; Cartpole hanging, N([0, 0, pi, 0], 0.02^2 I); ...). An evaluation protocol may
start elsewhere: the authors' released code evaluates Pendulum from upright,
theta, theta_dot ~ U(-0.05, 0.05). :class:`StartDistribution` names one distribution per state
coordinate, each a uniform box ``U(low, high)`` or a normal ``N(mean, std^2)``, drawn
independently; coordinates that are functions of others (Reacher's fingertip - target) are
recomputed by the simulator (:meth:`~torchrl_dr.envs.simulator.Simulator.complete_state`).

    >>> from torchrl_dr.envs import make_simulator
    >>> start = StartDistribution.from_mapping({"theta": {"uniform": [-0.05, 0.05]},
    ...                                         "theta_dot": {"uniform": [-0.05, 0.05]}})
    >>> sim = make_simulator("pendulum", start=start)
    >>> bool(sim.sample_initial_state(8).abs().max() <= 0.05)
    True

Glossary (code name -> paper symbol):
    StartDistribution: the start distribution mu_0 of the evaluation episodes.
    coordinate: one named state coordinate (``Simulator.state_names``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch

__all__ = ["CoordinateStart", "StartDistribution", "START_KINDS"]

#: the distribution kinds of one coordinate: ``uniform: [low, high]`` or ``normal: [mean, std]``.
START_KINDS: tuple[str, ...] = ("uniform", "normal")


@dataclass(frozen=True)
class CoordinateStart:
    """The start distribution of one state coordinate.

    Attributes:
        kind: ``uniform`` (U(a, b)) or ``normal`` (N(a, b^2)).
        a: the low end (uniform) or the mean (normal).
        b: the high end (uniform) or the standard deviation (normal).
    """

    kind: str
    a: float
    b: float

    def __post_init__(self) -> None:
        if self.kind not in START_KINDS:
            raise ValueError(f"start kind {self.kind!r}, expected one of {list(START_KINDS)}")
        if not (math.isfinite(self.a) and math.isfinite(self.b)):
            raise ValueError(f"{self.kind} start [{self.a}, {self.b}]: both numbers must be finite")
        if self.kind == "uniform" and self.a > self.b:
            raise ValueError(f"uniform start [{self.a}, {self.b}]: low > high, expected low <= high")
        if self.kind == "normal" and self.b < 0:
            raise ValueError(f"normal start [{self.a}, {self.b}]: std {self.b} < 0, expected std >= 0")

    def as_list(self) -> list[float]:
        """``[a, b]`` (the config form)."""
        return [self.a, self.b]


@dataclass(frozen=True)
class StartDistribution:
    """Independent per-coordinate start distributions, by coordinate name.

    Attributes:
        coordinates: ``(name, CoordinateStart)`` pairs, in the order given.
    """

    coordinates: tuple[tuple[str, CoordinateStart], ...]

    def __post_init__(self) -> None:
        names = [n for n, _ in self.coordinates]
        if not names:
            raise ValueError("a start distribution names at least one coordinate")
        if len(set(names)) != len(names):
            raise ValueError(f"start distribution names a coordinate twice: {names}")

    @classmethod
    def from_mapping(cls, spec: Mapping[str, Any], where: str = "start") -> StartDistribution:
        """Parses ``{coordinate: {uniform: [low, high]} | {normal: [mean, std]}}``.

        Args:
            spec: the mapping (a plain dict or an OmegaConf node).
            where: the config path named in error messages.

        Returns:
            The distribution.

        Raises:
            ValueError: naming the entry, on a malformed one (not a one-key mapping of a known kind
                to two finite numbers, low > high, std < 0).
        """
        if not isinstance(spec, Mapping) and not hasattr(spec, "items"):
            raise ValueError(f"{where}={spec!r}: expected a mapping coordinate -> {{uniform|normal: [a, b]}}")
        coords = []
        for name, entry in spec.items():
            key = f"{where}.{name}"
            if not hasattr(entry, "items") or len(entry) != 1:
                raise ValueError(f"{key}={entry!r}: expected one of {{uniform: [low, high]}} or {{normal: [mean, std]}}")
            ((kind, pair),) = entry.items()
            if kind not in START_KINDS:
                raise ValueError(f"{key}: unknown distribution {kind!r}, expected one of {list(START_KINDS)}")
            if isinstance(pair, (str, bytes)) or not hasattr(pair, "__iter__"):
                raise ValueError(f"{key}.{kind}={pair!r}: expected two numbers [a, b]")
            values = list(pair)
            if len(values) != 2:
                raise ValueError(f"{key}.{kind}={values!r}: expected two numbers [a, b]")
            try:
                a, b = (float(v) for v in values)
            except (TypeError, ValueError):
                raise ValueError(f"{key}.{kind}={values!r}: expected two numbers [a, b]") from None
            try:
                coords.append((str(name), CoordinateStart(str(kind), a, b)))
            except ValueError as err:
                raise ValueError(f"{key}: {err}") from None
        return cls(tuple(coords))

    def as_mapping(self) -> dict[str, dict[str, list[float]]]:
        """The config form, ``{coordinate: {kind: [a, b]}}``."""
        return {name: {c.kind: c.as_list()} for name, c in self.coordinates}

    def check(self, state_names: Sequence[str], free: Sequence[int], low: Sequence[float],
              high: Sequence[float], system: str, where: str = "start") -> None:
        """Checks the distribution against a system's state space.

        Every free coordinate (not derived from others) must be named, no other name may appear,
        a uniform box must lie in the state box, and a normal's mean must lie in it.

        Raises:
            ValueError: naming the coordinate, on an unknown or derived name, a missing coordinate,
                or support outside the state box.
        """
        index = {n: i for i, n in enumerate(state_names)}
        free_names = [state_names[i] for i in free]
        for name, c in self.coordinates:
            if name not in index:
                raise ValueError(f"{where}.{name}: unknown coordinate for {system!r}; its state coordinates are "
                                 f"{list(state_names)}")
            if index[name] not in free:
                raise ValueError(f"{where}.{name}: a derived coordinate of {system!r} (computed from the others); "
                                 f"name only {free_names}")
            i = index[name]
            lo, hi = float(low[i]), float(high[i])
            inside = (lo <= c.a and c.b <= hi) if c.kind == "uniform" else (lo <= c.a <= hi)
            if not inside:
                what = f"[{c.a}, {c.b}]" if c.kind == "uniform" else f"mean {c.a}"
                raise ValueError(f"{where}.{name}: {c.kind} {what} leaves the state box [{lo}, {hi}] of {system!r}")
        missing = [n for n in free_names if n not in dict(self.coordinates)]
        if missing:
            raise ValueError(f"{where}: no distribution for coordinate(s) {missing} of {system!r}; an explicit start "
                             f"names every one of {free_names}")

    def sample(self, shape: torch.Size, state_names: Sequence[str], state_dim: int,
               generator: torch.Generator | None, dtype: torch.dtype) -> torch.Tensor:
        """Draws states [*shape, state_dim]; coordinates not named (derived ones) are left at 0.

        One uniform and one standard-normal draw per coordinate and state, in the order of
        ``state_names``, so the stream does not depend on the kinds chosen.
        """
        index = {n: i for i, n in enumerate(state_names)}
        out = torch.zeros(*shape, state_dim, dtype=torch.float64)
        u = torch.rand(*shape, state_dim, generator=generator, dtype=torch.float64)
        z = torch.randn(*shape, state_dim, generator=generator, dtype=torch.float64)
        for name, c in self.coordinates:
            i = index[name]
            out[..., i] = c.a + (c.b - c.a) * u[..., i] if c.kind == "uniform" else c.a + c.b * z[..., i]
        return out.to(dtype)
