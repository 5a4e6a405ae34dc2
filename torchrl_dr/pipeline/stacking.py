"""Stacked SAC, offline and planner stages of a stacked group of runs (``stack=[seed]`` sweeps).

A group is S runs of the pipeline that differ only in keys of
:data:`torchrl_dr.config.STACKABLE_KEYS` (seed, ``algo.gamma``, ``algo.<method>.rho``).
:func:`torchrl_dr.pipeline.runner.run_group` runs every stage of every run as a separate run
would, except the SAC stages and the offline FQI / RFQI stages that can be stacked: those are
trained here, for all runs of the group at once, by
:func:`~torchrl_dr.trainers.sac_stacked.train_sac_stacked` (:func:`run_stacked_sac`) and
:class:`~torchrl_dr.trainers.offline_stacked.StackedOfflineTrainer` (:func:`run_stacked_offline`).

SAC (``behavior_model``: SAC on each run's learned model; ``baseline_true``: SAC on P^o). What
can be stacked (:func:`sac_stack_blocker`): the runs of a stage on the CPU with the ``csv`` (or
``none``) logger; runs whose keys differ in more than the seed and the upstream model are
stacked in separate trainings, and a group whose runs all share one key (a radius sweep) trains
that SAC per run as usual. Run s of a stacked SAC draws the random numbers of a sequential run
with its seed, but its updates are :class:`~torchrl_dr.trainers.sac_stacked_update.StackedSAC`'s
stacked maths, not ``SACLoss``: it matches the sequential run in distribution (and, on short
trainings, to float rounding), not bit for bit. Its artefact is stored under
:func:`stacked_key` with the per-run stage's files (``actor.pt``, ``logs/train/scalars/*.csv``)
and meta plus ``stacked: {"runs": S, "update_s": ...}``; every artefact downstream (datasets,
offline methods, evaluation) then has its own key too. A stacked SAC checkpoints like the
per-run stage (every ``checkpoint_every`` steps, into the work directory of its first pending
run): a killed group resumes it bit-identical.

Offline stages. What can be stacked (:func:`offline_stack_blocker` says why not, and the runner logs it
and falls back to the ordinary per-run stage): FQI, and RFQI with the single-sample TV target (``k_samples = 0``,
``divergence = tv``, any ``tv_floor``), on the CPU, with the ``csv`` (or ``none``) logger and no
``algo.loss_kwargs``. K-sample targets, KL / χ² duals, other devices and other loggers run per
run, unchanged.

Artefacts of the offline stages. Run s of a stacked training equals ``OfflineTrainer(seed=s)``
to float rounding only (batched matmuls round differently; Adam amplifies the difference where a gradient is near 0:
about 1e-5 on the weights after a few updates). So a stacked artefact is not the artefact a
sequential run would have written, and it is stored under its own content key: the sequential
key plus ``"stacked": true`` (:func:`stacked_key`). A later sequential run therefore recomputes
its offline stages instead of reusing numerically different weights, and a rerun of the same
stacked sweep skips them (resume). The files of a stacked artefact are those of a sequential
one (``loss.pt``, ``method.json``, ``logs/train/scalars/*.csv``), so loading, evaluation and the
report are unchanged; ``meta.json`` also holds ``stacked: {"runs": S, "update_s": ...}``. A
stacked training is not checkpointed: a run killed during it restarts that training (every
finished stage, of every run, is skipped).

Planner stages (``planner_mvr_rfvi`` / ``planner_mvr_fvi``). The actor-critic route with a fixed
or calibrated radius, on the CPU, is fitted for all runs at once by
:func:`~torchrl_dr.planners.build.fit_planners_stacked` (:func:`run_stacked_planners`); the
greedy and CEM routes (value iteration, no networks to stack) and the price rule (whose
candidates stack within the run, ``actor_critic.update_impl=lean``) run per run. Keys, files and
checkpoints as for the stacked SAC.
"""

from __future__ import annotations

import json
import shutil
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import torch

