"""Stage: train MVR+RFQI / MVR+FQI / RFQI / FQI on an offline dataset, and load the policy back.

RFQI (``robust=True``) uses :class:`torchrl_dr.objectives.RFQILoss` with the method's divergence
and radius rho; ``k_samples > 0`` selects the K-sample target inf_{p in P(s, a)} E_p[V(s')] on the
K next-state samples stored with the data, ``k_samples = 0`` the single-sample TV target
(``tv_target``: closed form, or the dual at a network eta(s, a), clamped or not) with the floor
``tv_floor``. FQI uses :class:`torchrl_dr.objectives.FQILoss`; with ``k_samples > 0`` it is the
K-sample control: the nominal mean over the same K atoms. Rewards are mapped to [0, 1] with the
simulator's ``reward_bounds`` inside the losses; with ``algo.angle_features`` the networks see the
simulator's angles as (cos, sin).

The radius of a robust method on model data is chosen by its ``radius_rule``, with no
true-environment query: ``fixed`` (``rho``); ``calibrated`` (a per-transition radius rho(s, a) of
:func:`torchrl_dr.planners.build.calibrated_rho`, the GP posterior's, stored with each transition
and read by ``RFQILoss(per_sample_rho=True)``); ``price`` (the price of robustness on f_hat: the
method is trained at rho -> 0, i.e. its non-robust twin on the same data and budget, and at every
radius of ``radius_grid``; each policy is rolled ``price_episodes`` episodes on the learned model's
mean from s_0 ~ P_0, and the largest rho with R(rho) >= R(0) - price_fraction |R(0)| is kept,
:func:`torchrl_dr.theory.radius.price_of_robustness`). The chosen rho and every candidate's return
on f_hat are in ``radius.json`` and the stage's meta.

Artefacts written before these settings existed hold no such keys; they are rebuilt with the
behaviour of that time (dual target, batch floor, raw angles, Polyak tau). :func:`build_loss`
therefore reads the plain ``method.json`` record (a mapping), while the stage itself reads its
typed :class:`OfflineStageConfig`.

Device: the loss, its trainer's updates and the rebuilt policy run on ``device``; the dataset
stays memory-mapped on the CPU and each minibatch is copied to the device.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Union

import torch
from omegaconf import DictConfig, OmegaConf
from torch import nn
from torchrl.record.loggers import Logger

from torchrl_dr.checkpointing import check_state_dict, load_tensors, save_atomic, tensors_to
from torchrl_dr.loggers import restart_logs_without_checkpoint
from torchrl_dr import registry
from torchrl_dr.pipeline.config import METHOD_LABELS, PLANNER_LABELS, AlgoConfig, EnvConfig, MethodConfig, register_check
from torchrl_dr.data import load_dataset
from torchrl_dr.pipeline.stages.common import EnvLike, StageConfig, StageFn, as_record, build_simulator
from torchrl_dr.eval.harness import EvalMethod
from torchrl_dr.modules import on_device
from torchrl_dr.pipeline import keys
from torchrl_dr.pipeline.artefacts import Artefact
from torchrl_dr.pipeline.stages.common import stage_seed
from torchrl_dr.pipeline.stages.dataset import dataset_name
from torchrl_dr.pipeline.stages.mvr import learned_env
from torchrl_dr.pipeline.stages.plan import ArtefactRef, RunContext, Stackable, StagePlan, plain

__all__ = ["OfflineStageConfig", "algo_record", "build_loss", "validate_loss_kwargs", "offline_stage", "load_offline_policy",
           "policy_model_return", "offline_plans"]

#: default number of candidate actions the BCQ evaluation policy decodes per state
#: (``eval.policy_samples``; the released RFQI ``select_action`` decodes 100).
POLICY_SAMPLES = 10


def algo_record(algo: AlgoConfig) -> dict[str, Any]:
    """The ``algo`` settings every offline method shares (no per-method entry), as a plain dict.

    This is what an ``offline_<method>`` artefact records in ``method.json`` and its key holds.

    Args:
        algo: the typed ``algo`` config.

    Returns:
        ``dataclasses.asdict(algo)`` without the method and planner entries.
    """
    return {k: v for k, v in as_record(algo).items() if k not in METHOD_LABELS and k not in PLANNER_LABELS}


@dataclass(frozen=True, kw_only=True)
class OfflineStageConfig(StageConfig):
    """Settings of one offline method's stage (and ``seed``: of the loss's and the trainer's
    generators and of torch's global generator; ``device``, ``progress``: where the loss and its
    updates run, the trainer's progress bar, :class:`~torchrl_dr.pipeline.stages.common.StageConfig`).

    Attributes:
        method: the method's settings (``algo.<method>``: steps, batch size, robust set, ...).
        algo: the shared ``algo`` settings (gamma, lr, tau, target updates, logging, checkpoints).
        env: the ``env`` config (dimensions and boxes of the simulator).
    """

    method: MethodConfig
    algo: AlgoConfig
    env: EnvConfig

    @classmethod
    def from_config(cls, cfg: DictConfig, name: str, seed: int) -> "OfflineStageConfig":
        """The settings of method ``name`` (``algo.<name>``) from the root config, with the stage's ``seed``."""
        return cls.from_root(cfg, seed, method=OmegaConf.to_object(cfg.algo[name]),
                             algo=OmegaConf.to_object(cfg.algo), env=OmegaConf.to_object(cfg.env))


