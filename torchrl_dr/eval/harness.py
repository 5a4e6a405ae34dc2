"""Perturbation evaluation: every policy x perturbation x magnitude x episodes, batched.

The paper's protocol (after RFQI): a policy trained for the nominal model P^o is run on perturbed
models P, 20 episodes per perturbation value; a perturbed constant is nominal * (1 + p)
(``mode="relative"``) or set directly (``mode="absolute"``, e.g. Reacher's arm-joint stiffness
whose nominal value is 0); the random-action perturbation replaces the policy's action with a
uniform one with probability ``e``.

Two kinds of environment are evaluated:

* the project's :class:`~torchrl_dr.envs.simulator.Simulator` (:func:`evaluate`,
  :func:`rollout_returns`), batched as below;
* any TorchRL env built by a *knob factory*, a callable knob value -> ``EnvBase`` (e.g.
  ``lambda g: GymEnv("Pendulum-v1", g=g)``): :class:`EnvSweep`, :func:`evaluate_env_sweeps`,
  :func:`env_rollout_returns`. Episode returns and lengths come from TorchRL's ``RewardSum`` and
  ``StepCounter`` transforms (the return accumulated in float64); the rows have the same columns.

All episodes of one (method, perturbation, value) point run as one batch of tensors on the
simulator (``sim.with_params`` builds the perturbed model): no gymnasium env per episode. The
initial states and the random-action draws of a point depend only on the seed, the perturbation
and the value (common random numbers across methods), so methods are compared on the same
episodes. Evaluation queries of perturbed simulators are not counted as training queries: the
``queries`` column holds what the *method* used on the nominal simulator P^o (training, data
and, for MPC, planning during the episode).

Glossary (code name -> paper symbol):
    sim: the true simulator, nominal P^o; ``with_params`` gives a perturbed P.
    value: perturbation magnitude p (relative), a knob value (absolute) or e (random action).
    return: undiscounted episode return sum_t r(s_t, a_t, s_(t+1)) over the horizon H.
"""

from __future__ import annotations

import hashlib
import math
import os
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded
from torchrl.envs import Compose, DTypeCastTransform, EnvBase, RewardSum, StepCounter, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_dr.checkpointing import load_checkpoint_dict, save_atomic
from torchrl_dr.data.keys import HISTORY_KEYS, wants_history
from torchrl_dr.envs.simulator import Simulator
# the results.csv format (RESULT_COLUMNS, PAPER_TEXT, write_results, read_results) lives in
# torchrl_dr.eval.results; imported here for the rows and the callers of the old path
from torchrl_dr.eval.results import PAPER_TEXT, RESULT_COLUMNS, read_results, write_results  # noqa: F401

__all__ = [
    "EvalMethod",
    "EvalProtocol",
    "Perturbation",
    "evaluation_sims",
    "point_seed",
    "policy_generators",
    "rollout_returns",
    "wants_history",
    "evaluate",
    "EnvSweep",
    "env_rollout_returns",
    "evaluate_env_sweeps",
]

RANDOM_ACTION = "random_action"


def policy_generators(method: EvalMethod) -> list[torch.Generator]:
    """The generators whose states decide a method's actions: its ``generators``, then each
    ``torch.Generator`` attribute of the modules of its policy (a BCQ policy's latent stream, MPC's
    planning env), each once, in a fixed order."""
    found = list(method.generators)
    if isinstance(method.policy, torch.nn.Module):
        for module in method.policy.modules():
            found += [v for _, v in sorted(vars(module).items()) if isinstance(v, torch.Generator)]
    out, seen = [], set()
    for g in found:
        if id(g) not in seen:
            seen.add(id(g))
            out.append(g)
    return out


def _check_values(what: str, values: Sequence[float]) -> None:
    """Checks the swept values of a perturbation or sweep: at least one, every one finite."""
    if len(values) == 0:
        raise ValueError(f"{what}: values is empty, expected at least one value")
    for v in values:
        if not math.isfinite(float(v)):
            raise ValueError(f"{what}: value {v!r} is not finite")