from torchrl_dr.checkpointing import save_atomic
from torchrl_dr.loggers import restart_logs_without_checkpoint
from torchrl_dr.pipeline.artefacts import Artefact, ArtefactStore, config_hash, verify_artefact
from torchrl_dr.pipeline.keys import stacked_key
from torchrl_dr.pipeline.stages.common import as_record
from torchrl_dr.pipeline.stages.offline import OfflineStageConfig, algo_record, build_loss

__all__ = ["NamedStageRequest", "OfflineRequest", "offline_stack_blocker", "stacked_key", "run_stacked_offline", "SACRequest", "sac_stack_blocker",
           "run_stacked_sac", "PlannerRequest", "planner_stack_blocker", "run_stacked_planners"]

#: logger backends whose logs the stacked trainer writes as the per-run stage would.
STACKABLE_LOGGERS = ("csv", "none")


@dataclass
class NamedStageRequest:
    """One run's stage of a named offline method or planner (``<PREFIX><name>``), as the runner
    would run it; :class:`OfflineRequest` and :class:`PlannerRequest` add what their stage reads.

    Attributes:
        name: the method's or planner's config key (``fqi``, ``mvr_rfqi``, ``mvr_rfvi``, ...).
        key: the sequential artefact key.
    """

    #: the stage's name before ``name`` (``offline_``, ``planner_``)
    PREFIX: ClassVar[str] = ""

    name: str
    key: dict[str, Any]

    @property
    def stage(self) -> str:
        return f"{self.PREFIX}{self.name}"


@dataclass
class OfflineRequest(NamedStageRequest):
    """One run's offline stage ``offline_<name>`` (see :func:`torchrl_dr.pipeline.runner.run_group`).

    Attributes:
        dataset: the dataset artefact the method trains on.
        config: the stage's typed settings.
        logger_backend: ``logger.backend`` of the run.
        store: the run's artefact store.
    """

    PREFIX: ClassVar[str] = "offline_"

    dataset: Artefact
    config: OfflineStageConfig
    logger_backend: str
    store: ArtefactStore | None = field(default=None, repr=False)


def offline_stack_blocker(req: OfflineRequest) -> str | None:
    """Why ``req``'s stage cannot be trained by StackedOfflineTrainer (None: it can)."""
    m, algo = req.config.method, req.config.algo
    if torch.device(req.config.device).type != "cpu":
        return f"device={req.config.device} (the stacked trainer runs on the CPU)"
    if m.robust and m.radius_rule != "fixed":
        return f"radius_rule={m.radius_rule} (the stacked trainer has a fixed rho per run)"
    if int(m.k_samples) > 0:
        return f"k_samples={m.k_samples} (the stacked trainer has the single-sample target only)"
    if int(m.model_horizon) != 1:
        return f"model_horizon={m.model_horizon} (the stacked trainer has the one-step backup only)"
    if m.robust and m.divergence != "tv":
        return f"divergence={m.divergence} (the stacked trainer has the single-sample TV target only)"
    if req.logger_backend not in STACKABLE_LOGGERS:
        return f"logger.backend={req.logger_backend} (the stacked trainer writes CSV logs only)"
    if dict(algo.loss_kwargs):
        return f"algo.loss_kwargs={dict(algo.loss_kwargs)} (not checked against the stacked maths)"
    return None


def _signature(req: OfflineRequest) -> str:
    """What runs stacked together must share: every setting but the stackable ones."""
    method = {k: v for k, v in as_record(req.config.method).items() if k != "rho"}
    algo = {k: v for k, v in algo_record(req.config.algo).items() if k != "gamma"}
    return json.dumps([req.name, method, algo, as_record(req.config.env)], sort_keys=True, default=str)


def _finished(store: ArtefactStore, stage: str, key: Mapping[str, Any]) -> bool:
    path = store.path_for(stage, key)
    return (path / "meta.json").exists() and verify_artefact(path)[1] is None