MethodLike = Union[MethodConfig, Mapping[str, Any]]


def build_loss(method: MethodLike, algo: Union[AlgoConfig, Mapping[str, Any]], env_cfg: EnvLike,
               seed: int) -> nn.Module:
    """The FQI / RFQI loss module of one method.

    It reads plain records (``method.json`` of artefacts of every version, with ``.get``
    defaults for keys older artefacts lack); typed configs are turned into such records first.

    Args:
        method: the ``algo.<method>`` config (robust, rho, divergence, k_samples, tv_target,
            tv_floor, tv_floor_quantile, tv_floor_states, tv_floor_every, tv_floor_clip,
            value_clip, num_target_actions_per_sample).
        algo: shared settings (gamma, angle_features, loss_kwargs).
        env_cfg: the ``env`` config (dimensions and boxes of the simulator).
        seed: seed of the loss's generator.

    Returns:
        ``FQILoss`` or ``RFQILoss`` with its value estimator set to gamma.
    """
    from torchrl_dr.objectives import FQILoss, RFQILoss

    method = as_record(method)
    algo = algo_record(algo) if isinstance(algo, AlgoConfig) else dict(algo)
    sim = build_simulator(env_cfg)
    kwargs = dict(
        action_bounds=sim.action_bounds, observation_bounds=sim.state_bounds, reward_bounds=sim.reward_bounds,
        gamma=float(algo["gamma"]), seed=int(seed), **dict(algo.get("loss_kwargs", {})),
    )
    # .get defaults: the behaviour of artefacts trained before these keys existed
    if algo.get("angle_features", False):
        kwargs["angle_dims"] = tuple(sim.angle_dims)
    if method.get("value_clip", False):
        kwargs["value_clip"] = True
    if int(method.get("model_horizon", 1)) != 1:
        kwargs["model_horizon"] = int(method["model_horizon"])  # its model_step is set by the stage
    if method.get("num_target_actions_per_sample") is not None:
        kwargs["num_target_actions_per_sample"] = int(method["num_target_actions_per_sample"])
    mode = "k_samples" if int(method["k_samples"]) > 0 else "single"
    if method["robust"]:
        tv = dict(tv_target=method.get("tv_target", "dual"), tv_floor=method.get("tv_floor", "batch"),
                  floor_quantile=float(method.get("tv_floor_quantile", 0.0)),
                  floor_states=int(method.get("tv_floor_states", 1024)),
                  floor_every=int(method.get("tv_floor_every", 100)),
                  floor_clip=bool(method.get("tv_floor_clip", False)))
        # the calibrated rule reads rho(s, a) from every transition (stored under "rho")
        per_sample = method.get("radius_rule", "fixed") == "calibrated"
        loss = RFQILoss(sim.state_dim, sim.action_dim, divergence=method["divergence"], rho=float(method["rho"]),
                        sample_mode=mode, **({"per_sample_rho": True} if per_sample else {}), **tv, **kwargs)
    else:
        loss = FQILoss(sim.state_dim, sim.action_dim, sample_mode=mode, **kwargs)
    loss.make_value_estimator(gamma=float(algo["gamma"]))
    return loss


