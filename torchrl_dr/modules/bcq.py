"""BCQ-style networks used by FQI / RFQI (Fujimoto et al. 2019, as in the released RFQI).

All networks work on *normalised* actions in [-1, 1]^|A| (the losses map the simulator's action
box to it and back). Shapes: observations [..., d_s], actions [..., d_a].

Glossary (code name -> RFQI / BCQ symbol):
    ActionVAE           -> the generative model G_omega of behaviour actions (latent dim 2|A|)
    PerturbationActor   -> xi_phi(s, a) with |xi| <= phi (phi = 0.05 in RFQI)
    TwinCritic          -> Q_theta1, Q_theta2 (one module, two heads, batched matmuls)
    DualNetwork         -> eta(s, a), the functional TV dual variable of single-sample RFQI
    StateFeatures       -> the input map of every network: box-normalised coordinates, with each
                           angle theta replaced by (cos theta, sin theta) (no seam at +-pi)
    BCQPolicy           -> pi(s) = argmax_{a_j} Q_theta1(s, a_j), a_j = a_hat_j + xi(s, a_hat_j),
                           a_hat_j ~ G_omega(s), j = 1..n

Every network is replaceable: the losses only use the call signatures documented here.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import torch
from tensordict.nn import TensorDictModule
from torch import Tensor, nn

__all__ = [
    "mlp",
    "ActionVAE",
    "PerturbationActor",
    "TwinCritic",
    "DualNetwork",
    "BCQPolicy",
    "BoxNormalizer",
    "StateFeatures",
]


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int) -> nn.Sequential:
    """ReLU MLP ``in_dim -> hidden... -> out_dim`` (no output activation)."""
    layers: list[nn.Module] = []
    last = in_dim
    for h in hidden:
        layers += [nn.Linear(last, h), nn.ReLU()]
        last = h
    layers.append(nn.Linear(last, out_dim))
    return nn.Sequential(*layers)


class BoxNormalizer(nn.Module):
    """Affine map of a box [low, high] to [-1, 1] and back (buffers travel with the state dict).

    Args:
        low: lower bounds, shape [d].
        high: upper bounds, shape [d], ``high > low`` elementwise.
    """

    def __init__(self, low: Tensor, high: Tensor) -> None:
        super().__init__()
        low = torch.as_tensor(low, dtype=torch.float32).flatten()
        high = torch.as_tensor(high, dtype=torch.float32).flatten()
        if low.shape != high.shape:
            raise ValueError(f"box bounds disagree in shape: low {tuple(low.shape)}, high {tuple(high.shape)}")
        if not (torch.isfinite(low).all() and torch.isfinite(high).all()):
            raise ValueError("box bounds must be finite")
        if not (high > low).all():
            raise ValueError(f"box bounds need high > low elementwise, got low={low.tolist()}, high={high.tolist()}")
        self.register_buffer("center", (high + low) / 2)
        self.register_buffer("half_width", (high - low) / 2)

    @property
    def dim(self) -> int:
        """Dimension of the box."""
        return self.center.numel()

    def normalize(self, x: Tensor) -> Tensor:
        """Maps ``x`` [..., dim] from the box to [-1, 1] (affine, no clipping)."""
        return (x - self.center) / self.half_width

    def unnormalize(self, x: Tensor) -> Tensor:
        """Inverse of :meth:`normalize`."""
        return x * self.half_width + self.center


class StateFeatures:
    """The state features every network sees: phi(s) = (normalised non-angle coords, cos theta, sin theta).

    Angles wrap at +-pi: a network fed the raw (or box-normalised) angle sees theta = pi - eps and
    -pi + eps, the same physical state, as inputs 2 apart, so its Q has a seam there. The features
    replace each angle coordinate by (cos theta, sin theta) of the raw angle (radians); the other
    coordinates are mapped from their box to [-1, 1] (or kept as they are without a box).

    Args:
        observation_box: optional box normaliser of the raw state (the angles' entries are unused).
        angle_dims: indices of the angle coordinates (``sim.angle_dims``); ``()``: no angle features,
            phi(s) = the normalised state.
        state_dim: d_s, the raw state dimension.

    Attributes:
        dim: feature dimension d_s + len(angle_dims) (the networks' observation input size).

    Raises:
        ValueError: ``angle_dims`` not distinct indices in [0, d_s), or a box of another dimension.
    """

    def __init__(self, observation_box: BoxNormalizer | None, angle_dims: Sequence[int], state_dim: int) -> None:
        dims = tuple(int(d) for d in angle_dims)
        if len(set(dims)) != len(dims) or any(not 0 <= d < state_dim for d in dims):
            raise ValueError(f"angle_dims must be distinct indices in [0, {state_dim}), got {tuple(angle_dims)}")
        if observation_box is not None and observation_box.dim != state_dim:
            raise ValueError(f"observation box has dim {observation_box.dim}, expected state_dim={state_dim}")
        self.box = observation_box  # shared with (owned by) the loss, not copied
        self.angle_dims = dims
        self.state_dim = int(state_dim)
        self.other_dims = tuple(d for d in range(state_dim) if d not in dims)
        self.dim = self.state_dim + len(dims)

    def __call__(self, x: Tensor) -> Tensor:
        """phi(s) of raw states ``x`` [..., d_s] -> [..., dim]."""
        z = self.box.normalize(x) if self.box is not None else x
        if not self.angle_dims:
            return z
        theta = x[..., list(self.angle_dims)]
        return torch.cat([z[..., list(self.other_dims)], theta.cos(), theta.sin()], -1)


class ActionVAE(nn.Module):
    """Conditional VAE of behaviour actions, G_omega(a | s) (BCQ: 750-750, latent 2|A|).

    Args:
        observation_dim: d_s.
        action_dim: d_a.
        latent_dim: latent size; default 2 * d_a.
        hidden: hidden sizes of encoder and decoder.
        latent_clip: decoder latents drawn from N(0, I) are clipped to [-latent_clip, latent_clip]
            (BCQ uses 0.5), which keeps decoded actions near the data's modes.
    """

    def __init__(
        self,
        observation_dim: int,
        action_dim: int,
        latent_dim: int | None = None,
        hidden: Sequence[int] = (750, 750),
        latent_clip: float = 0.5,
    ) -> None:
        super().__init__()
        self.observation_dim = observation_dim
        self.action_dim = action_dim
        self.latent_dim = latent_dim if latent_dim is not None else 2 * action_dim
        self.latent_clip = latent_clip
        self.encoder = mlp(observation_dim + action_dim, hidden[:-1], hidden[-1])
        self.enc_head = nn.Linear(hidden[-1], 2 * self.latent_dim)
        self.decoder = mlp(observation_dim + self.latent_dim, hidden, action_dim)

    def encode(self, obs: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        """Posterior mean and std of z given (s, a); log std limited to [-4, 15] as in BCQ."""
        h = torch.relu(self.encoder(torch.cat([obs, action], -1)))
        mean, log_std = self.enc_head(h).chunk(2, -1)
        return mean, log_std.clamp(-4.0, 15.0).exp()

    def decode(self, obs: Tensor, z: Tensor) -> Tensor:
        """Action in [-1, 1] decoded from latent z."""
        return torch.tanh(self.decoder(torch.cat([obs, z], -1)))

    def sample_latent(self, shape: Sequence[int], generator: torch.Generator | None, like: Tensor) -> Tensor:
        """Clipped standard normal latents of shape [*shape, latent_dim], on ``like``'s device and dtype.

        A generator on another device than ``like`` (a loss's CPU generator driving networks on
        CUDA) draws on its own device, and the latents are copied: the stream of draws is the
        generator's whatever device the networks are on.
        """
        where = generator.device if generator is not None else like.device
        z = torch.randn(*shape, self.latent_dim, generator=generator, dtype=like.dtype, device=where)
        return z.to(like.device).clamp(-self.latent_clip, self.latent_clip)

    def forward(self, obs: Tensor, action: Tensor, noise: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Reconstruction with the reparameterised latent mean + std * noise; returns (recon, mean, std).

        ``noise`` drawn on another device (a loss's CPU generator) is copied to the networks' device.
        """
        mean, std = self.encode(obs, action)
        noise = noise.to(mean.device)
        return self.decode(obs, mean + std * noise), mean, std


class PerturbationActor(nn.Module):
    """xi_phi: a -> clip(a + phi * tanh(f(s, a)), -1, 1) (BCQ / RFQI: 400-300, phi = 0.05).

    Args:
        observation_dim: d_s.
        action_dim: d_a.
        phi: maximal perturbation (in normalised action units).
        hidden: hidden sizes.
    """

    def __init__(
        self, observation_dim: int, action_dim: int, phi: float = 0.05, hidden: Sequence[int] = (400, 300)
    ) -> None:
        super().__init__()
        if not phi >= 0:
            raise ValueError(f"phi must be >= 0, got {phi}")
        self.phi = phi
        self.net = mlp(observation_dim + action_dim, hidden, action_dim)

    def forward(self, obs: Tensor, action: Tensor) -> Tensor:
        """Perturbed action clip(a + Φ tanh(ξ_φ(s, a)), -1, 1) in normalised units, [..., da]."""
        delta = self.phi * torch.tanh(self.net(torch.cat([obs, action], -1)))
        return (action + delta).clamp(-1.0, 1.0)


class _EnsembleLinear(nn.Module):
    """n independent linear layers evaluated with one batched matmul: [n, B, i] -> [n, B, o].

    Kept hand-written rather than ``tensordict.nn.EnsembleModule`` (what ``torchrl``'s ensembles
    build on): that module stores its members as ``params_td.module.weight`` [n, o, i] and
    ``params_td.module.bias`` [n, o], plus an unused ``module.module.*`` copy, and initialises
    them with other draws of the global generator. Swapping would rename and transpose every
    critic entry of the saved ``loss.pt`` artefacts (``layers.<k>.weight`` [n, i, o],
    ``layers.<k>.bias`` [n, 1, o]) and change every trained critic of a given seed;
    :mod:`torchrl_dr.modules.stacked` also stacks these exact tensors.
    """

    def __init__(self, n: int, in_dim: int, out_dim: int) -> None:
        super().__init__()
        bound = 1.0 / math.sqrt(in_dim)  # nn.Linear's default initialisation, per member
        self.weight = nn.Parameter(torch.empty(n, in_dim, out_dim).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(n, 1, out_dim).uniform_(-bound, bound))

    def forward(self, x: Tensor) -> Tensor:
        return torch.baddbmm(self.bias, x, self.weight)


class TwinCritic(nn.Module):
    """Q_theta1, Q_theta2 in one module (RFQI: 400-300 each). Returns [..., num_heads].

    Args:
        observation_dim: d_s.
        action_dim: d_a.
        hidden: hidden sizes of each head.
        num_heads: number of independent critics (2 for the clipped double-Q target).
    """

    def __init__(
        self, observation_dim: int, action_dim: int, hidden: Sequence[int] = (400, 300), num_heads: int = 2
    ) -> None:
        super().__init__()
        self.num_heads = num_heads
        dims = [observation_dim + action_dim, *hidden, 1]
        self.layers = nn.ModuleList(_EnsembleLinear(num_heads, i, o) for i, o in zip(dims[:-1], dims[1:]))

    def forward(self, obs: Tensor, action: Tensor) -> Tensor:
        """Q_θ1(s, a), Q_θ2(s, a) of every head, [..., num_heads]."""
        x = torch.cat([obs, action], -1)
        lead = x.shape[:-1]
        h = x.reshape(1, -1, x.shape[-1]).expand(self.num_heads, -1, -1)
        for i, layer in enumerate(self.layers):
            h = layer(h)
            if i < len(self.layers) - 1:
                h = torch.relu(h)
        return h.squeeze(-1).transpose(0, 1).reshape(*lead, self.num_heads)


class DualNetwork(nn.Module):
    """eta(s, a): the per-sample TV dual variable (RFQI: 64-64), output scaled by ``value_scale``.

    Args:
        observation_dim: d_s.
        action_dim: d_a.
        value_scale: 1 / (1 - gamma), the range of the values, so the raw output is O(1).
        hidden: hidden sizes.
    """

    def __init__(
        self, observation_dim: int, action_dim: int, value_scale: float, hidden: Sequence[int] = (64, 64)
    ) -> None:
        super().__init__()
        self.value_scale = float(value_scale)
        self.net = mlp(observation_dim + action_dim, hidden, 1)

    def forward(self, obs: Tensor, action: Tensor) -> Tensor:
        """The TV dual variable η(s, a) (scaled by ``value_scale``), [...]."""
        return self.value_scale * self.net(torch.cat([obs, action], -1)).squeeze(-1)


class _BCQPolicyNet(nn.Module):
    """argmax_j Q1(s, xi(s, a_hat_j)) over n decoded actions; reads raw observations."""

    def __init__(
        self,
        vae: ActionVAE,
        actor: nn.Module,
        critic: nn.Module,
        action_box: BoxNormalizer,
        features: Callable[[Tensor], Tensor],
        num_samples: int,
        generator: torch.Generator,
    ) -> None:
        super().__init__()
        # Plain references (not submodules): the policy shares the loss's live parameters.
        self.__dict__["_nets"] = (vae, actor, critic, action_box, features)
        self.num_samples = num_samples
        self.generator = generator

    @torch.no_grad()
    def forward(self, observation: Tensor) -> Tensor:
        vae, actor, critic, action_box, features = self.__dict__["_nets"]
        if not torch.isfinite(observation).all():
            raise ValueError("observation given to the BCQ policy contains NaN or inf; expected finite states")
        obs = features(observation.to(action_box.center.dtype))  # e.g. float64 MuJoCo observations
        lead = obs.shape[:-1]
        flat = obs.reshape(-1, obs.shape[-1])
        rep = flat.repeat_interleave(self.num_samples, 0)
        z = vae.sample_latent((rep.shape[0],), self.generator, rep)
        a = actor(rep, vae.decode(rep, z))
        q1 = critic(rep, a)[..., 0].view(-1, self.num_samples)
        best = q1.argmax(-1)
        a = a.view(-1, self.num_samples, a.shape[-1])[torch.arange(flat.shape[0]), best]
        return action_box.unnormalize(a).reshape(*lead, a.shape[-1]).to(observation.dtype)


def BCQPolicy(
    vae: ActionVAE,
    actor: nn.Module,
    critic: nn.Module,
    action_box: BoxNormalizer,
    observation_box: BoxNormalizer | StateFeatures | None = None,
    *,
    num_samples: int = 10,
    seed: int = 0,
    observation_key: str = "observation",
    action_key: str = "action",
) -> TensorDictModule:
    """TorchRL policy (reads ``observation``, writes ``action`` in the simulator's box).

    Args:
        vae, actor, critic: the trained networks (shared, not copied).
        action_box: maps the simulator action box to [-1, 1].
        observation_box: the state features used during training (a :class:`StateFeatures`), or
            an optional box normaliser (the features are then the normalised state).
        num_samples: n decoded candidate actions per state (BCQ: 10).
        seed: seed of the policy's own generator of decoder latents (same seed, same actions).
        observation_key, action_key: TensorDict keys.

    Returns:
        A ``TensorDictModule`` computing pi(s) = argmax_j Q_θ1(s, a_j) over ``num_samples``
        decoded, perturbed candidates a_j.

    Raises:
        ValueError: ``num_samples < 1`` (and, when called, NaN/inf observations).
    """
    if num_samples < 1:
        raise ValueError(f"num_samples must be >= 1, got {num_samples}")
    generator = torch.Generator(device=action_box.center.device).manual_seed(seed)
    if isinstance(observation_box, StateFeatures) or observation_box is None:
        features = observation_box if observation_box is not None else (lambda x: x)
    else:
        features = StateFeatures(observation_box, (), observation_box.dim)
    net = _BCQPolicyNet(vae, actor, critic, action_box, features, num_samples, generator)
    return TensorDictModule(net, in_keys=[observation_key], out_keys=[action_key])