@dataclass
class EvalMethod:
    """A policy to evaluate and the true-simulator queries it cost.

    Attributes:
        label: method name in the CSV (``MVR+RFQI``, ``SAC``, ...).
        policy: TensorDict callable reading ``observation`` [B, ds] and writing ``action``
            [B, da] in the simulator's action box.
        queries: true-simulator queries spent to obtain the policy (training and data).
        planning_counter: for planners that query P^o while acting (MPC on the true dynamics),
            a callable returning the cumulative number of those queries; the harness adds the
            per-episode increase to ``queries``.
        generators: generators the policy draws from while acting besides torch's global one and
            those held by its modules (found by :func:`policy_generators`), e.g. for a policy that
            is a plain callable: an evaluation checkpoint saves and restores their states, so a
            resumed evaluation acts as an uninterrupted one.
    """

    label: str
    policy: Callable[[TensorDictBase], TensorDictBase]
    queries: int = 0
    planning_counter: Callable[[], int] | None = None
    generators: tuple[torch.Generator, ...] = ()


@dataclass
class Perturbation:
    """One perturbation sweep.

    Attributes:
        name: label (CSV ``perturbation`` column).
        knob: a name in ``sim.params``, several comma-separated names perturbed together
            (e.g. ``"stiffness0,stiffness1"``: both arm joints), or ``"random_action"``.
        values: swept magnitudes.
        mode: ``relative`` (nominal * (1 + p)) or ``absolute`` (knob = value).
        fixed: other knobs set for the whole sweep.
    """

    name: str
    knob: str
    values: Sequence[float]
    mode: str = "relative"
    fixed: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.mode not in ("relative", "absolute"):
            raise ValueError(f"perturbation {self.name!r}: mode={self.mode!r}, expected 'relative' or 'absolute'")
        _check_values(f"perturbation {self.name!r}", self.values)
        if self.knob == RANDOM_ACTION and not all(0.0 <= float(v) <= 1.0 for v in self.values):
            raise ValueError(
                f"perturbation {self.name!r}: random-action probabilities must be in [0, 1], got {list(self.values)}"
            )


@dataclass(frozen=True)
class EvalProtocol:
    """Where an evaluation's episodes start and which model is its nominal one.

    The paper's text (:data:`PAPER_TEXT`, the default) starts every episode from the system's own
    start distribution on the training nominal P^o. The authors' released code starts elsewhere
    (Pendulum upright, Cartpole near upright) and evaluates Cartpole around another nominal
    (l = 0.5, g = 9.8 against training's 0.6 and 9.82); relative perturbations are then taken
    around that evaluation nominal.

    Attributes:
        name: the protocol's name (CSV ``protocol`` column).
        start: an explicit start distribution, ``{coordinate: {uniform: [low, high]} |
            {normal: [mean, std]}}`` (None or empty: the system's own).
        nominal: knobs of the evaluation's nominal model (empty: the training nominal).
    """

    name: str = PAPER_TEXT
    start: Mapping[str, Any] | None = None
    nominal: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name or not all(c.isalnum() or c == "_" for c in self.name):
            raise ValueError(f"protocol name {self.name!r}: expected a non-empty word of letters, digits and '_'")
        if self.name == PAPER_TEXT and (self.start or self.nominal):
            raise ValueError(f"protocol {PAPER_TEXT!r} evaluates from the system's own start at the training "
                             f"nominal; got start={dict(self.start or {})!r}, nominal={dict(self.nominal)!r}: "
                             "name the protocol that changes them")

    def simulator(self, nominal: Simulator) -> Simulator:
        """The evaluation's nominal simulator: ``nominal`` with this protocol's knobs and start.

        Raises:
            ValueError: naming the knob or coordinate, on an unknown knob, a non-physical value, or a
                start distribution that does not fit the system (:meth:`Simulator.with_start`).
        """
        sim = nominal.with_params(**{str(k): float(v) for k, v in dict(self.nominal).items()}) if self.nominal \
            else nominal
        return sim.with_start(dict(self.start)) if self.start else sim


