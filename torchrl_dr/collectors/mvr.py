"""Maximum Variance Reduction (Algorithm 1 of the paper) as a TorchRL-style collector.

Glossary (code name -> paper symbol):
    budget          -> n (N in the configs): number of simulator queries
    pool C [m, di]  -> a finite candidate set standing in for S × A (uniform in the normalised box)
    sigma2 [do, m]  -> σ²_{i-1}(c, l) for every candidate c and output l
    V [do, n, m]    -> L^{-1} k(X, C) per output (L: Cholesky factor of K + λI)
    score [m]       -> Σ_l w_l σ²_{i-1}(c, l) = ‖σ_{i-1}(c)‖²_w (w = 1: the paper's ‖σ‖₂²)
    query           -> (s_i, a_i) = argmax ‖σ_{i-1}(s, a)‖₂, s_{i+1} = f(s_i, a_i) + ω_i

Incremental variance update: when x_new joins the data, the Cholesky factor gains the row
[l, p] with l = L^{-1} k(X, x_new) and p = √(k(x_new, x_new) + λ - ‖l‖²); for a pool point j,
l is column j of V and p = √(σ²_j + λ). V gains the row v = (k(x_new, C) - lᵀ V) / p and every
candidate's variance drops by v²: O(n·m) per query and output, no triangular solve and no refit.
That arithmetic is the GP's public variance API (``whitened_cross_covariance``, ``cholesky_row``,
``cholesky_pivot``, ``whitened_row_update``); the collector keeps V and σ² and never reads the
factor itself.

Device: the collector computes where its model lives (``model.to(device)`` before building it):
V, σ², the pool and the weights are kept on ``model.device``. The random draws (pools, random
queries) come from CPU generators and are moved there afterwards, so every device draws the
same numbers; the simulator stays on the CPU (queried points cross to it and the next states
come back), and the transitions, the trace and the checkpoints are CPU tensors.
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
from collections.abc import Iterator
from typing import TYPE_CHECKING

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import LazyTensorStorage, ReplayBuffer
from tqdm.auto import tqdm

from torchrl_dr.checkpointing import (
    check_int_args,
    load_checkpoint_dict,
    save_atomic,
    tensordict_from_plain,
    tensordict_to_plain,
)
from torchrl_dr.models.gp import GPDynamicsModel

if TYPE_CHECKING:
    from torchrl_dr.envs.simulator import Simulator

__all__ = ["MVRCollector"]

log = logging.getLogger(__name__)

#: query rules of the collector (``collector.strategy``).
STRATEGIES = ("mvr", "random")
_STRATEGIES = STRATEGIES
_CKPT_VERSION = 2  # 2: transitions stored as a plain dict (weights_only loading); 1 still resumes


class MVRCollector:
    """Collects the N simulator transitions of Algorithm 1 (MVR) and grows the GP world model.

    Each query picks ``argmax_{c in C} ‖σ_{i-1}(c)‖₂`` over a candidate pool C drawn uniformly in
    the normalised box [-1, 1]^(ds+da) (optionally refined by gradient ascent on ‖σ‖² from the best
    candidates), queries the simulator there, and adds the transition to the model by an incremental
    Cholesky update. Iterating yields one TensorDict per round of ``queries_per_batch`` transitions
    (keys of docs/CONTRACTS.md, plus ``max_sigma``), and every transition is written to
    ``replay_buffer``.

    **How outputs are weighed in ‖σ‖₂.** σ(s, a) is the vector of posterior stds of the GP's
    outputs, which are the *normalised* state deltas (delta / half-width of that state's box). So
    ‖σ‖₂ = √(Σ_l σ_l²) compares outputs in units of their own state box: an output whose delta
    spans more of its box (a larger prior amplitude α_l) counts more. This is the paper's unweighted
    norm. ``output_weights`` changes it to √(Σ_l w_l σ_l²): a tensor [do] of weights, or ``"prior"``
    for w_l = 1/α_l² (every output's variance relative to its prior, so each counts equally at the
    start regardless of its signal scale).

    Outputs whose prior variance w_l α_l² is below 1e-10 of the largest (e.g. Reacher's constant
    target deltas, α = 1e-6) are not tracked in V: their σ_l² <= α_l² is counted as α_l² for every
    candidate, which moves no score by more than that negligible constant.

    **Batch mode.** With ``queries_per_batch = q > 1`` a round picks q points greedily before
    querying: the posterior variance does not depend on the observed values, so each pick is added
    to the model as a *pending* input (targets unknown) and the next pick sees the reduced variance.

    **Device.** Everything the selection computes (V, σ², the pool, the output weights) lives on
    ``model.device``; the selection and noise generators are CPU generators (the draws are moved
    to the device), the simulator is queried with CPU tensors, and the transitions and
    checkpoints hold CPU tensors (the fingerprint of the initial model is device-free too).

    **Checkpoint / resume.** Every ``checkpoint_every`` rounds the queried transitions and the state
    of the noise generator are saved (atomically) to ``checkpoint_path``. With ``resume=True`` a new
    collector with the same configuration, a model equal to the initial one and the same seed
    replays the selections from the checkpoint (no simulator queries: selection does not depend on
    the observations, which come from the checkpoint), checks they match, and continues; the final
    model equals that of an uninterrupted run.

    Args:
        simulator: generative model (docs/CONTRACTS.md); queried exactly ``budget`` times.
        model: the GP world model to grow (may already hold data, no pending targets).
        budget: number of queries N (paper: 60 Pendulum, 150 Cartpole, 2000 Reacher).
        strategy: ``"mvr"`` (max-variance queries) or ``"random"`` (uniform queries in the box).
        queries_per_batch: q, points per round (and per yielded batch).
        num_candidates: m, size of the candidate pool C.
        pool_refresh_every: draw a fresh pool after this many queries (None: one fixed pool).
        refine_top: refine the best ``refine_top`` candidates by projected Adam on ‖σ‖²_w (0: off).
        refine_steps: Adam steps of the refinement.
        refine_lr: Adam learning rate (normalised units).
        output_weights: None, ``"prior"`` or a tensor [do] of weights w_l (see above).
        pool_dtype: storage dtype of V. float32 (default) halves the memory traffic of the O(n·m)
            update; the selection then uses float32 Cholesky rows (columns of V) and the model's own
            factor stays float64: with the ``mvr`` strategy and no refinement the picks are added to
            the model by one float64 block update every ``model_sync_every`` queries (and at the end
            of the budget), otherwise after every pick by a float64 triangular solve. float64: the
            model's Cholesky rows are the columns of V (no triangular solve at all).
        model_sync_every: deferred picks held before the model is updated (float32 V only); the
            model is always complete when the budget is exhausted.
        replay_buffer: TorchRL replay buffer receiving the transitions (default: a new
            ``ReplayBuffer(storage=LazyTensorStorage(budget))``).
        seed: seed of the selection generator (pools, random queries); the simulator noise uses a
            second generator seeded with ``seed + 1``.
        checkpoint_path: file for checkpoints (None: no checkpoints).
        checkpoint_every: rounds between checkpoints (and one when the budget is exhausted).
        resume: continue from ``checkpoint_path`` if it exists.
        progress: show a tqdm progress bar.

    Example:
        >>> sim = make_simulator("pendulum")
        >>> model = GPDynamicsModel.from_simulator(sim)
        >>> collector = MVRCollector(sim, model, budget=60, seed=0)
        >>> for batch in collector:
        ...     pass
        >>> collector.max_sigma_trace[-1] < collector.max_sigma_trace[0]
        True
    """

    def __init__(
        self,
        simulator: Simulator,
        model: GPDynamicsModel,
        budget: int,
        *,
        strategy: str = "mvr",
        queries_per_batch: int = 1,
        num_candidates: int = 4096,
        pool_refresh_every: int | None = None,
        refine_top: int = 0,
        refine_steps: int = 20,
        refine_lr: float = 0.05,
        output_weights: torch.Tensor | str | None = None,
        pool_dtype: torch.dtype = torch.float32,
        model_sync_every: int = 64,
        replay_buffer: ReplayBuffer | None = None,
        seed: int = 0,
        checkpoint_path: str | os.PathLike | None = None,
        checkpoint_every: int = 25,
        resume: bool = False,
        progress: bool = True,
    ) -> None:
        if strategy not in _STRATEGIES:
            raise ValueError(f"strategy must be one of {_STRATEGIES}, got {strategy!r}")
        check_int_args((("budget", budget, 1), ("queries_per_batch", queries_per_batch, 1),
                        ("num_candidates", num_candidates, 1), ("refine_top", refine_top, 0),
                        ("refine_steps", refine_steps, 0), ("checkpoint_every", checkpoint_every, 1),
                        ("model_sync_every", model_sync_every, 1)))
        if pool_refresh_every is not None and (not isinstance(pool_refresh_every, int) or pool_refresh_every < 1):
            raise ValueError(f"pool_refresh_every must be None or an int >= 1, got {pool_refresh_every!r}")
        if pool_dtype not in (torch.float32, torch.float64):
            raise ValueError(f"pool_dtype must be torch.float32 or torch.float64, got {pool_dtype}")
        if not isinstance(model, GPDynamicsModel):
            raise ValueError(f"model must be a GPDynamicsModel, got {type(model).__name__}")
        if model.num_pending:
            raise ValueError(f"model has {model.num_pending} pending targets; set them before collecting")
        if (model.state_dim, model.action_dim) != (simulator.state_dim, simulator.action_dim):
            raise ValueError(
                f"model dims (ds={model.state_dim}, da={model.action_dim}) do not match the simulator's "
                f"(ds={simulator.state_dim}, da={simulator.action_dim})"
            )
        self.simulator = simulator
        self.model = model
        #: where V, σ² and the pool live: the model's device
        self.device = model.device
        self.budget = budget
        self.strategy = strategy
        self.queries_per_batch = queries_per_batch
        self.num_candidates = num_candidates
        self.pool_refresh_every = pool_refresh_every
        self.refine_top = min(refine_top, num_candidates)
        self.refine_steps = refine_steps
        self.refine_lr = float(refine_lr)
        self.pool_dtype = pool_dtype
        self.model_sync_every = model_sync_every
        # float32 V + pool picks: Cholesky rows come from V, the model is updated in blocks
        self._defer = pool_dtype == torch.float32 and strategy == "mvr" and refine_top == 0
        self.seed = int(seed)
        self.checkpoint_path = None if checkpoint_path is None else os.fspath(checkpoint_path)
        self.checkpoint_every = checkpoint_every
        self.resume = resume
        self.progress = progress
        self.weights = self._make_weights(output_weights)
        self._weights_spec = output_weights if isinstance(output_weights, str) or output_weights is None else "tensor"
        self.replay_buffer = (
            replay_buffer if replay_buffer is not None else ReplayBuffer(storage=LazyTensorStorage(budget))
        )
        # TorchRL-collector-like aliases
        self.frames_per_batch = queries_per_batch
        self.total_frames = budget
        self._n0 = model.num_train
        self._init_fingerprint = self._fingerprint()
        self._reset_state()

    @classmethod
    def from_simulator(
        cls, simulator: Simulator, budget: int, hyperparams: str | dict | None = None, **kwargs
    ) -> "MVRCollector":
        """Builds a fresh :class:`GPDynamicsModel` for ``simulator`` and a collector around it.

        Args:
            simulator: the generative model.
            budget: number of queries N.
            hyperparams: see :meth:`GPDynamicsModel.from_simulator`.
            **kwargs: further :class:`MVRCollector` arguments.

        Returns:
            The collector (its ``model`` attribute is the new GP).
        """
        return cls(simulator, GPDynamicsModel.from_simulator(simulator, hyperparams=hyperparams), budget, **kwargs)

    # ------------------------------------------------------------------ setup
    def _make_weights(self, output_weights) -> torch.Tensor:
        do = self.model.output_dim
        if output_weights is None:
            return torch.ones(do, dtype=torch.float64, device=self.device)
        if isinstance(output_weights, str):
            if output_weights != "prior":
                raise ValueError(f"output_weights must be None, 'prior' or a tensor, got {output_weights!r}")
            return 1.0 / self.model.signal_std.detach().clone() ** 2
        w = torch.as_tensor(output_weights, dtype=torch.float64).flatten()
        if w.shape != (do,) or not torch.isfinite(w).all() or bool((w < 0).any()) or not bool((w > 0).any()):
            raise ValueError(f"output_weights must be {do} finite non-negative weights (not all 0), got {w.tolist()}")
        return w.to(self.device)

    def _fingerprint(self) -> dict:
        m = self.model
        h = hashlib.sha256()
        for t in (m.train_inputs, m.train_targets, m.lengthscales, m.signal_std, m.noise_std, self.weights):
            h.update(t.detach().cpu().contiguous().numpy().tobytes())
        return {
            "strategy": self.strategy,
            "queries_per_batch": self.queries_per_batch,
            "num_candidates": self.num_candidates,
            "pool_refresh_every": self.pool_refresh_every,
            "refine": (self.refine_top, self.refine_steps, self.refine_lr),
            "pool_dtype": str(self.pool_dtype),
            "model_sync_every": self.model_sync_every,
            "seed": self.seed,
            "n0": self._n0,
            "model_and_weights_sha256": h.hexdigest(),
        }

    def _reset_state(self) -> None:
        self.select_generator = torch.Generator().manual_seed(self.seed)
        self.noise_generator = torch.Generator().manual_seed(self.seed + 1)
        self.num_queries = 0
        self.max_sigma_trace: list[float] = []
        self._transitions: list[TensorDictBase] = []
        cap = self._n0 + self.budget
        self.model.reserve(cap)
        # outputs whose prior variance w_l α_l² is negligible (e.g. Reacher's constant target deltas,
        # α = 1e-6) are not tracked: their σ² <= α_l² moves any score by < 1e-10 of the largest term
        prior_w = self.weights * self.model.signal_std.detach() ** 2
        self._act = torch.nonzero(prior_w > 1e-10 * prior_w.max()).flatten()
        self._V = torch.zeros(len(self._act), cap, self.num_candidates, dtype=self.pool_dtype, device=self.device)
        self._deferred: list[tuple[torch.Tensor, torch.Tensor | None]] = []
        self._new_pool()
        self._since_refresh = 0

    def _round_to_sim(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Maps normalised points to (state, action) representable in the simulator's dtype.

        Returns the states, actions (in the box, in the simulator's dtype) and the exact normalised
        inputs of those, so that the model's inputs are exactly the points queried (all on the
        model's device; :meth:`_round` takes the states and actions to the CPU simulator).
        """
        s, a = self.model.denormalize_input(x)
        m = self.model
        s = torch.minimum(torch.maximum(s, m.state_low), m.state_high).to(self.simulator.dtype)
        a = torch.minimum(torch.maximum(a, m.action_low), m.action_high).to(self.simulator.dtype)
        return s, a, m.normalize_input(s, a)

    def _uniform_points(self, k: int) -> torch.Tensor:
        u = torch.rand(k, self.model.input_dim, generator=self.select_generator, dtype=torch.float64) * 2 - 1
        return self._round_to_sim(u.to(self.device))[2]

    def _new_pool(self) -> None:
        """Draws C and rebuilds V = L^{-1}k(X, C) and σ² for the data held (pending included)."""
        self.pool = self._uniform_points(self.num_candidates)
        self._pool_scaled = self.model.scale_inputs(self.pool)
        n = self.model.num_train
        prior = (self.model.signal_std**2)[:, None].expand(-1, self.num_candidates)
        if n == 0:
            self._sigma2 = prior.clone()
            return
        act = self._act
        V = self.model.whitened_cross_covariance(scaled=self._pool_scaled, outputs=act)
        self._V[:, :n] = V.to(self.pool_dtype)
        self._sigma2 = prior.clone()
        self._sigma2[act] -= (V * V).sum(1)

    @property
    def candidate_variance(self) -> torch.Tensor:
        """σ²_i(c, l) of the current pool, tracked incrementally, [m, do] float64 (a copy).

        Outputs with negligible prior variance (see the class docstring) report their prior α_l².
        """
        return self._sigma2.mT.clone()

    # ------------------------------------------------------------------ selection
    def _score(self, sigma2: torch.Tensor) -> torch.Tensor:
        return (self.weights[:, None] * sigma2.clamp_min(0)).sum(0)

    def _refine(self, start: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Projected Adam ascent of ‖σ(x)‖²_w from ``start`` [r, di]; returns (best x, its score)."""
        x = start.clone().requires_grad_(True)
        opt = torch.optim.Adam([x], lr=self.refine_lr)
        for _ in range(self.refine_steps):
            opt.zero_grad()
            loss = -self._score(self.model.posterior_var(x).mT).sum()
            loss.backward()
            opt.step()
            with torch.no_grad():
                x.clamp_(-1.0, 1.0)  # projection onto the box S × A
        xr = self._round_to_sim(x.detach())[2]
        with torch.no_grad():
            scores = self._score(self.model.posterior_var(xr).mT)
        best = int(torch.argmax(scores))
        return xr[best], scores[best]

    def _flush(self) -> None:
        """Adds the deferred picks to the model (block update; those without targets as pending)."""
        if not self._deferred:
            return
        known = [(x, y) for x, y in self._deferred if y is not None]
        unknown = [x for x, y in self._deferred if y is None]
        if known:
            self.model.add_data(torch.stack([x for x, _ in known]), torch.stack([y for _, y in known]))
        if unknown:
            self.model.add_data(torch.stack(unknown), None)
        self._deferred = []

    def _select_one(self) -> torch.Tensor:
        """Picks one point, updates V and σ², and adds the point to the model (or defers it); returns x."""
        if self.pool_refresh_every is not None and self._since_refresh >= self.pool_refresh_every:
            self._flush()
            self._new_pool()
            self._since_refresh = 0
        model, act = self.model, self._act
        n = model.num_train + len(self._deferred)  # rows of V
        score = self._score(self._sigma2)
        j = int(torch.argmax(score))
        self.max_sigma_trace.append(float(score[j].sqrt()))
        if self._defer:
            # float32 V, pool point: the Cholesky row is column j of V, its pivot √(σ²_j + λ); the
            # model gets the point later by one float64 block update (see ``model_sync_every``).
            x = self.pool[j]
            l = self._V[:, :n, j]
            p = model.cholesky_pivot(self._sigma2[act, j], outputs=act)
            self._deferred.append((x, None))
        else:
            self._flush()
            cross = None
            if self.strategy == "mvr":
                x = self.pool[j]
                if self.refine_top > 0 and n > 0:  # with no data σ² = α² is flat: nothing to refine
                    top = torch.topk(score, self.refine_top).indices
                    xr, sr = self._refine(self.pool[top])
                    if sr > score[j]:
                        x = xr
                        j = -1
                if j >= 0 and self.pool_dtype == torch.float64:
                    cross = self._V[:, :n, j].unsqueeze(1)  # column j of V is the new Cholesky row
            else:
                x = self._uniform_points(1)[0]
            model.add_data(x[None], None, cross_rows=cross, cross_outputs=act)
            l, p = model.cholesky_row(n, outputs=act)  # the row [l, p] x added, float64
        v = model.whitened_row_update(x, (l, p), self._V[:, :n], self._pool_scaled, outputs=act)  # [do_act, m]
        self._V[:, n] = v.to(self.pool_dtype)
        self._sigma2[act] -= v * v
        self._since_refresh += 1
        return x

    # ------------------------------------------------------------------ rounds
    def _transition_td(self, s, a, s_next, trace) -> TensorDict:
        q = s.shape[0]
        r = self.simulator.reward(s, a, s_next).reshape(q, 1)
        flags = torch.zeros(q, 1, dtype=torch.bool, device=s.device)
        return TensorDict(
            {
                "observation": s,
                "action": a,
                "max_sigma": torch.tensor(trace, dtype=torch.float64),
                "next": {
                    "observation": s_next,
                    "reward": r,
                    "done": flags.clone(),
                    "terminated": flags.clone(),
                    "truncated": flags.clone(),
                },
            },
            batch_size=[q],
        )

    def _round(self, q: int, replay: TensorDictBase | None = None) -> TensorDict:
        t0 = len(self.max_sigma_trace)
        xs = torch.stack([self._select_one() for _ in range(q)])
        s_dev, a_dev, _ = self._round_to_sim(xs)
        s, a = s_dev.cpu(), a_dev.cpu()  # the simulator, the transitions and checkpoints live on the CPU
        if replay is None:
            s_next = self.simulator.query(s, a, generator=self.noise_generator)
        else:
            if not (torch.equal(replay["observation"], s) and torch.equal(replay["action"], a)):
                raise ValueError(
                    "checkpoint does not match this collector: replayed selections differ from the "
                    "checkpointed queries (different seed, configuration, simulator or initial model?)"
                )
            s_next = replay["next", "observation"]
        y = self.model.normalize_delta(s_dev, s_next.to(self.device))
        n_pending = self.model.num_pending  # the round's earliest picks (in the model as pending inputs)
        if n_pending:
            self.model.set_pending_targets(y[:n_pending])
        waiting = [i for i, (_, t) in enumerate(self._deferred) if t is None]
        if len(waiting) != q - n_pending:
            raise RuntimeError(f"internal error: {len(waiting)} deferred picks for {q - n_pending} targets")
        for i, t in zip(waiting, y[n_pending:], strict=True):
            self._deferred[i] = (self._deferred[i][0], t)
        self.num_queries += q
        if len(self._deferred) >= self.model_sync_every or self.num_queries >= self.budget:
            self._flush()
        return self._transition_td(s, a, s_next, self.max_sigma_trace[t0:])

    def __len__(self) -> int:
        return math.ceil(self.budget / self.queries_per_batch)

    def __iter__(self) -> Iterator[TensorDict]:
        done = self._maybe_resume()
        bar = tqdm(total=self.budget, initial=done, disable=not self.progress, desc=f"{self.strategy} queries")
        rounds = 0
        try:
            while self.num_queries < self.budget:
                q = min(self.queries_per_batch, self.budget - self.num_queries)
                td = self._round(q)
                self._transitions.append(td)
                self.replay_buffer.extend(td)
                rounds += 1
                bar.update(q)
                bar.set_postfix(max_sigma=f"{self.max_sigma_trace[-1]:.3g}")
                if self.checkpoint_path is not None and (
                    rounds % self.checkpoint_every == 0 or self.num_queries >= self.budget
                ):
                    self.save_checkpoint(self.checkpoint_path)
                log.debug("MVR query %d/%d max sigma %.4g", self.num_queries, self.budget, self.max_sigma_trace[-1])
                yield td
        finally:
            bar.close()

    def sync_model(self) -> GPDynamicsModel:
        """Adds any deferred picks (float32 V) to the model now and returns it.

        The model is always complete once the budget is exhausted; call this to use it mid-run
        (between yielded batches). Syncing at other points than the automatic ones changes the
        block structure of the Cholesky updates, so the model then equals an uninterrupted run's
        only up to rounding, not bitwise.
        """
        if self.model.num_pending or any(t is None for _, t in self._deferred):
            raise RuntimeError("cannot sync the model in the middle of a round")
        self._flush()
        return self.model

    def run(self) -> GPDynamicsModel:
        """Exhausts the collector (all remaining queries) and returns the model f̂_n = μ_n."""
        for _ in self:
            pass
        return self.model

    @property
    def transitions(self) -> TensorDict:
        """All transitions queried so far, TensorDict [num_queries]."""
        if not self._transitions:
            raise ValueError("no transitions collected yet")
        return torch.cat(self._transitions)

    def shutdown(self) -> None:
        """No-op (TorchRL collector interface)."""

    # ------------------------------------------------------------------ checkpoints
    def save_checkpoint(self, path: str | os.PathLike) -> None:
        """Atomically writes the queried transitions, the trace and the noise-generator state."""
        path = os.fspath(path)
        state = {
            "version": _CKPT_VERSION,
            "fingerprint": self._init_fingerprint,
            "num_queries": self.num_queries,
            "transitions": tensordict_to_plain(self.transitions) if self._transitions else None,
            "noise_generator": self.noise_generator.get_state(),
        }
        save_atomic(state, path)

    def _maybe_resume(self) -> int:
        if not self.resume or self.checkpoint_path is None or not os.path.exists(self.checkpoint_path):
            return self.num_queries
        if self.num_queries or self.max_sigma_trace:
            return self.num_queries  # already running or resumed in this process
        state = load_checkpoint_dict(
            self.checkpoint_path,
            ("version", "fingerprint", "num_queries", "transitions", "noise_generator"),
            "MVR checkpoint",
        )
        if state["version"] not in (1, _CKPT_VERSION):
            raise ValueError(f"checkpoint version {state.get('version')} is not 1 or {_CKPT_VERSION}")
        if not isinstance(state["fingerprint"], dict):
            raise ValueError(
                f"checkpoint {self.checkpoint_path} has a {type(state['fingerprint']).__name__} fingerprint, expected a dict"
            )
        if state["fingerprint"] != self._init_fingerprint:
            diff = {
                k: (state["fingerprint"].get(k), v)
                for k, v in self._init_fingerprint.items()
                if state["fingerprint"].get(k) != v
            }
            raise ValueError(f"checkpoint {self.checkpoint_path} was written with another configuration: {diff}")
        done = int(state["num_queries"])
        if done > self.budget:
            raise ValueError(f"checkpoint holds {done} queries, more than the budget {self.budget}")
        if done == 0:
            return 0
        stored = state["transitions"]
        if stored is not None:
            stored = tensordict_from_plain(stored, f"transitions of MVR checkpoint {self.checkpoint_path}")
        if not isinstance(stored, TensorDictBase) or len(stored) < done:
            got = f"{len(stored)} transitions" if isinstance(stored, TensorDictBase) else type(stored).__name__
            raise ValueError(
                f"checkpoint {self.checkpoint_path} records {done} queries but holds {got}; expected a TensorDict "
                f"of at least {done} transitions"
            )
        rb_len = len(self.replay_buffer)
        if rb_len not in (0, done):
            raise ValueError(
                f"replay buffer holds {rb_len} transitions; expected 0 (it is refilled) or {done} (already filled)"
            )
        pos = 0
        while pos < done:
            q = min(self.queries_per_batch, done - pos)
            td = self._round(q, replay=stored[pos : pos + q])
            self._transitions.append(td)
            if rb_len == 0:
                self.replay_buffer.extend(td)
            pos += q
        self.noise_generator.set_state(state["noise_generator"])
        log.info("resumed MVR from %s at %d/%d queries", self.checkpoint_path, done, self.budget)
        return done
