"""The generative-model contract shared by every simulator.

The paper's setting is a *generative model* (simulator) of the true MDP: the learner may query
any state-action pair (s, a) and receives the next state s' = f(s, a) + omega, with
omega ~ N(0, noise_std^2 I). Every queried transition counts towards the sample complexity
``n`` of Maximum Variance Reduction (MVR), so :class:`Simulator` counts them in
:attr:`Simulator.num_queries`.

Glossary (code name -> paper symbol):
    state, s: state s in S (a box, :attr:`Simulator.state_bounds`).
    action, a: action a in A (a box, :attr:`Simulator.action_bounds`).
    query(s, a): one call of the generative model, s' ~ P(. | s, a).
    noise_std: standard deviation of the transition noise omega.
    reward(s, a, s'): the known reward r (not learned).
    horizon: episode length H.
    params: the physical constants of the nominal model P^o; ``with_params`` /
        ``perturbed`` build perturbed models P used to evaluate robustness.

Concrete systems (:mod:`torchrl_dr.envs.pendulum`, :mod:`torchrl_dr.envs.cartpole`,
:mod:`torchrl_dr.envs.reacher`) implement the physics hooks; this module owns validation,
action clipping, noise, counting, angle wrapping and the knob machinery.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import torch

from torchrl_dr.angles import wrap_angle
from torchrl_dr.envs.start import StartDistribution

__all__ = ["Simulator", "StartDistribution", "wrap_angle"]


class Simulator(abc.ABC):
    """Batched, stateless generative model of one system with named physical knobs.

    Subclasses set the class attributes and implement ``_step``, ``_reward``,
    ``_initial_state``, ``_state_bounds``, ``_action_bounds`` and ``_reward_bounds``.

    All public methods are batched over any leading shape: a ``state`` of shape
    ``[..., state_dim]`` and an ``action`` of shape ``[..., action_dim]`` (leading shapes are
    broadcast together) give a next state of shape ``[..., state_dim]`` in the dtype of
    ``state``. Actions outside :attr:`action_bounds` are clipped to the box (as gymnasium's
    environments clip them); states are not clipped. Angle coordinates
    (:attr:`angle_dims`) of the returned next state are wrapped to [-pi, pi).

    Args:
        noise_std: standard deviation of the additive Gaussian transition noise omega
            (default 0: the deterministic physics used in the paper's experiments).
        dtype: floating dtype of tensors the simulator creates (initial states, bounds).
            Queries keep the dtype of the ``state`` they are given.
        start: an explicit start distribution of the episodes (:class:`StartDistribution`, or its
            mapping form ``{coordinate: {uniform: [low, high]} | {normal: [mean, std]}}``) in place
            of the system's own; None (the default) keeps the system's own.
        **params: overrides of the nominal physical constants (see :attr:`params`).

    Raises:
        ValueError: on an unknown knob name (the message lists the valid ones), a non-finite
            value, a non-positive mass/length/time step (or other positive-only constant), or
            a negative ``noise_std``.
    """

    #: registry name used by :func:`torchrl_dr.envs.make_simulator`.
    name: ClassVar[str]
    #: dimension of the state s.
    state_dim: ClassVar[int]
    #: dimension of the action a.
    action_dim: ClassVar[int]
    #: episode length H.
    horizon: ClassVar[int]
    #: indices of state coordinates that are angles wrapped to [-pi, pi).
    angle_dims: ClassVar[tuple[int, ...]] = ()
    #: human-readable names of the state coordinates.
    state_names: ClassVar[tuple[str, ...]]
    #: nominal value of every physical constant (the nominal model P^o).
    nominal_params: ClassVar[Mapping[str, float]]
    #: constants that must be > 0 (masses, lengths, time steps, ...).
    positive_params: ClassVar[frozenset[str]] = frozenset()
    #: constants that must be >= 0 (friction, damping, stiffness, ...).
    nonnegative_params: ClassVar[frozenset[str]] = frozenset()
    #: indices of state coordinates computed from the others (:meth:`complete_state`).
    derived_dims: ClassVar[tuple[int, ...]] = ()

    def __init__(
        self, *, noise_std: float = 0.0, dtype: torch.dtype = torch.float32,
        start: StartDistribution | Mapping[str, Any] | None = None, **params: float
    ) -> None:
        if not isinstance(dtype, torch.dtype) or not dtype.is_floating_point:
            raise ValueError(f"dtype must be a floating torch.dtype, got {dtype!r}")
        noise_std = float(noise_std)
        if not math.isfinite(noise_std) or noise_std < 0:
            raise ValueError(f"noise_std must be a finite number >= 0, got {noise_std}")
        self._params = dict(self.nominal_params)
        self._params.update(self._validate_params(params))
        self.noise_std = noise_std
        self.dtype = dtype
        self.num_queries = 0
        self.start = self._check_start(start)

    # ------------------------------------------------------------------ knobs
    @classmethod
    def _validate_params(cls, overrides: Mapping[str, Any]) -> dict[str, float]:
        unknown = sorted(set(overrides) - set(cls.nominal_params))
        if unknown:
            raise ValueError(
                f"unknown parameter(s) {unknown} for simulator {cls.name!r}; "
                f"valid parameters are {sorted(cls.nominal_params)} (plus noise_std)"
            )
        out: dict[str, float] = {}
        for key, value in overrides.items():
            if isinstance(value, torch.Tensor):
                if value.numel() != 1:
                    raise ValueError(f"parameter {key!r} must be a scalar, got shape {tuple(value.shape)}")
                value = value.item()
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise ValueError(f"parameter {key!r} must be a number, got {value!r}") from None
            if not math.isfinite(value):
                raise ValueError(f"parameter {key!r} must be finite, got {value}")
            if key in cls.positive_params and value <= 0:
                raise ValueError(f"parameter {key!r} must be > 0 (a physical constant), got {value}")
            if key in cls.nonnegative_params and value < 0:
                raise ValueError(f"parameter {key!r} must be >= 0, got {value}")
            out[key] = value
        return out

    @property
    def params(self) -> dict[str, float]:
        """Every physical constant of this simulator by name (a copy)."""
        return dict(self._params)

    def with_params(self, **overrides: float) -> Simulator:
        """Returns a new simulator of the same system with some constants overridden.

        The new simulator has a fresh query counter and the same ``noise_std`` and ``dtype``
        (``noise_std`` may itself be overridden).

        Args:
            **overrides: constant name -> new value.

        Returns:
            A new :class:`Simulator` of the same class.

        Raises:
            ValueError: on an unknown name or a non-physical value.
        """
        noise_std = overrides.pop("noise_std", self.noise_std)
        self._validate_params(overrides)
        return type(self)(
            noise_std=noise_std, dtype=self.dtype, start=self.start, **self._extra_init_kwargs(),
            **{**self._params, **overrides}
        )

    def with_start(self, start: StartDistribution | Mapping[str, Any] | None) -> Simulator:
        """Returns a new simulator of the same system whose episodes start from ``start``.

        Args:
            start: the start distribution (or its mapping form); None restores the system's own.

        Returns:
            A new :class:`Simulator` with the same constants, ``noise_std`` and ``dtype``.

        Raises:
            ValueError: naming the coordinate, on a malformed distribution, an unknown or derived
                coordinate, a missing one, or support outside the state box.
        """
        return type(self)(noise_std=self.noise_std, dtype=self.dtype, start=start, **self._extra_init_kwargs(),
                          **self._params)

    def _check_start(self, start: StartDistribution | Mapping[str, Any] | None) -> StartDistribution | None:
        if start is None:
            return None
        if not isinstance(start, StartDistribution):
            start = StartDistribution.from_mapping(start)
        low, high = self._state_bounds()
        free = [i for i in range(self.state_dim) if i not in self.derived_dims]
        start.check(self.state_names, free, low, high, self.name)
        return start

    def _extra_init_kwargs(self) -> dict[str, Any]:
        """Non-knob constructor arguments that :meth:`with_params` passes on (none here)."""
        return {}

    def perturbed(self, name: str, p: float) -> Simulator:
        """Returns the simulator with constant ``name`` scaled to value * (1 + p).

        This is the paper's perturbation protocol (after RFQI): the perturbed parameter is the
        nominal value times (1 + p). The scaled value is this simulator's current value (the
        nominal one for a simulator built with defaults). A constant whose value is 0 (e.g.
        Reacher's arm-joint stiffness) stays 0: set it with :meth:`with_params` instead.

        Args:
            name: constant to perturb.
            p: relative perturbation (e.g. 0.5 for +50 %).

        Returns:
            A new :class:`Simulator`.

        Raises:
            ValueError: on an unknown name, a non-finite ``p`` or a non-physical result.
        """
        if name not in self._params:
            raise ValueError(
                f"unknown parameter {name!r} for simulator {self.name!r}; "
                f"valid parameters are {sorted(self._params)}"
            )
        p = float(p)
        if not math.isfinite(p):
            raise ValueError(f"perturbation p must be finite, got {p}")
        return self.with_params(**{name: self._params[name] * (1.0 + p)})

    def reset_num_queries(self) -> None:
        """Sets :attr:`num_queries` back to 0."""
        self.num_queries = 0

    # ------------------------------------------------------------------ boxes
    @property
    def state_bounds(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(low, high)`` float tensors of shape [state_dim]: the box of S used to normalise."""
        low, high = self._state_bounds()
        return (torch.tensor(low, dtype=self.dtype), torch.tensor(high, dtype=self.dtype))

    @property
    def action_bounds(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(low, high)`` float tensors of shape [action_dim]: the action box (clip range)."""
        low, high = self._action_bounds()
        return (torch.tensor(low, dtype=self.dtype), torch.tensor(high, dtype=self.dtype))

    @property
    def reward_bounds(self) -> tuple[float, float]:
        """``(r_min, r_max)``: bounds of one-step rewards for states in :attr:`state_bounds`."""
        return self._reward_bounds()

    # ------------------------------------------------------------------ validation
    def validate_tensor(self, x: Any, arg: str, dim: int, like: torch.Tensor | None = None) -> torch.Tensor:
        """Checks a state/action argument and returns it as a tensor.

        Args:
            x: a tensor (or array-like, converted in the simulator's dtype).
            arg: its name, for error messages.
            dim: expected trailing dimension (``state_dim`` or ``action_dim``).
            like: if given, the result is cast to its dtype and device.

        Returns:
            ``x`` as a floating tensor [..., dim].

        Raises:
            ValueError: not convertible, not floating, wrong trailing dim, or NaN/inf values.
        """
        if not isinstance(x, torch.Tensor):
            try:
                x = torch.as_tensor(x, dtype=self.dtype if like is None else like.dtype)
            except (TypeError, ValueError, RuntimeError) as err:
                raise ValueError(f"{arg} must be a tensor of floats, got {type(x).__name__}") from err
        if not x.dtype.is_floating_point:
            raise ValueError(f"{arg} must have a floating dtype, got {x.dtype}")
        if x.ndim == 0 or x.shape[-1] != dim:
            got = "a scalar" if x.ndim == 0 else f"{x.shape[-1]} (shape {tuple(x.shape)})"
            raise ValueError(f"{arg} must have trailing dimension {dim} for {self.name!r}, got {got}")
        if not torch.isfinite(x).all():
            raise ValueError(f"{arg} contains NaN or inf values")
        if like is not None:
            x = x.to(dtype=like.dtype, device=like.device)
        return x

    def _broadcast(
        self, state: torch.Tensor, action: torch.Tensor, *others: torch.Tensor
    ) -> tuple[torch.Tensor, ...]:
        tensors = (state, action, *others)
        lead0 = state.shape[:-1]
        if all(t.shape[:-1] == lead0 for t in tensors):
            return tensors
        try:
            lead = torch.broadcast_shapes(*(t.shape[:-1] for t in tensors))
        except RuntimeError as err:
            shapes = ", ".join(str(tuple(t.shape)) for t in tensors)
            raise ValueError(f"leading shapes of state/action do not broadcast: {shapes}") from err
        return tuple(t.expand(*lead, t.shape[-1]) for t in tensors)

    def _clip_action(self, action: torch.Tensor) -> torch.Tensor:
        key = (action.dtype, action.device)
        cache = self.__dict__.setdefault("_action_box_cache", {})
        if key not in cache:
            low, high = self._action_bounds()
            cache[key] = (
                torch.tensor(low, dtype=action.dtype, device=action.device),
                torch.tensor(high, dtype=action.dtype, device=action.device),
            )
        low_t, high_t = cache[key]
        return torch.maximum(torch.minimum(action, high_t), low_t)

    # ------------------------------------------------------------------ public API
    def query(
        self,
        state: torch.Tensor,
        action: torch.Tensor,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """One call of the generative model: s' = f(s, a) + omega for a batch of (s, a).

        Actions are clipped to :attr:`action_bounds` first. Angle coordinates of s' are wrapped
        to [-pi, pi). :attr:`num_queries` grows by the number of transitions (the product of
        the broadcast leading shape).

        Args:
            state: s, shape [..., state_dim], floating dtype.
            action: a, shape [..., action_dim]; cast to the dtype/device of ``state``.
            generator: random generator for the noise omega (used only when
                ``noise_std > 0``; None uses torch's global generator).

        Returns:
            s', shape [..., state_dim], dtype of ``state``.

        Raises:
            ValueError: if ``state`` or ``action`` holds NaN/inf, has a wrong trailing
                dimension, a non-floating dtype, or leading shapes that do not broadcast.
        """
        state = self.validate_tensor(state, "state", self.state_dim)
        action = self.validate_tensor(action, "action", self.action_dim, like=state)
        state, action = self._broadcast(state, action)
        action = self._clip_action(action)
        next_state = self._step(state, action)
        if self.noise_std > 0:
            noise = torch.randn(
                next_state.shape, generator=generator, dtype=next_state.dtype, device=next_state.device
            )
            next_state = next_state + self.noise_std * noise
        for d in self.angle_dims:  # _step returns a fresh tensor: wrap in place
            next_state[..., d] = wrap_angle(next_state[..., d])
        self.num_queries += math.prod(state.shape[:-1])
        return next_state

    def reward(self, state: torch.Tensor, action: torch.Tensor, next_state: torch.Tensor) -> torch.Tensor:
        """The known reward r(s, a, s').

        The action is clipped to :attr:`action_bounds` (the action actually applied) before the
        control cost is computed. Calling this does not count as a query.

        Args:
            state: s, shape [..., state_dim].
            action: a, shape [..., action_dim].
            next_state: s', shape [..., state_dim].

        Returns:
            Rewards of shape [...] (no trailing 1), dtype of ``state``.

        Raises:
            ValueError: on NaN/inf, wrong trailing dimensions or non-broadcasting shapes.
        """
        state = self.validate_tensor(state, "state", self.state_dim)
        action = self.validate_tensor(action, "action", self.action_dim, like=state)
        next_state = self.validate_tensor(next_state, "next_state", self.state_dim, like=state)
        state, action, next_state = self._broadcast(state, action, next_state)
        return self._reward(state, self._clip_action(action), next_state)

    def sample_initial_state(
        self, n: int | Sequence[int] = 1, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """Draws initial states s_0 from the system's start distribution.

        Args:
            n: number of states, or a batch shape tuple.
            generator: random generator (None uses torch's global generator).

        Returns:
            Tensor of shape [n, state_dim] (or [*n, state_dim]) in :attr:`dtype`, drawn from
            :attr:`start` where one was given.

        Raises:
            ValueError: if ``n`` is not a non-negative int or tuple of them.
        """
        shape = (n,) if isinstance(n, int) else tuple(n)
        if not all(isinstance(k, int) and not isinstance(k, bool) and k >= 0 for k in shape):
            raise ValueError(f"n must be a non-negative int or a tuple of them, got {n!r}")
        if self.start is None:
            return self._initial_state(torch.Size(shape), generator, self.dtype)
        state = self.start.sample(torch.Size(shape), self.state_names, self.state_dim, generator, torch.float64)
        return self.complete_state(state).to(self.dtype)

    def complete_state(self, state: torch.Tensor) -> torch.Tensor:
        """Recomputes the derived coordinates (:attr:`derived_dims`) of ``state`` from the others.

        Systems without derived coordinates return ``state`` unchanged.

        Args:
            state: tensor [..., state_dim].

        Returns:
            The state with consistent derived coordinates (a new tensor where any change).
        """
        return state

    def sample_state_space(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """Draws n states spread over the state space S (for planners that fit V over S).

        The default is uniform over :attr:`state_bounds`. Systems whose state has derived
        coordinates (Reacher's fingertip - target is a function of the angles and the target)
        override :meth:`_state_space_sample` so every drawn state is physically consistent.

        Args:
            n: number of states (>= 1).
            generator: random generator (None uses torch's global generator).

        Returns:
            Tensor [n, state_dim] in :attr:`dtype`.

        Raises:
            ValueError: if ``n`` is not an int >= 1.
        """
        if not isinstance(n, int) or isinstance(n, bool) or n < 1:
            raise ValueError(f"n must be an int >= 1, got {n!r}")
        return self._state_space_sample(n, generator).to(self.dtype)

    def _state_space_sample(self, n: int, generator: torch.Generator | None) -> torch.Tensor:
        low, high = self.state_bounds
        u = torch.rand(n, self.state_dim, generator=generator, dtype=torch.float64)
        return low.double() + (high.double() - low.double()) * u

    def __repr__(self) -> str:
        knobs = ", ".join(f"{k}={v:g}" for k, v in self._params.items())
        return f"{type(self).__name__}({knobs}, noise_std={self.noise_std:g})"

    # ------------------------------------------------------------------ hooks
    @abc.abstractmethod
    def _step(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Deterministic physics f(s, a) as a new tensor; inputs validated, broadcast, clipped."""

    @abc.abstractmethod
    def _reward(self, state: torch.Tensor, action: torch.Tensor, next_state: torch.Tensor) -> torch.Tensor:
        """Reward r(s, a, s') of shape [...]; inputs validated and broadcast."""

    @abc.abstractmethod
    def _initial_state(
        self, shape: torch.Size, generator: torch.Generator | None, dtype: torch.dtype
    ) -> torch.Tensor:
        """Initial states of shape [*shape, state_dim]."""

    @abc.abstractmethod
    def _state_bounds(self) -> tuple[list[float], list[float]]:
        """State box (low, high) as lists."""

    @abc.abstractmethod
    def _action_bounds(self) -> tuple[list[float], list[float]]:
        """Action box (low, high) as lists."""

    @abc.abstractmethod
    def _reward_bounds(self) -> tuple[float, float]:
        """(r_min, r_max) of one-step rewards."""