def evaluation_sims(nominal: Simulator, pert: Perturbation) -> list[tuple[float, Simulator, float]]:
    """Builds the simulator of every value of a sweep.

    Args:
        nominal: the nominal simulator P^o.
        pert: the sweep.

    Returns:
        ``(value, simulator, random_action_probability)`` per value, in order.

    Raises:
        ValueError: on an unknown knob (listing the valid ones) or a non-physical value.
    """
    base = nominal.with_params(**dict(pert.fixed)) if pert.fixed else nominal
    knobs = [k.strip() for k in pert.knob.split(",")]
    if pert.knob != RANDOM_ACTION:
        unknown = [k for k in knobs if k not in base.params]
        if unknown or not knobs:
            raise ValueError(
                f"perturbation {pert.name!r}: unknown knob(s) {unknown or pert.knob!r} for {nominal.name!r}; "
                f"valid knobs are {sorted(base.params)} and {RANDOM_ACTION!r}"
            )
    out = []
    for v in pert.values:
        v = float(v)
        if pert.knob == RANDOM_ACTION:
            out.append((v, base.with_params(), v))
        elif pert.mode == "relative":
            nominal_values = base.params
            out.append((v, base.with_params(**{k: nominal_values[k] * (1.0 + v) for k in knobs}), 0.0))
        else:
            out.append((v, base.with_params(**{k: v for k in knobs}), 0.0))
    return out


def _seed_for(*parts: Any) -> int:
    blob = "|".join(str(p) for p in parts).encode()
    return int.from_bytes(hashlib.sha256(blob).digest()[:8], "little") & ((1 << 63) - 1)


def point_seed(seed: int, perturbation: str, value: float) -> int:
    """The seed of one evaluation point's episode stream (initial states, random actions).

    It depends only on the evaluation seed, the sweep's name and the value, so every method of a
    run meets the same starts at a point, and a rerun of one point (a resumed evaluation, a probe
    of what the policies do there) replays the evaluation's episodes.

    Args:
        seed: the evaluation's seed (CSV ``seed`` column).
        perturbation: the sweep's name (CSV ``perturbation`` column).
        value: the swept value.

    Returns:
        A non-negative 63-bit integer.
    """
    return _seed_for(seed, perturbation, repr(float(value)))


@torch.no_grad()
def rollout_returns(
    sim: Simulator,
    policy: Callable[[TensorDictBase], TensorDictBase],
    episodes: int,
    generator: torch.Generator,
    random_action_prob: float = 0.0,
    return_diverged: bool = False,
) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
    """Rolls ``episodes`` episodes of ``policy`` on ``sim`` as one batch and returns their returns.

    A strongly perturbed simulator can leave floating-point range (e.g. explicit-Euler Cartpole
    at +300 % force under random actions). Such an episode is marked *diverged*: its state stays
    at the last finite value and every remaining step earns the reward lower bound
    ``sim.reward_bounds[0]`` (the worst outcome). Diverged episodes are reported, not hidden
    (``return_diverged`` and the ``diverged`` column of ``results.csv``).

    Args:
        sim: the (perturbed) simulator.
        policy: TensorDict callable (``observation`` -> ``action``), run in deterministic
            exploration mode. A policy with memory (:func:`wants_history`) also gets
            ``prev_observation`` (s_(t-1), s_0 at t = 0) and ``prev_action`` (the action applied at
            t - 1, after any random-action replacement; the centre of the action box at t = 0).
        episodes: batch size B.
        generator: drives initial states and the random-action perturbation.
        random_action_prob: e, probability that the applied action is uniform in the box.
        return_diverged: also return the bool mask [B] of diverged episodes.

    Returns:
        float64 tensor [B] of undiscounted returns over ``sim.horizon`` steps (and the mask).

    Raises:
        ValueError: if the policy returns actions of the wrong shape or non-finite values.
    """
    if episodes <= 0:
        raise ValueError(f"episodes must be > 0, got {episodes}")
    low, high = sim.action_bounds
    r_min = float(sim.reward_bounds[0])
    state = sim.sample_initial_state(episodes, generator=generator)
    returns = torch.zeros(episodes, dtype=torch.float64)
    diverged = torch.zeros(episodes, dtype=torch.bool)
    memory = wants_history(policy)
    prev_state = state.clone()
    prev_action = ((low + high) / 2).to(state.dtype).expand(episodes, sim.action_dim).clone()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(sim.horizon):
            td = TensorDict({"observation": state}, batch_size=[episodes])
            if memory:
                td.set(HISTORY_KEYS[0], prev_state)
                td.set(HISTORY_KEYS[1], prev_action)
            action = policy(td)["action"]
            if action.shape != (episodes, sim.action_dim):
                raise ValueError(
                    f"policy returned action of shape {tuple(action.shape)}, expected {(episodes, sim.action_dim)}"
                )
            action = action.to(state.dtype)
            # draw both every step so the random stream does not depend on e
            coin = torch.rand(episodes, generator=generator, dtype=state.dtype)
            uniform = low + (high - low) * torch.rand(episodes, sim.action_dim, generator=generator, dtype=state.dtype)
            if random_action_prob > 0:
                action = torch.where((coin < random_action_prob)[:, None], uniform, action)
            next_state = sim.query(state, action)
            finite = torch.isfinite(next_state).all(-1)
            diverged |= ~finite
            next_state = torch.where(diverged[:, None], state, next_state)
            reward = sim.reward(state, action, next_state).double()
            returns += torch.where(diverged, torch.full_like(reward, r_min), reward)
            prev_state, prev_action, state = state, action, next_state
    return (returns, diverged) if return_diverged else returns


