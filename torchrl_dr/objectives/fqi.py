"""Fitted Q-Iteration with a BCQ-style actor (the non-robust baseline of RFQI) as a LossModule.

Glossary (code name -> paper / RFQI symbol):
    gamma               -> discount gamma
    reward_bounds       -> (r_min, r_max): rewards are mapped to r~ = (r - r_min) / (r_max - r_min)
                           in [0, 1], so values lie in [0, 1/(1 - gamma)] (the duals' assumption)
    y, y_k              -> one-step backups r~ + gamma (1 - terminated) V(s'), per next-state atom
    next_state_value    -> V(s') = max_j [lmbda min_i Q'_i(s', a_j) + (1 - lmbda) max_i Q'_i(s', a_j)],
                           a_j = xi'(s', a_hat_j), a_hat_j ~ G_omega(s') (targets primed)
    lmbda               -> 0.75, the clipped double-Q mixing weight of BCQ / RFQI

Data (docs/CONTRACTS.md, "Offline transition data"): ``observation`` [B, d_s], ``action`` [B, d_a]
(simulator units), ``("next", "observation")``, ``("next", "reward")`` [B, 1],
``("next", "terminated")`` [B, 1]; in K-sample mode ``("next", "observation_samples")`` [B, K, d_s],
``("next", "reward_samples")`` [B, K, 1] and optionally ``("next", "terminated_samples")``
[B, K, 1]. Bootstrapping stops on ``terminated`` (not on ``done``/``truncated``), as TorchRL's TD0.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import Tensor, nn
from torchrl.data import TensorSpec
from torchrl.objectives.common import LossModule
from torchrl.objectives.utils import ValueEstimators

from torchrl_dr.modules.bcq import ActionVAE, BCQPolicy, BoxNormalizer, PerturbationActor, StateFeatures, TwinCritic
from torchrl_dr.objectives.construction import BackupEstimator, as_network, clip_to_value_range, resolve_spaces
from torchrl_dr.objectives.construction import as_bounds as _as_bounds

__all__ = ["FQILoss"]

SampleMode = Literal["single", "k_samples"]


class FQILoss(LossModule):
    """Non-robust FQI with a BCQ actor: targets r~ + gamma (1 - terminated) V(s') (mean over atoms).

    ``forward`` returns ``loss_vae`` (reconstruction + 0.5 KL of the action VAE), ``loss_qvalue``
    (sum over the twin critics of the mean squared error to the target), ``loss_actor``
    (-Q_theta1 of the perturbed decoded actions; critics detached) and diagnostics. Each loss only
    reaches its own networks, so their sum can be minimised by one optimiser.

    Args:
        observation_dim: d_s, the raw state dimension (or None: read from ``observation_spec``).
        action_dim: d_a (used for the default networks; or None: read from ``action_spec``).

    Keyword Args:
        action_bounds: (low, high) of the simulator's action box; actions are normalised to [-1, 1].
            Not needed with a bounded ``action_spec``.
        observation_bounds: optional (low, high) box to normalise observations to [-1, 1].
        action_spec: the TorchRL spec of the action (``Bounded``, e.g. ``env.action_spec``, or a
            ``Composite`` holding ``"action"``): gives ``action_dim`` and ``action_bounds``.
        observation_spec: the TorchRL spec of the observation (or ``env.observation_spec``, a
            ``Composite`` holding the observation key): gives ``observation_dim``, and
            ``observation_bounds`` when it is bounded. Explicit dims or bounds given beside a spec
            must agree with it (``ValueError`` otherwise); built from specs or from the equivalent
            dims and bounds, the loss is the same (same parameters, same losses).
        angle_dims: state coordinates that are angles (``sim.angle_dims``): every network sees them
            as (cos theta, sin theta) (:class:`StateFeatures`), so Q has no seam at +-pi. ``()``
            (default): the networks see the normalised state. The networks' observation input has
            ``feature_dim = observation_dim + len(angle_dims)`` entries.
        reward_bounds: (r_min, r_max) of one-step rewards (``sim.reward_bounds``); rewards are mapped
            to [0, 1] before any backup. A reward outside the bounds raises ``ValueError``. ``None``
            (FQI only) keeps rewards as they are.
        gamma: discount gamma (also settable with :meth:`make_value_estimator`).
        sample_mode: ``"single"`` (one s' per (s, a): ``("next", "observation")``) or
            ``"k_samples"`` (K atoms per (s, a): ``("next", "observation_samples")``; FQI averages
            the K backups, i.e. the nominal expectation).
        vae_network, actor_network, qvalue_network: replacements for the default
            :class:`ActionVAE`, :class:`PerturbationActor`, :class:`TwinCritic` with the same call
            signatures (state features [..., feature_dim], normalised actions; the critic returns
            [..., n_heads]). The actor and the critic may also be the user's own TensorDict modules
            (e.g. ``TensorDictModule(MLP(...), in_keys=["features", "action"], out_keys=[...])``; a
            critic's output is [..., n_heads]): they receive the state features at their first in key
            and the normalised action at their second (:class:`~torchrl_dr.objectives.construction.TensorDictCall`),
            and their first out key is read. The VAE must be an ``ActionVAE``-like module.
        phi: perturbation bound of the default actor (normalised units).
        lmbda: mixing weight of min / max over critic heads in the target (0.75).
        num_target_actions: decoded candidate actions per next state in the target (10).
        num_target_actions_per_sample: candidates per atom in K-sample mode (default:
            ``num_target_actions``). The target's cost grows as K times this number (K = 16 at 10
            per atom is ~11x FQI's update time, at 3 per atom ~3-5x, see benchmarks/bench_rfqi.py),
            but fewer candidates bias V(s'_k) low and the robust infimum picks exactly the unlucky
            atoms (tests/test_losses.py's chain: max error 0.06 at 10, 0.47 at 3).
        target_bf16: evaluate the target's candidate actions (decoder, target actor, target
            critics; no gradients) under bfloat16 autocast. About 2.4x faster on CPUs with AMX /
            AVX512-BF16 (benchmarks/bench_rfqi.py), at ~0.5% relative error on V(s'); off by default.
        value_clip: project V(s') onto [0, 1 / (1 - gamma)] in every backup
            (:func:`clip_to_value_range`), so y stays in that range too. Every valid value lies
            there, because rewards are mapped to [0, 1]; the projected backup is still a
            gamma-contraction with the same fixed point, but the critic's extrapolation on
            off-data actions can no longer feed overestimates back into its own targets (on
            Cartpole the unprojected MVR+FQI critic ended at Q = 218-422, above the valid 100).
            The share of projected values of each minibatch is the ``value_clip_fraction``
            output. Needs ``reward_bounds``; off by default.
        model_horizon: H, the steps of each backup (single-sample FQI only). H = 1 is the one-step
            backup. H > 1 rolls f̂'s mean forward from the data's s' with the greedy action of
            the target networks (the argmax of V's decoded candidates) and backs up
            y = r̃_0 + sum_{h=1}^{H-1} gamma^h r̃_h + gamma^H V(s_H) (model-based value expansion).
            Each refresh of the target networks then propagates value H steps instead of one: at
            the appendix's Pendulum budget (2000 updates, Polyak 0.005, so about 10 refreshes) the
            one-step critic sees a 10-step horizon of gamma's 100. On model data the rollout adds
            no model beyond the one that generated D. Needs ``model_step`` and ``reward_bounds``.
        model_step: ``(state, action) -> (next_state, reward)`` in simulator units, batched: f̂'s
            mean transition (``GPModelEnv.mean_transition``). Used only when ``model_horizon > 1``;
            it may be set after construction (``loss.model_step = env.mean_transition``), as
            rebuilding a trained loss for its policy needs no model.
        seed: seed of the loss's generator (VAE noise, decoder latents).
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable TensorDict keys (set with ``set_keys``); next-step keys live under "next".

        Attributes:
            observation: ``"observation"``.
            action: ``"action"``.
            reward: ``"reward"`` (read as ``("next", reward)``).
            done: ``"done"`` (accepted for TorchRL compatibility; bootstrapping uses terminated).
            terminated: ``"terminated"`` (read as ``("next", terminated)``).
            observation_samples: ``"observation_samples"`` (``("next", ...)``, K-sample mode).
            reward_samples: ``"reward_samples"`` (``("next", ...)``, K-sample mode).
            terminated_samples: ``"terminated_samples"`` (``("next", ...)``, optional).
        """

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        reward: NestedKey = "reward"
        done: NestedKey = "done"
        terminated: NestedKey = "terminated"
        observation_samples: NestedKey = "observation_samples"
        reward_samples: NestedKey = "reward_samples"
        terminated_samples: NestedKey = "terminated_samples"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    default_value_estimator = ValueEstimators.TD0
    out_keys = ["loss_vae", "loss_qvalue", "loss_actor", "pred_value", "target_value"]

    actor_network: nn.Module
    qvalue_network: nn.Module
    actor_network_params: TensorDictParams
    qvalue_network_params: TensorDictParams
    target_actor_network_params: TensorDictParams
    target_qvalue_network_params: TensorDictParams

    def __init__(
        self,
        observation_dim: int | None = None,
        action_dim: int | None = None,
        *,
        action_bounds: tuple | None = None,
        observation_bounds: tuple | None = None,
        action_spec: TensorSpec | None = None,
        observation_spec: TensorSpec | None = None,
        angle_dims: Sequence[int] = (),
        reward_bounds: tuple[float, float] | None = None,
        gamma: float = 0.99,
        sample_mode: SampleMode = "single",
        vae_network: nn.Module | None = None,
        actor_network: nn.Module | None = None,
        qvalue_network: nn.Module | None = None,
        phi: float = 0.05,
        lmbda: float = 0.75,
        num_target_actions: int = 10,
        num_target_actions_per_sample: int | None = None,
        target_bf16: bool = False,
        value_clip: bool = False,
        model_horizon: int = 1,
        model_step: Callable[[Tensor, Tensor], tuple[Tensor, Tensor]] | None = None,
        seed: int = 0,
    ) -> None:
        super().__init__()
        observation_dim, action_dim, action_bounds, observation_bounds = resolve_spaces(
            observation_dim, action_dim, action_bounds, observation_bounds, action_spec, observation_spec,
            self.tensor_keys.observation,
        )
        if observation_dim < 1 or action_dim < 1:
            raise ValueError(f"observation_dim and action_dim must be >= 1, got {observation_dim}, {action_dim}")
        if sample_mode not in ("single", "k_samples"):
            raise ValueError(f"sample_mode must be 'single' or 'k_samples', got {sample_mode!r}")
        if not 0.0 <= lmbda <= 1.0:
            raise ValueError(f"lmbda must lie in [0, 1], got {lmbda}")
        if num_target_actions < 1:
            raise ValueError(f"num_target_actions must be >= 1, got {num_target_actions}")
        per_sample = num_target_actions if num_target_actions_per_sample is None else num_target_actions_per_sample
        if per_sample < 1:
            raise ValueError(f"num_target_actions_per_sample must be >= 1, got {per_sample}")
        self._set_gamma(gamma)
        self.observation_dim = observation_dim
        self.action_dim = action_dim
        self.sample_mode = sample_mode
        self.lmbda = float(lmbda)
        self.num_target_actions = int(num_target_actions)
        self.num_target_actions_per_sample = int(per_sample)
        self.target_block_rows = 4096
        self.target_bf16 = bool(target_bf16)

        self.action_box = BoxNormalizer(*_as_bounds(action_bounds, "action_bounds"))
        if self.action_box.dim != action_dim:
            raise ValueError(f"action_bounds have dim {self.action_box.dim}, expected action_dim={action_dim}")
        self.observation_box = (
            BoxNormalizer(*_as_bounds(observation_bounds, "observation_bounds"))
            if observation_bounds is not None
            else None
        )
        if self.observation_box is not None and self.observation_box.dim != observation_dim:
            raise ValueError(
                f"observation_bounds have dim {self.observation_box.dim}, expected {observation_dim}"
            )
        self.features = StateFeatures(self.observation_box, angle_dims, observation_dim)
        self.angle_dims = self.features.angle_dims
        self.feature_dim = self.features.dim
        if reward_bounds is not None:
            r_min, r_max = (float(reward_bounds[0]), float(reward_bounds[1]))
            if not (torch.isfinite(torch.tensor([r_min, r_max])).all() and r_max > r_min):
                raise ValueError(f"reward_bounds must be finite with r_max > r_min, got {reward_bounds}")
            self.reward_bounds: tuple[float, float] | None = (r_min, r_max)
        else:
            self.reward_bounds = None
        if value_clip and self.reward_bounds is None:
            raise ValueError("value_clip=True needs reward_bounds: the value range [0, 1 / (1 - gamma)] holds only "
                             "for rewards mapped to [0, 1]")
        self.value_clip = bool(value_clip)
        self._value_clip_fraction: Tensor | None = None
        if isinstance(model_horizon, bool) or int(model_horizon) != model_horizon or model_horizon < 1:
            raise ValueError(f"model_horizon must be an integer >= 1, got {model_horizon!r}")
        if model_horizon > 1 and sample_mode != "single":
            raise ValueError(f"model_horizon={model_horizon} expands single-sample backups only, got "
                             f"sample_mode={sample_mode!r}")
        if model_horizon > 1 and self.reward_bounds is None:
            raise ValueError(f"model_horizon={model_horizon} needs reward_bounds: the model's rewards are mapped "
                             "to [0, 1] like the data's")
        if model_step is not None and not callable(model_step):
            raise ValueError(f"model_step must be callable (state, action) -> (next_state, reward), "
                             f"got {type(model_step).__name__}")
        self.model_horizon = int(model_horizon)
        self.model_step = model_step

        self.generator = torch.Generator().manual_seed(int(seed))
        fd = self.feature_dim
        if isinstance(vae_network, TensorDictModuleBase):
            raise ValueError("vae_network must be an ActionVAE-like nn.Module (forward, decode, sample_latent, "
                             "latent_dim), not a TensorDict module")
        self.vae_network = vae_network if vae_network is not None else ActionVAE(fd, action_dim)
        actor = as_network(actor_network) if actor_network is not None else PerturbationActor(fd, action_dim, phi)
        critic = as_network(qvalue_network) if qvalue_network is not None else TwinCritic(fd, action_dim)
        self.convert_to_functional(actor, "actor_network", create_target_params=True)
        self.convert_to_functional(critic, "qvalue_network", create_target_params=True)

    # ------------------------------------------------------------------ configuration
    def _set_gamma(self, gamma: float) -> None:
        gamma = float(gamma)
        if not 0.0 <= gamma < 1.0:
            raise ValueError(f"gamma must lie in [0, 1), got {gamma}")
        self.gamma = gamma

    @property
    def value_scale(self) -> float:
        """1 / (1 - gamma): the upper end of the value range when rewards lie in [0, 1]."""
        return 1.0 / (1.0 - self.gamma)

    def make_value_estimator(self, value_type: ValueEstimators | None = None, **hyperparams) -> "FQILoss":
        """Set the one-step (TD0) backup's discount: ``make_value_estimator(gamma=0.99)``.

        The (robust) backup is computed by the loss itself; only TD0 is meaningful.
        """
        if value_type not in (None, ValueEstimators.TD0):
            raise NotImplementedError(f"{type(self).__name__} only supports a TD0 backup, got {value_type}")
        unknown = set(hyperparams) - {"gamma", "device"}
        if unknown:
            raise ValueError(f"unsupported value-estimator hyperparameters {sorted(unknown)}; only gamma")
        if "gamma" in hyperparams:
            self._set_gamma(hyperparams["gamma"])
        self.value_type = ValueEstimators.TD0
        return self

    @property
    def value_estimator(self) -> BackupEstimator:
        """The loss's own (robust) TD0 backup as a TorchRL value estimator (:class:`BackupEstimator`).

        ``loss.value_estimator.value_estimate(td)`` is the target the critic regresses on; its
        discount is ``loss.gamma`` (set it with :meth:`make_value_estimator`).
        """
        est = self.__dict__.get("_backup_estimator")
        if est is None or est.loss is not self:
            est = BackupEstimator(self)
            self.__dict__["_backup_estimator"] = est  # not a submodule: the state dict is unchanged
        return est

    def __setattr__(self, name: str, value) -> None:
        if name == "value_estimator":
            raise AttributeError(f"{type(self).__name__} computes its own TD0 backup (loss.value_estimator is "
                                 "read-only); set its discount with make_value_estimator(gamma=...)")
        super().__setattr__(name, value)

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    @property
    def in_keys(self) -> list[NestedKey]:
        """Keys read from a batch: observation, action and the next-step keys of the sample mode."""
        k = self.tensor_keys
        keys = [k.observation, k.action, ("next", k.terminated)]
        if self.sample_mode == "single":
            keys += [("next", k.observation), ("next", k.reward)]
        else:
            keys += [("next", k.observation_samples), ("next", k.reward_samples)]
        return keys

    def get_extra_state(self) -> dict:
        """The loss's own generator state and discount γ (saved with ``state_dict``)."""
        return {"generator": self.generator.get_state(), "gamma": self.gamma}

    def set_extra_state(self, state: dict) -> None:
        """Restores what :meth:`get_extra_state` saved.

        Raises:
            ValueError: ``state`` lacks ``generator`` or ``gamma``.
        """
        if not isinstance(state, dict) or not {"generator", "gamma"} <= set(state):
            got = sorted(state) if isinstance(state, dict) else type(state).__name__
            raise ValueError(f"FQILoss extra state must be a dict with 'generator' and 'gamma', got {got}")
        self.generator.set_state(state["generator"])
        self._set_gamma(state["gamma"])

    # ------------------------------------------------------------------ policy
    def policy(self, num_samples: int = 10, seed: int = 0) -> TensorDictModule:
        """The BCQ evaluation policy pi(s) = argmax_j Q_theta1(s, a_j) over decoded candidates.

        Args:
            num_samples: n candidate actions decoded per state (BCQ: 10; the released RFQI
                ``select_action``: 100).
            seed: seed of the policy's own latent generator (same seed, same actions).

        Returns:
            A ``TensorDictModule`` reading ``observation`` and writing ``action`` in the simulator's
            action box; it shares (does not copy) the loss's live parameters.
        """
        return BCQPolicy(
            self.vae_network,
            self.actor_network,
            self.qvalue_network,
            self.action_box,
            self.features,
            num_samples=num_samples,
            seed=seed,
            observation_key=self.tensor_keys.observation,
            action_key=self.tensor_keys.action,
        )

    # ------------------------------------------------------------------ data
    def _map_reward(self, reward: Tensor, name: str) -> Tensor:
        if not torch.isfinite(reward).all():
            raise ValueError(f"{name} contains NaN or inf")
        if self.reward_bounds is None:
            return reward
        r_min, r_max = self.reward_bounds
        tol = 1e-5 * (r_max - r_min)
        lo, hi = reward.min().item(), reward.max().item()
        if lo < r_min - tol or hi > r_max + tol:
            raise ValueError(
                f"{name} outside reward_bounds={self.reward_bounds}: got values in [{lo}, {hi}]"
            )
        return (reward - r_min) / (r_max - r_min)

    def _obs(self, x: Tensor) -> Tensor:
        """The networks' input phi(s) of raw states (normalised, angles as (cos, sin))."""
        return self.features(x)

    def _get(self, td: TensorDictBase, key: NestedKey, what: str) -> Tensor:
        value = td.get(key, None)
        if value is None:
            raise KeyError(f"{type(self).__name__} ({self.sample_mode} mode) needs {what} at key {key!r}")
        return value

    def _get_finite(self, td: TensorDictBase, key: NestedKey, what: str) -> Tensor:
        value = self._get(td, key, what)
        if not torch.isfinite(value).all():
            bad = int((~torch.isfinite(value)).sum())
            raise ValueError(f"{what} at key {key!r} contain {bad} NaN or inf value(s); expected finite data")
        return value

    def _backups(self, td: TensorDictBase) -> Tensor:
        """One-step backups y = r~ + gamma (1 - term) V(s'): [B] (single mode) or [B, K] (K atoms)."""
        k = self.tensor_keys
        if self.sample_mode == "single":
            next_obs = self._obs(self._get_finite(td, ("next", k.observation), "next observations"))
            reward = self._map_reward(self._get(td, ("next", k.reward), "rewards"), "reward")
            term = self._get(td, ("next", k.terminated), "terminated flags")
            if reward.shape != (*td.batch_size, 1) or term.shape != (*td.batch_size, 1):
                raise ValueError(
                    f"expected reward and terminated of shape [B, 1] = {[*td.batch_size, 1]}, "
                    f"got {tuple(reward.shape)} and {tuple(term.shape)}"
                )
            alive = (~term.squeeze(-1).bool()).to(next_obs.dtype)
            if self.model_horizon > 1:
                raw_next = self._get_finite(td, ("next", k.observation), "next observations")
                return self._expanded_backups(raw_next, reward.squeeze(-1), alive)
            value = self._clipped(self._next_state_value(next_obs, self.num_target_actions))
            return reward.squeeze(-1) + self.gamma * alive.to(value.dtype) * value
        next_obs = self._obs(self._get_finite(td, ("next", k.observation_samples), "K next-state samples"))
        reward = self._map_reward(self._get(td, ("next", k.reward_samples), "K reward samples"), "reward_samples")
        if next_obs.ndim != 3 or reward.shape != (*next_obs.shape[:2], 1):
            raise ValueError(
                f"expected observation_samples [B, K, d_s] and reward_samples [B, K, 1], got "
                f"{tuple(next_obs.shape)} and {tuple(reward.shape)}"
            )
        term = td.get(("next", k.terminated_samples), None)
        b, n_atoms = next_obs.shape[:2]
        value = self._next_state_value(next_obs.reshape(b * n_atoms, -1), self.num_target_actions_per_sample)
        value = self._clipped(value.view(b, n_atoms))
        alive = torch.ones_like(value) if term is None else (~term.squeeze(-1).bool()).to(value.dtype)
        return reward.squeeze(-1) + self.gamma * alive * value

    def _clipped(self, value: Tensor) -> Tensor:
        """V(s') projected onto the value range with ``value_clip`` (recording the projected share), else V(s')."""
        if not self.value_clip:
            return value
        clipped = clip_to_value_range(value, self.gamma)
        self._value_clip_fraction = (clipped != value).to(value.dtype).mean()
        return clipped

    @torch.no_grad()
    def _expanded_backups(self, next_state: Tensor, reward: Tensor, alive: Tensor) -> Tensor:
        """H-step backups through ``model_step`` (``model_horizon`` = H > 1). [B].

        From the data's s' = s_1 the greedy action a_h of the target networks (the argmax of
        :meth:`_next_state_value`'s candidates) is stepped through f̂'s mean for h = 1 .. H - 1;
        the result is r̃_0 + sum_h gamma^h r̃_h + gamma^H V(s_H), with every term after r̃_0
        dropped where the data's transition terminated. The model's rollouts do not terminate.
        """
        if self.model_step is None:
            raise ValueError(f"model_horizon={self.model_horizon} needs model_step (f̂'s mean transition), "
                             "set loss.model_step = env.mean_transition")
        y, disc, state = reward, self.gamma * alive, next_state
        for _ in range(1, self.model_horizon):
            _, action = self._next_state_value(self._obs(state), self.num_target_actions, return_action=True)
            nxt, r = self.model_step(state, self.action_box.unnormalize(action))
            if nxt.shape != state.shape or r.reshape(-1).shape != reward.shape:
                raise ValueError(f"model_step returned next states {tuple(nxt.shape)} and rewards {tuple(r.shape)}; "
                                 f"expected {tuple(state.shape)} and {tuple(reward.shape)}")
            r = self._map_reward(r.reshape(reward.shape).to(reward.dtype), "model_step reward")
            y = y + disc * r
            disc = disc * self.gamma
            state = nxt.to(next_state.dtype)
        value = self._clipped(self._next_state_value(self._obs(state), self.num_target_actions))
        return y + disc.to(value.dtype) * value

    @torch.no_grad()
    def _next_state_value(self, next_obs: Tensor, n: int, latents: Tensor | None = None,
                          return_action: bool = False) -> Tensor | tuple[Tensor, Tensor]:
        """V(s') = max over n decoded, perturbed actions of the target critics' lmbda-mix. [N].

        ``next_obs`` are state features [N, feature_dim]; ``latents`` ([N * n, latent_dim], optional)
        replace the decoder latents drawn from the loss's generator. With ``return_action`` also
        the maximising candidate (normalised action, [N, d_a]).
        """
        rep = next_obs.repeat_interleave(n, 0)
        z = self.vae_network.sample_latent((rep.shape[0],), self.generator, rep) if latents is None else latents
        mixed, actions = [], []
        # Row blocks keep the 750-wide activations in cache (same numbers as one block).
        autocast = torch.autocast(rep.device.type, dtype=torch.bfloat16, enabled=self.target_bf16)
        with self.target_actor_network_params.to_module(self.actor_network), autocast:
            with self.target_qvalue_network_params.to_module(self.qvalue_network):
                for s_blk, z_blk in zip(rep.split(self.target_block_rows), z.split(self.target_block_rows)):
                    a = self.actor_network(s_blk, self.vae_network.decode(s_blk, z_blk))
                    q = self.qvalue_network(s_blk, a).to(next_obs.dtype)
                    mixed.append(self.lmbda * q.min(-1).values + (1.0 - self.lmbda) * q.max(-1).values)
                    if return_action:
                        actions.append(a.to(next_obs.dtype))
        if not return_action:
            return torch.cat(mixed).view(-1, n).max(-1).values
        best = torch.cat(mixed).view(-1, n).max(-1)
        cand = torch.cat(actions).view(best.values.shape[0], n, -1)
        return best.values, cand.gather(1, best.indices[:, None, None].expand(-1, 1, cand.shape[-1])).squeeze(1)

    def _target(self, td: TensorDictBase, obs: Tensor, action: Tensor) -> tuple[Tensor, dict]:
        """Nominal target: the backup (single) or its mean over the K atoms."""
        y = self._backups(td)
        return (y if y.ndim == 1 else y.mean(-1)), {}

    def _extra_losses(self, td: TensorDictBase, obs: Tensor, action: Tensor, aux: dict) -> dict:
        return {}

    # ------------------------------------------------------------------ loss
    @staticmethod
    def _flat(tensordict: TensorDictBase) -> TensorDictBase:
        """The batch as a flat [B] TensorDict (leading dims such as [B, T] flattened; [] becomes [1])."""
        if not isinstance(tensordict, TensorDictBase):
            raise ValueError(f"expected a TensorDict of transitions, got {type(tensordict).__name__}")
        return tensordict if tensordict.batch_dims == 1 else tensordict.reshape(-1)

    def _inputs(self, tensordict: TensorDictBase) -> tuple[Tensor, Tensor]:
        """State features φ(s) [B, feature_dim] and normalised actions [B, d_a] of a flat batch."""
        k = self.tensor_keys
        raw_obs = self._get_finite(tensordict, k.observation, "observations")
        action = self.action_box.normalize(self._get_finite(tensordict, k.action, "actions"))
        if raw_obs.shape[-1] != self.observation_dim or action.shape[-1] != self.action_dim:
            raise ValueError(
                f"expected observation [B, {self.observation_dim}] and action [B, {self.action_dim}], "
                f"got {tuple(raw_obs.shape)} and {tuple(action.shape)}"
            )
        return self._obs(raw_obs), action

    @torch.no_grad()
    def backup_target(self, tensordict: TensorDictBase) -> Tensor:
        """The critic's regression target of every transition (what ``target_value`` averages).

        FQI: the mean one-step backup; RFQI: the robust target. Draws decoder latents from the
        loss's generator, as :meth:`forward` does.

        Args:
            tensordict: transitions, any batch shape (keys in the module docstring).

        Returns:
            The targets, shaped like the batch.
        """
        flat = self._flat(tensordict)
        obs, action = self._inputs(flat)
        target, _ = self._target(flat, obs, action)
        return target.reshape(tensordict.batch_size)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Losses and diagnostics of one minibatch.

        Args:
            tensordict: transitions with any batch shape, e.g. [B] or [B, T] (keys in the module
                docstring); leading dims are flattened, so a [4, 25] batch gives the losses of the
                same 100 transitions as a flat [100] batch.

        Returns:
            TensorDict (batch []) of ``loss_vae``, ``loss_qvalue``, ``loss_actor``, ``pred_value``,
            ``target_value``, ``value_clip_fraction`` with ``value_clip`` (and the subclass's extras).

        Raises:
            KeyError: a key the sample mode needs is missing.
            ValueError: wrong shapes, NaN/inf observations, actions or rewards, or rewards outside
                ``reward_bounds``.
        """
        tensordict = self._flat(tensordict)
        obs, action = self._inputs(tensordict)

        # Action VAE: reconstruction + 0.5 KL(N(mean, std) || N(0, I)) as in BCQ.
        noise = torch.randn(
            *obs.shape[:-1], self.vae_network.latent_dim, generator=self.generator, dtype=obs.dtype
        )
        recon, mean, std = self.vae_network(obs, action, noise)
        recon_loss = (recon - action).square().mean()
        kl = -0.5 * (1 + (std.square()).log() - mean.square() - std.square()).mean()
        loss_vae = recon_loss + 0.5 * kl

        # Critic regression on the (robust) target.
        with torch.no_grad():
            target, aux = self._target(tensordict, obs, action)
        q = self.qvalue_network(obs, action)
        loss_qvalue = (q - target.unsqueeze(-1)).square().mean(0).sum()

        # Actor: ascend Q_theta1 of perturbed decoded actions, critics detached.
        with torch.no_grad():
            z = self.vae_network.sample_latent(obs.shape[:-1], self.generator, obs)
            sampled = self.vae_network.decode(obs, z)
        perturbed = self.actor_network(obs, sampled)
        with self.qvalue_network_params.detach().to_module(self.qvalue_network):
            q_actor = self.qvalue_network(obs, perturbed)[..., 0]
        loss_actor = -q_actor.mean()

        out = {
            "loss_vae": loss_vae,
            "loss_qvalue": loss_qvalue,
            "loss_actor": loss_actor,
            "pred_value": q.detach().mean(),
            "target_value": target.mean(),
        }
        if self.value_clip:
            out["value_clip_fraction"] = self._value_clip_fraction
        out.update(self._extra_losses(tensordict, obs, action, aux))
        return TensorDict(out, batch_size=[])