def validate_loss_kwargs(cfg: Any) -> None:
    """Checks ``algo.loss_kwargs`` by building the loss of every method the run trains.

    Cheap (small networks, no data); one loss per kind (robust or not, divergence, rho, K-sample
    or single-sample). Registered with :func:`torchrl_dr.config.register_check` when this module
    is imported, so :func:`torchrl_dr.config.validate` runs it last.

    Args:
        cfg: the composed root config.

    Raises:
        ValueError: naming ``algo.loss_kwargs``, the method whose loss refuses it and why.
    """

    def plain(node: Any) -> Any:
        return OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node

    labels = [METHOD_LABELS[k] for k in METHOD_LABELS] + [registry.online_label(cfg.behavior.kind)]
    wanted = set(cfg.eval.methods) if len(cfg.eval.methods) > 0 else set(labels)
    algo = {k: plain(v) for k, v in dict(plain(cfg.algo)).items() if k not in METHOD_LABELS and k not in PLANNER_LABELS}
    env_cfg = plain(cfg.env)
    built = set()
    for key in METHOD_LABELS:
        m = plain(getattr(cfg.algo, key))
        if not (m["enabled"] and METHOD_LABELS[key] in wanted):
            continue
        kind = (bool(m["robust"]), m["divergence"], float(m["rho"]), int(m["k_samples"]) > 0) if m["robust"] else (False,)
        if kind in built:
            continue
        built.add(kind)
        try:
            build_loss(m, algo, env_cfg, 0)
        except (ValueError, TypeError) as err:
            raise ValueError(f"algo.loss_kwargs={algo.get('loss_kwargs')!r} is not accepted by the loss of algo.{key} "
                             f"(robust={m['robust']}): {err}") from None


register_check(validate_loss_kwargs)


@torch.no_grad()
def policy_model_return(policy: nn.Module, env: Any, episodes: int) -> float:
    """Mean undiscounted return of ``policy`` over ``episodes`` episodes on the learned env.

    Args:
        policy: TensorDict policy (``observation`` -> ``action``), run deterministically.
        env: a batch-unlocked env (the ``GPModelEnv`` on f_hat's mean), freshly seeded: the
            episodes start from s_0 ~ P_0 drawn with its generator.
        episodes: parallel episodes B, each ``env.simulator.horizon`` steps long.

    Returns:
        The mean return over the B episodes, in simulator reward units.
    """
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    td = env.reset(TensorDict({}, batch_size=[int(episodes)]))
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        out = env.rollout(int(env.simulator.horizon), policy, tensordict=td, auto_reset=False,
                          break_when_any_done=False)
    return float(out["next", "reward"].sum(-2).double().mean())


def _with_calibrated_rho(rb: Any, model: Any, method: Mapping[str, Any]) -> tuple[Any, dict]:
    """The dataset in memory with ``rho`` = rho(s, a) of the calibrated rule per transition."""
    from torchrl.data import TensorDictReplayBuffer, TensorStorage

    from torchrl_dr.planners.build import calibrated_rho

    data = rb.storage.get(slice(0, len(rb))).to_tensordict()
    radius = calibrated_rho(model, str(method["divergence"]), float(method["calibration_delta"]))
    obs, act = data["observation"].to(torch.float64), data["action"].to(torch.float64)
    rho = torch.cat([radius(o, a) for o, a in zip(obs.split(65536), act.split(65536))]).to(torch.float32)
    data["rho"] = rho[:, None]
    stats = {"min": float(rho.min()), "median": float(rho.median()), "mean": float(rho.mean()), "max": float(rho.max())}
    return TensorDictReplayBuffer(storage=TensorStorage(data)), stats