def evaluate(
    nominal: Simulator,
    methods: Iterable[EvalMethod],
    perturbations: Iterable[Perturbation],
    episodes: int = 20,
    seed: int = 0,
    progress: Callable[[str], None] | None = None,
    protocol: str = PAPER_TEXT,
    checkpoint: str | os.PathLike | None = None,
    checkpoint_every: float = 60.0,
) -> list[dict[str, Any]]:
    """Evaluates every method on every perturbation value; one row per episode.

    The episodes start from ``nominal``'s start distribution (its own, or the explicit one it was
    built with: :meth:`~torchrl_dr.envs.simulator.Simulator.with_start`).

    Resumable: with ``checkpoint``, the rows of the finished (perturbation, value) points are saved
    after a point once ``checkpoint_every`` seconds have passed since the last save, with torch's
    global generator and every method's ``generators``; an evaluation that finds the file goes on
    after the last saved point and returns the rows an uninterrupted one would (the per-point
    episode streams depend only on the seed, the perturbation and the value).

    Args:
        nominal: the nominal true simulator P^o.
        methods: the policies and their query costs.
        perturbations: the sweeps.
        episodes: episodes per point (20 in the paper).
        seed: seed of the evaluation streams (CSV ``seed`` column).
        progress: optional callable receiving one line per point.
        protocol: the evaluation protocol's name (CSV ``protocol`` column).
        checkpoint: file for the resumable checkpoint (None: none).
        checkpoint_every: seconds between checkpoint saves (0: after every point).

    Returns:
        Rows with the keys :data:`RESULT_COLUMNS`.

    Raises:
        ValueError: a negative ``checkpoint_every``, or a checkpoint written for another evaluation
            (other methods, sweeps, episodes, seed or protocol) or unreadable, naming the file.
    """
    methods = list(methods)
    perturbations = list(perturbations)
    if not checkpoint_every >= 0:
        raise ValueError(f"checkpoint_every must be >= 0 seconds, got {checkpoint_every}")
    path = Path(checkpoint) if checkpoint is not None else None
    signature = {"env": nominal.name, "methods": [[m.label, int(m.queries)] for m in methods],
                 "perturbations": [[p.name, p.knob, [repr(v) for v in p.values], p.mode, sorted(
                     (k, repr(v)) for k, v in dict(p.fixed).items())] for p in perturbations],
                 "episodes": int(episodes), "seed": int(seed), "protocol": str(protocol)}
    per_method = [policy_generators(m) for m in methods]
    generators = [g for gs in per_method for g in gs]
    signature["generators"] = [len(gs) for gs in per_method]
    rows: list[dict[str, Any]] = []
    done = 0
    if path is not None and path.exists():
        ck = load_checkpoint_dict(path, ("signature", "points", "rows", "torch_rng", "generators"),
                                  "evaluation checkpoint")
        if ck["signature"] != signature:
            raise ValueError(f"evaluation checkpoint {path} was written for another evaluation ({ck['signature']}), "
                             f"expected {signature}; delete it")
        rows, done = list(ck["rows"]), int(ck["points"])
        torch.set_rng_state(ck["torch_rng"])
        for g, state in zip(generators, ck["generators"]):
            g.set_state(state)
    point, saved_at = 0, time.monotonic()
    for pert in perturbations:
        for value, sim, e in evaluation_sims(nominal, pert):
            point += 1
            if point <= done:  # evaluated before the checkpoint
                continue
            for method in methods:
                gen = torch.Generator().manual_seed(point_seed(seed, pert.name, value))
                before = method.planning_counter() if method.planning_counter is not None else 0
                returns, diverged = rollout_returns(sim, method.policy, episodes, gen, random_action_prob=e,
                                                    return_diverged=True)
                planning = (method.planning_counter() - before) if method.planning_counter is not None else 0
                if planning % episodes:
                    raise ValueError(
                        f"{method.label}: {planning} planning queries do not split evenly over {episodes} episodes"
                    )
                per_episode = planning // episodes
                per_step = per_episode / sim.horizon
                for i, (ret, div) in enumerate(zip(returns.tolist(), diverged.tolist())):
                    rows.append({
                        "method": method.label, "env": nominal.name, "perturbation": pert.name,
                        "value": value, "episode": i, "return": ret, "seed": seed,
                        "queries": method.queries + per_episode,
                        "queries_per_step": per_step, "diverged": int(div), "protocol": protocol,
                    })
                if progress is not None:
                    progress(f"{method.label:>9s} {pert.name}={value:g}: mean return {returns.mean().item():.2f}")
            if path is not None and time.monotonic() - saved_at >= checkpoint_every:
                save_atomic({"signature": signature, "points": point, "rows": rows, "torch_rng": torch.get_rng_state(),
                             "generators": [g.get_state() for g in generators]}, path)
                saved_at = time.monotonic()
    return rows


