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
``stack_stages`` names, trained once for all runs (:mod:`torchrl_dr.pipeline.stacking`). ``_run``
is a generator for that: it yields its SAC stages' requests, then its offline stages' requests,
then its planner stages' requests, and is sent back the artefacts run elsewhere each time
(``run_pipeline`` sends ``{}``).

This module is wiring only: it decides which stages run, builds each stage's typed config from
the root config (``<StageConfig>.from_config``), its artefact key (exactly the entries of the
earlier versions, plus ``device`` off the CPU for the stages that compute on it) and its
inputs; the work is in :mod:`torchrl_dr.pipeline.stages`.
"""

from __future__ import annotations

import copy
import json
import shutil
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf, open_dict

from torchrl_dr import registry
from torchrl_dr.pipeline.config import (METHOD_LABELS, PLANNER_LABELS, ZERO_ACTION_LABEL, Config, eval_protocol,
                                        perturbation_configs, rename_old_root_keys, validate, validate_stack_stages)
from torchrl_dr.envs import PlanningSimulatorEnv, SimulatorEnv
from torchrl_dr.eval.harness import EvalMethod, Perturbation
from torchrl_dr.eval.report import make_report
from torchrl_dr.loggers import make_logger
from torchrl_dr.modules import on_device
from torchrl_dr.pipeline import keys, stages
from torchrl_dr.pipeline.artefacts import Artefact, ArtefactStore, check_artefact_root
from torchrl_dr.pipeline.timing import GROUP_FIELD, StageTimer, process_peak_rss_mb
from torchrl_dr.pipeline.stacking import (OfflineRequest, PlannerRequest, SACRequest, run_stacked_offline,
                                          run_stacked_planners, run_stacked_sac)

__all__ = ["run_pipeline", "run_group", "as_config"]


def as_config(cfg: Config | DictConfig | Mapping[str, Any]) -> DictConfig:
    """Returns ``cfg`` as a typed ``DictConfig`` of the :class:`~torchrl_dr.config.Config` schema
    (an older run's config with a renamed root key is read with the new name)."""
    if not isinstance(cfg, Config):
        cfg = rename_old_root_keys(cfg)
    if isinstance(cfg, DictConfig):
        return cfg
    if isinstance(cfg, Config):
        return OmegaConf.structured(cfg)
    return OmegaConf.merge(OmegaConf.structured(Config), cfg)


def _plain(node: Any) -> Any:
    return OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node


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


def _run(cfg: DictConfig, run_dir: Path, store: ArtefactStore, log: Callable[[str], None]):
    """The pipeline of one run, as a generator: it yields its SAC stages' requests, is sent back
    ``{stage: Artefact}`` of those run elsewhere (``{}``: none), then yields its offline stages'
    requests and is sent back ``{method: Artefact}`` likewise, then its planner stages' requests
    (sent back ``{planner: Artefact}``); returns the summary."""
    env_cfg = _plain(cfg.env)
    seed = int(cfg.seed)
    progress = bool(cfg.progress)
    device = str(cfg.device) if "device" in cfg else "cpu"
    on_dev = keys.device_key(device)  # {} on the CPU: the keys (and hashes) of earlier versions
    nominal = stages.build_simulator(env_cfg)
    kind = cfg.behavior.kind
    online_label = registry.online_label(kind)
    all_labels = [METHOD_LABELS[k] for k in METHOD_LABELS] + [PLANNER_LABELS[k] for k in PLANNER_LABELS] + [
        online_label, ZERO_ACTION_LABEL]
    # a tagged planner variant ("MVR+RFVI [price]") is asked for by its method's label
    wanted = {m.split(" [")[0] for m in cfg.eval.methods} if len(cfg.eval.methods) > 0 else set(all_labels)
    unknown = wanted - set(all_labels)
    if unknown:
        raise ValueError(f"eval.methods names {sorted(unknown)}, expected some of {all_labels}")
    # only what the evaluated methods need is trained (e.g. a sweep over MVR+RFQI's rho)
    enabled = {k: getattr(cfg.algo, k) for k in METHOD_LABELS
               if getattr(cfg.algo, k).enabled and METHOD_LABELS[k] in wanted}
    planners = {k: getattr(cfg.algo, k) for k in PLANNER_LABELS
                if getattr(cfg.algo, k).enabled and PLANNER_LABELS[k] in wanted}
    need_true_policy = online_label in wanted or any(m.data == "simulator" for m in enabled.values())
    need_model_policy = any(m.data == "model" for m in enabled.values())
    stage_log = log if progress else None

    # ---------------------------------------------------------------- 1. MVR model
    mvr_key = keys.mvr_stage_key(env_cfg, seed, _plain(cfg.model), _plain(cfg.collector), on_dev)
    mvr = store.run("mvr", mvr_key, stages.mvr_stage(stages.MVRStageConfig.from_config(cfg)))

    logger_cfg = _plain(cfg.logger) if "logger" in cfg else None
    backend = str(logger_cfg.get("backend", "csv")) if logger_cfg else "csv"

    def logger_for(stage: str) -> Callable[[Path], Any]:
        """The ``logger`` config's TorchRL logger of one training stage (CSV: in its artefact)."""
        return lambda out: make_logger(logger_cfg, stage, out / "logs", run_dir)

    def model_env(mode: str = "mean", tag: str = "env", num_samples: int = 0, on: str = "cpu"):
        """The learned env f_hat; ``on``: the device its GP (and so the env) steps on."""
        model = stages.load_gp_model(mvr.path, env_cfg, on)
        sim = stages.build_simulator(env_cfg)  # the model env never queries it: its counter stays 0
        env = stages.make_model_env(model, sim, mode, stages.stage_seed(seed, "model_env", tag), num_samples,
                                    bool(cfg.behavior.dataset.include_model_std),
                                    bool(cfg.model.project_to_state_box), float(cfg.behavior.dataset.model_std_scale))
        return env, sim

    def true_env(tag: str = "env"):
        sim = stages.build_simulator(env_cfg)
        return SimulatorEnv(sim, seed=stages.stage_seed(seed, "true_env", tag)), sim

    # ---------------------------------------------------------------- 2./3. behaviour policies
    behavior_arts: dict[str, Artefact | None] = {"model": None, "true": None}  # MPC: no training
    sac_requests: list[SACRequest] = []
    if kind == "sac":
        sac_cfg = _plain(cfg.behavior.sac)
        if need_model_policy:
            sac_requests.append(SACRequest(
                "behavior_model",
                keys.behavior_model_stage_key(mvr.key_hash, sac_cfg, sac_cfg["model_steps"], seed, on_dev),
                lambda: model_env("mean", "sac", on=device),  # SAC on f_hat: the learned env on the device too
                stages.SACStageConfig.from_config(cfg, cfg.behavior.sac.model_steps,
                                                  stages.stage_seed(seed, "sac", "model")),
                backend, logger_for("behavior_model"), log))
        if need_true_policy:
            sac_requests.append(SACRequest(
                "baseline_true", keys.baseline_true_stage_key(env_cfg, seed, sac_cfg, sac_cfg["true_steps"], on_dev),
                lambda: true_env("sac"),
                stages.SACStageConfig.from_config(cfg, cfg.behavior.sac.true_steps,
                                                  stages.stage_seed(seed, "sac", "true")),
                backend, logger_for("baseline_true"), log))
    # a stacked group (run_group) trains the stackable ones of all its runs together and sends
    # their artefacts back; a run alone gets {} and runs each stage here
    sac_done = yield sac_requests
    for req in sac_requests:
        art = sac_done.get(req.stage) if sac_done else None
        if art is None:
            art = store.run(req.stage, req.key, stages.sac_stage(req.env_factory, req.config, log, req.logger_factory))
        behavior_arts["model" if req.stage == "behavior_model" else "true"] = art
    mpc_cfg = _plain(cfg.behavior.mpc)
    mpc_typed = OmegaConf.to_object(cfg.behavior.mpc)

    def sac_policy(source: str):
        """The trained SAC actor of ``source``, acting on ``device`` for CPU envs."""
        return on_device(stages.load_sac_actor(behavior_arts[source].path, nominal, device), device)

    def behaviour_policy(source: str) -> Callable[[Any, Any], Any]:
        def factory(env, sim):
            if kind == "sac":
                return sac_policy(source)
            planner_env = env if source == "model" else PlanningSimulatorEnv(sim, seed=stages.stage_seed(seed, "mpc"))
            return stages.make_mpc_policy(planner_env, mpc_typed)
        return factory

    def behaviour_hash(source: str) -> str:
        art = behavior_arts[source]
        return art.key_hash if art is not None else f"mpc:{json.dumps(mpc_cfg, sort_keys=True)}"

    def behaviour_queries(source: str) -> int:
        art = behavior_arts[source]
        return art.queries if art is not None else 0

    # ---------------------------------------------------------------- 4. datasets
    dataset_cfg = _plain(cfg.behavior.dataset)
    needs: dict[tuple[str, float], int] = {}
    for m in enabled.values():
        key = (m.data, float(m.epsilon))
        needs[key] = max(needs.get(key, 0), int(m.k_samples))
    datasets: dict[tuple[str, float], Artefact] = {}
    for (source, eps), k in sorted(needs.items()):
        key = keys.dataset_stage_key(source, eps, k, dataset_cfg, behaviour_hash("model" if source == "model" else "true"),
                                     mvr.key_hash if source == "model" else None, env_cfg, seed)
        env_factory = (lambda k=k: model_env(cfg.behavior.dataset.model_mode, "data", k)) if source == "model" else (
            lambda: true_env("data"))
        policy_source = "model" if source == "model" else "true"
        ds_config = stages.DatasetStageConfig.from_config(cfg, eps, k, stages.stage_seed(seed, "dataset", source, eps))
        datasets[(source, eps)] = store.run(
            f"dataset_{source}", key, stages.dataset_stage(env_factory, behaviour_policy(policy_source), ds_config, log))

    # ---------------------------------------------------------------- 5. offline methods
    algo_plain = _plain(cfg.algo)
    requests = [OfflineRequest(
        name, keys.offline_stage_key(datasets[(m.data, float(m.epsilon))].key_hash, _plain(m), algo_plain, seed, on_dev),
        datasets[(m.data, float(m.epsilon))],
        stages.OfflineStageConfig.from_config(cfg, name, stages.stage_seed(seed, "offline", name)), backend)
        for name, m in enabled.items()]
    # a stacked group (run_group) trains the stackable ones of all its runs together and sends
    # their artefacts back; a run alone gets {} and runs each stage here
    done = yield requests
    methods: list[EvalMethod] = []
    for req in requests:
        name, m, ds = req.name, enabled[req.name], req.dataset
        art = done.get(name) if done else None
        if art is None:
            art = store.run(req.stage, req.key, stages.offline_stage(
                ds.path, req.config, logger_for(req.stage),
                (lambda: model_env("mean", "radius")) if m.data == "model" else None))
        upstream = mvr.queries if m.data == "model" else behaviour_queries("true") + ds.queries
        policy = stages.load_offline_policy(art.path, env_cfg, int(cfg.eval.policy_samples), device)
        label = METHOD_LABELS[name] + (f" [{m.tag}]" if m.get("tag", "") else "")
        methods.append(EvalMethod(label, on_device(policy, device), queries=upstream))

    # planning on the learned model (MVR+RFVI / MVR+FVI): no data, no query beyond MVR's
    acting: dict[str, Any] = {}  # acting settings outside the planner key (they decide the evaluation)
    planner_requests = [PlannerRequest(
        name, keys.planner_stage_key(mvr.key_hash, _plain(p), seed, on_dev), mvr,
        stages.PlannerStageConfig.from_config(cfg, name, stages.stage_seed(seed, "planner", name)))
        for name, p in planners.items()]
    # a stacked group (run_group) fits the stackable ones of all its runs together and sends
    # their artefacts back; a run alone gets {} and runs each stage here
    planner_done = yield planner_requests
    for req in planner_requests:
        name, p, p_config = req.name, planners[req.name], req.config
        pcfg = _plain(p)
        art = planner_done.get(name) if planner_done else None
        if art is None:
            art = store.run(req.stage, req.key, stages.planner_stage(mvr.path, p_config, log))
        label = PLANNER_LABELS[name] + (f" [{p.tag}]" if p.tag else "")
        if act := keys.acting_key(pcfg):
            acting[label] = act
        policy = stages.load_planner_policy(art.path, mvr.path, env_cfg, p_config.planner, p_config.seed, device)
        methods.append(EvalMethod(label, on_device(policy, device), queries=mvr.queries + art.queries))
    if bool(cfg.eval.zero_action):
        methods.append(EvalMethod(ZERO_ACTION_LABEL, stages.zero_action_policy(nominal), queries=0))

    # the online baseline (SAC on P^o, or MPC planning in P^o)
    if online_label in wanted and kind == "sac":
        methods.append(EvalMethod(online_label, sac_policy("true"), queries=behaviour_queries("true")))
    elif online_label in wanted:
        plan_sim = stages.build_simulator(env_cfg)
        mpc = stages.make_mpc_policy(PlanningSimulatorEnv(plan_sim, seed=stages.stage_seed(seed, "mpc_eval")), mpc_typed)
        methods.append(EvalMethod(online_label, mpc, queries=0, planning_counter=lambda: plan_sim.num_queries))
    methods.sort(key=lambda e: registry.method_sort_key(e.label))
    if not methods:
        raise ValueError("no method to evaluate: every method is disabled or filtered out by eval.methods")

    # ---------------------------------------------------------------- 6. evaluation + report
    perts = [Perturbation(name=k, knob=p.knob, values=list(p["values"]), mode=p.mode, fixed=dict(p.fixed))
             for k, p in perturbation_configs(cfg).items()]
    evaluation_key = keys.evaluation_stage_key([[e.label, e.queries] for e in methods],
                                               sorted(a["artefact"] for a in store.entries), _plain(cfg.eval),
                                               env_cfg, seed, on_dev, acting)
    # the protocol's nominal model and start (training, data and MPC's planning model stay on env)
    ev = store.run("evaluation", evaluation_key, stages.evaluation_stage(
        eval_protocol(cfg).simulator(nominal), methods, perts, stages.EvaluationStageConfig.from_config(cfg), log))
    results = run_dir / "results.csv"
    shutil.copyfile(ev.path / "results.csv", results)
    report = make_report(results, run_dir, plots=bool(cfg.eval.plot), echo=True)
    sys.stdout.flush()
    return {"results": str(results), "report": report}
