"""The stages of the paper's experiment, each a function ``(out_dir, work_dir) -> meta``.

Module 1 (learn the model): :func:`mvr_stage` queries the true simulator P^o ``budget`` times
by Maximum Variance Reduction and saves the GP world model f_hat_n.

Module 2 (robust policy from offline data): :func:`sac_stage` trains SAC (TorchRL ``SACLoss``)
on an env (the learned model for the behaviour policy, P^o for the SAC baseline);
:func:`dataset_stage` rolls the epsilon-greedy behaviour policy (SAC or CEM MPC) for |D|
transitions into a memory-mapped buffer (with K next-state samples from the learned model when a
K-sample robust loss needs them); :func:`offline_stage` trains RFQI / FQI on a dataset.

Every stage returns ``meta`` with ``queries``: the true-simulator queries the stage itself made,
read from the simulator's counter (``sim.num_queries``), never computed from the config.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from torchrl.record.loggers import Logger

from torchrl_dr.modules import EpsilonGreedy, MPCPolicy, make_sac_actor
from torchrl_dr.trainers.sac import train_sac
from torchrl_dr.checkpointing import load_tensors, save_atomic
from torchrl_dr.envs import make_simulator
from torchrl_dr.envs.simulator import Simulator
from torchrl_dr.data import generate_dataset

__all__ = [
    "stage_seed",
    "build_simulator",
    "mvr_stage",
    "load_gp_model",
    "make_model_env",
    "sac_stage",
    "load_sac_actor",
    "make_mpc_policy",
    "dataset_stage",
    "planner_stage",
    "load_planner_policy",
    "zero_action_policy",
]


def stage_seed(seed: int, *parts: Any) -> int:
    """A seed for one stage derived from the run's master seed and the stage's identity.

    Args:
        seed: master seed of the run.
        *parts: names that identify the stage (e.g. ``"sac", "true"``).

    Returns:
        A non-negative int below 2**31.
    """
    blob = json.dumps([int(seed), *[str(p) for p in parts]]).encode()
    return int.from_bytes(hashlib.sha256(blob).digest()[:4], "little") & 0x7FFFFFFF


def build_simulator(env_cfg: Mapping[str, Any]) -> Simulator:
    """The nominal true simulator P^o from the ``env`` config group."""
    return make_simulator(env_cfg["name"], noise_std=float(env_cfg.get("noise_std", 0.0)),
                          **{k: float(v) for k, v in dict(env_cfg.get("params", {})).items()})


# ---------------------------------------------------------------------- Module 1: MVR
def mvr_stage(env_cfg: Mapping[str, Any], model_cfg: Mapping[str, Any], collector_cfg: Mapping[str, Any],
              seed: int, progress: bool) -> Callable[[Path, Path], dict[str, Any]]:
    """Stage: learn f_hat_n with ``collector.budget`` MVR queries of P^o (Algorithm 1).

    Writes ``model.pt`` (the GP's state dict) and ``transitions.pt`` (the queried (s, a, s')).
    With ``model.hyperparameters = fit`` the GP hyperparameters are first fitted by ML-II on
    ``fit_points`` uniform random transitions, which count as queries too.
    """

    def run(out: Path, work: Path) -> dict[str, Any]:
        from torchrl_dr.collectors import MVRCollector
        from torchrl_dr.models import GPDynamicsModel

        sim = build_simulator(env_cfg)
        overrides = {} if model_cfg.get("noise_std") is None else {"noise_std": float(model_cfg["noise_std"])}
        model = GPDynamicsModel.from_simulator(sim, hyperparams=sim.name, **overrides)
        hp_info: dict[str, Any] = {"hyperparameters": model_cfg["hyperparameters"]}
        if model_cfg["hyperparameters"] == "fit":
            gen = torch.Generator().manual_seed(stage_seed(seed, "gp_fit"))
            n = int(model_cfg["fit_points"])
            s_low, s_high = sim.state_bounds
            a_low, a_high = sim.action_bounds
            s = s_low + (s_high - s_low) * torch.rand(n, sim.state_dim, generator=gen)
            a = a_low + (a_high - a_low) * torch.rand(n, sim.action_dim, generator=gen)
            s_next = sim.query(s, a, generator=gen)
            x = model.normalize_input(s, a)
            y = model.normalize_delta(s, s_next)
            fit = model.fit_hyperparameters(x, y, iterations=int(model_cfg["fit_iterations"]))
            hp_info["mll"] = float(fit["mll"]) if "mll" in fit else None
        fit_queries = sim.num_queries
        collector = MVRCollector(
            sim, model, int(collector_cfg["budget"]), strategy=collector_cfg["strategy"],
            queries_per_batch=int(collector_cfg["queries_per_batch"]),
            num_candidates=int(collector_cfg["num_candidates"]),
            pool_refresh_every=collector_cfg.get("pool_refresh_every"),
            refine_top=int(collector_cfg["refine_top"]), refine_steps=int(collector_cfg["refine_steps"]),
            seed=stage_seed(seed, "mvr"), checkpoint_path=work / "mvr_checkpoint.pt", resume=True,
            progress=progress,
        )
        model = collector.run()
        save_atomic(model.state_dict(), out / "model.pt")
        save_atomic(collector.transitions.to_dict(), out / "transitions.pt")
        trace = [float(v) for v in collector.max_sigma_trace]
        return {"queries": sim.num_queries, "fit_queries": fit_queries, "mvr_queries": sim.num_queries - fit_queries,
                "max_sigma_first": trace[0], "max_sigma_last": trace[-1], **hp_info}

    return run


def load_gp_model(path: Path, env_cfg: Mapping[str, Any]):
    """Rebuilds the GP world model f_hat_n saved by :func:`mvr_stage` (identical predictions)."""
    from torchrl_dr.models import GPDynamicsModel

    sim = build_simulator(env_cfg)
    model = GPDynamicsModel.from_simulator(sim, hyperparams=sim.name)
    model.load_state_dict(load_tensors(Path(path) / "model.pt", "GP model artefact"))
    return model


def make_model_env(model, sim: Simulator, mode: str, seed: int, num_samples: int = 0,
                   include_model_std: bool = False, project_to_state_box: bool = True) -> EnvBase:
    """The learned environment (``GPModelEnv``) on f_hat_n with P^o's reward, horizon, s_0 law.

    Args:
        model: the GP world model.
        sim: supplies reward, horizon, initial states and action box (never queried).
        mode: ``mean`` (s' = mu_n) or ``sample`` (s' ~ P_f_hat(s, a)).
        seed: seed of the env's generator.
        num_samples: K next-state samples per step from P_f_hat(s, a) (0 = none).
        include_model_std: add sigma_n^2 to the sampling variance of P_f_hat.
        project_to_state_box: project predicted next states onto the state space S (the box
            ``sim.state_bounds``), see :class:`~torchrl_dr.envs.GPModelEnv`.
    """
    from torchrl_dr.envs import GPModelEnv

    return GPModelEnv(model, sim, mode=mode, seed=seed, num_samples=int(num_samples),
                      include_model_std=include_model_std, project_to_state_box=project_to_state_box)


def projected_fraction(env: EnvBase) -> float | None:
    """Fraction of predicted next states a ``GPModelEnv(project_to_state_box=True)`` moved onto S."""
    return getattr(env, "projected_fraction", None)


# ---------------------------------------------------------------------- SAC
def sac_stage(env_factory: Callable[[], tuple[EnvBase, Simulator]], sac_cfg: Mapping[str, Any], steps: int,
              seed: int, log: Callable[[str], None] | None,
              logger_factory: Callable[[Path], Logger | None] | None = None) -> Callable[[Path, Path], dict[str, Any]]:
    """Stage: SAC (TorchRL ``SACLoss``) for ``steps`` environment steps; writes ``actor.pt``.

    Args:
        env_factory: returns ``(env, true_sim)``; the stage's ``queries`` are
            ``true_sim.num_queries`` afterwards (0 for the learned model, ``steps`` on P^o).
        sac_cfg: the ``behavior.sac`` config.
        steps: environment steps.
        seed: seed of torch's global generator (SAC's exploration and replay sampling).
        log: optional progress callable.
        logger_factory: ``artefact_dir -> Logger`` receiving SAC's scalars (see
            :func:`torchrl_dr.loggers.make_logger`); None: no scalar logs.
    """

    def run(out: Path, work: Path) -> dict[str, Any]:
        torch.manual_seed(seed)
        env, true_sim = env_factory()
        logger = logger_factory(out) if logger_factory is not None else None
        before = true_sim.num_queries
        actor, info = train_sac(
            env, int(steps), num_envs=int(sac_cfg["num_envs"]), init_random_steps=int(sac_cfg["init_random_steps"]),
            frames_per_batch=int(sac_cfg["frames_per_batch"]), utd_ratio=float(sac_cfg["utd_ratio"]),
            batch_size=int(sac_cfg["batch_size"]), buffer_size=int(sac_cfg["buffer_size"]), lr=float(sac_cfg["lr"]),
            hidden=list(sac_cfg["hidden"]), gamma=float(sac_cfg["gamma"]), tau=float(sac_cfg["tau"]), progress=log,
            checkpoint_path=work / "sac_checkpoint.pt", checkpoint_every=int(sac_cfg.get("checkpoint_every", 10_000)),
            logger=logger,
        )
        save_atomic({"state_dict": actor.state_dict(), "hidden": [int(h) for h in sac_cfg["hidden"]]}, out / "actor.pt")
        return {"queries": true_sim.num_queries - before, "projected_fraction": projected_fraction(env), **info}

    return run


def load_sac_actor(path: Path, sim: Simulator):
    """Rebuilds the SAC actor saved by :func:`sac_stage` for the action box of ``sim``."""
    blob = load_tensors(Path(path) / "actor.pt", "SAC actor artefact")
    if not (isinstance(blob, dict) and {"state_dict", "hidden"} <= set(blob)):
        got = sorted(blob) if isinstance(blob, dict) else type(blob).__name__
        raise ValueError(f"SAC actor artefact {Path(path) / 'actor.pt'} holds {got}; expected 'state_dict' and 'hidden'")
    low, high = sim.action_bounds
    actor = make_sac_actor(sim.state_dim, low, high, blob["hidden"])
    actor.load_state_dict(blob["state_dict"])
    return actor


def make_mpc_policy(env: EnvBase, mpc_cfg: Mapping[str, Any]) -> MPCPolicy:
    """CEM MPC (TorchRL ``CEMPlanner``) planning in ``env`` with the ``behavior.mpc`` settings."""
    return MPCPolicy(env, num_candidates=int(mpc_cfg["num_candidates"]),
                     planning_horizon=int(mpc_cfg["planning_horizon"]), top_k=int(mpc_cfg["top_k"]),
                     optim_steps=int(mpc_cfg["optim_steps"]))


# ---------------------------------------------------------------------- datasets
def dataset_stage(
    env_factory: Callable[[], tuple[EnvBase, Simulator]],
    policy_factory: Callable[[EnvBase, Simulator], Callable[[TensorDictBase], TensorDictBase]],
    dataset_cfg: Mapping[str, Any],
    epsilon: float,
    k_samples: int,
    seed: int,
    log: Callable[[str], None] | None,
) -> Callable[[Path, Path], dict[str, Any]]:
    """Stage: |D| epsilon-greedy transitions (random-action probability ``epsilon``) on an env.

    The env is the learned model (MVR+ methods) or P^o (RFQI / FQI: every transition, and every
    planning rollout of an MPC behaviour policy on P^o, is a counted query).

    Args:
        env_factory: returns ``(env, true_sim)``.
        policy_factory: ``(env, true_sim) -> policy``: the greedy behaviour policy.
        dataset_cfg: the ``behavior.dataset`` config.
        epsilon: random-action probability.
        k_samples: K next-state samples to store per transition (0 = none; the env writes them).
        seed: seed of the epsilon-greedy generator and torch's global generator.
        log: optional progress callable.
    """

    def run(out: Path, work: Path) -> dict[str, Any]:
        torch.manual_seed(seed)
        env, true_sim = env_factory()
        before = true_sim.num_queries
        base = policy_factory(env, true_sim)
        low, high = true_sim.action_bounds
        policy = EpsilonGreedy(base, low, high, epsilon, torch.Generator().manual_seed(seed))
        info = generate_dataset(env, policy, int(dataset_cfg["num_transitions"]), out,
                                num_envs=int(dataset_cfg["num_envs"]), k_samples=int(k_samples),
                                progress=log)
        return {"queries": true_sim.num_queries - before, "epsilon": epsilon,
                "projected_fraction": projected_fraction(env), **info}

    return run


# ---------------------------------------------------------------------- planning on the model
def planner_stage(mvr_path: Path, env_cfg: Mapping[str, Any], settings: Mapping[str, Any], seed: int,
                  log: Callable[[str], None] | None) -> Callable[[Path, Path], dict[str, Any]]:
    """Stage: robust fitted value iteration on f_hat_n (MVR+RFVI / MVR+FVI); writes ``planner.pt``.

    The planner queries only the learned model: the stage's ``queries`` are 0 (the method's
    ``queries`` are MVR's). Checkpoints of every fit live in the work directory, so a killed
    stage resumes where it stopped.

    Args:
        mvr_path: the MVR artefact (the GP).
        env_cfg: the ``env`` config (reward, boxes, s_0, horizon of the task).
        settings: the planner's config (``algo.mvr_rfvi`` / ``algo.mvr_fvi``).
        seed: seed of the fit.
        log: optional progress callable.
    """

    def run(out: Path, work: Path) -> dict[str, Any]:
        from torchrl_dr.planners import fit_planner, save_planner

        model = load_gp_model(mvr_path, env_cfg)
        sim = build_simulator(env_cfg)
        planner, info = fit_planner(model, sim, settings, seed, work_dir=work, log=log)
        save_planner(planner, info, out)
        if sim.num_queries:
            raise RuntimeError(f"the planner queried the true simulator {sim.num_queries} times; it must not")
        return {"queries": 0, **info}

    return run


def load_planner_policy(path: Path, mvr_path: Path, env_cfg: Mapping[str, Any], settings: Mapping[str, Any],
                        seed: int):
    """The TorchRL policy (``observation`` -> ``action``) of a planner saved by :func:`planner_stage`."""
    from torchrl_dr.planners import as_tensordict_policy, load_planner

    model = load_gp_model(mvr_path, env_cfg)
    _, policy = load_planner(model, build_simulator(env_cfg), settings, seed, path)
    return as_tensordict_policy(policy)


class _BoxCentre(torch.nn.Module):
    def __init__(self, centre: torch.Tensor) -> None:
        super().__init__()
        self.register_buffer("centre", centre)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return self.centre.to(observation.dtype).expand(*observation.shape[:-1], self.centre.numel())


def zero_action_policy(sim: Simulator):
    """The do-nothing reference: the action at the centre of the action box (0 for symmetric boxes)."""
    from tensordict.nn import TensorDictModule

    low, high = sim.action_bounds
    return TensorDictModule(_BoxCentre((low + high) / 2), in_keys=["observation"], out_keys=["action"])
