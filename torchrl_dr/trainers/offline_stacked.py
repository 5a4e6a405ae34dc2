"""S independent offline runs (FQI or single-sample TV RFQI) trained in one process, stacked.

:class:`StackedOfflineTrainer` takes S project loss modules (:class:`~torchrl_dr.objectives.FQILoss`
or :class:`~torchrl_dr.objectives.RFQILoss` with ``sample_mode="single"``, ``divergence="tv"``),
one per run, built as the sequential pipeline builds them (``torch.manual_seed(seed)`` then
:func:`torchrl_dr.pipeline.stages.offline.build_loss`). It stacks their networks along a run dimension
(:mod:`torchrl_dr.modules.stacked`) and does, for every run at once, exactly the update of
:class:`~torchrl_dr.trainers.OfflineTrainer` on that loss:

* minibatch indices ``torch.randint(N, (B,), generator=g_s)`` with ``g_s`` seeded by the run's
  seed (what ``OfflineTrainer(seed=s)``'s replay-buffer sampler draws);
* the loss's random numbers (VAE noise, target latents, actor latents) from a copy of the run's
  loss generator, drawn in the loss's order and shapes;
* the loss maths of ``FQILoss.forward`` / ``RFQILoss`` (see those modules for the symbols),
  evaluated with one batched matmul per layer for all runs;
* one Adam step over the stacked parameters (elementwise, so per run the same step) and the
  target update of the target actor and critics: Polyak θ' <- (1 - τ) θ' + τ θ (``"soft"``) or
  a copy θ' <- θ after every M-th update (``"hard"``, TorchRL ``HardUpdate``'s schedule).

The losses may use angle features (``angle_dims``: the data are mapped once by the loss's
``_obs``) and, for RFQI, ``tv_target`` ``"closed_form"`` (no dual network), ``"dual"`` or
``"dual_clamped"`` with any ``tv_floor``: ``"batch"``, ``"zero"`` or ``"state_sample"`` (m = γ
q_α(V(s_j)) over each run's own fixed uniform state sample and decoder latents, refreshed every
``floor_every`` updates with the target networks, as :class:`~torchrl_dr.objectives.RFQILoss`
does; the runs must share ``floor_quantile``, ``floor_every`` and the sample size). K-sample
targets and the KL / χ² duals are not reimplemented (they raise ``ValueError``).

So run s of a stacked training follows the sequential run with the same seed up to float
rounding (tests/test_offline_stacked.py). Runs may differ in seed, radius ρ and discount γ; every
other setting must agree (it changes shapes or code paths). :meth:`write_back` copies the trained
weights into the S loss modules, so their policies and ``state_dict`` are used as usual.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor, nn
from torchrl.record.loggers.csv import CSVLogger

from torchrl_dr.modules.stacked import StackedMLP, linears_of, stack_linears
from torchrl_dr.modules.bcq import ActionVAE, DualNetwork, PerturbationActor, TwinCritic
from torchrl_dr.objectives.fqi import FQILoss
from torchrl_dr.objectives.construction import clip_to_value_range
from torchrl_dr.objectives.rfqi import RFQILoss, tv_sample_target
from torchrl_dr.trainers.offline import make_adam

__all__ = ["StackedOfflineTrainer"]

_SAME = ("observation_dim", "action_dim", "angle_dims", "feature_dim", "sample_mode", "lmbda", "num_target_actions", "reward_bounds", "target_bf16", "value_clip")


class _Frozen(nn.Module):
    """A stand-in layer carrying (weight, bias) copies for :func:`stack_linears`."""

    def __init__(self, w: Tensor, b: Tensor) -> None:
        super().__init__()
        self.weight, self.bias = w, b


class StackedOfflineTrainer:
    """Trains S FQI / single-sample TV RFQI runs stacked in one process (see the module docstring).

    Args:
        losses: one loss module per run (all ``FQILoss`` or all single-sample TV ``RFQILoss``);
            their current weights, target weights, generators, ρ and γ are the runs' start.
        data: the offline transitions, flat batch [N], with ``observation``, ``action``,
            ``("next", "observation")``, ``("next", "reward")`` [N, 1] and ``("next", "terminated")``
            [N, 1], shared by all runs (e.g. a radius sweep), or a list of S such datasets, one per
            run (e.g. a seed sweep, sizes may differ); checked once here (finite, rewards inside
            ``reward_bounds``).
        seeds: the runs' minibatch-sampler seeds (``OfflineTrainer(seed=...)``).

    Keyword Args:
        batch_size: minibatch size B of every run.
        lr: Adam learning rate.
        tau: Polyak coefficient τ of the target networks (``target_update="soft"``).
        target_update: ``"soft"`` (Polyak τ every update, TorchRL ``SoftUpdate``) or ``"hard"``
            (θ' <- θ after every ``target_update_period``-th update, TorchRL ``HardUpdate``), as
            :class:`~torchrl_dr.trainers.OfflineTrainer`.
        target_update_period: M, updates between hard copies.
        adam_impl: ``"fused"``, ``"foreach"`` or ``"single"``.
        log_dirs: optional per-run CSV log directories (``<dir>/<exp_name>/scalars/*.csv``, the
            layout and keys of ``OfflineTrainer``'s logs).
        exp_name: CSV experiment name.
        log_every: updates between log rows (0: never).

    Raises:
        ValueError: mixed or unsupported losses, settings that differ between runs, a seed count
            that is not S, or bad data.
    """

    def __init__(
        self,
        losses: Sequence[FQILoss],
        data: TensorDictBase | Sequence[TensorDictBase],
        seeds: Sequence[int],
        *,
        batch_size: int = 100,
        lr: float = 1e-3,
        tau: float = 0.005,
        target_update: str = "soft",
        target_update_period: int = 200,
        adam_impl: str = "fused",
        log_dirs: Sequence[str | Path] | None = None,
        exp_name: str = "train",
        log_every: int = 0,
    ) -> None:
        losses = list(losses)
        self._check_losses(losses)
        S = len(losses)
        if len(seeds) != S:
            raise ValueError(f"need one seed per run: {S} losses, {len(seeds)} seeds")
        if batch_size < 1 or not lr > 0 or not 0.0 < tau <= 1.0 or log_every < 0:
            raise ValueError(
                f"expected batch_size >= 1, lr > 0, tau in (0, 1], log_every >= 0; got {batch_size}, {lr}, {tau}, {log_every}"
            )
        if target_update not in ("soft", "hard"):
            raise ValueError(f"target_update must be 'soft' or 'hard', got {target_update!r}")
        if target_update == "hard" and (isinstance(target_update_period, bool) or int(target_update_period) != target_update_period
                                        or target_update_period < 1):
            raise ValueError(f"target_update_period must be an int >= 1, got {target_update_period!r}")
        self.target_update, self.target_update_period = target_update, int(target_update_period)
        if log_dirs is not None and len(log_dirs) != S:
            raise ValueError(f"need one log dir per run: {S} losses, {len(log_dirs)} log dirs")
        first = losses[0]
        for i, l in enumerate(losses):
            if getattr(l, "model_horizon", 1) != 1:
                raise ValueError(f"loss {i} has model_horizon={l.model_horizon}: the stacked trainer has the one-step "
                                 "backup only (train it with OfflineTrainer)")
        self.losses, self.num_runs, self.batch_size, self.tau = losses, S, int(batch_size), float(tau)
        self.robust = isinstance(first, RFQILoss)
        self.value_clip = first.value_clip
        self.lmbda, self.n_target = first.lmbda, first.num_target_actions
        self.latent_dim = first.vae_network.latent_dim
        self.latent_clip = first.vae_network.latent_clip
        self.phi = first.actor_network.phi
        self.target_bf16 = first.target_bf16
        self.gamma = torch.tensor([l.gamma for l in losses])[:, None]  # [S, 1]
        self.rho = torch.tensor([l.rho for l in losses])[:, None] if self.robust else None
        # tv_target="closed_form" has no dual network eta(s, a) (RFQILoss builds none)
        self.uses_dual = self.robust and first.dual_network is not None
        self.value_scale = torch.tensor([float(l.value_scale) for l in losses]) if self.robust else None
        self.tv_floor = first.tv_floor if self.robust else None
        self.tv_target = first.tv_target if self.robust else None
        self._init_state_floor(losses)
        self._prepare_data(first, data)
        self.loss_generators = [torch.Generator().manual_seed(0) for _ in losses]
        for g, l in zip(self.loss_generators, losses):
            g.set_state(l.generator.get_state())
        self.sampler_generators = [torch.Generator().manual_seed(int(s)) for s in seeds]

        self.vae_encoder = StackedMLP.from_modules([l.vae_network.encoder for l in losses])
        self.vae_head = stack_linears([l.vae_network.enc_head for l in losses])
        self.vae_decoder = StackedMLP.from_modules([l.vae_network.decoder for l in losses])
        self.actor = self._stack(losses, "actor_network", "actor_network_params")
        self.critic = self._stack(losses, "qvalue_network", "qvalue_network_params")
        self.num_heads = first.qvalue_network.num_heads
        self.target_actor = [p.detach().clone() for p in self._stack(losses, "actor_network", "target_actor_network_params").parameters()]
        self.target_critic = [p.detach().clone() for p in self._stack(losses, "qvalue_network", "target_qvalue_network_params").parameters()]
        self.dual = StackedMLP.from_modules([l.dual_network.net for l in losses]) if self.uses_dual else None
        self.modules = nn.ModuleDict({"vae_encoder": self.vae_encoder, "vae_head": self.vae_head,
                                      "vae_decoder": self.vae_decoder, "actor": self.actor, "critic": self.critic})
        if self.dual is not None:
            self.modules["dual"] = self.dual
        self.optimizer = make_adam(list(self.modules.parameters()), lr, adam_impl)
        self.updates = 0
        self.log_every = int(log_every)
        self.loggers = [CSVLogger(exp_name=exp_name, log_dir=str(d)) for d in log_dirs] if log_dirs is not None else None

    # ------------------------------------------------------------------ construction
    @staticmethod
    def _check_losses(losses: list) -> None:
        if not losses:
            raise ValueError("need at least one loss module (one per run)")
        kinds = {type(l) for l in losses}
        if len(kinds) != 1 or kinds.pop() not in (FQILoss, RFQILoss):
            raise ValueError(f"all runs must use FQILoss or all RFQILoss, got {sorted(t.__name__ for t in {type(l) for l in losses})}")
        for l in losses:
            if l.sample_mode != "single":
                raise ValueError(f"stacked training supports sample_mode='single' only, got {l.sample_mode!r}")
            if isinstance(l, RFQILoss) and (l.divergence != "tv" or l.per_sample_rho):
                raise ValueError(f"stacked RFQI supports the TV dual with a constant rho, got divergence={l.divergence!r}, per_sample_rho={l.per_sample_rho}")
        nets = (("vae_network", ActionVAE), ("actor_network", PerturbationActor), ("qvalue_network", TwinCritic))
        for l in losses:
            uses_dual = isinstance(l, RFQILoss) and l.dual_network is not None
            for name, cls in nets + ((("dual_network", DualNetwork),) if uses_dual else ()):
                if type(getattr(l, name)) is not cls:
                    raise ValueError(f"stacked training reimplements the default {cls.__name__} as {name}, "
                                     f"got a {type(getattr(l, name)).__name__}")
        first = losses[0]
        for l in losses[1:]:
            for attr, a, b in (("phi", l.actor_network.phi, first.actor_network.phi),
                               ("latent_clip", l.vae_network.latent_clip, first.vae_network.latent_clip),
                               ("latent_dim", l.vae_network.latent_dim, first.vae_network.latent_dim)):
                if a != b:
                    raise ValueError(f"runs must share {attr}: {b!r} vs {a!r}")
            for name in _SAME + (("tv_floor", "tv_target", "floor_quantile", "floor_every", "floor_clip")
                           if isinstance(first, RFQILoss) else ()):
                if getattr(l, name) != getattr(first, name):
                    raise ValueError(f"runs must share {name}: {getattr(first, name)!r} vs {getattr(l, name)!r}")
            for box in ("action_box", "observation_box"):
                a, b = getattr(first, box), getattr(l, box)
                if (a is None) != (b is None) or (a is not None and not (torch.equal(a.center, b.center) and torch.equal(a.half_width, b.half_width))):
                    raise ValueError(f"runs must share {box}")

    def _stack(self, losses, module_name: str, params_name: str) -> StackedMLP:
        per_run = []
        for l in losses:
            module = getattr(l, module_name)
            with getattr(l, params_name).to_module(module):
                per_run.append([_Frozen(lin.weight.detach().clone(), lin.bias.detach().clone()) for lin in linears_of(module)])
        return StackedMLP([stack_linears([p[i] for p in per_run]) for i in range(len(per_run[0]))])

    def _prepare_data(self, loss: FQILoss, data: TensorDictBase | Sequence[TensorDictBase]) -> None:
        """Checks the data once and stores it normalised, all runs' datasets concatenated."""
        datasets = [data] if isinstance(data, TensorDictBase) else list(data)
        if len(datasets) not in (1, self.num_runs):
            raise ValueError(f"need one dataset for all runs or one per run ({self.num_runs}), got {len(datasets)}")
        parts = [self._check_dataset(loss, d, i) for i, d in enumerate(datasets)]
        sizes = [p[0].shape[0] for p in parts]
        if len(parts) == 1:
            sizes = sizes * self.num_runs
        self.num_transitions = torch.tensor(sizes)
        self.offsets = torch.tensor([0, *sizes[:-1]]).cumsum(0) if len(parts) > 1 else torch.zeros(self.num_runs, dtype=torch.long)
        self.obs, self.act, self.next_obs, self.reward, self.alive = (torch.cat(t) for t in zip(*parts))

    @staticmethod
    def _check_dataset(loss: FQILoss, data: TensorDictBase, i: int) -> tuple[Tensor, ...]:
        if not isinstance(data, TensorDictBase) or data.batch_dims != 1 or data.shape[0] == 0:
            raise ValueError(f"dataset {i} must be a non-empty TensorDict with a flat batch [N], got {type(data).__name__}")
        n = data.shape[0]
        keys = ("observation", "action", ("next", "observation"), ("next", "reward"), ("next", "terminated"))
        missing = [k for k in keys if k not in data.keys(include_nested=True)]
        if missing:
            raise ValueError(f"dataset {i} lacks the keys {missing}")
        obs, act, nxt = (data.get(k).to(torch.float32) for k in keys[:3])
        reward, term = data.get(("next", "reward")), data.get(("next", "terminated"))
        for name, t, d in (("observation", obs, loss.observation_dim), ("action", act, loss.action_dim),
                           ("next observation", nxt, loss.observation_dim)):
            if t.shape != (n, d):
                raise ValueError(f"dataset {i}: {name} must have shape [{n}, {d}], got {tuple(t.shape)}")
            if not torch.isfinite(t).all():
                raise ValueError(f"dataset {i}: {name}s contain {int((~torch.isfinite(t)).sum())} NaN or inf value(s)")
        if reward.shape != (n, 1) or term.shape != (n, 1):
            raise ValueError(f"dataset {i}: reward and terminated must have shape [{n}, 1], got "
                             f"{tuple(reward.shape)}, {tuple(term.shape)}")
        return (loss._obs(obs), loss.action_box.normalize(act), loss._obs(nxt),
                loss._map_reward(reward, f"dataset {i} reward").squeeze(-1), (~term.squeeze(-1).bool()).to(torch.float32))

    # ------------------------------------------------------------------ networks
    def _vae_decode(self, obs: Tensor, z: Tensor) -> Tensor:
        return torch.tanh(self.vae_decoder(torch.cat([obs, z], -1)))

    def _perturb(self, actor_out: Tensor, action: Tensor) -> Tensor:
        return (action + self.phi * torch.tanh(actor_out)).clamp(-1.0, 1.0)

    def _critic(self, obs: Tensor, action: Tensor, params=None, detach: bool = False) -> Tensor:
        """Q of every head [S, heads, rows] from inputs [S, rows, ·]."""
        x = torch.cat([obs, action], -1)
        S, rows, d = x.shape
        x = x[:, None].expand(S, self.num_heads, rows, d).reshape(S * self.num_heads, rows, d)
        q = self.critic.forward_with(params, x) if params is not None else self.critic(x, detach=detach)
        return q.view(S, self.num_heads, rows)

    def _randn(self, rows: int) -> Tensor:
        return torch.stack([torch.randn(rows, self.latent_dim, generator=g) for g in self.loss_generators])

    @torch.no_grad()
    def _next_state_value(self, next_obs: Tensor, latents: Tensor | None = None) -> Tensor:
        """V(s') [S, B]: max over n decoded, perturbed actions of the target critics' λ-mix.

        ``latents`` [S, B * n, latent_dim] (clipped) replace the decoder latents drawn from the runs'
        loss generators (the fixed latents of the state-sample floor).
        """
        S, B, _ = next_obs.shape
        n = self.n_target
        rep = next_obs.repeat_interleave(n, 1)
        z = self._randn(B * n).clamp(-self.latent_clip, self.latent_clip) if latents is None else latents
        ta = [(self.target_actor[2 * i], self.target_actor[2 * i + 1]) for i in range(len(self.target_actor) // 2)]
        tc = [(self.target_critic[2 * i], self.target_critic[2 * i + 1]) for i in range(len(self.target_critic) // 2)]
        block = max(256, 4096 // S)
        mixed = []
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.target_bf16):
            for s_blk, z_blk in zip(rep.split(block, 1), z.split(block, 1)):
                dec = self._vae_decode(s_blk, z_blk)
                a = self._perturb(self.actor.forward_with(ta, torch.cat([s_blk, dec], -1)), dec)
                q = self._critic(s_blk, a, params=tc).float()
                mixed.append(self.lmbda * q.min(1).values + (1.0 - self.lmbda) * q.max(1).values)
        return torch.cat(mixed, 1).view(S, B, n).max(-1).values

    # ------------------------------------------------------------------ TV floor over S
    def _init_state_floor(self, losses: Sequence[FQILoss]) -> None:
        """Stacks the runs' fixed floor samples and floor state (``tv_floor="state_sample"``)."""
        self.state_floor = self.robust and self.tv_floor == "state_sample"
        if not self.state_floor:
            return
        shapes = {(tuple(l._floor_features.shape), tuple(l._floor_latents.shape)) for l in losses}
        if len(shapes) != 1:
            raise ValueError(f"runs must share the floor sample size (floor_states), got shapes {sorted(shapes)}")
        values, ages = [l._floor_value for l in losses], {l._floor_age for l in losses}
        if len(ages) != 1 or len({v is None for v in values}) != 1:
            raise ValueError(f"runs must start from the same floor schedule: floor ages {sorted(ages)}, "
                             f"values {values}")
        self.floor_features = torch.stack([l._floor_features for l in losses])  # [S, n, feature_dim]
        self.floor_latents = torch.stack([l._floor_latents for l in losses])  # [S, n * n_target, latent_dim]
        self.floor_quantile, self.floor_every = losses[0].floor_quantile, losses[0].floor_every
        self.floor_clip = losses[0].floor_clip
        self.gamma64 = torch.tensor([l.gamma for l in losses], dtype=torch.float64)
        self.floor_value = None if values[0] is None else torch.tensor(values, dtype=torch.float64)  # [S]
        self.floor_age = ages.pop()

    @torch.no_grad()
    def state_sample_floor(self) -> Tensor:
        """m [S] (float64): γ q_α(V(s_j)) over each run's fixed state sample, with the current target nets.

        With ``floor_clip`` each run's quantile is first projected onto [0, 1 / (1 - γ)], as the loss does.
        """
        v = self._next_state_value(self.floor_features, self.floor_latents)
        q = torch.quantile(v.double(), self.floor_quantile, dim=1)
        return self.gamma64 * (clip_to_value_range(q, self.gamma64) if self.floor_clip else q)

    def _floor(self, y: Tensor) -> Tensor:
        """m [S, 1] of every run for this update (the state-sample estimate ages by one update)."""
        if self.tv_floor == "batch":
            return y.min(1, keepdim=True).values
        if self.tv_floor == "zero":
            return torch.zeros(self.num_runs, 1)
        if self.floor_value is None or self.floor_age >= self.floor_every:
            self.floor_value, self.floor_age = self.state_sample_floor(), 0
        self.floor_age += 1
        return self.floor_value.to(y.dtype)[:, None]

    # ------------------------------------------------------------------ update
    def sample_indices(self) -> Tensor:
        """Next minibatch indices [S, B] into the concatenated data, one generator per run
        (``OfflineTrainer``'s draws ``randint(N_s, (B,))`` on run s's own dataset)."""
        return torch.stack([torch.randint(0, int(n), (self.batch_size,), generator=g) + int(o)
                            for g, n, o in zip(self.sampler_generators, self.num_transitions, self.offsets)])

    def losses_of(self, idx: Tensor) -> dict[str, Tensor]:
        """Per-run losses and diagnostics [S] of the minibatches ``idx`` [S, B] (draws the losses' noise)."""
        obs, act = self.obs[idx], self.act[idx]
        noise = self._randn(idx.shape[1])
        h = torch.relu(self.vae_encoder(torch.cat([obs, act], -1)))
        mean, log_std = self.vae_head(h).chunk(2, -1)
        std = log_std.clamp(-4.0, 15.0).exp()
        recon = self._vae_decode(obs, mean + std * noise)
        recon_loss = (recon - act).square().mean((1, 2))
        kl = -0.5 * (1 + std.square().log() - mean.square() - std.square()).mean((1, 2))
        out = {"loss_vae": recon_loss + 0.5 * kl}

        with torch.no_grad():
            value = self._next_state_value(self.next_obs[idx])
            if self.value_clip:  # the loss's value_clip: V(s') onto [0, 1 / (1 - gamma)]
                clipped = clip_to_value_range(value, self.gamma)
                clip_fraction = (clipped != value).to(value.dtype).mean(1)
                value = clipped
            y = self.reward[idx] + self.gamma * self.alive[idx] * value
            if self.robust:
                eta = self._dual(obs, act).detach() if self.uses_dual else None
                floor = self._floor(y)
                target = tv_sample_target(y, floor, self.rho, self.tv_target, eta)  # the loss's own TV target
            else:
                target = y
        q = self._critic(obs, act)
        out["loss_qvalue"] = (q - target[:, None]).square().mean(2).sum(1)

        with torch.no_grad():
            z = self._randn(idx.shape[1]).clamp(-self.latent_clip, self.latent_clip)
            sampled = self._vae_decode(obs, z)
        perturbed = self._perturb(self.actor(torch.cat([obs, sampled], -1)), sampled)
        out["loss_actor"] = -self._critic(obs, perturbed, detach=True)[:, 0].mean(1)
        out["pred_value"] = q.detach().mean((1, 2))
        out["target_value"] = target.mean(1)
        if self.value_clip:
            out["value_clip_fraction"] = clip_fraction
        if self.robust:
            out["nominal_target_value"] = y.mean(1)
            out["tv_floor_value"] = floor.squeeze(-1)
        if self.uses_dual:
            eta = self._dual(obs, act)
            objective = eta - (eta - y).clamp_min(0.0) - self.rho * (eta - floor).clamp_min(0.0)
            out["loss_dual"] = -objective.mean(1) / self.value_scale
            out["dual_value"] = eta.detach().mean(1)
        return out

    def _dual(self, obs: Tensor, act: Tensor) -> Tensor:
        return self.value_scale[:, None] * self.dual(torch.cat([obs, act], -1)).squeeze(-1)

    def step(self) -> TensorDict:
        """One update of every run; returns the per-run losses and diagnostics, batch [S] (detached)."""
        out = self.losses_of(self.sample_indices())
        total = sum(v.sum() for k, v in out.items() if k.startswith("loss_"))
        if not torch.isfinite(total):
            raise FloatingPointError(f"non-finite loss at update {self.updates}: {out}")
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        self.optimizer.step()
        with torch.no_grad():
            live = list(self.actor.parameters()) + list(self.critic.parameters())
            if self.target_update == "soft":
                # SoftUpdate's weight 1 - eps with eps = 1 - tau (same rounding)
                torch._foreach_lerp_(self.target_actor + self.target_critic, live, 1 - (1 - self.tau))
            elif (self.updates + 1) % self.target_update_period == 0:
                # HardUpdate(value_network_update_interval=M) copies after the M-th, 2M-th, ... update
                torch._foreach_copy_(self.target_actor + self.target_critic, live)
        self.updates += 1
        return TensorDict({k: v.detach() for k, v in out.items()}, batch_size=[self.num_runs])

    def train(self, total_updates: int) -> TensorDict:
        """Updates every run until ``total_updates``; logs per run every ``log_every``; returns the last step's outputs."""
        if total_updates < self.updates:
            raise ValueError(f"total_updates={total_updates} is below the {self.updates} updates already done")
        out = None
        t_last, n_last = time.perf_counter(), self.updates
        while self.updates < total_updates:
            out = self.step()
            if self.loggers is not None and self.log_every and self.updates % self.log_every == 0:
                now = time.perf_counter()
                rate = (self.updates - n_last) / max(now - t_last, 1e-12)
                t_last, n_last = now, self.updates
                for s, logger in enumerate(self.loggers):
                    for key, value in out[s].items():
                        logger.log_scalar(key, float(value), step=self.updates)
                    logger.log_scalar("updates_per_second", rate, step=self.updates)
        return out

    # ------------------------------------------------------------------ export
    @torch.no_grad()
    def write_back(self) -> list[FQILoss]:
        """Copies every run's trained (and target) weights into its loss module; returns the losses."""
        def copy(stacked: list[Tensor], layers: list[nn.Module], s: int, per_run: int) -> None:
            for i, lin in enumerate(layers):
                w, b = stacked[2 * i], stacked[2 * i + 1]
                ws, bs = w[s * per_run:(s + 1) * per_run], b[s * per_run:(s + 1) * per_run]
                if isinstance(lin, nn.Linear):
                    lin.weight.copy_(ws[0].T)
                    lin.bias.copy_(bs[0, 0])
                else:
                    lin.weight.copy_(ws)
                    lin.bias.copy_(bs.reshape(lin.bias.shape))

        for s, l in enumerate(self.losses):
            heads = self.num_heads
            copy(list(self.vae_encoder.parameters()), linears_of(l.vae_network.encoder), s, 1)
            copy(list(self.vae_head.parameters()), [l.vae_network.enc_head], s, 1)
            copy(list(self.vae_decoder.parameters()), linears_of(l.vae_network.decoder), s, 1)
            for net, params, stacked, per in (
                ("actor_network", "actor_network_params", list(self.actor.parameters()), 1),
                ("actor_network", "target_actor_network_params", self.target_actor, 1),
                ("qvalue_network", "qvalue_network_params", list(self.critic.parameters()), heads),
                ("qvalue_network", "target_qvalue_network_params", self.target_critic, heads),
            ):
                module = getattr(l, net)
                with getattr(l, params).to_module(module):
                    copy(stacked, linears_of(module), s, per)
            if self.uses_dual:
                copy(list(self.dual.parameters()), linears_of(l.dual_network.net), s, 1)
            l.generator.set_state(self.loss_generators[s].get_state())
            if self.state_floor:
                l._floor_value = None if self.floor_value is None else float(self.floor_value[s])
                l._floor_age = self.floor_age
        return self.losses