def _train(reqs: Sequence[OfflineRequest], scratch: Path, log: Callable[[str], None]) -> list[dict[str, Any]]:
    """Trains the runs of ``reqs`` stacked; returns per run its state dict, final metrics and log dir."""
    from torchrl_dr.data import load_dataset
    from torchrl_dr.trainers.offline_stacked import StackedOfflineTrainer

    first = reqs[0].config
    losses, data = [], {}
    for r in reqs:
        c = r.config
        torch.manual_seed(c.seed)  # what offline_stage does before build_loss
        losses.append(build_loss(as_record(c.method), algo_record(c.algo), as_record(c.env), c.seed))
        if r.dataset.key_hash not in data:
            rb = load_dataset(r.dataset.path)
            data[r.dataset.key_hash] = rb[: len(rb)]
    # one copy of a dataset the runs share (a radius sweep), else one dataset per run
    datasets = [data[r.dataset.key_hash] for r in reqs]
    shared = len(data) == 1
    log_dirs = [scratch / f"run{i}" / "logs" for i in range(len(reqs))] if reqs[0].logger_backend == "csv" else None
    vec = StackedOfflineTrainer(
        losses, datasets[0] if shared else datasets, [r.config.seed for r in reqs],
        batch_size=first.method.batch_size, lr=first.algo.lr, tau=first.algo.tau,
        target_update=first.algo.target_update, target_update_period=first.algo.target_update_period,
        adam_impl="fused", log_dirs=log_dirs, exp_name="train", log_every=first.algo.log_every)
    t0 = time.perf_counter()
    out = vec.train(first.method.steps)
    update_s = time.perf_counter() - t0
    for lg in vec.loggers or []:
        lg.flush()
    vec.write_back()
    results = []
    for i, (r, loss) in enumerate(zip(reqs, losses)):
        final = {k: float(v) for k, v in out[i].items()} if out is not None else {}
        results.append({"state": loss.state_dict(), "final": final, "updates": vec.updates, "update_s": update_s,
                        "runs": len(reqs), "logs": log_dirs[i] if log_dirs is not None else None})
    log(f"[stack] offline_{reqs[0].name}: {len(reqs)} runs stacked, {vec.updates} updates each, "
        f"{update_s:.1f} s ({update_s / len(reqs):.2f} s per run)")
    return results


def run_stacked_offline(requests: Sequence[Sequence[OfflineRequest]],
                        log: Callable[[str], None]) -> list[dict[str, Artefact]]:
    """Runs the stackable offline stages of a group of runs together.

    Args:
        requests: per run, its offline stages (:class:`OfflineRequest`, ``store`` set).
        log: line logger.

    Returns:
        Per run, ``{method name: Artefact}`` of the stages run (or found finished) here, under
        :func:`stacked_key`; the runner runs the other stages per run, as usual.
    """
    done: list[dict[str, Artefact]] = [{} for _ in requests]
    for _, group in _stackable_groups(requests, lambda r: r.stage, offline_stack_blocker, _signature, log):
        _run_group(group, done, log)
    return done


def _stackable_groups(requests: Sequence[Sequence[Any]], stage_of: Callable[[Any], str],
                      blocker: Callable[[Any], str | None], signature: Callable[[Any], str],
                      log: Callable[[str], None]) -> list[tuple[str, list[tuple[int, Any]]]]:
    """The requests of all runs, by stage, split into the groups that can be trained stacked.

    A stage with a blocker in any run is left out (logged: it runs per run); the runs of a stage
    are grouped by ``signature`` (everything but the stackable keys must agree within a group).

    Returns:
        ``(stage, [(run index, request), ...])`` per stacked training, in the order of the stages.
    """
    by_stage: dict[str, list[tuple[int, Any]]] = {}
    for i, reqs in enumerate(requests):
        for r in reqs:
            by_stage.setdefault(stage_of(r), []).append((i, r))
    out = []
    for stage, members in by_stage.items():
        blockers = {blocker(r) for _, r in members} - {None}
        if blockers:
            log(f"[stack] {stage}: not stacked, runs per run as usual: {'; '.join(sorted(blockers))}")
            continue
        groups: dict[str, list[tuple[int, Any]]] = {}
        for i, r in members:
            groups.setdefault(signature(r), []).append((i, r))
        if len(groups) > 1:
            log(f"[stack] {stage}: runs differ in a setting that is not stackable; "
                f"{len(groups)} stacked trainings")
        out += [(stage, group) for group in groups.values()]
    return out


