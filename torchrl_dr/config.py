"""Structured configuration of the experiment pipeline (hydra / OmegaConf schema).

Each dataclass is the schema of one hydra config group under ``conf/``; :class:`Config` is the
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

from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional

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
    "Config",
    "register_configs",
    "validate",
    "validate_offline_targets",
    "perturbation_configs",
    "METHOD_LABELS",
]

#: config key of each offline method -> the label the paper uses (CSV ``method`` column).
METHOD_LABELS: Dict[str, str] = {
    "mvr_rfqi": "MVR+RFQI",
    "mvr_fqi": "MVR+FQI",
    "rfqi": "RFQI",
    "fqi": "FQI",
}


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


@dataclass
class MPCConfig:
    """CEM model-predictive control (TorchRL ``CEMPlanner``), replanning every step.

    Defaults: the iCEM settings the paper reused for Cartpole (30 samples, horizon 15,
    6 elites, 5 iterations: 30 * 5 * 15 = 2250 model queries per step).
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
    """

    num_transitions: int = 1000000
    num_envs: int = 1000
    model_mode: str = "mean"
    include_model_std: bool = False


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
        num_target_actions_per_sample: decoded candidate actions per next-state atom in the
            K-sample target (None: the loss's ``num_target_actions``, 10). Fewer bias V(s'_k) low.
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
    num_target_actions_per_sample: Optional[int] = None


@dataclass
class AlgoConfig:
    """The four offline methods and the settings they share.

    Attributes:
        mvr_rfqi, mvr_fqi, rfqi, fqi: per-method settings.
        gamma: discount gamma.
        lr: Adam learning rate.
        tau: Polyak coefficient of target networks (``target_update: soft``).
        target_update: ``soft`` (Polyak ``tau`` every update: about N tau backups in N updates) or
            ``hard`` (copy every ``target_update_period`` updates: N / M backups). Default: hard
            copies every 200 updates, the best MVR+FQI nominal return of the issue-13 study
            (notes/issue-13.md; Polyak 0.005, the same 10 backups in 2000 updates, was within
            noise of it, 4x more backups was much worse). The appendix's Polyak 0.005 is the
            preset ``+target=appendix`` (``conf/target/``).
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
    gamma: float = 0.99
    lr: float = 1e-3
    tau: float = 0.005
    target_update: str = "hard"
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
            results/REPORT.md for the measured difference).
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
        progress: show progress bars.
        env, model, collector, behavior, algo, eval: the config groups.
    """

    name: str = "default"
    seed: int = 0
    artefact_dir: str = ""
    num_threads: int = 0
    progress: bool = True
    env: EnvConfig = field(default_factory=EnvConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    behavior: BehaviorConfig = field(default_factory=BehaviorConfig)
    algo: AlgoConfig = field(default_factory=AlgoConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)


def register_configs() -> None:
    """Registers the schemas in hydra's ``ConfigStore``.

    The root schema is stored as ``base_config`` (the first entry of ``conf/config.yaml``'s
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
    ):
        cs.store(group=group, name=f"base_{group}", node=node)


# Values the stages check (kept next to the schema so the config test can see them).
VALID_CHOICES: Dict[str, List[str]] = {
    "env.name": ["pendulum", "cartpole", "reacher"],
    "model.hyperparameters": ["paper", "fit"],
    "collector.strategy": ["mvr", "random"],
    "behavior.kind": ["sac", "mpc"],
    "behavior.dataset.model_mode": ["mean", "sample"],
    "method.data": ["model", "simulator"],
    "method.divergence": ["tv", "kl", "chi2"],
    "perturbation.mode": ["relative", "absolute"],
    "method.tv_target": ["closed_form", "dual_clamped", "dual"],
    "method.tv_floor": ["state_sample", "batch", "zero"],
    "algo.target_update": ["soft", "hard"],
}