def offline_stage(dataset_path: Path, config: OfflineStageConfig,
                  logger_factory: Callable[[Path], Logger | None] | None = None,
                  model_env_factory: Callable[[], tuple[Any, Any]] | None = None) -> StageFn:
    """Stage function: trains one method on the dataset at ``dataset_path``; writes ``loss.pt``.

    Training runs in :class:`torchrl_dr.trainers.OfflineTrainer` (fused Adam, ``SoftUpdate`` or
    ``HardUpdate`` of the target networks, checkpoints in the stage's work directory so an
    interrupted run resumes where it stopped; under the ``price`` rule each candidate radius has
    its own checkpoints, so a resume skips the finished candidates' updates).

    Args:
        dataset_path: the ``dataset_*`` artefact directory.
        config: the stage's settings.
        logger_factory: ``artefact_dir -> Logger`` (see :func:`torchrl_dr.loggers.make_logger`);
            default: TorchRL ``CSVLogger`` logs in the artefact (``logs/train/scalars/``). Under
            the ``price`` rule it logs the chosen radius's training; every candidate also writes
            CSV logs to ``logs/price_<candidate>/``.
        model_env_factory: ``() -> (env, sim)``, the learned env on f_hat's mean with a fixed seed
            (never querying ``sim``); needed by the ``calibrated`` (its GP) and ``price`` (its
            rollouts) radius rules, and by ``model_horizon > 1`` (its ``mean_transition``).

    Returns:
        The stage function; ``meta`` holds ``queries`` (0), ``updates`` (summed over the price
        rule's candidates), ``update_s``, the last logged metrics (``final``) and, for a
        ``calibrated`` or ``price`` rule, ``radius`` (what ``radius.json`` holds).

    Raises:
        ValueError: a ``calibrated`` or ``price`` rule, or ``model_horizon > 1``, without ``model_env_factory``.
    """
    method, algo, seed = config.method, config.algo, config.seed
    method_rec, algo_rec, env_rec = as_record(method), algo_record(algo), as_record(config.env)
    rule = method.radius_rule if method.robust else "fixed"
    if rule != "fixed" and model_env_factory is None:
        raise ValueError(f"radius_rule={rule!r} needs model_env_factory (the learned env on f_hat)")
    if method.model_horizon != 1 and model_env_factory is None:
        raise ValueError(f"model_horizon={method.model_horizon} needs model_env_factory (f_hat's mean transition)")

    def train(record: Mapping[str, Any], rb: Any, work: Path, logger: Logger | None, log_dir: Path | None):
        from torchrl_dr.trainers import OfflineTrainer
        from torchrl_dr.trainers.offline import CHECKPOINT_NAME

        restart_logs_without_checkpoint(log_dir, work / CHECKPOINT_NAME, logger)  # killed before a first checkpoint
        torch.manual_seed(seed)
        loss = build_loss(record, algo_rec, env_rec, seed)
        if method.model_horizon != 1:  # the H-step backup rolls f_hat's mean (the data's own model)
            loss.model_step = model_env_factory()[0].mean_transition
        device = torch.device(config.device)
        trainer = OfflineTrainer(
            loss, rb, total_updates=method.steps, batch_size=method.batch_size, lr=algo.lr,
            tau=algo.tau, target_update=algo.target_update, target_update_period=algo.target_update_period,
            adam_impl="fused", logger=logger, log_dir=log_dir, exp_name="train", log_every=algo.log_every,
            checkpoint_dir=work, checkpoint_every=algo.checkpoint_every,
            resume=True, progress_bar=config.progress, seed=seed, device=None if device.type == "cpu" else device,
        )
        t0 = time.perf_counter()
        final = trainer.train()
        return loss, trainer.updates, time.perf_counter() - t0, {k: float(v) for k, v in (final or {}).items()}

    def write(out: Path, loss: nn.Module, record: Mapping[str, Any]) -> None:
        save_atomic(tensors_to(loss.state_dict(), "cpu"), out / "loss.pt")  # device-free (the CPU's as it is)
        (out / "method.json").write_text(json.dumps(
            {"method": dict(record), "algo": algo_rec, "env": env_rec, "seed": seed}, default=str))

    def run(out: Path, work: Path) -> dict[str, Any]:
        # The CSV logs are written beside the checkpoints, where a killed attempt's rows survive (each
        # attempt gets a fresh ``out``); the trainer rewinds them to the checkpoint it resumes from,
        # and they move into the artefact at the end.
        meta = _run(out, work)
        if (work / "logs").is_dir():
            shutil.copytree(work / "logs", out / "logs", dirs_exist_ok=True)
        return meta

    def _run(out: Path, work: Path) -> dict[str, Any]:
        rb = load_dataset(dataset_path)
        logger = logger_factory(work) if logger_factory is not None else None
        log_dir = work / "logs" if logger_factory is None else None
        if rule == "fixed":
            loss, updates, update_s, final = train(method_rec, rb, work, logger, log_dir)
            write(out, loss, method_rec)
            return {"queries": 0, "updates": updates, "update_s": update_s, "final": final}
        if rule == "calibrated":
            rb, stats = _with_calibrated_rho(rb, model_env_factory()[0].world_model, method_rec)
            loss, updates, update_s, final = train(method_rec, rb, work, logger, log_dir)
            info = {"radius_rule": "calibrated", "calibration_delta": float(method.calibration_delta), "rho_stats": stats}
            write(out, loss, method_rec)
            (out / "radius.json").write_text(json.dumps(info, indent=2, sort_keys=True))
            return {"queries": 0, "updates": updates, "update_s": update_s, "final": final, "radius": info}
        return _price_rule(out, work, rb, logger, train, write)

    def _price_rule(out: Path, work: Path, rb: Any, logger: Logger | None, train, write) -> dict[str, Any]:
        from torchrl_dr.theory.radius import choose_radius

        cost = {"update_s": 0.0, "updates": 0}  # summed over the nominal fit and every candidate

        def candidate(tag: str, record: Mapping[str, Any]) -> tuple[nn.Module, float, dict]:
            loss, updates, update_s, final = train(record, rb, work / tag, None, work / "logs" / f"price_{tag}")
            cost["update_s"] += update_s
            cost["updates"] += updates
            env, _ = model_env_factory()  # the same seed for every candidate: the same s_0
            policy = loss.policy(num_samples=POLICY_SAMPLES, seed=seed)
            return loss, policy_model_return(policy, env, method.price_episodes), final

        def fit_candidate(rho: float) -> tuple[tuple[nn.Module, dict, dict], float]:
            record = {**method_rec, "rho": rho}
            loss, ret, final = candidate(f"rho{rho!r}", record)
            return (loss, record, final), ret

        choice = choose_radius("price", radius_grid=list(method.radius_grid), price_fraction=float(method.price_fraction),
                               fit_nominal=lambda: candidate("nominal", {**method_rec, "robust": False})[1],
                               fit_candidate=fit_candidate)
        chosen, threshold, r0, returns = choice.rho, choice.threshold, choice.nominal_return, choice.returns
        total_s, total_updates = cost["update_s"], cost["updates"]
        loss, record, final = choice.fitted
        if logger is not None:  # the chosen candidate's final metrics, in the run's own logger
            for k, v in final.items():
                logger.log_scalar(k, v, step=int(method.steps))
        elif (work / "logs" / f"price_rho{chosen!r}").exists():
            shutil.copytree(work / "logs" / f"price_rho{chosen!r}", work / "logs", dirs_exist_ok=True)
        write(out, loss, record)
        info = {"radius_rule": "price", "rho": chosen, "nominal_model_return": r0, "threshold": threshold,
                "model_returns": {repr(k): v for k, v in returns.items()}, "price_fraction": float(method.price_fraction),
                "price_episodes": int(method.price_episodes)}
        (out / "radius.json").write_text(json.dumps(info, indent=2, sort_keys=True))
        return {"queries": 0, "updates": total_updates, "update_s": total_s, "final": final, "radius": info}

    return run