def _run_group(group: list[tuple[int, OfflineRequest]], done: list[dict[str, Artefact]],
               log: Callable[[str], None]) -> None:
    # runs with the same key (e.g. FQI in a radius sweep of RFQI) are trained once
    unique: dict[str, OfflineRequest] = {}
    for _, r in group:
        k = config_hash(stacked_key(r.key))
        if k not in unique and not _finished(r.store, r.stage, stacked_key(r.key)):
            unique[k] = r
    trained: dict[str, dict[str, Any]] = {}
    scratch_root = group[0][1].store.root
    with tempfile.TemporaryDirectory(prefix=f".stacked-{group[0][1].stage}-", dir=scratch_root) as scratch:

        def result(k: str) -> dict[str, Any]:
            if k not in trained:  # the first stage to need it trains all pending runs together
                todo = list(unique) if k in unique else [k]
                reqs = [unique[h] for h in todo] if k in unique else [next(r for _, r in group if
                                                                            config_hash(stacked_key(r.key)) == k)]
                sub = Path(scratch) / f"t{len(trained)}"
                for h, res in zip(todo, _train(reqs, sub, log)):
                    trained[h] = res
            return trained[k]

        for i, r in group:
            key = stacked_key(r.key)
            k = config_hash(key)

            def stage(out: Path, work: Path, k: str = k, r: OfflineRequest = r) -> dict[str, Any]:
                res = result(k)
                if res["logs"] is not None and Path(res["logs"]).exists():
                    shutil.copytree(res["logs"], out / "logs")
                save_atomic(res["state"], out / "loss.pt")
                c = r.config
                (out / "method.json").write_text(json.dumps(
                    {"method": as_record(c.method), "algo": algo_record(c.algo), "env": as_record(c.env),
                     "seed": c.seed}, default=str))
                runs = res["runs"]
                return {"queries": 0, "updates": res["updates"], "update_s": res["update_s"] / runs,
                        "final": res["final"], "stacked": {"runs": runs, "update_s": res["update_s"]}}

            done[i][r.name] = r.store.run(r.stage, key, stage)


# ---------------------------------------------------------------------- stacked SAC stages
@dataclass
class SACRequest:
    """One run's SAC stage (``behavior_model`` or ``baseline_true``), as the runner would run it.

    Attributes:
        stage: the stage name.
        key: the sequential artefact key.
        env_factory: returns ``(env, true_sim)`` as for :func:`~torchrl_dr.pipeline.stages.sac_stage`.
        config: the stage's typed settings.
        logger_backend: ``logger.backend`` of the run.
        logger_factory: ``directory -> Logger | None`` of the run's stage (CSV: ``<directory>/logs``).
        log: the run's line logger (progress lines, when ``config.progress``).
        store: the run's artefact store.
    """

    stage: str
    key: dict[str, Any]
    env_factory: Callable[[], tuple[Any, Any]] = field(repr=False)
    config: Any
    logger_backend: str
    logger_factory: Callable[[Path], Any] | None = field(default=None, repr=False)
    log: Callable[[str], None] | None = field(default=None, repr=False)
    store: ArtefactStore | None = field(default=None, repr=False)


def sac_stack_blocker(req: SACRequest) -> str | None:
    """Why ``req``'s SAC stage cannot be trained by :func:`~torchrl_dr.trainers.sac_stacked.train_sac_stacked`
    (None: it can)."""
    if torch.device(req.config.device).type != "cpu":
        return f"device={req.config.device} (the stacked SAC runs on the CPU)"
    if req.logger_backend not in STACKABLE_LOGGERS:
        return f"logger.backend={req.logger_backend} (the stacked SAC writes CSV logs only)"
    return None