def validate(cfg: Any) -> None:
    """Checks choices and ranges hydra's type check cannot express, before any work starts.

    Args:
        cfg: a composed :class:`Config` (DictConfig or dataclass instance).

    Raises:
        ValueError: naming the offending key, its value and what was expected.
    """

    def choice(key: str, value: Any, kind: Optional[str] = None) -> None:
        valid = VALID_CHOICES[kind or key]
        if value not in valid:
            raise ValueError(f"{key}={value!r} is not valid; expected one of {valid}")

    def positive(key: str, value: Any, allow_zero: bool = False) -> None:
        if value < 0 or (value == 0 and not allow_zero):
            raise ValueError(f"{key}={value!r} must be {'>= 0' if allow_zero else '> 0'}")

    choice("env.name", cfg.env.name)
    choice("model.hyperparameters", cfg.model.hyperparameters)
    choice("collector.strategy", cfg.collector.strategy)
    choice("behavior.kind", cfg.behavior.kind)
    choice("behavior.dataset.model_mode", cfg.behavior.dataset.model_mode)
    positive("collector.budget", cfg.collector.budget)
    positive("collector.num_candidates", cfg.collector.num_candidates)
    positive("collector.queries_per_batch", cfg.collector.queries_per_batch)
    positive("behavior.dataset.num_transitions", cfg.behavior.dataset.num_transitions)
    positive("behavior.dataset.num_envs", cfg.behavior.dataset.num_envs)
    positive("behavior.sac.model_steps", cfg.behavior.sac.model_steps)
    positive("behavior.sac.true_steps", cfg.behavior.sac.true_steps)
    positive("behavior.sac.batch_size", cfg.behavior.sac.batch_size)
    positive("behavior.sac.frames_per_batch", cfg.behavior.sac.frames_per_batch)
    positive("behavior.sac.utd_ratio", cfg.behavior.sac.utd_ratio)
    positive("behavior.sac.num_envs", cfg.behavior.sac.num_envs)
    positive("behavior.sac.checkpoint_every", cfg.behavior.sac.checkpoint_every)
    positive("eval.episodes", cfg.eval.episodes)
    positive("eval.policy_samples", cfg.eval.policy_samples)
    if not 0.0 < cfg.algo.gamma < 1.0:
        raise ValueError(f"algo.gamma={cfg.algo.gamma!r} must be in (0, 1)")
    for key in METHOD_LABELS:
        m = getattr(cfg.algo, key)
        choice(f"algo.{key}.data", m.data, "method.data")
        choice(f"algo.{key}.divergence", m.divergence, "method.divergence")
        positive(f"algo.{key}.steps", m.steps)
        positive(f"algo.{key}.batch_size", m.batch_size)
        positive(f"algo.{key}.k_samples", m.k_samples, allow_zero=True)
        if not 0.0 <= m.epsilon <= 1.0:
            raise ValueError(f"algo.{key}.epsilon={m.epsilon!r} must be a probability in [0, 1]")
        if m.robust and not m.rho > 0:
            raise ValueError(f"algo.{key}.rho={m.rho!r} must be > 0 for a robust method")
        if m.k_samples > 0 and m.data != "model":
            raise ValueError(
                f"algo.{key}.k_samples={m.k_samples} needs data=model (K next-state samples come "
                f"from the learned model), got data={m.data!r}"
            )
    for name, p in perturbation_configs(cfg).items():
        choice(f"eval.perturbations.{name}.mode", p.mode, "perturbation.mode")
        if len(p["values"]) == 0:
            raise ValueError(f"eval.perturbations.{name}.values is empty; expected at least one value")
        if p.knob == "random_action" and not all(0.0 <= v <= 1.0 for v in p["values"]):
            raise ValueError(
                f"eval.perturbations.{name}.values={list(p['values'])} must be probabilities in [0, 1] "
                "for knob=random_action"
            )
    validate_offline_targets(cfg)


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
