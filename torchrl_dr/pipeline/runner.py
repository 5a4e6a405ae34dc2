"""The whole experiment of the paper as a chain of cached stages (no hydra needed).

``run_pipeline(cfg, run_dir)`` runs, for the env in ``cfg``:

1. ``mvr``: f_hat_n from ``collector.budget`` MVR queries of the true simulator P^o;
2. ``behavior_model``: the behaviour policy on f_hat_n (SAC trained on the learned model, or CEM
   MPC planning in it, which needs no training);
3. ``baseline_true``: the online baseline on P^o (SAC trained with counted queries, or MPC
   planning in P^o while acting);
4. ``dataset``: one epsilon-greedy dataset per (source, epsilon) the enabled methods need;
5. ``offline``: MVR+RFQI, MVR+FQI (data from f_hat_n) and RFQI, FQI (data from P^o);
   ``planner``: MVR+RFVI, MVR+FVI (robust / nominal fitted value iteration on f_hat_n itself);
6. ``evaluation``: every policy, and the zero-action reference, on every perturbation ->
   ``results.csv``; then the report.

Each stage's artefact is content-addressed by its settings and upstream artefacts
(:class:`~torchrl_dr.pipeline.artefacts.ArtefactStore`), so a rerun skips finished stages.
The ``queries`` of a method are the sum of the true-simulator counters of the stages it consumed.

``run_group(cfgs, run_dirs)`` runs S such runs that differ only in stackable keys (a job of a
``stack=[seed]`` sweep, :mod:`torchrl_dr.sweeps`): every stage per run as above, except the
SAC, offline and actor-critic planner stages that can be stacked and whose kind the runs'
``stack_stages`` names, trained once for all runs (:mod:`torchrl_dr.pipeline.stacking`).

This module only wires: each stage module plans its stage for a run
(:mod:`torchrl_dr.pipeline.stages.plan`: the stage name, its artefact key, the upstream artefacts
the key names and the stage function, from one ``RunContext``), and ``_run`` loops over the plans
of :data:`PLAN_STEPS` in order, computing each in the run's store. ``_run`` is a generator for
``run_group``: at each stacking point (the SAC stages, then the offline methods, then the
planners) it yields that step's plans as requests and is sent back the artefacts computed
elsewhere (``run_pipeline`` sends ``{}``). :func:`list_plans` lists a config's plans without
running anything.
"""

from __future__ import annotations

import copy
import json
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf, open_dict

from torchrl_dr.eval.harness import EvalMethod
from torchrl_dr.pipeline import stages
from torchrl_dr.pipeline.artefacts import Artefact, ArtefactStore, check_artefact_root, config_hash
from torchrl_dr.pipeline.config import Config, rename_old_root_keys, validate, validate_stack_stages
from torchrl_dr.pipeline.timing import GROUP_FIELD, StageTimer, process_peak_rss_mb
from torchrl_dr.pipeline.stacking import (OfflineRequest, PlannerRequest, SACRequest, run_stacked_offline,
                                          run_stacked_planners, run_stacked_sac)

__all__ = ["run_pipeline", "run_group", "as_config", "list_plans", "PLAN_STEPS"]


def as_config(cfg: Config | DictConfig | Mapping[str, Any]) -> DictConfig:
    """Returns ``cfg`` as a typed ``DictConfig`` of the :class:`~torchrl_dr.config.Config` schema
    (an older run's config with a renamed root key is read with the new name).

    A ``DictConfig`` of the schema (hydra's composed config) is returned as it is; an untyped one
    (``OmegaConf.load`` of a run's ``config.yaml``) is merged onto the schema like a mapping, so
    its method and planner nodes are the schema's dataclasses downstream.
    """
    if not isinstance(cfg, Config):
        cfg = rename_old_root_keys(cfg)
    if isinstance(cfg, DictConfig) and OmegaConf.get_type(cfg) is Config:
        return cfg
    if isinstance(cfg, Config):
        return OmegaConf.structured(cfg)
    return OmegaConf.merge(OmegaConf.structured(Config), cfg)


#: root keys that say how a sweep schedules its runs, not what a run computes
_SCHEDULING_KEYS = ("stack", "stack_stages")


def _config_yaml(cfg: DictConfig) -> str:
    """``config.yaml`` of a run: the config without ``stack`` and ``stack_stages``, which say how a
    sweep schedules its runs, not what a run computes (a run of a stacked group writes what it
    writes alone)."""
    if not any(k in cfg for k in _SCHEDULING_KEYS):
        return OmegaConf.to_yaml(cfg)
    plain = copy.deepcopy(cfg)
    with open_dict(plain):
        for k in _SCHEDULING_KEYS:
            if k in plain:
                del plain[k]
    return OmegaConf.to_yaml(plain)