def _sac_signature(req: SACRequest) -> str:
    """What SAC runs stacked together must share: the key but for the seed and the upstream model."""
    rest = {k: v for k, v in req.key.items() if k not in ("seed", "mvr")}
    return json.dumps([req.stage, rest, req.config.steps], sort_keys=True, default=str)


def _train_sac(reqs: Sequence[SACRequest], checkpoint: Path, log_root: Path,
               log: Callable[[str], None]) -> list[dict[str, Any]]:
    """Trains the SAC runs of ``reqs`` stacked; returns per run its actor, info, queries and log dir.

    The runs' CSV logs go to ``log_root/run<i>/logs``, beside the checkpoint: a killed group's rows
    survive there, and the resumed training rewinds them to its checkpoint (or empties them when
    there is none), as a per-run stage's."""
    from torchrl_dr.pipeline.stages.common import projected_fraction
    from torchrl_dr.trainers.sac import SACSettings
    from torchrl_dr.trainers.sac_stacked import train_sac_stacked

    first = reqs[0].config
    envs, sims, before, loggers, log_dirs = [], [], [], [], []
    for i, r in enumerate(reqs):
        torch.manual_seed(r.config.seed)  # what sac_stage does before building its env
        env, sim = r.env_factory()
        envs.append(env)
        sims.append(sim)
        before.append(sim.num_queries)
        run_dir = log_root / f"run{i}"
        restart_logs_without_checkpoint(run_dir / "logs", checkpoint)  # killed before a first checkpoint
        loggers.append(r.logger_factory(run_dir) if r.logger_factory is not None else None)
        log_dirs.append(run_dir / "logs")
    t0 = time.perf_counter()
    out = train_sac_stacked(
        envs, first.steps, SACSettings.of(first.sac), seeds=[r.config.seed for r in reqs],
        progress=reqs[0].log if first.progress else None, checkpoint_path=checkpoint, loggers=loggers)
    wall = time.perf_counter() - t0
    results = []
    for i, ((actor, info), env, sim) in enumerate(zip(out, envs, sims)):
        results.append({"actor": actor, "info": info, "queries": sim.num_queries - before[i],
                        "projected_fraction": projected_fraction(env), "runs": len(reqs),
                        "update_s": info["update_s"] * len(reqs), "logs": log_dirs[i]})
    log(f"[stack] {reqs[0].stage}: {len(reqs)} runs stacked (SAC), {out[0][1]['updates']} updates each, "
        f"{wall:.1f} s ({wall / len(reqs):.2f} s per run)")
    return results


def run_stacked_sac(requests: Sequence[Sequence[SACRequest]], log: Callable[[str], None]) -> list[dict[str, Artefact]]:
    """Runs the stackable SAC stages of a group of runs together.

    Stacked: the runs of one stage with the same settings (their keys but for ``seed`` and the
    upstream model) on the CPU with the ``csv`` or ``none`` logger, when they are not all one
    key (a radius sweep trains one SAC: it runs as usual). Run s of a stacked training is a
    sequential run with its seed in distribution, not bit for bit
    (:mod:`torchrl_dr.trainers.sac_stacked`), so its artefact is stored under
    :func:`stacked_key` with the files of the per-run stage (``actor.pt``,
    ``logs/train/scalars/*.csv``) and the per-run stage's meta plus ``stacked: {"runs", "update_s"}``.
    The stacked training checkpoints every ``checkpoint_every`` steps into the work directory of
    its first pending run's artefact: a killed group resumes it, and the scalar logs, kept there too,
    hold every row of an uninterrupted training, as a resumed per-run stage's do.

    Args:
        requests: per run, its SAC stages (:class:`SACRequest`, ``store`` set).
        log: line logger.

    Returns:
        Per run, ``{stage: Artefact}`` of the stages run (or found finished) here; the runner
        runs the other stages per run, as usual.
    """
    def train(reqs: list[SACRequest], work: Path, tag: str, scratch: Path) -> list[dict[str, Any]]:
        results = _train_sac(reqs, work / f"sac_stacked_{tag}.pt", work / f"sac_stacked_{tag}_logs", log)
        for i, res in enumerate(results):  # the first run's work dir goes when its stage is stored
            if Path(res["logs"]).exists():
                res["logs"] = shutil.copytree(res["logs"], scratch / f"run{i}" / "logs")
        return results

    def write(res: dict[str, Any], out: Path, r: SACRequest) -> dict[str, Any]:
        if Path(res["logs"]).exists():
            shutil.copytree(res["logs"], out / "logs")
        save_atomic({"state_dict": res["actor"].state_dict(), "hidden": [int(h) for h in r.config.sac.hidden]},
                    out / "actor.pt")
        return {"queries": res["queries"], "projected_fraction": res["projected_fraction"], **res["info"],
                "stacked": {"runs": res["runs"], "update_s": res["update_s"]}}

    return _run_stacked_stages(requests, sac_stack_blocker, _sac_signature, " (one SAC to train)", train, write,
                               lambda r: r.stage, log)


