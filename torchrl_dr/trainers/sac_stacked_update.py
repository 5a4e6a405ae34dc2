"""The SAC update of TorchRL's ``SACLoss`` as plain tensor code, for S stacked runs at once.

:class:`StackedSAC` holds S independent SAC learners (actor π_φ, twin critics Q_θ1, Q_θ2, their
Polyak targets Q_θ̄1, Q_θ̄2, temperature α = exp(log α)) with their parameters stacked along a run
dimension (:mod:`torchrl_dr.modules.stacked`), and does one gradient update of all of them per
call with one batched matmul per layer. It is also the *lean* single-run path (S = 1): the same
maths as the update :func:`torchrl_dr.trainers.sac.train_sac` does through ``SACLoss`` (v2, twin
critics, learned α, ``loss_function="l2"``, TD(0) target, target entropy -d_a), without the
tensordict / functional-parameter machinery (benchmarks/bench_stacked.py measures both).

One update on minibatches (s, a, r, s', term) of every run:

* target: a' = tanh(u'), u' = μ_φ(s') + σ_φ(s') ε₁, y = r + γ (1 - term) (min_i Q_θ̄i(s', a') - α log π_φ(a' | s'));
* ``loss_qvalue`` = mean_B Σ_i (Q_θi(s, a) - y)²;
* ``loss_actor`` = mean_B (α log π_φ(a | s) - min_i Q_θi(s, a)) with a = tanh(μ_φ(s) + σ_φ(s) ε₂),
  critics detached;
* ``loss_alpha`` = mean_B (-log α (log π_φ(a | s) + target_entropy));
* one Adam step on the sum, then θ̄ <- (1 - τ) θ̄ + τ θ.

log π is TorchRL's ``TanhNormal`` log-density (Normal log-density of u minus the tanh and box
Jacobians), σ = softplus(x + softplus⁻¹(1 - 0.01)) + 0.01 clamped at 1e-4 (``NormalParamExtractor``
with ``"biased_softplus_1.0"``). ε₁, ε₂ are drawn from each run's own generator, in that order.
tests/test_sac_stacked_update.py checks one update against ``SACLoss`` on the same parameters, batch
and noise.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import torch
from tensordict import TensorDict
from tensordict.nn.utils import inv_softplus
from torch import Tensor, nn
from torchrl.modules.distributions.utils import safetanh_noeps
from torchrl.objectives import SACLoss

from torchrl_dr.modules.stacked import StackedMLP, linears_of, stack_linears
from torchrl_dr.trainers.offline import make_adam

__all__ = ["StackedSAC"]


class _Copy(nn.Module):
    def __init__(self, w: Tensor, b: Tensor) -> None:
        super().__init__()
        self.weight, self.bias = w, b


def _layers_of(params, module: nn.Module) -> list[_Copy]:
    with params.to_module(module):
        return [_Copy(lin.weight.detach().clone(), lin.bias.detach().clone()) for lin in linears_of(module)]


_LEAVES = {"Linear", "ReLU", "NormalParamExtractor", "biased_softplus", "SafeProbabilisticModule", "BoxNormalizer"}


def _features_of(loss: SACLoss):
    """The state features phi(s) of the loss's networks (:class:`~torchrl_dr.modules.sac.FeatureMLP`), or None.

    Raises:
        ValueError: only one of the actor and the critic has features, or their boxes / angles differ.
    """
    from torchrl_dr.modules.sac import FeatureMLP

    def find(net):
        found = [m for m in net.modules() if isinstance(m, FeatureMLP)]
        return found[0]._features if found else None

    fa, fc = find(loss.actor_network), find(loss.qvalue_network)
    if (fa is None) != (fc is None):
        raise ValueError("StackedSAC needs the actor and the critic to see the same inputs: one of them has "
                         "state features (FeatureMLP) and the other has not")
    if fa is not None and not _same_features(fa, fc):
        raise ValueError("StackedSAC needs the actor's and the critic's state features to be equal (box, angles)")
    return fa


def _same_features(a, b) -> bool:
    return (a.angle_dims == b.angle_dims and a.state_dim == b.state_dim
            and torch.equal(a.box.center, b.box.center) and torch.equal(a.box.half_width, b.box.half_width))


class _RunBoxes:
    """The boxes of S runs as one normaliser of [S, N, d] inputs (each run its own box)."""

    def __init__(self, boxes: Sequence[Any]) -> None:
        self.center = torch.stack([b.center for b in boxes])[:, None, :]
        self.half_width = torch.stack([b.half_width for b in boxes])[:, None, :]
        self.dim = int(self.center.shape[-1])

    def normalize(self, x: Tensor) -> Tensor:
        return (x - self.center) / self.half_width


def _stacked_features(features: Sequence[Any]):
    """One features map for S runs: the shared one, or the runs' boxes stacked when only they differ.

    Raises:
        ValueError: the runs' angles or state sizes differ (the networks' inputs would).
    """
    from torchrl_dr.modules.bcq import StateFeatures

    first = features[0]
    if all(_same_features(f, first) for f in features[1:]):
        return first
    if any(f.angle_dims != first.angle_dims or f.state_dim != first.state_dim for f in features):
        raise ValueError("the stacked runs' networks must see the same state features (angles, state size)")
    return StateFeatures(_RunBoxes([f.box for f in features]), first.angle_dims, first.state_dim)


def _check_sac_loss(loss: SACLoss) -> None:
    """Raises ``ValueError`` unless ``loss`` is the SAC of ``trainers.sac.train_sac`` that StackedSAC reimplements."""
    if not isinstance(loss, SACLoss):
        raise ValueError(f"expected a torchrl SACLoss, got {type(loss).__name__}")
    settings = {"num_qvalue_nets": (loss.num_qvalue_nets, 2), "loss_function": (loss.loss_function, "l2"),
                "version": (loss._version, 2), "delay_qvalue": (loss.delay_qvalue, True),
                "delay_actor": (loss.delay_actor, False), "fixed_alpha": (loss.fixed_alpha, False),
                "min_alpha": (loss.min_log_alpha, None), "max_alpha": (loss.max_log_alpha, None)}
    bad = {k: got for k, (got, want) in settings.items() if got != want}
    leaves = {type(m).__name__ for net in (loss.actor_network, loss.qvalue_network) for m in net.modules()
              if not list(m.children())}
    actor = loss.actor_network
    try:
        extractor = actor.module[0].module[1]
        dist_ok = (actor.module[1].distribution_class.__name__ == "TanhNormal"
                   and not actor.module[1].distribution_kwargs.get("tanh_loc", False)
                   and type(extractor.scale_mapping).__name__ == "biased_softplus")
    except (AttributeError, IndexError, TypeError):
        dist_ok = False
    if bad or not leaves <= _LEAVES or not dist_ok:
        raise ValueError(
            "StackedSAC reimplements the SACLoss of torchrl_dr.trainers.sac.train_sac (2 critics, l2, v2, "
            "ReLU MLPs, TanhNormal actor with a biased-softplus scale); got "
            f"settings {bad or 'ok'}, layers {sorted(leaves)}, distribution {'ok' if dist_ok else 'other'}"
        )


class StackedSAC(nn.Module):
    """S SAC learners updated together (see the module docstring for the maths).

    Build it with :meth:`from_losses` from S ``SACLoss`` modules (one per run, e.g. built as
    :func:`torchrl_dr.trainers.sac.train_sac` builds them after ``torch.manual_seed(seed)``).

    Args:
        actor: stacked actor MLPs, [S, B, d_s] -> [S, B, 2 d_a] (loc, raw scale).
        critic: stacked critic MLPs, 2 per run (run-major), [2S, B, d_s + d_a] -> [2S, B, 1].
        target_critic: copies of ``critic``'s parameters (the Polyak targets).
        log_alpha: [S] initial log α.
        action_low, action_high: the action box [d_a].
        seeds: per run, the seed of its own noise generator (ε₁, ε₂), or a ``torch.Generator`` to
            draw from (``torch.default_generator``: the global RNG, in ``SACLoss``'s order).
        gamma: discount γ, scalar or [S].
        tau: Polyak coefficient τ.
        lr: Adam learning rate.
        target_entropy: the temperature's target entropy (TorchRL's "auto": -d_a).
        adam_impl: ``"fused"``, ``"foreach"`` or ``"single"``.
        scale_bias, scale_min, scale_lb: σ = softplus(x + scale_bias) + scale_min, at least
            scale_lb (``NormalParamExtractor("biased_softplus_1.0")``: softplus⁻¹(0.99), 0.01, 1e-4).
        features: optional state features phi(s) applied to every observation before the actor and
            the critics (:class:`~torchrl_dr.modules.bcq.StateFeatures`: the box-normalised state
            with each angle as (cos, sin), what :class:`~torchrl_dr.modules.sac.FeatureMLP`
            networks see); shared by all runs. None: the networks see the raw state.
        autocast_bf16: evaluate the losses (forward and backward matmuls) under bfloat16 autocast;
            parameters, Adam and the targets stay float32. About 1.9x the updates/s with S = 8 on
            CPUs with AMX (benchmarks/bench_stacked.py), at bfloat16 precision of the
            activations (~1e-2 relative on the losses): *not* the float32 maths of ``SACLoss``,
            off by default.
    """

    def __init__(
        self,
        actor: StackedMLP,
        critic: StackedMLP,
        target_critic: Sequence[Tensor],
        log_alpha: Tensor,
        action_low: Tensor,
        action_high: Tensor,
        seeds: Sequence[int | torch.Generator],
        *,
        gamma: float | Sequence[float] = 0.99,
        tau: float = 0.005,
        lr: float = 1e-3,
        target_entropy: float | None = None,
        adam_impl: str = "fused",
        autocast_bf16: bool = False,
        scale_bias: float | None = None,
        scale_min: float = 0.01,
        scale_lb: float = 1e-4,
        features: Callable[[Tensor], Tensor] | None = None,
    ) -> None:
        super().__init__()
        S = actor.num_runs
        if critic.num_runs != 2 * S or log_alpha.shape != (S,) or len(seeds) != S:
            raise ValueError(
                f"expected 2 critics, one log alpha and one seed per run for S={S} actors, got "
                f"{critic.num_runs} critics, log_alpha {tuple(log_alpha.shape)}, {len(seeds)} seeds"
            )
        if not 0.0 < tau <= 1.0 or not lr > 0:
            raise ValueError(f"expected tau in (0, 1] and lr > 0, got tau={tau}, lr={lr}")
        gamma_t = torch.as_tensor(gamma, dtype=torch.float32).flatten().expand(S).clone()
        if not bool(((gamma_t >= 0) & (gamma_t < 1)).all()):
            raise ValueError(f"gamma must lie in [0, 1), got {gamma_t.tolist()}")
        self.num_runs, self.tau = S, float(tau)
        self.actor, self.critic = actor, critic
        self.target_critic = [t.detach().clone() for t in target_critic]
        self.log_alpha = nn.Parameter(log_alpha.detach().clone().float())
        low, high = torch.as_tensor(action_low).float().flatten(), torch.as_tensor(action_high).float().flatten()
        self.action_dim = low.numel()
        self.register_buffer("gamma", gamma_t[:, None])
        self.register_buffer("center", (high + low) / 2)
        self.register_buffer("half_width", (high - low) / 2)
        self.affine = bool((high != 1.0).any() or (low != -1.0).any())
        self.target_entropy = float(-self.action_dim if target_entropy is None else target_entropy)
        self.scale_bias = float(inv_softplus(1.0 - scale_min) if scale_bias is None else scale_bias)
        self.scale_min, self.scale_lb = float(scale_min), float(scale_lb)
        self.autocast_bf16 = bool(autocast_bf16)
        self.features = features
        self.generators = [s if isinstance(s, torch.Generator) else torch.Generator().manual_seed(int(s)) for s in seeds]
        self.optimizer = make_adam(list(self.parameters()), lr, adam_impl)
        self.updates = 0

    @classmethod
    def from_losses(cls, losses: Sequence[SACLoss], seeds: Sequence[int | torch.Generator], **kwargs) -> "StackedSAC":
        """Stacks S ``SACLoss`` modules (live, target critic parameters and log α).

        Args:
            losses: one ``SACLoss`` per run with ``num_qvalue_nets=2`` and the same networks' shapes.
            seeds: the runs' noise seeds or generators (see the constructor).
            **kwargs: the other constructor arguments; ``action_low`` / ``action_high`` default to
                the actor's ``TanhNormal`` box, ``target_entropy`` to the loss's.

        Raises:
            ValueError: a loss without two critics, or shapes that differ between runs.
        """
        if not losses:
            raise ValueError("need at least one SACLoss")
        actors, critics, targets = [], [], []
        per_run = [_features_of(loss) for loss in losses]
        if any((f is None) != (per_run[0] is None) for f in per_run):
            raise ValueError("the stacked runs' networks must all see state features (FeatureMLP), or none")
        features = None if per_run[0] is None else _stacked_features(per_run)  # boxes may differ per run
        for loss in losses:
            _check_sac_loss(loss)
            actors.append(_layers_of(loss.actor_network_params, loss.actor_network))
            for i in range(2):
                critics.append(_layers_of(loss.qvalue_network_params[i], loss.qvalue_network))
                targets.append(_layers_of(loss.target_qvalue_network_params[i], loss.qvalue_network))
        stack = lambda per: StackedMLP([stack_linears([p[i] for p in per]) for i in range(len(per[0]))])  # noqa: E731
        kw = dict(kwargs)
        dist_kwargs = losses[0].actor_network.module[-1].distribution_kwargs
        kw.setdefault("target_entropy", float(losses[0].target_entropy))
        low = kw.pop("action_low", dist_kwargs.get("low", -1.0))
        high = kw.pop("action_high", dist_kwargs.get("high", 1.0))
        extractor = losses[0].actor_network.module[0].module[1]
        kw.setdefault("scale_min", float(extractor.scale_mapping.min_val))
        kw.setdefault("scale_bias", float(extractor.scale_mapping.bias))
        kw.setdefault("scale_lb", float(extractor.scale_lb))
        log_alpha = torch.stack([loss.log_alpha.detach().reshape(()) for loss in losses])
        kw.setdefault("features", features)
        return cls(stack(actors), stack(critics), list(stack(targets).parameters()), log_alpha, low, high, seeds, **kw)

    # ------------------------------------------------------------------ policy
    def _phi(self, obs: Tensor) -> Tensor:
        return obs if self.features is None else self.features(obs)

    def _dist(self, obs: Tensor, detach: bool = False) -> tuple[Tensor, Tensor]:
        loc, raw = self.actor(self._phi(obs), detach=detach).chunk(2, -1)
        scale = (nn.functional.softplus(raw + self.scale_bias) + self.scale_min).clamp_min(self.scale_lb)
        return loc, scale

    def _sample(self, loc: Tensor, scale: Tensor, eps: Tensor) -> tuple[Tensor, Tensor]:
        """Action in the box and its ``TanhNormal`` log-density [S, B]."""
        u = loc + eps * scale
        a = safetanh_noeps(u)
        var = scale**2
        normal = -((u - loc) ** 2) / (2 * var) - scale.log() - math.log(math.sqrt(2 * math.pi))
        ladj = 2.0 * (math.log(2.0) - u - nn.functional.softplus(-2.0 * u))
        logp = (normal - ladj).sum(-1)
        if self.affine:
            a = a * self.half_width + self.center
            logp = logp - self.half_width.abs().log().sum()
        return a, logp

    def _critic(self, obs: Tensor, action: Tensor, params=None, detach: bool = False) -> Tensor:
        x = torch.cat([self._phi(obs), action], -1)
        S, B, d = x.shape
        x = x[:, None].expand(S, 2, B, d).reshape(2 * S, B, d)
        q = self.critic.forward_with(params, x) if params is not None else self.critic(x, detach=detach)
        return q.view(S, 2, B)

    def _noise(self, batch: int) -> Tensor:
        return torch.stack([torch.randn(batch, self.action_dim, generator=g) for g in self.generators])

    # ------------------------------------------------------------------ update
    @torch.no_grad()
    def soft_value(self, obs: Tensor, runs: Sequence[int] | None = None) -> Tensor:
        """V(s) = min_i Q_θ̄i(s, a) - α log π_φ(a | s), a ~ π_φ(· | s), of every run on states [S, N, d_s] -> [S, N].

        The target critics and the current α; draws one ε per state from each run's generator,
        or only from those of ``runs`` (the other runs' rows are then computed at ε = 0 and their
        generators are left alone).
        """
        alpha = self.log_alpha.detach().exp()[:, None]  # [S, 1]
        loc, scale = self._dist(obs)
        if runs is None:
            eps = self._noise(obs.shape[1])
        else:
            eps = torch.zeros_like(loc)
            for s in runs:
                eps[s] = torch.randn(obs.shape[1], self.action_dim, generator=self.generators[s])
        a, logp = self._sample(loc, scale, eps)
        tc = [(self.target_critic[2 * i], self.target_critic[2 * i + 1]) for i in range(len(self.target_critic) // 2)]
        q = self._critic(obs, a, params=tc)
        return (q - alpha[:, None] * logp[:, None]).min(1).values

    def losses(self, obs: Tensor, action: Tensor, reward: Tensor | None, next_obs: Tensor | None,
               terminated: Tensor | None, target: Tensor | None = None) -> dict[str, Tensor]:
        """Per-run losses [S] on minibatches [S, B, ·] (``reward`` and ``terminated`` [S, B]); draws ε₁, ε₂.

        ``target``: optional critic targets y [S, B] computed by the caller (e.g. a robust target
        over next-state atoms from :meth:`soft_value`); ``reward``, ``next_obs`` and ``terminated``
        are then unused (and ε₁ is not drawn).
        """
        alpha = self.log_alpha.detach().exp()[:, None]  # [S, 1]
        if target is None:
            v_next = self.soft_value(next_obs)
            with torch.no_grad():
                target = reward + self.gamma * (~terminated.bool()).int() * v_next
        pred = self._critic(obs, action)
        loss_q = (pred - target[:, None]).square().sum(1).mean(1)
        loc, scale = self._dist(obs)
        a, logp = self._sample(loc, scale, self._noise(obs.shape[1]))
        min_q = self._critic(obs, a, detach=True).min(1).values
        loss_actor = (alpha * logp - min_q).mean(1)
        loss_alpha = (-self.log_alpha[:, None] * (logp.detach() + self.target_entropy)).mean(1)
        return {"loss_actor": loss_actor, "loss_qvalue": loss_q, "loss_alpha": loss_alpha,
                "alpha": alpha[:, 0], "entropy": -logp.detach().mean(1)}

    def update(self, obs: Tensor, action: Tensor, reward: Tensor | None, next_obs: Tensor | None,
               terminated: Tensor | None, target: Tensor | None = None) -> TensorDict:
        """One SAC update of every run (see :meth:`losses`); returns the per-run losses, batch [S]."""
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.autocast_bf16):
            out = self.losses(obs, action, reward, next_obs, terminated, target)
        total = (out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]).sum()
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        self.optimizer.step()
        with torch.no_grad():
            torch._foreach_lerp_(self.target_critic, list(self.critic.parameters()), 1 - (1 - self.tau))
        self.updates += 1
        return TensorDict({k: v.detach() for k, v in out.items()}, batch_size=[self.num_runs])

    @torch.no_grad()
    def act(self, obs: Tensor, deterministic: bool = False) -> Tensor:
        """Actions [S, B, d_a] of every run's policy (the tanh of the mean if ``deterministic``)."""
        loc, scale = self._dist(obs, detach=True)
        eps = torch.zeros_like(loc) if deterministic else self._noise(obs.shape[1])
        return self._sample(loc, scale, eps)[0]

    def full_state(self) -> dict:
        """Everything a resumed run needs: parameters, target critics, optimiser, own generators, update count."""
        return {
            "module": self.state_dict(),
            "target_critic": [t.clone() for t in self.target_critic],
            "optimizer": self.optimizer.state_dict(),
            "generators": [g.get_state() for g in self.generators],
            "updates": self.updates,
        }

    def load_full_state(self, state: dict) -> None:
        """Restores :meth:`full_state` (generators shared with the caller, e.g. the global one, included).

        Raises:
            ValueError: missing entries or target critics of other shapes.
        """
        keys = ("module", "target_critic", "optimizer", "generators", "updates")
        if not isinstance(state, dict) or any(k not in state for k in keys):
            raise ValueError(f"StackedSAC state must be a dict with entries {list(keys)}")
        if [tuple(t.shape) for t in state["target_critic"]] != [tuple(t.shape) for t in self.target_critic]:
            raise ValueError("StackedSAC state has target critics of other shapes")
        self.load_state_dict(state["module"])
        with torch.no_grad():
            for t, v in zip(self.target_critic, state["target_critic"]):
                t.copy_(v)
        self.optimizer.load_state_dict(state["optimizer"])
        for g, gs in zip(self.generators, state["generators"]):
            g.set_state(gs)
        self.updates = int(state["updates"])

    @torch.no_grad()
    def write_back(self, losses: Sequence[SACLoss]) -> None:
        """Copies run s's actor, critics, target critics and log α into ``losses[s]``."""
        if len(losses) != self.num_runs:
            raise ValueError(f"need {self.num_runs} losses, got {len(losses)}")

        def copy(stacked: list[Tensor], params, module: nn.Module, k: int) -> None:
            with params.to_module(module):
                for i, lin in enumerate(linears_of(module)):
                    lin.weight.copy_(stacked[2 * i][k].T)
                    lin.bias.copy_(stacked[2 * i + 1][k, 0])

        actor, critic = list(self.actor.parameters()), list(self.critic.parameters())
        for s, loss in enumerate(losses):
            copy(actor, loss.actor_network_params, loss.actor_network, s)
            for i in range(2):
                copy(critic, loss.qvalue_network_params[i], loss.qvalue_network, 2 * s + i)
                copy(self.target_critic, loss.target_qvalue_network_params[i], loss.qvalue_network, 2 * s + i)
            loss.log_alpha.copy_(self.log_alpha[s].reshape(loss.log_alpha.shape))