# ---------------------------------------------------------------------- any TorchRL env
#: keys the harness adds to a factory's env (chosen not to collide with the env's own).
EVAL_RETURN_KEY = "eval_episode_return"
EVAL_STEP_KEY = "eval_step_count"


@dataclass
class EnvSweep:
    """A perturbation sweep over any TorchRL env built by a knob factory.

    Attributes:
        name: label (CSV ``perturbation`` column).
        factory: knob value -> a fresh ``torchrl.envs.EnvBase`` (unbatched, or batched with as many
            elements as episodes), e.g. ``lambda g: GymEnv("Pendulum-v1", g=g)``.
        values: swept knob values.
        random_action: the values are probabilities e of the random-action perturbation (the action
            is replaced by a uniform one from the env's ``Bounded`` action spec with probability e);
            the env is then ``factory(nominal)``.
        nominal: the knob value of the env used by a random-action sweep.
    """

    name: str
    factory: Callable[[float], EnvBase]
    values: Sequence[float]
    random_action: bool = False
    nominal: float | None = None

    def __post_init__(self) -> None:
        if not callable(self.factory):
            raise ValueError(f"sweep {self.name!r}: factory must be a callable knob value -> EnvBase")
        _check_values(f"sweep {self.name!r}", self.values)
        if self.random_action:
            if self.nominal is None:
                raise ValueError(f"sweep {self.name!r}: a random-action sweep needs the nominal knob value")
            if not all(0.0 <= float(v) <= 1.0 for v in self.values):
                raise ValueError(f"sweep {self.name!r}: random-action probabilities must be in [0, 1], "
                                 f"got {list(self.values)}")

    def make_env(self, value: float) -> tuple[EnvBase, float]:
        """The env of one value and its random-action probability.

        Raises:
            ValueError: the factory did not return a TorchRL env.
        """
        v = float(value)
        env = self.factory(float(self.nominal) if self.random_action else v)
        if not isinstance(env, EnvBase):
            raise ValueError(f"sweep {self.name!r}: factory({v!r}) returned {type(env).__name__}, expected a TorchRL EnvBase")
        return env, (v if self.random_action else 0.0)