def _run_stacked_stages(requests: Sequence[Sequence[Any]], blocker: Callable[[Any], str | None],
                        signature: Callable[[Any], str], one_key_note: str,
                        train: Callable[[list[Any], Path, str, Path], list[dict[str, Any]]],
                        write: Callable[[dict[str, Any], Path, Any], dict[str, Any]],
                        done_key: Callable[[Any], str], log: Callable[[str], None]) -> list[dict[str, Artefact]]:
    """The checkpointed stacked stages (SAC, planners) of a group of runs.

    For each stackable group (:func:`_stackable_groups`) whose runs are not all one key, the first
    run whose stage is pending trains every pending run of the group at once (``train(reqs, its
    work directory, a tag of the set of runs, a scratch directory)``, checkpointing in its work
    directory), and every run's stage writes its own result (``write(result, out, request)``
    returns the stage's meta) under :func:`stacked_key`.

    Returns:
        Per run, ``{done_key(request): Artefact}`` of the stages run (or found finished) here.
    """
    done: list[dict[str, Artefact]] = [{} for _ in requests]
    for stage, group in _stackable_groups(requests, lambda r: r.stage, blocker, signature, log):
        if len({config_hash(r.key) for _, r in group}) == 1:
            log(f"[stack] {stage}: not stacked, runs per run as usual: the {len(group)} runs share "
                f"one key{one_key_note}")
            continue
        unique: dict[str, Any] = {}  # the pending runs, one per stacked key
        for _, r in group:
            k = config_hash(stacked_key(r.key))
            if k not in unique and not _finished(r.store, r.stage, stacked_key(r.key)):
                unique[k] = r
        trained: dict[str, dict[str, Any]] = {}
        with tempfile.TemporaryDirectory(prefix=f".stacked-{stage}-", dir=group[0][1].store.root) as scratch:
            for i, r in group:
                key = stacked_key(r.key)
                k = config_hash(key)

                def run(out: Path, work: Path, k: str = k, r: Any = r) -> dict[str, Any]:
                    if k not in trained:  # the first pending run trains them all, checkpointing in its work dir
                        todo = [h for h in unique if h not in trained] if k in unique else [k]
                        reqs = [unique[h] for h in todo] if k in unique else [r]
                        tag = config_hash({"stacked": todo})  # another set of runs: another checkpoint
                        for h, res in zip(todo, train(reqs, work, tag, Path(scratch) / f"t{len(trained)}")):
                            trained[h] = res
                    return write(trained[k], out, r)

                done[i][done_key(r)] = r.store.run(r.stage, key, run)
    return done


# ---------------------------------------------------------------------- stacked planner stages
@dataclass
class PlannerRequest(NamedStageRequest):
    """One run's planner stage ``planner_<name>`` (MVR+RFVI / MVR+FVI).

    Attributes:
        mvr: the MVR artefact (the GP the planner fits on).
        config: the stage's typed settings (:class:`~torchrl_dr.pipeline.stages.planner.PlannerStageConfig`).
        store: the run's artefact store.
    """

    PREFIX: ClassVar[str] = "planner_"

    mvr: Artefact
    config: Any
    store: ArtefactStore | None = field(default=None, repr=False)