def _artefact_root(cfg: DictConfig, run_dir: Path) -> Path:
    """The run's artefact directory, refused before any work when it cannot be written
    (:func:`~torchrl_dr.pipeline.artefacts.check_artefact_root`); the default one, in ``run_dir``,
    is created with the store."""
    if not cfg.artefact_dir:
        return run_dir / "artefacts"
    return check_artefact_root(Path(cfg.artefact_dir))


class _Run:
    """One run: its config, directory, artefact store and the pipeline as a generator (:func:`_run`)."""

    def __init__(self, cfg: Config | DictConfig | Mapping[str, Any], run_dir: Path | str,
                 log: Callable[[str], None]) -> None:
        cfg = as_config(cfg)
        validate(cfg)
        self.cfg, self.log = cfg, log
        self.run_dir = run_dir = Path(run_dir)
        artefact_root = _artefact_root(cfg, run_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
        if cfg.num_threads > 0:
            torch.set_num_threads(int(cfg.num_threads))
        (run_dir / "config.yaml").write_text(_config_yaml(cfg))
        self.store = ArtefactStore(artefact_root, timing_log=run_dir / "timings.json", log=log)
        self.steps = _run(cfg, run_dir, self.store, log)
        self.summary: dict[str, Any] | None = None
        self.wall_s = self.cpu_s = 0.0

    def advance(self, done: Mapping[str, Artefact] | None = None) -> list[Any] | None:
        """Runs the pipeline to its next stacking point and returns that point's requests: its SAC
        stages (first call, ``done`` None), its offline stages (second call, sent the SAC artefacts
        run elsewhere: ``done``), its planner stages (third call, sent the offline artefacts), then
        None at its end (fourth call, sent the planner artefacts); times what it runs."""
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            requests = next(self.steps) if done is None else self.steps.send(dict(done))
            for r in requests:
                r.store = self.store
            return requests
        except StopIteration as stop:
            self.summary = stop.value
            return None
        finally:
            self.wall_s += time.perf_counter() - t0
            self.cpu_s += time.process_time() - c0

    def finish(self, wall_s: float, cpu_s: float, extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """Writes ``timings.json``; returns the run's summary."""
        store = self.store
        timings = {"stages": store.entries, "total_wall_s": wall_s, "total_cpu_s": cpu_s,
                   "peak_rss_mb": process_peak_rss_mb()}
        # cost of computing every artefact (skipped ones report the run that computed them)
        compute = sum(e["wall_s"] for e in store.entries)
        grad = sum(e.get("update_s", 0.0) for e in store.entries)
        timings["stages_wall_s"] = compute
        timings["gradient_update_s"] = grad
        timings["outside_updates_fraction"] = (1.0 - grad / compute) if compute > 0 else None
        timings.update(extra or {})
        (self.run_dir / "timings.json").write_text(json.dumps(timings, indent=2, sort_keys=True))
        summary = dict(self.summary)
        summary.update(wall_s=wall_s, peak_rss_mb=timings["peak_rss_mb"], stages=store.entries)
        return summary


def _print(msg: str) -> None:
    print(msg, flush=True)


def run_pipeline(cfg: Config | DictConfig | Mapping[str, Any], run_dir: Path | str,
                 log: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Runs (or resumes) the experiment in ``run_dir``; returns a summary.

    Args:
        cfg: the root config (dataclass, DictConfig or a mapping merged into the schema).
        run_dir: output directory (``results.csv``, ``report.md``, plots, ``timings.json``).
        log: line logger (default: print to stdout, flushed).

    Returns:
        ``{"results": path, "report": markdown, "stages": [...], "wall_s": ..., "peak_rss_mb": ...}``.
    """
    run = _Run(cfg, run_dir, log or _print)
    with StageTimer() as total:
        requests = run.advance()
        while requests is not None:  # alone, a run runs every stage itself
            requests = run.advance({})
    return run.finish(total.wall_s, total.cpu_s)


def run_group(cfgs: Sequence[Config | DictConfig | Mapping[str, Any]], run_dirs: Sequence[Path | str],
              log: Callable[[str], None] | None = None) -> list[dict[str, Any]]:
    """Runs (or resumes) S runs of a stacked sweep together; each writes its own ``run_dir``.

    The runs must differ only in :data:`torchrl_dr.config.STACKABLE_KEYS` (the sweeper of
    :mod:`torchrl_dr.sweeps` builds such groups). Every config is validated before any work.
    Each run's MVR stage runs per run, as :func:`run_pipeline` runs it; then the SAC stages
    (``behavior_model``, ``baseline_true``) that can be stacked are trained for all runs at once
    (:func:`torchrl_dr.pipeline.stacking.run_stacked_sac`), the others per run; then each run's
    datasets, per run; then the offline stages that can be stacked, for all runs at once
    (:func:`torchrl_dr.pipeline.stacking.run_stacked_offline`), the others per run; then the
    actor-critic planners that can be stacked (:func:`~torchrl_dr.pipeline.stacking.run_stacked_planners`);
    then each run's other planners, evaluation and report, per run. Only the stages named in the
    runs' ``stack_stages`` (``sac``, ``offline``, ``planner``; the same in every run) are stacked:
    the others run per run through the sequential path, under the sequential keys. Stacked
    artefacts are stored under keys marked ``stacked``. Each run's
    ``results.csv``, ``report.md``, plots, ``config.yaml`` and ``timings.json`` are the files a
    separate run writes (``timings.json`` adds :data:`~torchrl_dr.pipeline.timing.GROUP_FIELD`: the run's index and S).

    Args:
        cfgs: one root config per run.
        run_dirs: one output directory per run.
        log: line logger (default: print to stdout, flushed).

    Returns:
        One summary per run (as :func:`run_pipeline`'s).
    """
    log = log or _print
    if len(cfgs) != len(run_dirs) or not cfgs:
        raise ValueError(f"need one run directory per config, got {len(cfgs)} configs and {len(run_dirs)} directories")
    dirs = [Path(d).resolve() for d in run_dirs]
    if len(set(dirs)) != len(dirs):
        raise ValueError(f"two runs of the group write the same directory: {[str(d) for d in run_dirs]}")
    for i, c in enumerate(cfgs):
        validate(as_config(c))  # every run's config fails here, before any run starts
        _artefact_root(as_config(c), dirs[i])
    stacked_stages = _stack_stages(cfgs)
    runs = []
    for c, d in zip(cfgs, run_dirs):
        runs.append(_Run(c, d, log))
    S = len(runs)

    def advance_all(done: Sequence[Mapping[str, Artefact] | None], what: str) -> list[Any]:
        out = []
        for i, (run, d) in enumerate(zip(runs, done)):
            log(f"[stack] run {i + 1}/{S} ({run.run_dir}): {what}")
            out.append(run.advance(d))
        return out

    requests = advance_all([None] * S, "stages before SAC")
    log(f"[stack] {S} runs: MVR ran per run; stacked where they can be: "
        f"{', '.join(_POINT_LABELS[s] for s in stacked_stages) or 'nothing'} (stack_stages={stacked_stages}); "
        "every other stage (datasets, evaluation, ...) runs per run")
    stacked_wall = stacked_cpu = 0.0
    # the stacking points in order: their stackable stages train for all runs at once (a stage
    # left out of stack_stages runs per run), then the runs advance to the next point (what they
    # run on the way is in the label)
    points = (("sac", run_stacked_sac, "stages before the offline methods"),
              ("offline", run_stacked_offline, "offline methods' policies; stages before the planners"),
              ("planner", run_stacked_planners, None))
    for stage, run_stacked, next_label in points:
        t0, c0 = time.perf_counter(), time.process_time()
        if stage in stacked_stages:
            done = run_stacked(requests, log)
        else:  # each run runs these stages itself, through the sequential path and keys
            done = [{} for _ in requests]
            if any(requests):
                log(f"[stack] {_POINT_LABELS[stage]}: not stacked (stack_stages={stacked_stages}), "
                    "run per run as usual")
        stacked_wall += time.perf_counter() - t0
        stacked_cpu += time.process_time() - c0
        if next_label is not None:
            requests = advance_all(done, next_label)
    # the stacked stages' cost, shared equally by the runs
    share_wall, share_cpu = stacked_wall / S, stacked_cpu / S
    summaries = []
    for i, (run, d) in enumerate(zip(runs, done)):
        log(f"[stack] run {i + 1}/{S} ({run.run_dir}): remaining stages")
        run.advance(d)
        summaries.append(run.finish(run.wall_s + share_wall, run.cpu_s + share_cpu,
                                    {GROUP_FIELD: {"run": i, "runs": S}}))
    return summaries


#: what each entry of ``stack_stages`` stacks, for the log
_POINT_LABELS = {"sac": "the SAC stages", "offline": "the offline FQI / single-sample TV RFQI stages",
                 "planner": "the actor-critic planners"}


def _stack_stages(cfgs: Sequence[Any]) -> list[str]:
    """The ``stack_stages`` of a group (validated; every run must name the same stages)."""
    chosen = [validate_stack_stages(as_config(c).stack_stages) for c in cfgs]
    if any(set(c) != set(chosen[0]) for c in chosen):
        raise ValueError(f"the runs of a group stack different stages: stack_stages={chosen}; expected one list for all")
    return chosen[0]


#: the stages of a run before its evaluation, in order: each stage module's plan function, and the
#: stacking point at which a group of runs (run_group) may compute its plans for all runs at once
#: (None: every run computes them itself)
PLAN_STEPS: tuple[tuple[Callable[[stages.RunContext, Mapping[str, Any]], list[stages.StagePlan]], str | None], ...] = (
    (stages.mvr_plans, None),
    (stages.behaviour_plans, "sac"),
    (stages.dataset_plans, None),
    (stages.offline_plans, "offline"),
    (stages.planner_plans, "planner"),
)


def list_plans(cfg: Config | DictConfig | Mapping[str, Any], run_dir: Path | str) -> list[stages.StagePlan]:
    """The plans of every stage a run of ``cfg`` in ``run_dir`` stores before its evaluation, in
    the order it runs them; nothing runs and nothing is written.

    Each plan's upstream is a :class:`~torchrl_dr.pipeline.stages.plan.PlannedArtefact`: where a
    run alone stores that artefact, under the hash of its plan's key (a group of runs stores its
    stacked stages under keys marked ``stacked``, and so the stages downstream of them under other
    keys). The ``evaluation`` is not listed: its key holds the query counts its upstream
    artefacts report, known once they have run (:func:`~torchrl_dr.pipeline.stages.evaluation_plan`).

    Args:
        cfg: the root config (validated first).
        run_dir: the run's directory.

    Returns:
        The plans.
    """
    cfg = as_config(cfg)
    validate(cfg)
    run_dir = Path(run_dir)
    root = Path(cfg.artefact_dir) if cfg.artefact_dir else run_dir / "artefacts"
    ctx = stages.RunContext.from_config(cfg, run_dir, _print)
    resolved: dict[str, stages.ArtefactRef] = {}
    listed = []
    for plans_for, _ in PLAN_STEPS:
        for plan in plans_for(ctx, resolved):
            _check_unique(plan, resolved)
            key_hash = config_hash(plan.key)
            resolved[plan.name] = stages.PlannedArtefact(plan.stage, root / f"{plan.stage}-{key_hash}", key_hash)
            listed.append(plan)
    return listed


def _check_unique(plan: stages.StagePlan, resolved: Mapping[str, Any]) -> None:
    """Refuses a plan whose name an earlier plan of the run has (its artefact would hide the other's)."""
    if plan.name in resolved:
        raise ValueError(f"two plans of the run are named {plan.name!r} (stage {plan.stage}); expected one "
                         "name per plan")


def _request(plan: stages.StagePlan, point: str, ctx: stages.RunContext) -> SACRequest | OfflineRequest | PlannerRequest:
    """The request of a plan at stacking point ``point`` (what a group of runs may train stacked)."""
    s = plan.stackable
    if s is None or s.point != point:
        raise ValueError(f"plan {plan.name} at the {point!r} stacking point is marked stackable at "
                         f"{None if s is None else s.point!r}; expected {point!r}")
    if s.point == "sac":
        return SACRequest(plan.stage, dict(plan.key), s.env_factory, s.config, ctx.backend, s.logger_factory, ctx.log)
    if s.point == "offline":
        return OfflineRequest(plan.name, dict(plan.key), plan.upstream["dataset"], s.config, ctx.backend)
    return PlannerRequest(plan.name, dict(plan.key), plan.upstream["mvr"], s.config)


def _run(cfg: DictConfig, run_dir: Path, store: ArtefactStore, log: Callable[[str], None]):
    """The pipeline of one run, as a generator over :data:`PLAN_STEPS`: at each stacking point it
    yields the requests of that step's plans and is sent back ``{plan name: Artefact}`` of those
    computed elsewhere (``{}``: none; the SAC stages first, then the offline methods, then the
    planners), and computes the others itself; then the evaluation and the report. Returns the
    summary."""
    ctx = stages.RunContext.from_config(cfg, run_dir, log)
    resolved: dict[str, Artefact] = {}
    methods: list[EvalMethod] = []  # the policies the evaluation rolls out, in plan order
    for plans_for, stacking in PLAN_STEPS:
        plans = plans_for(ctx, resolved)
        done = (yield [_request(p, stacking, ctx) for p in plans]) if stacking else None
        for plan in plans:
            _check_unique(plan, resolved)
            art = done.get(plan.name) if done else None
            resolved[plan.name] = art = art if art is not None else store.run(plan.stage, plan.key, plan.run)
            if plan.evaluated is not None:
                methods.append(plan.evaluated(art))
    evaluation = stages.evaluation_plan(ctx, resolved, methods)
    return stages.publish_results(ctx, store.run(evaluation.stage, evaluation.key, evaluation.run))