def load_offline_policy(path: Path, env_cfg: EnvLike, num_samples: int = POLICY_SAMPLES,
                        device: str | torch.device = "cpu") -> nn.Module:
    """Rebuilds a trained method's BCQ policy (``observation`` -> ``action``) from its artefact.

    Args:
        path: the ``offline_<method>`` artefact directory.
        env_cfg: the ``env`` config.
        num_samples: candidate actions decoded, perturbed and ranked by Q_1 per state.
        device: where the networks (and the policy's latent generator) live; the policy then
            reads observations on that device (wrap it with :func:`torchrl_dr.modules.on_device`
            for CPU callers).

    Returns:
        The policy (``TensorDictModule``).

    Raises:
        ValueError: ``loss.pt`` is missing, corrupt or unsafe, or holds an entry of another shape or
            dtype than the method's loss.
    """
    spec = json.loads((Path(path) / "method.json").read_text())
    loss = build_loss(spec["method"], spec["algo"], env_cfg, int(spec["seed"]))
    file = Path(path) / "loss.pt"
    loss.load_state_dict(check_state_dict(load_tensors(file, "offline method artefact"), loss, file,
                                          "offline method artefact"))
    if torch.device(device).type != "cpu":
        loss.to(device)
    return loss.policy(num_samples=int(num_samples), seed=int(spec["seed"]))