def planner_stack_blocker(req: PlannerRequest) -> str | None:
    """Why ``req``'s planner cannot be fitted by :func:`~torchrl_dr.planners.build.fit_planners_stacked` (None: it can)."""
    from torchrl_dr.planners.build import stack_blocker as blocker

    return blocker(as_record(req.config.planner), req.config.device)


def _planner_signature(req: PlannerRequest) -> str:
    """What planner runs stacked together must share: every setting but rho, gamma and the labels."""
    settings = {k: v for k, v in as_record(req.config.planner).items() if k not in ("rho", "gamma", "tag")}
    return json.dumps([req.name, settings, as_record(req.config.env)], sort_keys=True, default=str)


def _fit_planners(reqs: Sequence[PlannerRequest], checkpoint: Path, log: Callable[[str], None]) -> list[dict[str, Any]]:
    """Fits the planners of ``reqs`` stacked; returns per run its planner, info and the training's wall time."""
    from torchrl_dr.pipeline.stages.common import build_simulator
    from torchrl_dr.pipeline.stages.mvr import load_gp_model
    from torchrl_dr.planners.build import fit_planners_stacked

    models = [load_gp_model(r.mvr.path, r.config.env, r.config.device, r.config.mean_kernel) for r in reqs]
    sims = [build_simulator(r.config.env) for r in reqs]
    first = reqs[0].config
    t0 = time.perf_counter()
    fitted = fit_planners_stacked(models, sims, [as_record(r.config.planner) for r in reqs],
                                  [r.config.seed for r in reqs], checkpoint_path=checkpoint,
                                  log=log if first.progress else None)
    wall = time.perf_counter() - t0
    for r, sim in zip(reqs, sims):
        if sim.num_queries:
            raise RuntimeError(f"the planner of {r.stage} queried the true simulator {sim.num_queries} times; it must not")
    log(f"[stack] {reqs[0].stage}: {len(reqs)} runs stacked (actor-critic), "
        f"{int(first.planner.actor_critic.updates)} updates each, {wall:.1f} s ({wall / len(reqs):.2f} s per run)")
    return [{"planner": p, "info": info, "runs": len(reqs), "wall_s": wall} for p, info in fitted]


def run_stacked_planners(requests: Sequence[Sequence[PlannerRequest]],
                         log: Callable[[str], None]) -> list[dict[str, Artefact]]:
    """Runs the stackable planner stages of a group of runs together.

    Stacked: the actor-critic route with a fixed or calibrated radius on the CPU
    (:func:`planner_stack_blocker`), for runs of one stage whose settings agree but for rho,
    gamma and the tag (and the seed and the MVR model), when they are not all one key. Run s of a
    stacked fit draws the random numbers of its sequential fit but runs the lean maths
    (:mod:`torchrl_dr.planners.actor_critic_stacked`): its artefact is stored under
    :func:`stacked_key`, with the per-run stage's files (``planner.pt``, ``planner.json``) and meta
    plus ``stacked: {"runs", "update_s"}``. The stacked fit checkpoints into the work directory of
    its first pending run: a killed group resumes it.

    Args:
        requests: per run, its planner stages (:class:`PlannerRequest`, ``store`` set).
        log: line logger.

    Returns:
        Per run, ``{planner name: Artefact}`` of the stages run (or found finished) here; the
        runner runs the other planner stages per run, as usual.
    """
    from torchrl_dr.planners import save_planner

    def train(reqs: list[PlannerRequest], work: Path, tag: str, scratch: Path) -> list[dict[str, Any]]:
        return _fit_planners(reqs, work / f"ac_stacked_{tag}.pt", log)

    def write(res: dict[str, Any], out: Path, r: PlannerRequest) -> dict[str, Any]:
        save_planner(res["planner"], res["info"], out)
        return {"queries": 0, **res["info"], "stacked": {"runs": res["runs"], "update_s": res["wall_s"]}}

    return _run_stacked_stages(requests, planner_stack_blocker, _planner_signature, "", train, write,
                               lambda r: r.name, log)