class _RandomActions:
    """Wraps a policy: with probability e its action is replaced by a uniform one in the box.

    Both draws happen every step, so the random stream does not depend on e (as in
    :func:`rollout_returns`).
    """

    def __init__(self, policy: Callable[[TensorDictBase], TensorDictBase], spec: Bounded, prob: float,
                 generator: torch.Generator, action_key: Any = "action") -> None:
        self.policy, self.prob, self.generator, self.action_key = policy, float(prob), generator, action_key
        self.low, self.high = spec.space.low, spec.space.high

    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        td = self.policy(td)
        action = td.get(self.action_key)
        lead = action.shape[: action.ndim - self.low.ndim]
        coin = torch.rand(lead, generator=self.generator, dtype=torch.float64)
        u = torch.rand(action.shape, generator=self.generator, dtype=torch.float64)
        uniform = (self.low.double() + (self.high.double() - self.low.double()) * u).to(action.dtype)
        if self.prob > 0:
            mask = (coin < self.prob).reshape(*lead, *([1] * self.low.ndim))
            td.set(self.action_key, torch.where(mask, uniform, action))
        return td


@torch.no_grad()
def env_rollout_returns(
    env: EnvBase,
    policy: Callable[[TensorDictBase], TensorDictBase],
    episodes: int,
    max_steps: int,
    seed: int,
    random_action_prob: float = 0.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Runs ``episodes`` episodes of ``policy`` on a TorchRL env; returns their returns and lengths.

    The env is wrapped in ``StepCounter(max_steps)`` (episodes end at the env's own done or after
    ``max_steps`` steps) and ``RewardSum`` (the reward cast to float64 first), and seeded with
    ``env.set_seed(seed)``. An unbatched env runs its episodes one after the other
    (``rollout(..., break_when_any_done=True)``, each from a fresh reset); a batched env with
    ``episodes`` elements runs them at once and each element's first episode counts. The policy
    runs in deterministic exploration mode.

    Args:
        env: the env (not modified: it is wrapped).
        policy: TensorDict callable writing the env's action key.
        episodes: number of episodes.
        max_steps: episode length cap (the horizon H).
        seed: seed of the env and of the random-action draws.
        random_action_prob: e of the random-action perturbation (needs a ``Bounded`` action spec).

    Returns:
        ``(returns, lengths)``: float64 [episodes] undiscounted returns and int64 [episodes] lengths.

    Raises:
        ValueError: non-positive ``episodes`` / ``max_steps``, a batched env whose size is not
            ``episodes``, or a random-action perturbation on an env without a bounded action spec.
    """
    if episodes <= 0 or max_steps <= 0:
        raise ValueError(f"episodes and max_steps must be > 0, got {episodes} and {max_steps}")
    if wants_history(policy):
        raise ValueError(f"the policy reads {list(HISTORY_KEYS)} (a policy with memory); TorchRL env sweeps do not "
                         "supply them: evaluate it on a Simulator (evaluate / rollout_returns)")
    if not isinstance(env, EnvBase):
        raise ValueError(f"env must be a TorchRL EnvBase, got {type(env).__name__}")
    batch = env.batch_size.numel() if env.batch_dims else 0
    if batch and batch != episodes:
        raise ValueError(f"a batched env of {batch} elements runs {batch} episodes at once, asked for {episodes}")
    reward_key = env.reward_key
    reward_dtype = env.output_spec["full_reward_spec"][reward_key].dtype
    transforms = [StepCounter(max_steps=max_steps, step_count_key=EVAL_STEP_KEY),
                  RewardSum(in_keys=[reward_key], out_keys=[EVAL_RETURN_KEY])]
    if reward_dtype != torch.float64:
        transforms.insert(0, DTypeCastTransform(reward_dtype, torch.float64, in_keys=[reward_key]))
    wrapped = TransformedEnv(env, Compose(*transforms), auto_unwrap=False)
    wrapped.set_seed(int(seed))
    if not 0.0 <= random_action_prob <= 1.0:
        raise ValueError(f"random_action_prob must be in [0, 1], got {random_action_prob}")
    spec = env.action_spec
    if random_action_prob > 0 and not isinstance(spec, Bounded):
        raise ValueError(f"the random-action perturbation needs a Bounded action spec, got {type(spec).__name__}")
    if isinstance(spec, Bounded):
        gen = torch.Generator().manual_seed(int(seed) + 1)
        policy = _RandomActions(policy, spec, random_action_prob, gen, env.action_key)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        if not batch:
            returns, lengths = [], []
            for _ in range(episodes):
                td = wrapped.rollout(max_steps, policy, break_when_any_done=True)
                returns.append(td["next", EVAL_RETURN_KEY][-1].reshape(()))
                lengths.append(td["next", EVAL_STEP_KEY][-1].reshape(()))
            return torch.stack(returns).double(), torch.stack(lengths).long()
        td = wrapped.rollout(max_steps, policy, break_when_any_done=False).reshape(episodes, -1)
        done = td["next", "done"].reshape(episodes, -1)
        first = torch.where(done.any(-1), done.long().argmax(-1), done.shape[-1] - 1)
        rows = torch.arange(episodes)
        returns = td["next", EVAL_RETURN_KEY].reshape(episodes, done.shape[-1])[rows, first]
        lengths = td["next", EVAL_STEP_KEY].reshape(episodes, done.shape[-1])[rows, first]
        return returns.double(), lengths.long()


def evaluate_env_sweeps(
    env_name: str,
    methods: Iterable[EvalMethod],
    sweeps: Iterable[EnvSweep],
    max_steps: int,
    episodes: int = 20,
    seed: int = 0,
    progress: Callable[[str], None] | None = None,
    protocol: str = PAPER_TEXT,
) -> list[dict[str, Any]]:
    """:func:`evaluate` for TorchRL envs built by knob factories; one row per episode.

    The episodes start where each env's reset puts them; for the project's simulators an explicit
    start distribution travels with the simulator the factory wraps (e.g.
    ``lambda g: SimulatorEnv(sim.with_params(g=g))`` with ``sim = make_simulator(..., start=...)``).

    Every (method, value) point gets a fresh ``sweep.factory(value)`` seeded from (seed, sweep,
    value) only, so all methods see the same episodes (common random numbers). A return that is
    not finite marks the episode ``diverged``.

    Args:
        env_name: CSV ``env`` column.
        methods: the policies and their query costs.
        sweeps: the knob sweeps.
        max_steps: episode length cap H.
        episodes: episodes per point.
        seed: seed of the evaluation streams (CSV ``seed`` column).
        progress: optional callable receiving one line per point.
        protocol: the evaluation protocol's name (CSV ``protocol`` column).

    Returns:
        Rows with the keys :data:`RESULT_COLUMNS` (``queries_per_step`` per the cap H).
    """
    methods = list(methods)
    rows: list[dict[str, Any]] = []
    for sweep in sweeps:
        for value in sweep.values:
            value = float(value)
            for method in methods:
                env, e = sweep.make_env(value)
                stream = point_seed(seed, sweep.name, value) & 0x7FFFFFFF
                before = method.planning_counter() if method.planning_counter is not None else 0
                try:
                    returns, _ = env_rollout_returns(env, method.policy, episodes, max_steps, stream,
                                                     random_action_prob=e)
                finally:
                    env.close()
                planning = (method.planning_counter() - before) if method.planning_counter is not None else 0
                if planning % episodes:
                    raise ValueError(
                        f"{method.label}: {planning} planning queries do not split evenly over {episodes} episodes"
                    )
                per_episode = planning // episodes
                for i, ret in enumerate(returns.tolist()):
                    rows.append({
                        "method": method.label, "env": env_name, "perturbation": sweep.name,
                        "value": value, "episode": i, "return": ret, "seed": seed,
                        "queries": method.queries + per_episode,
                        "queries_per_step": per_episode / max_steps, "diverged": int(not math.isfinite(ret)),
                        "protocol": protocol,
                    })
                if progress is not None:
                    progress(f"{method.label:>9s} {sweep.name}={value:g}: mean return {returns.mean().item():.2f}")
    return rows