# ---------------------------------------------------------------------- plans of a run
def offline_plans(ctx: RunContext, resolved: Mapping[str, ArtefactRef]) -> list[StagePlan]:
    """The run's ``offline_<method>`` stages: every enabled method on its (source, epsilon) dataset.

    All are stackable (stacking point ``offline``); each plan's ``evaluated`` loads the trained
    policy, its ``queries`` those of the stages it consumed: MVR's for model data, the SAC
    baseline's and the dataset's for data from P^o.

    Args:
        ctx: the run.
        resolved: the artefacts of earlier stages (``mvr``, the datasets, ``baseline_true``).

    Returns:
        The plans, in the order of ``algo``'s methods, named by the method's config key.
    """
    cfg, seed, mvr = ctx.cfg, ctx.seed, resolved["mvr"]
    baseline = resolved.get("baseline_true")  # None: CEM MPC (no training, no queries of its own)
    algo_plain = plain(cfg.algo)
    plans = []
    for name, m in ctx.enabled.items():
        ds = resolved[dataset_name(m.data, float(m.epsilon))]
        key = keys.offline_stage_key(ds.key_hash, plain(m), algo_plain, seed, ctx.on_dev)
        config = OfflineStageConfig.from_config(cfg, name, stage_seed(seed, "offline", name))
        model_env = (lambda: learned_env(ctx, mvr, "mean", "radius")) if m.data == "model" else None
        run = offline_stage(ds.path, config, ctx.logger_for(f"offline_{name}"), model_env)
        label = METHOD_LABELS[name] + (f" [{m.tag}]" if m.get("tag", "") else "")
        plans.append(StagePlan(f"offline_{name}", key, {"dataset": ds}, run, name=name,
                               stackable=Stackable("offline", config),
                               evaluated=_evaluated(ctx, label, (mvr,) if m.data == "model" else (baseline, ds))))
    return plans


def _evaluated(ctx: RunContext, label: str, consumed: tuple[ArtefactRef | None, ...]) -> Callable[[Artefact], EvalMethod]:
    """``artefact -> EvalMethod`` of a trained method; ``queries``: the sum over the ``consumed`` stages."""
    def method(art: Artefact) -> EvalMethod:
        upstream = sum(a.queries if a is not None else 0 for a in consumed)
        policy = load_offline_policy(art.path, ctx.env_cfg, int(ctx.cfg.eval.policy_samples), ctx.device)
        return EvalMethod(label, on_device(policy, ctx.device), queries=upstream)
    return method
