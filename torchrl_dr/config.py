"""Structured configuration of the experiment pipeline (hydra / OmegaConf schema).

Each dataclass is the schema of one hydra config group under ``torchrl_dr/conf/``; :class:`Config` is the
root. The schemas are registered in hydra's ``ConfigStore`` by :func:`register_configs` (called
by :mod:`torchrl_dr.run`), so an unknown key or a value of the wrong type fails with hydra's
message before any stage runs. This module does not import hydra at import time: library code
stays usable without it (``OmegaConf.structured(Config)`` builds the same schema).

Glossary (config name -> paper symbol):
    collector.budget: n, the number of MVR queries of the true simulator (60 / 150 / 2000).
    behavior.dataset.num_transitions: size of the offline dataset D (10^6 in the paper).
    algo.<method>.epsilon: random-action probability of the epsilon-greedy data rule (0.3 / 0.5).
    algo.<method>.rho: radius rho of the uncertainty set P(s, a).
    algo.<method>.divergence: the uncertainty set's divergence (``tv``, ``kl``, ``chi2``).
    algo.<method>.k_samples: K next-state samples per (s, a) for the K-sample robust target
        (0: single-sample RFQI with a dual network eta(s, a)).
    algo.gamma: discount factor gamma.
    eval.episodes: episodes per perturbation value (20 in the paper).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from collections.abc import Mapping
from collections.abc import Callable
from typing import Any, Dict, List, Optional

from torchrl_dr import registry

__all__ = [
    "EnvConfig",
    "ModelConfig",
    "CollectorConfig",
    "SACConfig",
    "MPCConfig",
    "DatasetConfig",
    "BehaviorConfig",
    "MethodConfig",
    "AlgoConfig",
    "PerturbationConfig",
    "EvalConfig",
    "LoggerConfig",
    "Config",
    "register_configs",
    "register_check",
    "validate",
    "validate_device",
    "validate_offline_targets",
    "perturbation_configs",
    "eval_key",
    "eval_protocol",
    "METHOD_LABELS",
    "VECTORIZABLE_KEYS",
    "validate_vectorize",
    "PLANNER_LABELS",
    "ZERO_ACTION_LABEL",
    "CEMConfig",
    "PlannerConfig",
]

#: config key of each offline method (``algo.<key>``) -> the label the paper uses (CSV ``method``
#: column); a view of :data:`torchrl_dr.registry.METHODS` (the entries of kind ``offline``).
METHOD_LABELS: Dict[str, str] = registry.offline_method_labels()

#: config key of each planning method (robust planning on the learned model, ``algo.<key>``) ->
#: CSV label; a view of the registry's entries of kind ``planner``.
PLANNER_LABELS: Dict[str, str] = registry.method_labels("planner")

#: label of the do-nothing reference (action at the centre of the box, 0 queries).
ZERO_ACTION_LABEL: str = registry.method("zero_action").label


@dataclass
class EnvConfig:
    """The true (nominal) simulator P^o.

    Attributes:
        name: simulator name for :func:`torchrl_dr.envs.make_simulator`
            (``pendulum``, ``cartpole``, ``reacher``).
        params: knob overrides of the nominal model (physical constant name -> value).
        noise_std: std of the transition noise omega of the true simulator.
    """

    name: str = "pendulum"
    params: Dict[str, float] = field(default_factory=dict)
    noise_std: float = 0.0


@dataclass
class ModelConfig:
    """The GP world model f_hat_n (independent exact GPs on normalised state deltas).

    Attributes:
        hyperparameters: ``paper`` (the fixed published values of the reference notes, in
            :data:`torchrl_dr.models.HYPERPARAMS`) or ``fit`` (ML-II with gpytorch on
            ``fit_points`` uniform random transitions before MVR; those queries are counted too).
        fit_points: transitions used by ``fit``.
        fit_iterations: Adam steps of the ML-II fit.
        noise_std: GP observation-noise std in normalised units (None: the hyperparameter set's
            value, 0.01 in the paper).
        project_to_state_box: project the learned model's predicted next states onto the state
            space S (``sim.state_bounds``) and recompute the known reward there (see
            :class:`torchrl_dr.pipeline.stages.make_model_env`); keeps model rewards inside
            ``sim.reward_bounds``, which the robust losses require.
    """

    hyperparameters: str = "paper"
    fit_points: int = 1500
    fit_iterations: int = 200
    noise_std: Optional[float] = None
    project_to_state_box: bool = True


@dataclass
class CollectorConfig:
    """MVR data collection (Algorithm 1 of the paper, :class:`torchrl_dr.collectors.MVRCollector`).

    Attributes:
        strategy: ``mvr`` (argmax_(s,a) ||sigma_(i-1)(s, a)||_2) or ``random`` (uniform queries).
        budget: n, number of true-simulator queries.
        num_candidates: size m of the uniform candidate pool in the normalised box.
        queries_per_batch: points picked per round (q; 1 = the sequential Algorithm 1).
        pool_refresh_every: draw a fresh pool after this many queries (None: one fixed pool).
        refine_top: gradient-refine the best candidates (0 = off).
        refine_steps: Adam steps of the refinement.
    """

    strategy: str = "mvr"
    budget: int = 60
    num_candidates: int = 1000
    queries_per_batch: int = 1
    pool_refresh_every: Optional[int] = None
    refine_top: int = 0
    refine_steps: int = 20


@dataclass
class SACConfig:
    """Soft Actor-Critic (TorchRL ``SACLoss``) used as behaviour policy and baseline.

    Defaults follow rl-baselines3-zoo's Pendulum-v1 SAC (lr 1e-3, batch 256, 256-256 MLPs,
    tau 0.005, gamma 0.99, one update per environment step).

    Attributes:
        model_steps: environment steps of SAC trained on the learned model f_hat_n.
        true_steps: environment steps of the SAC baseline on the true simulator (each a query).
        init_random_steps: uniformly random steps before learning starts.
        frames_per_batch: environment steps collected between blocks of updates.
        utd_ratio: gradient updates per environment step.
        batch_size: minibatch size of the updates.
        buffer_size: replay-buffer capacity.
        lr: Adam learning rate of actor, critics and temperature.
        hidden: hidden layer widths of actor and critics.
        gamma: discount gamma.
        tau: Polyak coefficient of the target critics.
        checkpoint_every: environment steps between resumable checkpoints (kept in the stage's
            work directory until it finishes; not part of the artefact's key).
        num_envs: environments stepped in parallel (a batched tensor env).
        update_impl: ``sacloss`` (TorchRL's ``SACLoss``, the default: the published rows) or
            ``lean`` (the same maths as plain tensor code, ``StackedSAC`` with one run: 1.6–2x the
            updates/s here, and the random streams of the stacked SAC of ``vectorize=[seed]``
            sweeps; CPU only). Left out of the SAC artefact key at ``sacloss``.
    """

    model_steps: int = 20000
    true_steps: int = 10000
    init_random_steps: int = 100
    frames_per_batch: int = 50
    utd_ratio: float = 1.0
    batch_size: int = 256
    buffer_size: int = 1000000
    lr: float = 1e-3
    hidden: List[int] = field(default_factory=lambda: [256, 256])
    gamma: float = 0.99
    tau: float = 0.005
    checkpoint_every: int = 10000
    num_envs: int = 1
    update_impl: str = "sacloss"


@dataclass
class MPCConfig:
    """CEM model-predictive control (TorchRL ``CEMPlanner``), replanning every step.

    Defaults: the iCEM settings the paper reused for Cartpole (30 samples, horizon 15,
    6 elites, 5 iterations: 30 * 5 * 15 = 2250 model queries per step).

    Attributes:
        num_candidates: action sequences sampled per CEM iteration.
        planning_horizon: length of each sequence (steps).
        top_k: elites the sampling distribution is refitted to.
        optim_steps: CEM iterations per step.
    """

    num_candidates: int = 30
    planning_horizon: int = 15
    top_k: int = 6
    optim_steps: int = 5


@dataclass
class DatasetConfig:
    """Offline dataset D generated with the epsilon-greedy behaviour policy.

    Attributes:
        num_transitions: |D| (10^6 in the paper).
        num_envs: episodes rolled out in parallel (batched tensors).
        model_mode: ``mean`` (f_hat_n = mu_n) or ``sample`` (s' ~ P_f_hat(s, a) = N(mu_n, sigma^2 I))
            for the next state stored from the learned model.
        include_model_std: add the GP posterior variance sigma_n^2(s, a) to the variance of
            P_f_hat (for ``sample`` mode and the K next-state samples); default: sigma = the GP's
            noise std only.
        model_std_scale: beta of that epistemic spread, variance sigma^2 + beta^2 sigma_n^2
            (``include_model_std`` only; default 1). Left out of the dataset's artefact key at 1.
    """

    num_transitions: int = 1000000
    num_envs: int = 1000
    model_mode: str = "mean"
    include_model_std: bool = False
    model_std_scale: float = 1.0


def dataset_key(dataset: Mapping[str, Any]) -> Dict[str, Any]:
    """The record of ``behavior.dataset`` that enters a dataset's artefact key.

    ``model_std_scale`` is left out at its default 1 (so the keys of datasets made before it existed
    stay valid).
    """
    return {k: v for k, v in dataset.items() if not (k == "model_std_scale" and float(v) == 1.0)}


@dataclass
class BehaviorConfig:
    """The non-robust behaviour policy (on the learned model) and online baseline (on P^o).

    Attributes:
        kind: ``sac`` (Pendulum, Reacher) or ``mpc`` (Cartpole).
        sac: SAC settings.
        mpc: CEM MPC settings.
        dataset: offline-dataset generation settings.
    """

    kind: str = "sac"
    sac: SACConfig = field(default_factory=SACConfig)
    mpc: MPCConfig = field(default_factory=MPCConfig)
    dataset: DatasetConfig = field(default_factory=DatasetConfig)


@dataclass
class MethodConfig:
    """One offline method (MVR+RFQI, MVR+FQI, RFQI, FQI): its data and its loss.

    Attributes:
        enabled: train and evaluate this method.
        data: ``model`` (D generated on f_hat_n) or ``simulator`` (D generated on the true
            simulator P^o, every step a counted query).
        robust: RFQI (True) or FQI (False).
        steps: gradient updates.
        batch_size: minibatch size.
        rho: uncertainty-set radius rho (robust only).
        divergence: ``tv``, ``kl`` or ``chi2`` (robust only).
        k_samples: K next-state samples per (s, a) (K-sample target); 0 = single-sample
            RFQI with a dual network (TV only). K > 0 needs ``data: model``.
        epsilon: random-action probability of the data-generating epsilon-greedy rule.
        tv_target: per-sample TV target of single-sample RFQI (k_samples = 0):
            ``closed_form`` ((1 - rho) y + rho min(y, m), exact on deterministic data: the learned
            model's mean, a noise-free simulator), ``dual_clamped`` (the dual at the network's
            eta(s, a), clamped below at m: for stochastic data) or ``dual`` (the released RFQI's
            unclamped dual, kept for comparison). See :mod:`torchrl_dr.objectives.rfqi`.
        tv_floor: estimate of m, the lowest value the TV adversary moves mass to:
            ``state_sample`` (gamma * a low quantile of V over a fixed uniform sample of the state
            box), ``batch`` (minibatch minimum of y, kept for comparison) or ``zero`` (the released
            RFQI's convention).
        tv_floor_quantile: the quantile alpha in [0, 1) of ``state_sample`` (0 = the minimum).
        tv_floor_states: size of the fixed uniform state sample of ``state_sample``.
        tv_floor_every: updates between refreshes of the ``state_sample`` floor.
        tv_floor_clip: project the ``state_sample`` quantile onto the value range [0, 1 / (1 - gamma)]
            (default; on Cartpole the unclipped minimum over a uniform sample of the 4-D box, mostly
            off the data, ran the RFQI critics down to -92). ``false`` is the behaviour before the
            option existed; it is left out of the artefact key then, and wherever it has no effect
            (non-robust, K-sample, or another ``tv_floor``).
        value_clip: project V(s') onto the value range [0, 1 / (1 - gamma)] in every backup
            (``FQILoss(value_clip=True)``): on Cartpole the unprojected MVR+FQI critic ended at
            Q = 218-422, above the valid 100. Off by default; left out of the artefact key when off.
        model_horizon: H, the steps of each FQI backup (``FQILoss(model_horizon=H)``): H > 1 rolls
            f_hat's mean forward H - 1 steps from the data's s' with the target networks' greedy
            action, so that each refresh of the target networks propagates value H steps (model-based
            value expansion). Non-robust methods on ``data: model`` only (the data's own model; the
            robust targets are one-step operators). 1 (default) is the paper's one-step backup and is
            left out of the artefact key.
        num_target_actions_per_sample: decoded candidate actions per next-state atom in the
            K-sample target (None: the loss's ``num_target_actions``, 10). Fewer bias V(s'_k) low.
        radius_rule: how rho is chosen, with no true-environment query (robust methods on
            ``data: model`` only for the last two): ``fixed`` (``rho``), ``calibrated`` (a
            per-transition rho(s, a) from the GP posterior, as the planners' rule) or ``price``
            (train at rho -> 0 and at each ``radius_grid`` radius; keep the largest rho whose
            return on f_hat stays within ``price_fraction`` of the nominal one).
        radius_grid: candidate radii of the ``price`` rule.
        price_fraction: allowed relative loss of return on f_hat of the ``price`` rule.
        price_episodes: episodes on f_hat per candidate of the ``price`` rule.
        calibration_delta: delta of beta = Phi^-1(1 - delta / (2 d)) (``calibrated`` rule).
        tag: optional variant name: the CSV label becomes ``<method> [tag]`` (e.g. ``MVR+RFQI [price-0.1]``),
            so a variant's rows can sit beside the method's own. Not part of the artefact key.
    """

    enabled: bool = True
    data: str = "model"
    robust: bool = True
    steps: int = 5000
    batch_size: int = 100
    rho: float = 0.5
    divergence: str = "tv"
    k_samples: int = 0
    epsilon: float = 0.5
    tv_target: str = "closed_form"
    tv_floor: str = "state_sample"
    tv_floor_quantile: float = 0.0
    tv_floor_states: int = 1024
    tv_floor_every: int = 100
    tv_floor_clip: bool = True
    value_clip: bool = False
    model_horizon: int = 1
    num_target_actions_per_sample: Optional[int] = None
    radius_rule: str = "fixed"
    radius_grid: List[float] = field(default_factory=lambda: [0.02, 0.05, 0.1, 0.2, 0.5])
    price_fraction: float = 0.2
    price_episodes: int = 16
    calibration_delta: float = 0.05
    tag: str = ""


#: the radius-rule fields of an offline method; left out of its artefact key under the ``fixed``
#: rule, so the keys (and artefacts) of runs made before the rules existed stay valid
RADIUS_RULE_FIELDS = ("radius_rule", "radius_grid", "price_fraction", "price_episodes", "calibration_delta")


def offline_method_key(method: Mapping[str, Any]) -> Dict[str, Any]:
    """The record of an offline method's settings that enters its artefact key.

    Args:
        method: the ``algo.<method>`` settings as a plain mapping.

    Returns:
        The settings, without :data:`RADIUS_RULE_FIELDS` when ``radius_rule`` is ``fixed`` (or absent),
        without ``tv_floor_clip`` when it is off or has no effect, without ``value_clip`` when it is
        off, without ``model_horizon`` when it is 1, and without ``tag`` (a label).
    """
    drop = set(RADIUS_RULE_FIELDS) if method.get("radius_rule", "fixed") == "fixed" else set()
    drop.add("tag")  # a label only: the trained method does not depend on it
    floor_used = (method.get("robust", False) and int(method.get("k_samples", 0)) == 0
                  and method.get("tv_floor") == "state_sample")
    if not (floor_used and method.get("tv_floor_clip", False)):
        drop.add("tv_floor_clip")  # the behaviour of every key written before the option existed
    if not method.get("value_clip", False):
        drop.add("value_clip")  # likewise
    if int(method.get("model_horizon", 1)) == 1:
        drop.add("model_horizon")  # likewise
    return {k: v for k, v in method.items() if k not in drop}


@dataclass
class CEMConfig:
    """CEM over action sequences on the learned model, the robust V as terminal value.

    Attributes:
        horizon: H, planning horizon (steps).
        num_candidates: action sequences per CEM round.
        top_k: elites per round.
        iterations: CEM rounds per step.
        scenario_rho: ``None`` (rollouts on the nominal mean), or the radius in (0, 1] of a scenario
            MPC: each sequence is scored by its worst return over the ``"delta"`` model set (the
            predicted change rescaled by one of the 2 ds + 3 vertices of [1 - rho, 1 + rho]^ds,
            held along the rollout). An acting setting: it does not change what the planner fits.
    """

    horizon: int = 15
    num_candidates: int = 30
    top_k: int = 6
    iterations: int = 5
    scenario_rho: Optional[float] = None


@dataclass
class ActorCriticConfig:
    """Robust soft actor-critic on the learned model (the planner's ``actor_critic`` route).

    SAC (TorchRL's ``SACLoss``: tanh-Gaussian actor, twin critics, learned alpha) on transitions
    rolled on f_hat, with the critic target replaced by the planner's exact robust target over
    its K next-state atoms (:mod:`torchrl_dr.planners.actor_critic`).

    Attributes:
        hidden: hidden widths of actor and critics.
        num_envs: episodes rolled on f_hat side by side.
        updates: gradient updates in all.
        updates_per_round: updates after each model step of the ``num_envs`` episodes.
        batch_size: minibatch size.
        buffer_size: replay capacity (transitions).
        init_random_transitions: transitions with uniform actions before the actor acts.
        lr: Adam learning rate.
        tau: Polyak coefficient of the target critics.
        uniform_start_fraction: probability that an episode starts uniform over S instead of at s_0.
        floor_every: updates between re-estimates of m = min_S V (``tv_s``).
        log_every: updates between diagnostics rows (with a return on f_hat).
        checkpoint_every: updates between resumable checkpoints (0 = none; not part of the key).
        update_impl: ``sacloss`` (each fit through TorchRL's ``SACLoss``, the default: the published
            rows) or ``lean`` (the same maths as plain tensor code,
            :func:`~torchrl_dr.planners.actor_critic_stacked.fit_actor_critics_stacked`; the
            ``price`` rule's candidates are then trained stacked, in one batched update; CPU only).
            Left out of the planner's key at ``sacloss``.
        history: actor and critics also see the previous action and the last state change
            (an adaptive policy with memory; not with ``target=tv_s``). Left out of the key when off.
        gain_randomization: each episode on f_hat holds one actuator gain c ~ U[1 - rho, 1 + rho] of
            the gain set (``target=gain``), and the critic target
            is the nominal one under that gain: domain randomisation over the set (with ``history``,
            a policy that infers the gain). Left out of the key when off.
    """

    hidden: List[int] = field(default_factory=lambda: [256, 256])
    num_envs: int = 16
    updates: int = 20000
    updates_per_round: int = 4
    batch_size: int = 256
    buffer_size: int = 1000000
    init_random_transitions: int = 2000
    lr: float = 3e-4
    tau: float = 0.005
    uniform_start_fraction: float = 0.0
    floor_every: int = 100
    log_every: int = 1000
    checkpoint_every: int = 2000
    update_impl: str = "sacloss"
    history: bool = False
    gain_randomization: bool = False


@dataclass
class PlannerConfig:
    """Robust fitted value iteration directly on the learned GP f_hat_n (MVR+RFVI / MVR+FVI).

    No offline data and no true-simulator query beyond MVR's (:mod:`torchrl_dr.planners`).

    Attributes:
        enabled: fit and evaluate this method.
        robust: the robust target (MVR+RFVI) or the nominal one (MVR+FVI).
        target: robust target: ``ksample`` (exact K-sample dual of ``divergence`` over
            N(mu_n, sigma^2 (+ beta^2 sigma_n^2))), ``tv_s`` (the TV set over S in closed form,
            (1 - rho) E[V] + rho min_S V), ``action`` (with probability rho the worst action of the
            set is taken), ``delta`` (the predicted change mu_n - s rescaled per dimension by the
            worst factor in [1 - rho, 1 + rho]) or ``gain`` (the action's effect
            mu_n(s, a) - mu_n(s, a_0) scaled by the worst actuator gain of {1, 1 + rho, 1 - rho});
            see :mod:`torchrl_dr.planners.fvi`.
        divergence: ``kl``, ``chi2`` or ``tv`` (``ksample`` target).
        rho: the radius rho (``radius_rule=fixed``).
        radius_rule: ``fixed``, ``calibrated`` (rho(s, a) from the GP posterior) or ``price``
            (the largest rho of ``radius_grid`` whose return on f_hat stays within
            ``price_fraction`` of the nominal planner's).
        radius_grid: candidate radii of the ``price`` rule.
        price_fraction: allowed relative loss of model return of the ``price`` rule.
        price_episodes: episodes on f_hat per candidate of the ``price`` rule.
        calibration_delta: delta of beta = Phi^-1(1 - delta / (2 d)) (``calibrated`` rule).
        gamma: discount gamma of the planner.
        num_samples: K next-state atoms per (s, a).
        epistemic_beta: beta of the epistemic widening sigma^2 + beta^2 sigma_n^2 (0 = off).
        value: ``grid`` (multilinear averager; low-dimensional states) or ``mlp``.
        grid_points: nodes per state dim (one value = all dims).
        mlp_hidden, mlp_epochs, mlp_lr, mlp_batch_size: the MLP value function and its fit.
        iterations: fitted value-iteration backups.
        states_per_iteration: M states per backup.
        policy_state_fraction: fraction of each backup's states visited by the current policy on f_hat
            (the rest uniform over S).
        policy_refresh_every: backups between re-rolling the visited states.
        policy_rollouts: episodes (from s_0, horizon H) rolled on f_hat per refresh.
        num_actions: action-grid points per action dim (the backup's max and the greedy route).
        route: ``greedy`` (robust one-step lookahead over the action grid), ``cem`` (CEM on f_hat
            with the robust V as terminal value) or ``actor_critic`` (robust SAC on f_hat: the
            value-iteration fields are then unused).
        cem: the CEM route's settings.
        actor_critic: the actor-critic route's settings (part of the key only on that route).
        floor_states: uniform states of S on which m = min_S V is estimated (``tv_s``).
        checkpoint_every: backups between resumable checkpoints (0 = none; not part of the key).
        tag: optional variant name: the CSV label becomes ``MVR+RFVI [tag]`` (so variants of one
            method, e.g. its radius rules, sit side by side in one results.csv).
    """

    enabled: bool = True
    robust: bool = True
    target: str = "ksample"
    divergence: str = "kl"
    rho: float = 0.1
    radius_rule: str = "fixed"
    radius_grid: List[float] = field(default_factory=lambda: [0.02, 0.05, 0.1, 0.2, 0.5])
    price_fraction: float = 0.2
    price_episodes: int = 16
    calibration_delta: float = 0.05
    gamma: float = 0.98
    num_samples: int = 16
    epistemic_beta: float = 0.0
    value: str = "grid"
    grid_points: List[int] = field(default_factory=lambda: [31])
    mlp_hidden: List[int] = field(default_factory=lambda: [256, 256])
    mlp_epochs: int = 5
    mlp_lr: float = 1e-3
    mlp_batch_size: int = 256
    iterations: int = 80
    states_per_iteration: int = 1000
    policy_state_fraction: float = 0.0
    policy_refresh_every: int = 10
    policy_rollouts: int = 64
    num_actions: int = 11
    route: str = "greedy"
    cem: CEMConfig = field(default_factory=CEMConfig)
    actor_critic: ActorCriticConfig = field(default_factory=ActorCriticConfig)
    floor_states: int = 4096
    checkpoint_every: int = 10
    tag: str = ""


@dataclass
class AlgoConfig:
    """The four offline methods and the settings they share.

    Attributes:
        mvr_rfqi, mvr_fqi, rfqi, fqi: per-method settings of the offline methods.
        mvr_rfvi, mvr_fvi: the planners on the learned model (robust / nominal target).
        gamma: discount gamma.
        lr: Adam learning rate.
        tau: Polyak coefficient of target networks (``target_update: soft``).
        target_update: ``soft`` (Polyak ``tau`` every update: about N tau backups in N updates) or
            ``hard`` (copy every ``target_update_period`` updates: N / M backups). Default: the
            appendix's Polyak 0.005, chosen by the offline-chain study on 3 seeds (lab notes):
            against hard copies every 200 updates (the same 10 backups in 2000 updates) MVR+FQI
            ties at nominal (mean -582 vs -579) and is better on the grid and the large lengths
            on all three seeds; 4x more backups was much worse. The presets ``+target=appendix``
            and ``+target=hard200`` (``conf/target/``) pin either schedule.
        target_update_period: M, updates between hard target copies.
        angle_features: every network (critics, dual network, BCQ VAE and actor) sees each angle
            of the state (``sim.angle_dims``) as (cos theta, sin theta): no seam in Q at +-pi.
        log_every: updates between CSV log rows of the trainer.
        checkpoint_every: updates between trainer checkpoints (0 = only at the end); they live in
            the stage's work directory, so an interrupted training resumes.
        loss_kwargs: extra keyword arguments passed to the loss constructors.
    """

    mvr_rfqi: MethodConfig = field(
        default_factory=lambda: MethodConfig(data="model", robust=True, steps=5000, batch_size=100, rho=0.3)
    )
    mvr_fqi: MethodConfig = field(
        default_factory=lambda: MethodConfig(data="model", robust=False, steps=2000, batch_size=100)
    )
    rfqi: MethodConfig = field(
        default_factory=lambda: MethodConfig(data="simulator", robust=True, steps=2000, batch_size=100, rho=0.9)
    )
    fqi: MethodConfig = field(
        default_factory=lambda: MethodConfig(data="simulator", robust=False, steps=5000, batch_size=500)
    )
    mvr_rfvi: PlannerConfig = field(default_factory=PlannerConfig)
    mvr_fvi: PlannerConfig = field(default_factory=lambda: PlannerConfig(robust=False))
    gamma: float = 0.99
    lr: float = 1e-3
    tau: float = 0.005
    target_update: str = "soft"
    target_update_period: int = 200
    angle_features: bool = True
    log_every: int = 100
    checkpoint_every: int = 1000
    loss_kwargs: Dict[str, Any] = field(default_factory=dict)


@dataclass
class PerturbationConfig:
    """One perturbation sweep of the evaluation.

    Attributes:
        knob: a simulator constant (any name in ``sim.params``), several comma-separated
            constants changed together (``stiffness0,stiffness1``), or ``random_action`` (with
            probability ``value`` the applied action is uniform in the action box).
        values: the swept values (relative p, or absolute values, or probabilities).
        mode: ``relative`` (knob = nominal * (1 + p), the paper's protocol) or ``absolute``
            (knob = value; needed when the nominal value is 0, e.g. Reacher's stiffness).
        fixed: other knobs set for the whole sweep (e.g. Reacher's ``springref``).
    """

    knob: str = "l"
    values: List[float] = field(default_factory=lambda: [0.0])
    mode: str = "relative"
    fixed: Dict[str, float] = field(default_factory=dict)


@dataclass
class EvalConfig:
    """The perturbation evaluation on the true simulator.

    Attributes:
        episodes: episodes per (method, perturbation, value) point (20 in the paper).
        perturbations: name -> sweep; the name is the CSV ``perturbation`` column.
        methods: labels to evaluate (empty = every method); only the stages these need run
            (a sweep over MVR+RFQI's rho trains neither the SAC baseline nor RFQI / FQI).
        plot: write the report's PNG plots.
        policy_samples: candidate actions the offline methods' BCQ policy decodes per state,
            perturbs and ranks by Q_1 (the argmax is the action). The released RFQI
            ``select_action`` uses 100; 10 here by default (10x cheaper evaluation, see
            the research log, notes/2026-12-23-report-log.md, for the measured difference).
        zero_action: also evaluate the do-nothing reference (the action at the centre of the
            action box, 0 queries), whatever ``methods`` holds.
        protocol: the evaluation protocol's name, the CSV ``protocol`` column: ``paper_text`` (the
            default: the system's own start distribution at the training nominal) or the name of
            the protocol that ``start`` / ``nominal`` define (``released_code`` for the authors'
            released evaluation, ``eval=<system>_released``).
        start: an explicit start distribution of the episodes, one entry per state coordinate
            (``Simulator.state_names``; derived ones excluded): ``{uniform: [low, high]}`` or
            ``{normal: [mean, std]}``. Empty (the default): the system's own. On the command line a
            whole mapping is given with ``+``: ``+eval.start={theta: {uniform: [-0.05, 0.05]}, ...}``.
        nominal: knobs of the evaluation's nominal model (e.g. Cartpole ``{pole_length: 0.5,
            g: 9.8}``; ``+eval.nominal={...}`` on the command line); relative perturbations are taken
            around it. Empty: the training nominal.
            Training, data and MPC's planning model stay on ``env``.
    """

    episodes: int = 20
    # Dict[str, Any] rather than Dict[str, PerturbationConfig]: OmegaConf cannot add a typed
    # entry from the command line (``+eval.perturbations.mass={knob: m, values: [0, 1]}``); each
    # entry is merged into the PerturbationConfig schema by ``perturbation_configs`` instead,
    # which rejects unknown keys and wrong types before any work starts.
    perturbations: Dict[str, Any] = field(default_factory=dict)
    methods: List[str] = field(default_factory=list)
    plot: bool = True
    policy_samples: int = 10
    zero_action: bool = True
    protocol: str = "paper_text"
    start: Dict[str, Any] = field(default_factory=dict)
    nominal: Dict[str, float] = field(default_factory=dict)


def eval_key(eval_cfg: Mapping[str, Any]) -> Dict[str, Any]:
    """The record of ``eval`` that enters the evaluation's artefact key.

    ``protocol``, ``start`` and ``nominal`` are left out at their defaults (so the keys of
    evaluations made before they existed stay valid).
    """
    defaults = {"protocol": "paper_text", "start": {}, "nominal": {}}
    return {k: v for k, v in eval_cfg.items() if not (k in defaults and v == defaults[k])}


def eval_protocol(cfg: Any):
    """The :class:`~torchrl_dr.eval.harness.EvalProtocol` of ``cfg.eval``.

    Raises:
        ValueError: naming the key, on a malformed protocol name, a start or nominal set under
            ``paper_text``.
    """
    from omegaconf import OmegaConf

    from torchrl_dr.eval.harness import EvalProtocol

    def plain(node: Any) -> Any:
        return OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node

    ev = cfg.eval
    try:
        return EvalProtocol(name=ev.get("protocol", "paper_text"), start=plain(ev.get("start", {})) or None,
                            nominal=plain(ev.get("nominal", {})) or {})
    except ValueError as err:
        raise ValueError(f"eval.protocol={ev.get('protocol')!r}: {err}") from None


@dataclass
class LoggerConfig:
    """Where the trainers' scalars go (TorchRL ``torchrl.record.loggers``).

    Attributes:
        backend: ``csv`` (``CSVLogger``, the default: one CSV per scalar in each training stage's
            artefact, ``logs/train/scalars/``), ``tensorboard`` (``TensorboardLogger``, event
            files under ``log_dir``), ``wandb`` (``WandbLogger`` in offline mode unless
            ``offline`` is false; needs the ``wandb`` package) or ``none``.
        log_dir: directory of the TensorBoard / W&B runs ("" = ``<run_dir>/logs``); each training
            stage logs to its own experiment ``<stage>`` there. Ignored by ``csv``.
        project: W&B project name.
        offline: W&B offline mode (no network; ``wandb sync`` uploads later).
    """

    backend: str = "csv"
    log_dir: str = ""
    project: str = "torchrl_dr"
    offline: bool = True


@dataclass
class Config:
    """Root config of ``python -m torchrl_dr.run``.

    Attributes:
        name: experiment name (used in the run directory).
        seed: master seed; each stage derives its own seed from it and the stage name.
        artefact_dir: where stage artefacts live ("" = ``<run_dir>/artefacts``); point several
            runs of a sweep at one shared directory to compute shared stages (MVR, behaviour
            policy, datasets) once.
        num_threads: torch intra-op threads (0 = leave torch's default).
        device: torch device of the learned parts of every stage (``"cpu"``, ``"cuda"``,
            ``"cuda:1"``, ``"mps"``): the GP world model behind the learned env, SAC's
            networks and updates, the offline losses and their trainer, the planner's model and
            value fits, and the evaluated policies. The true simulators stay on the CPU (their
            states cross to and from the device at the env boundary). ``validate`` rejects an
            unavailable or malformed device before any work. ``"cpu"`` adds nothing to the
            artefact keys (CPU artefacts keep their hashes); another device is part of every
            stage's key (its artefacts differ numerically).
        progress: show progress bars.
        vectorize: keys of a ``-m`` sweep whose values may be trained together in one process
            (``vectorize=[seed]``, ``vectorize=[algo.rfqi.rho]``; allowed: :data:`VECTORIZABLE_KEYS`).
            The sweeper of ``torchrl_dr.sweeps`` groups the jobs that differ only in these keys
            into one job; its SAC stages
            (:func:`~torchrl_dr.trainers.sac_stacked.train_sac_stacked`) and its offline FQI /
            RFQI-TV stages (:class:`~torchrl_dr.trainers.vectorized.VectorizedOfflineTrainer`)
            are stacked, every other stage runs per run, and each run writes its own directory. ``[]`` (default): one job
            per run. Outside a sweep it has no effect.
        env, model, collector, behavior, algo, eval, logger: the config groups.
    """

    name: str = "default"
    seed: int = 0
    artefact_dir: str = ""
    num_threads: int = 0
    device: str = "cpu"
    progress: bool = True
    vectorize: List[str] = field(default_factory=list)
    env: EnvConfig = field(default_factory=EnvConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    behavior: BehaviorConfig = field(default_factory=BehaviorConfig)
    algo: AlgoConfig = field(default_factory=AlgoConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)


def register_configs() -> None:
    """Registers the schemas in hydra's ``ConfigStore``.

    The root schema is stored as ``base_config`` (the first entry of ``torchrl_dr/conf/config.yaml``'s
    defaults list) and each group schema as ``<group>/base_<group>`` so group yaml files can
    extend it.
    """
    from hydra.core.config_store import ConfigStore

    cs = ConfigStore.instance()
    cs.store(name="base_config", node=Config)
    for group, node in (
        ("env", EnvConfig),
        ("model", ModelConfig),
        ("collector", CollectorConfig),
        ("behavior", BehaviorConfig),
        ("algo", AlgoConfig),
        ("eval", EvalConfig),
        ("logger", LoggerConfig),
    ):
        cs.store(group=group, name=f"base_{group}", node=node)
    # the default sweeper of config.yaml, ``hydra/sweeper/vectorized``, is stored by the sweeper's
    # side: torchrl_dr.sweeps.register_sweeper_config (called by torchrl_dr.conf and the plugin)


# Values the stages check (kept next to the schema so the config test can see them).
VALID_CHOICES: Dict[str, List[str]] = {
    "env.name": registry.system_names(),
    "model.hyperparameters": ["paper", "fit"],
    "collector.strategy": ["mvr", "random"],
    "behavior.kind": ["sac", "mpc"],
    "behavior.dataset.model_mode": ["mean", "sample"],
    "method.data": ["model", "simulator"],
    "method.divergence": list(registry.DIVERGENCES),
    "perturbation.mode": ["relative", "absolute"],
    "planner.target": ["ksample", "tv_s", "action", "delta", "gain"],
    "planner.radius_rule": ["fixed", "calibrated", "price"],
    "planner.value": ["grid", "mlp"],
    "planner.route": ["greedy", "cem", "actor_critic"],
    "logger.backend": ["csv", "tensorboard", "wandb", "none"],
    "method.tv_target": ["closed_form", "dual_clamped", "dual"],
    "method.tv_floor": ["state_sample", "batch", "zero"],
    "method.radius_rule": ["fixed", "calibrated", "price"],
    "behavior.sac.update_impl": ["sacloss", "lean"],
    "planner.actor_critic.update_impl": ["sacloss", "lean"],
    "algo.target_update": ["soft", "hard"],
}


#: uncertainty-set radius range (low, high] per divergence, as ``objectives.functional.check_rho``
#: enforces it (tv: (0, 1]; kl, chi2: (0, inf)).
RHO_RANGES: Dict[str, tuple] = {"tv": (0.0, 1.0), "kl": (0.0, math.inf), "chi2": (0.0, math.inf)}
#: divergences single-sample RFQI (``k_samples = 0``, a dual network eta(s, a)) supports, as
#: ``objectives.rfqi.RFQILoss(sample_mode="single")`` does; the others need K > 0 next-state samples.
SINGLE_SAMPLE_DIVERGENCES: tuple = ("tv",)
#: ``perturbation.knob`` value that perturbs the action instead of a simulator constant.
RANDOM_ACTION_KNOB = "random_action"


def validate(cfg: Any) -> None:
    """Checks every choice, range and cross-key rule of ``cfg`` before any work starts.

    Called by :func:`torchrl_dr.pipeline.runner.run_pipeline` (and the hydra entry point) before
    a directory or an artefact is written, so a bad value fails within seconds rather than after
    hours of upstream stages. Beyond single-key ranges it checks:

    * per robust method, rho against its divergence (:data:`RHO_RANGES`), and that single-sample
      RFQI (``k_samples = 0``) uses a divergence in :data:`SINGLE_SAMPLE_DIVERGENCES` (KL and
      chi2 need ``k_samples > 0``, which needs ``data = model``);
    * budgets and step counts >= 1, non-empty perturbation sweeps and value grids;
    * ``env.params``, each perturbation's knob(s) and ``fixed`` keys against the system's
      ``sim.params`` (plus ``random_action``), and every swept value giving a physical
      simulator (e.g. a relative length change p <= -1 is rejected);
    * ``eval.methods`` against the labels of the run, and that something is left to evaluate;
    * the checks higher layers add with :func:`register_check` (the offline stage,
      :mod:`torchrl_dr.pipeline.stages.offline`, adds ``algo.loss_kwargs`` against the loss
      constructors of the enabled methods);
    * ``device`` names a device torch can use here (:func:`validate_device`);
    * ``vectorize`` names keys of :data:`VECTORIZABLE_KEYS` only (:func:`validate_vectorize`).

    Args:
        cfg: a composed :class:`Config` (DictConfig or dataclass instance).

    Raises:
        ValueError: naming the offending key, its value and what was expected.
    """
    from omegaconf import OmegaConf

    if not OmegaConf.is_config(cfg):  # a Config dataclass instance
        cfg = OmegaConf.structured(cfg)
    _validate_known_keys(cfg)
    validate_vectorize(cfg.vectorize if "vectorize" in cfg else [])
    validate_device(cfg.device if "device" in cfg else "cpu")
    _validate_choices(cfg)
    _validate_budgets(cfg)
    for key in METHOD_LABELS:
        _validate_method(f"algo.{key}", getattr(cfg.algo, key))
    _validate_planners(cfg, _choice, lambda key, value, allow_zero=False: _at_least(key, value, 0 if allow_zero else 1))
    _validate_env(cfg)
    _validate_perturbations(cfg)
    _validate_eval_methods(cfg)
    validate_offline_targets(cfg)
    for check in _REGISTERED_CHECKS:
        check(cfg)


#: checks added to :func:`validate` by the layers above the schema (:func:`register_check`), run
#: after the schema's own checks, in registration order.
_REGISTERED_CHECKS: List[Callable[[Any], None]] = []


def register_check(check: Callable[[Any], None]) -> None:
    """Adds ``check(cfg)`` to :func:`validate` (once; registering it again changes nothing).

    A check that needs code above the schema (building a loss, say) lives with that code and
    registers itself when its module is imported, so this module imports nothing above it.

    Args:
        check: called with the composed config (a DictConfig); raises ``ValueError`` naming the
            offending key, its value and what was expected.
    """
    if not callable(check):
        raise ValueError(f"check must be callable, got {check!r}")
    if check not in _REGISTERED_CHECKS:
        _REGISTERED_CHECKS.append(check)


#: keys a sweep may vectorize (``vectorize=[...]``): values that change no shape and no code
#: path of a stage, so runs differing in them can be stacked (the offline stage's
#: VectorizedOfflineTrainer stacks runs differing in seed, rho and gamma).
VECTORIZABLE_KEYS: tuple = ("seed", "algo.gamma", *(f"algo.{k}.rho" for k in METHOD_LABELS))


def validate_vectorize(keys: Any) -> List[str]:
    """Checks a ``vectorize`` list (every entry in :data:`VECTORIZABLE_KEYS`, no repeats).

    Args:
        keys: the ``vectorize`` value (list of config keys).

    Returns:
        The keys as a list of str.

    Raises:
        ValueError: naming the bad entry and the allowed keys.
    """
    keys = [str(k) for k in (keys or [])]
    for k in keys:
        if k not in VECTORIZABLE_KEYS:
            raise ValueError(f"vectorize={keys}: {k!r} cannot be vectorized (it may change shapes or code paths); "
                             f"allowed keys: {list(VECTORIZABLE_KEYS)}")
    dup = sorted({k for k in keys if keys.count(k) > 1})
    if dup:
        raise ValueError(f"vectorize={keys} names {dup} more than once")
    return keys


#: device types the stages can run on (torch's other backends are not supported by the pipeline).
DEVICE_TYPES: tuple = ("cpu", "cuda", "mps")


def validate_device(value: Any, key: str = "device") -> Any:
    """Parses the ``device`` config value and checks that this machine has that device.

    Args:
        value: a device string such as ``"cpu"``, ``"cuda"``, ``"cuda:1"`` or ``"mps"``.
        key: the config key, for the error message.

    Returns:
        The ``torch.device``.

    Raises:
        ValueError: naming ``key`` and ``value`` when the string is malformed, names a device type
            other than :data:`DEVICE_TYPES`, or names a device this machine lacks (e.g.
            ``device=cuda`` without CUDA, or ``cuda:3`` on a machine with two GPUs).
    """
    import torch

    if not isinstance(value, str) or not value.strip():
        raise ValueError(f"{key}={value!r} is not a device; expected a string such as 'cpu', 'cuda' or 'cuda:0'")
    try:
        device = torch.device(value)
    except (RuntimeError, ValueError, TypeError) as err:
        raise ValueError(f"{key}={value!r} is not a valid torch device string ({err}); "
                         "expected e.g. 'cpu', 'cuda' or 'cuda:0'") from None
    if device.type not in DEVICE_TYPES:
        raise ValueError(f"{key}={value!r} names device type {device.type!r}; expected one of {list(DEVICE_TYPES)}")
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"{key}={value!r} needs CUDA, which is not available on this machine "
                             f"(torch {torch.__version__}, CUDA build: {torch.version.cuda}); use {key}=cpu")
        count = torch.cuda.device_count()
        if device.index is not None and device.index >= count:
            raise ValueError(f"{key}={value!r} names CUDA device {device.index}, but this machine has {count} "
                             f"(indices 0..{count - 1})")
    if device.type == "mps" and not torch.backends.mps.is_available():
        raise ValueError(f"{key}={value!r} needs Apple's MPS backend, which is not available on this machine; "
                         f"use {key}=cpu")
    return device


def _validate_known_keys(node: Any, prefix: str = "") -> None:
    """Refuses a key added to a group of the schema: hydra's ``+key=value`` adds one even to a
    structured node (``+algo.nokey=1``), where it would change artefact keys and do nothing else."""
    import dataclasses

    from omegaconf import DictConfig, OmegaConf

    schema = OmegaConf.get_type(node)
    known = {f.name for f in dataclasses.fields(schema)} if dataclasses.is_dataclass(schema) else None
    for key in node.keys():
        if known is not None and key not in known:
            raise ValueError(f"{prefix}{key} is not a key of {schema.__name__}; expected one of {sorted(known)}")
        child = node._get_node(key)
        if isinstance(child, DictConfig) and not child._is_none() and not child._is_missing():
            _validate_known_keys(child, f"{prefix}{key}.")


def _choice(key: str, value: Any, kind: Optional[str] = None) -> None:
    valid = VALID_CHOICES[kind or key]
    if value not in valid:
        raise ValueError(f"{key}={value!r} is not valid; expected one of {valid}")


def _at_least(key: str, value: Any, low: float) -> None:
    """``value >= low`` (and finite); ``low = 1`` for counts, ``0`` for optional counts."""
    if value is None or not math.isfinite(float(value)) or value < low:
        raise ValueError(f"{key}={value!r} must be >= {low:g}")


def _positive(key: str, value: Any) -> None:
    if value is None or not math.isfinite(float(value)) or not value > 0:
        raise ValueError(f"{key}={value!r} must be a finite number > 0")


def _in_range(key: str, value: Any, low: float, high: float, low_open: bool, high_open: bool) -> None:
    ok = value is not None and math.isfinite(float(value))
    ok = ok and (value > low if low_open else value >= low) and (value < high if high_open else value <= high)
    if not ok:
        interval = f"{'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
        raise ValueError(f"{key}={value!r} must lie in {interval}")


def _validate_choices(cfg: Any) -> None:
    _choice("env.name", cfg.env.name)
    _choice("model.hyperparameters", cfg.model.hyperparameters)
    _choice("collector.strategy", cfg.collector.strategy)
    _choice("behavior.kind", cfg.behavior.kind)
    _choice("behavior.dataset.model_mode", cfg.behavior.dataset.model_mode)
    _choice("behavior.sac.update_impl", cfg.behavior.sac.update_impl)
    if cfg.behavior.sac.update_impl == "lean" and "device" in cfg and str(cfg.device) != "cpu":
        raise ValueError(f"behavior.sac.update_impl='lean' runs on the CPU only, got device={cfg.device!r}; "
                         "use update_impl=sacloss")
    beta = cfg.behavior.dataset.model_std_scale
    if not (math.isfinite(beta) and beta >= 0.0):
        raise ValueError(f"behavior.dataset.model_std_scale={beta!r} must be finite and >= 0")
    if beta != 1.0 and not cfg.behavior.dataset.include_model_std:
        raise ValueError(f"behavior.dataset.model_std_scale={beta!r} scales sigma_n, which only enters with "
                         "behavior.dataset.include_model_std=true")
    if "logger" in cfg:
        _choice("logger.backend", cfg.logger.backend)
        _check_logger_installed(cfg.logger.backend)


def _check_logger_installed(backend: str) -> None:
    """The logger backend's package is importable (checked before any work, not at the first log)."""
    import importlib.util

    package = {"tensorboard": "tensorboard", "wandb": "wandb"}.get(backend)
    if package is not None and importlib.util.find_spec(package) is None:
        raise ValueError(f"logger.backend={backend!r} needs the {package} package, which is not installed "
                         f"(pip install {package}); expected an installed backend or logger=csv")


def _validate_budgets(cfg: Any) -> None:
    """Budgets, step counts and sizes >= 1; rates and coefficients in their ranges."""
    _at_least("num_threads", cfg.num_threads, 0)
    col = cfg.collector
    for name in ("budget", "num_candidates", "queries_per_batch"):
        _at_least(f"collector.{name}", getattr(col, name), 1)
    _at_least("collector.refine_top", col.refine_top, 0)
    _at_least("collector.refine_steps", col.refine_steps, 0)
    if col.pool_refresh_every is not None:
        _at_least("collector.pool_refresh_every", col.pool_refresh_every, 1)
    if cfg.model.hyperparameters == "fit":
        _at_least("model.fit_points", cfg.model.fit_points, 1)
        _at_least("model.fit_iterations", cfg.model.fit_iterations, 1)
    if cfg.model.noise_std is not None:
        _at_least("model.noise_std", cfg.model.noise_std, 0)
    ds = cfg.behavior.dataset
    _at_least("behavior.dataset.num_transitions", ds.num_transitions, 1)
    _at_least("behavior.dataset.num_envs", ds.num_envs, 1)
    sac = cfg.behavior.sac
    for name in ("model_steps", "true_steps", "batch_size", "frames_per_batch", "num_envs", "checkpoint_every",
                 "buffer_size"):
        _at_least(f"behavior.sac.{name}", getattr(sac, name), 1)
    _at_least("behavior.sac.init_random_steps", sac.init_random_steps, 0)
    _positive("behavior.sac.utd_ratio", sac.utd_ratio)
    _positive("behavior.sac.lr", sac.lr)
    _in_range("behavior.sac.gamma", sac.gamma, 0.0, 1.0, True, True)
    _in_range("behavior.sac.tau", sac.tau, 0.0, 1.0, True, False)
    if len(sac.hidden) == 0 or not all(int(h) >= 1 for h in sac.hidden):
        raise ValueError(f"behavior.sac.hidden={list(sac.hidden)!r} must be a non-empty list of layer widths >= 1")
    if cfg.behavior.kind == "mpc":
        mpc = cfg.behavior.mpc
        for name in ("num_candidates", "planning_horizon", "optim_steps"):
            _at_least(f"behavior.mpc.{name}", getattr(mpc, name), 1)
        if not 1 <= mpc.top_k <= mpc.num_candidates:
            raise ValueError(
                f"behavior.mpc.top_k={mpc.top_k!r} must lie in [1, behavior.mpc.num_candidates={mpc.num_candidates}]"
            )
    algo = cfg.algo
    _in_range("algo.gamma", algo.gamma, 0.0, 1.0, True, True)
    _positive("algo.lr", algo.lr)
    _in_range("algo.tau", algo.tau, 0.0, 1.0, True, False)
    _at_least("algo.log_every", algo.log_every, 0)
    _at_least("algo.checkpoint_every", algo.checkpoint_every, 0)
    _at_least("eval.episodes", cfg.eval.episodes, 1)
    _at_least("eval.policy_samples", cfg.eval.policy_samples, 1)


def _check_tag(name: str, tag: str) -> None:
    """A variant tag becomes the ``[tag]`` of a CSV label: no commas, brackets or newlines."""
    if any(c in str(tag) for c in ",[]\n"):
        raise ValueError(f"{name}={tag!r} must not contain commas, brackets or newlines")


def _validate_method(prefix: str, m: Any) -> None:
    """One offline method: data source, counts, epsilon, and the robust set (rho, divergence, K)."""
    _choice(f"{prefix}.data", m.data, "method.data")
    _choice(f"{prefix}.divergence", m.divergence, "method.divergence")
    _at_least(f"{prefix}.steps", m.steps, 1)
    _at_least(f"{prefix}.batch_size", m.batch_size, 1)
    _at_least(f"{prefix}.k_samples", m.k_samples, 0)
    _in_range(f"{prefix}.epsilon", m.epsilon, 0.0, 1.0, False, False)
    _check_tag(f"{prefix}.tag", m.tag)
    if m.k_samples > 0 and m.data != "model":
        raise ValueError(
            f"{prefix}.k_samples={m.k_samples} needs data=model (K next-state samples come "
            f"from the learned model), got data={m.data!r}"
        )
    if not m.robust:
        return  # FQI: rho and divergence are not used
    low, high = RHO_RANGES[m.divergence]
    if not (math.isfinite(float(m.rho)) and low < m.rho <= high):
        raise ValueError(
            f"{prefix}.rho={m.rho!r} is out of range for divergence={m.divergence!r}: expected rho in "
            f"({low:g}, {high:g}]" + ("" if math.isfinite(high) else " (finite)")
        )
    if m.k_samples == 0 and m.divergence not in SINGLE_SAMPLE_DIVERGENCES:
        raise ValueError(
            f"{prefix}.divergence={m.divergence!r} with {prefix}.k_samples=0 is not supported: single-sample RFQI "
            f"supports divergence in {list(SINGLE_SAMPLE_DIVERGENCES)}; {m.divergence} needs k_samples >= 1 "
            "(K next-state samples from the learned model, data=model)"
        )


def _nominal_simulator(cfg: Any):
    from torchrl_dr.envs import make_simulator

    params = {str(k): v for k, v in dict(cfg.env.params).items()}
    try:
        return make_simulator(cfg.env.name, noise_std=float(cfg.env.noise_std), **params)
    except (ValueError, TypeError) as err:
        raise ValueError(f"env.params={params!r} / env.noise_std={cfg.env.noise_std!r} for env.name="
                         f"{cfg.env.name!r}: {err}") from None


def _validate_env(cfg: Any) -> None:
    _nominal_simulator(cfg)


def _evaluation_simulator(cfg: Any):
    """The evaluation's nominal simulator (``eval.nominal`` knobs and ``eval.start``), checked."""
    protocol = eval_protocol(cfg)
    sim = _nominal_simulator(cfg)
    for k, v in protocol.nominal.items():
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            raise ValueError(f"eval.nominal.{k}={v!r}: expected a number")
    try:
        sim = sim.with_params(**{str(k): float(v) for k, v in protocol.nominal.items()})
    except ValueError as err:
        raise ValueError(f"eval.nominal={dict(protocol.nominal)!r} for env.name={cfg.env.name!r}: {err}") from None
    try:
        return sim.with_start(dict(protocol.start)) if protocol.start else sim
    except ValueError as err:
        msg = str(err)
        raise ValueError(f"eval.{msg}" if msg.startswith("start") else f"eval.start: {msg}") from None


def _validate_perturbations(cfg: Any) -> None:
    """Each sweep's mode, values, knob names and fixed keys, by building its simulators (no query)."""
    from torchrl_dr.eval.harness import Perturbation, evaluation_sims

    perts = perturbation_configs(cfg)
    if not perts:
        raise ValueError("eval.perturbations is empty; expected at least one sweep (name -> {knob, values})")
    nominal = _evaluation_simulator(cfg)
    valid_knobs = sorted(nominal.params)
    for name, p in perts.items():
        key = f"eval.perturbations.{name}"
        _choice(f"{key}.mode", p.mode, "perturbation.mode")
        values = list(p["values"])
        if len(values) == 0:
            raise ValueError(f"{key}.values is empty; expected at least one value")
        if not all(math.isfinite(float(v)) for v in values):
            raise ValueError(f"{key}.values={values} must be finite numbers")
        if p.knob == RANDOM_ACTION_KNOB and not all(0.0 <= v <= 1.0 for v in values):
            raise ValueError(f"{key}.values={values} must be probabilities in [0, 1] for knob=random_action")
        knobs = [k.strip() for k in str(p.knob).split(",")]
        if p.knob != RANDOM_ACTION_KNOB:
            bad = [k for k in knobs if k not in nominal.params]
            if bad:
                raise ValueError(f"{key}.knob={p.knob!r} names unknown knob(s) {bad} for env.name={cfg.env.name!r}; "
                                 f"expected {RANDOM_ACTION_KNOB!r} or comma-separated names among {valid_knobs}")
        unknown_fixed = [k for k in p.fixed if k not in nominal.params]
        if unknown_fixed:
            raise ValueError(f"{key}.fixed has unknown knob(s) {unknown_fixed} for env.name={cfg.env.name!r}; "
                             f"expected names among {valid_knobs}")
        try:
            evaluation_sims(nominal, Perturbation(name=str(name), knob=p.knob, values=values, mode=p.mode,
                                                  fixed=dict(p.fixed)))
        except ValueError as err:
            raise ValueError(f"{key} (knob={p.knob!r}, mode={p.mode!r}, values={values}, fixed={dict(p.fixed)}) "
                             f"gives no valid simulator: {err}") from None


def _online_label(cfg: Any) -> str:
    return "SAC" if cfg.behavior.kind == "sac" else "MPC"


def _validate_eval_methods(cfg: Any) -> None:
    """``eval.methods`` names known labels, and at least one method is left to train and evaluate."""
    labels = ([METHOD_LABELS[k] for k in METHOD_LABELS] + [PLANNER_LABELS[k] for k in PLANNER_LABELS]
              + [_online_label(cfg), ZERO_ACTION_LABEL])
    # a tagged planner variant ("MVR+RFVI [price]") is asked for by its method's label
    wanted = {m.split(" [")[0] for m in cfg.eval.methods} if len(cfg.eval.methods) > 0 else set(labels)
    unknown = sorted(wanted - set(labels))
    if unknown:
        raise ValueError(f"eval.methods={list(cfg.eval.methods)} names {unknown}; expected some of {labels} "
                         f"(behavior.kind={cfg.behavior.kind!r})")
    runnable = ([METHOD_LABELS[k] for k in METHOD_LABELS if getattr(cfg.algo, k).enabled]
                + [PLANNER_LABELS[k] for k in PLANNER_LABELS if getattr(cfg.algo, k).enabled] + [_online_label(cfg)])
    if cfg.eval.zero_action:
        runnable.append(ZERO_ACTION_LABEL)
    if not wanted & set(runnable) and not cfg.eval.zero_action:
        raise ValueError(f"eval.methods={sorted(wanted)} leaves no method to evaluate: enabled methods are "
                         f"{runnable}")


def _validate_planners(cfg: Any, choice: Any, positive: Any) -> None:
    """Range checks of ``algo.mvr_rfvi`` / ``algo.mvr_fvi`` (part of :func:`validate`)."""
    import math

    for key in PLANNER_LABELS:
        p = getattr(cfg.algo, key)
        k = f"algo.{key}"
        choice(f"{k}.target", p.target, "planner.target")
        choice(f"{k}.divergence", p.divergence, "method.divergence")
        choice(f"{k}.radius_rule", p.radius_rule, "planner.radius_rule")
        choice(f"{k}.value", p.value, "planner.value")
        choice(f"{k}.route", p.route, "planner.route")
        if not 0.0 < p.gamma < 1.0:
            raise ValueError(f"{k}.gamma={p.gamma!r} must be in (0, 1)")
        tv = p.target in ("tv_s", "action", "delta", "gain") or p.divergence == "tv"
        radii = [("rho", p.rho)] + [(f"radius_grid[{i}]", r) for i, r in enumerate(p.radius_grid)]
        for name, r in radii:
            if not (math.isfinite(r) and r > 0 and (r <= 1.0 or not tv)):
                raise ValueError(f"{k}.{name}={r!r} must be in {'(0, 1]' if tv else '(0, inf)'} "
                                 f"for target={p.target!r}, divergence={p.divergence!r}")
        if p.robust and p.target in ("delta", "gain") and p.radius_rule == "calibrated":
            raise ValueError(f"{k}.radius_rule='calibrated' gives a divergence radius; target={p.target!r} scales the "
                             "model's predicted change and needs radius_rule='fixed' or 'price'")
        if p.robust and p.target == "action" and p.route == "actor_critic":
            raise ValueError(f"{k}.target='action' needs the Q of every action of the set; route='actor_critic' "
                             "supports targets ksample, tv_s, delta and gain (use route='greedy' or 'cem')")
        if p.radius_rule == "price" and len(p.radius_grid) == 0:
            raise ValueError(f"{k}.radius_grid is empty; the price rule needs at least one radius")
        if not 0.0 <= p.price_fraction:
            raise ValueError(f"{k}.price_fraction={p.price_fraction!r} must be >= 0")
        if not 0.0 < p.calibration_delta < 1.0:
            raise ValueError(f"{k}.calibration_delta={p.calibration_delta!r} must be in (0, 1)")
        if not (math.isfinite(p.epistemic_beta) and p.epistemic_beta >= 0):
            raise ValueError(f"{k}.epistemic_beta={p.epistemic_beta!r} must be finite and >= 0")
        if p.epistemic_beta > 0 and not (p.robust and p.target == "ksample"):
            raise ValueError(f"{k}.epistemic_beta={p.epistemic_beta!r} widens the K-sample set only; it needs "
                             f"robust=true and target=ksample, got robust={p.robust}, target={p.target!r}")
        if not 0.0 <= p.policy_state_fraction <= 1.0:
            raise ValueError(f"{k}.policy_state_fraction={p.policy_state_fraction!r} must be in [0, 1]")
        if not p.mlp_lr > 0:
            raise ValueError(f"{k}.mlp_lr={p.mlp_lr!r} must be > 0")
        if len(p.grid_points) == 0 or min(p.grid_points) < 2:
            raise ValueError(f"{k}.grid_points={list(p.grid_points)} must hold node counts >= 2")
        if len(p.mlp_hidden) == 0 or min(p.mlp_hidden) < 1:
            raise ValueError(f"{k}.mlp_hidden={list(p.mlp_hidden)} must hold widths >= 1")
        if p.num_actions < 2:
            raise ValueError(f"{k}.num_actions={p.num_actions!r} must be >= 2")
        for name in ("price_episodes", "num_samples", "mlp_epochs", "mlp_batch_size", "iterations",
                     "states_per_iteration", "policy_refresh_every", "policy_rollouts", "floor_states"):
            positive(f"{k}.{name}", getattr(p, name))
        positive(f"{k}.checkpoint_every", p.checkpoint_every, allow_zero=True)
        for name in ("horizon", "num_candidates", "top_k", "iterations"):
            positive(f"{k}.cem.{name}", getattr(p.cem, name))
        _check_tag(f"{k}.tag", p.tag)
        ac = p.actor_critic
        choice(f"{k}.actor_critic.update_impl", ac.update_impl, "planner.actor_critic.update_impl")
        if ac.update_impl == "lean" and "device" in cfg and str(cfg.device) != "cpu":
            raise ValueError(f"{k}.actor_critic.update_impl='lean' runs on the CPU only, got device={cfg.device!r}; "
                             "use update_impl=sacloss")
        for name in ("num_envs", "updates", "updates_per_round", "batch_size", "buffer_size", "floor_every",
                     "log_every"):
            positive(f"{k}.actor_critic.{name}", getattr(ac, name))
        for name in ("init_random_transitions", "checkpoint_every"):
            positive(f"{k}.actor_critic.{name}", getattr(ac, name), allow_zero=True)
        if len(ac.hidden) == 0 or min(ac.hidden) < 1:
            raise ValueError(f"{k}.actor_critic.hidden={list(ac.hidden)} must hold widths >= 1")
        if not (math.isfinite(ac.lr) and ac.lr > 0):
            raise ValueError(f"{k}.actor_critic.lr={ac.lr!r} must be > 0")
        if not 0.0 < ac.tau <= 1.0:
            raise ValueError(f"{k}.actor_critic.tau={ac.tau!r} must be in (0, 1]")
        if not 0.0 <= ac.uniform_start_fraction <= 1.0:
            raise ValueError(f"{k}.actor_critic.uniform_start_fraction={ac.uniform_start_fraction!r} must be in [0, 1]")
        if p.route == "actor_critic" and ac.gain_randomization:
            if not (p.robust and p.target == "gain"):
                raise ValueError(f"{k}.actor_critic.gain_randomization=true draws a gain of the gain set per episode; it "
                                 f"needs robust=true and target='gain', got robust={p.robust}, target={p.target!r}")
        if p.route == "actor_critic" and ac.history and p.robust and p.target == "tv_s":
            raise ValueError(f"{k}.actor_critic.history=true is not supported with target='tv_s' "
                             "(its floor min_S V is taken over states without a history)")
        if p.cem.scenario_rho is not None and not 0.0 < p.cem.scenario_rho <= 1.0:
            raise ValueError(f"{k}.cem.scenario_rho={p.cem.scenario_rho} must be null or lie in (0, 1]")
        if p.cem.top_k > p.cem.num_candidates:
            raise ValueError(f"{k}.cem.top_k={p.cem.top_k} must be <= cem.num_candidates={p.cem.num_candidates}")


def validate_offline_targets(cfg: Any) -> None:
    """Checks the offline losses' target settings (TV target and floor, target-network schedule).

    Args:
        cfg: a composed :class:`Config`.

    Raises:
        ValueError: naming the key, its value and what was expected; ``tv_target=closed_form`` on
            stochastic single-sample data (where it is optimistic: use ``dual_clamped``).
    """
    algo = cfg.algo
    if algo.target_update not in VALID_CHOICES["algo.target_update"]:
        raise ValueError(
            f"algo.target_update={algo.target_update!r} is not valid; expected one of {VALID_CHOICES['algo.target_update']}"
        )
    if algo.target_update == "soft" and not 0.0 < algo.tau <= 1.0:
        raise ValueError(f"algo.tau={algo.tau!r} must be in (0, 1]")
    if algo.target_update_period < 1:
        raise ValueError(f"algo.target_update_period={algo.target_update_period!r} must be >= 1")
    for key in METHOD_LABELS:
        m = getattr(algo, key)
        for field_name, kind in (("tv_target", "method.tv_target"), ("tv_floor", "method.tv_floor")):
            value = getattr(m, field_name)
            if value not in VALID_CHOICES[kind]:
                raise ValueError(f"algo.{key}.{field_name}={value!r} is not valid; expected one of {VALID_CHOICES[kind]}")
        if not 0.0 <= m.tv_floor_quantile < 1.0:
            raise ValueError(f"algo.{key}.tv_floor_quantile={m.tv_floor_quantile!r} must be in [0, 1)")
        if m.tv_floor_states < 1 or m.tv_floor_every < 1:
            raise ValueError(
                f"algo.{key}.tv_floor_states={m.tv_floor_states!r} and tv_floor_every={m.tv_floor_every!r} must be >= 1"
            )
        _validate_radius_rule(f"algo.{key}", m)
        if isinstance(m.model_horizon, bool) or int(m.model_horizon) != m.model_horizon or m.model_horizon < 1:
            raise ValueError(f"algo.{key}.model_horizon={m.model_horizon!r} must be an integer >= 1")
        if m.model_horizon > 1 and (m.robust or m.data != "model" or m.k_samples > 0):
            raise ValueError(
                f"algo.{key}.model_horizon={m.model_horizon} expands the non-robust single-sample backup through "
                f"f_hat's mean: it needs robust=false, data=model and k_samples=0, got robust={m.robust}, "
                f"data={m.data!r}, k_samples={m.k_samples}")
        if m.num_target_actions_per_sample is not None and m.num_target_actions_per_sample < 1:
            raise ValueError(
                f"algo.{key}.num_target_actions_per_sample={m.num_target_actions_per_sample!r} must be >= 1 (or null)"
            )
        single_tv = m.robust and m.k_samples == 0 and m.divergence == "tv"
        stochastic = (cfg.env.noise_std > 0) if m.data == "simulator" else (cfg.behavior.dataset.model_mode == "sample")
        if single_tv and m.tv_target == "closed_form" and stochastic and m.enabled:
            raise ValueError(
                f"algo.{key}.tv_target='closed_form' is exact only on deterministic data, but the {m.data} data "
                f"are stochastic (env.noise_std={cfg.env.noise_std}, behavior.dataset.model_mode="
                f"{cfg.behavior.dataset.model_mode!r}); use tv_target=dual_clamped"
            )


def _validate_radius_rule(k: str, m: Any) -> None:
    """Checks an offline method's radius rule (:class:`MethodConfig`), naming the key and its value."""
    from torchrl_dr.objectives.functional import check_rho

    rules = VALID_CHOICES["method.radius_rule"]
    if m.radius_rule not in rules:
        raise ValueError(f"{k}.radius_rule={m.radius_rule!r} is not valid; expected one of {rules}")
    if m.radius_rule == "fixed":
        return
    if not m.robust or m.data != "model":
        raise ValueError(f"{k}.radius_rule={m.radius_rule!r} needs a robust method on model data (it chooses rho "
                         f"from the GP f_hat), got robust={m.robust}, data={m.data!r}; use radius_rule=fixed")
    if m.radius_rule == "price":
        if len(m.radius_grid) == 0:
            raise ValueError(f"{k}.radius_grid is empty; the price rule needs at least one radius")
        for i, r in enumerate(m.radius_grid):
            try:
                check_rho(float(r), m.divergence, f"{k}.radius_grid[{i}]")
            except ValueError as err:
                raise ValueError(f"{k}.radius_grid[{i}]={r!r} is not a valid {m.divergence} radius: {err}") from None
        if not m.price_fraction >= 0.0:
            raise ValueError(f"{k}.price_fraction={m.price_fraction!r} must be >= 0")
        if m.price_episodes < 1:
            raise ValueError(f"{k}.price_episodes={m.price_episodes!r} must be >= 1")
    if m.radius_rule == "calibrated" and not 0.0 < m.calibration_delta < 1.0:
        raise ValueError(f"{k}.calibration_delta={m.calibration_delta!r} must be in (0, 1)")


def perturbation_configs(cfg: Any) -> Dict[str, Any]:
    """The ``eval.perturbations`` entries merged into the :class:`PerturbationConfig` schema.

    Args:
        cfg: the root config.

    Returns:
        name -> typed DictConfig of :class:`PerturbationConfig` (defaults filled in).

    Raises:
        ValueError: naming the entry, on an unknown key or a value of the wrong type.
    """
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    out = {}
    for name, p in cfg.eval.perturbations.items():
        try:
            out[str(name)] = OmegaConf.merge(OmegaConf.structured(PerturbationConfig), p)
        except OmegaConfBaseException as err:
            raise ValueError(
                f"eval.perturbations.{name}={p!r} does not match the PerturbationConfig schema "
                f"(knob, values, mode, fixed): {err}"
            ) from None
    return out
