"""One launcher for the named experiment presets (each a hydra run of ``python -m torchrl_dr.run``).

Usage:
    python experiments/launch.py --list
    python experiments/launch.py <preset> [--seeds 0 1 2] [--threads 1] [--dry-run] [-- extra overrides]
    python experiments/launch.py <preset> --status [--seeds ...] [--protocol released] [-- extra overrides]

One argument convention for every preset: the seeds (``--seeds``, default the preset's own), the
torch / OpenMP threads of each run (``--threads``, default the preset's own, usually 1) and extra
hydra overrides after ``--``. In the overrides ``{seed}`` stands for the seed of each run, e.g.
``-- artefact_dir=outputs/planners_pendulum/seed_{seed}/artefacts`` reuses another preset's MVR
model and planner fits (same settings, same hash) instead of recomputing them.

A preset names the experiment, the run name (``outputs/<name>/seed_<k>/``; a multirun preset
writes ``outputs/<name>/<override dir>/``) and its overrides. Presets that train on another
preset's artefacts (``needs``) check that ``outputs/<that run>/seed_<k>/artefacts`` exists and
stop with the command to run first. The seeds run one after another in this process's shell
(resumable: a rerun skips finished stages; a SIGTERM / SIGHUP to the launcher stops its run too);
launch several presets side by side with ``nohup ... &`` and one thread each. ``--dry-run`` prints
the commands only (nothing is checked or run). ``--status`` prints, per seed, where each stage of
the run stands in its artefact store (done, running, stopped, not started; SAC steps and offline
updates against their budgets; the time spent), read without running or locking anything
(:mod:`torchrl_dr.pipeline.status`); a long preset is followed with it between relaunches. The rows of a finished preset are put beside the
paper-settings rows with ``python experiments/merge.py <env> <name>``.

Presets ``<name>`` replace the former ``results/run_*.sh`` scripts (the run names are theirs):
see :data:`PRESETS`, each entry's ``doc`` says which script and what it measures.
"""

from __future__ import annotations

import argparse
import os
import shlex
import signal
import subprocess
import sys
import threading
from dataclasses import dataclass
from pathlib import Path

PLANNERS = "eval.methods=[MVR+RFVI,MVR+FVI]"
# the budgets of the first reduced-budget Pendulum runs (results/archive/pendulum.tar.xz: session1_reduced/)
PENDULUM_R = ["behavior.sac.model_steps=3000", "behavior.sac.true_steps=3000"]
PAPER_ARTEFACTS = "artefact_dir=outputs/pendulum_paper/seed_{seed}/artefacts"
CHAIN_ARTEFACTS = "artefact_dir=outputs/chain/artefacts"
HARD200 = ["algo.target_update=hard", "algo.target_update_period=200"]


@dataclass(frozen=True)
class Preset:
    """One named experiment: ``python -m torchrl_dr.run experiment=<experiment> name=<name> ...``.

    Attributes:
        experiment: the hydra experiment (``conf/experiment/<experiment>.yaml``).
        name: the run name, ``outputs/<name>/seed_<k>/``.
        overrides: hydra overrides; ``{seed}`` is replaced by each run's seed.
        doc: what the preset measures (and which former script it replaces).
        seeds: the default seeds.
        threads: the default threads per run.
        needs: the run whose ``outputs/<needs>/seed_<k>/artefacts`` this preset trains on (it
            would silently recompute every upstream stage without them).
        multirun: a hydra sweep (``-m``; comma-separated values in the overrides).
        stacked: all seeds in one ``stack=[seed]`` sweep (one command, one process: the
            stackable stages of the seeds train stacked), written to ``outputs/<name>/seed_<k>/``
            as separate runs would be; ``{seed}`` in the overrides becomes hydra's ``${seed}``.
        seed_overrides: ``(seed, overrides)`` pairs: settings fixed per seed (e.g. the radius a rule
            chose on that seed), put after ``overrides``. Such a preset runs only the seeds it lists,
            and it cannot be stacked (the stacked runs share one command).
    """

    experiment: str
    name: str
    overrides: tuple[str, ...] = ()
    doc: str = ""
    seeds: tuple[int, ...] = (0, 1, 2)
    threads: int = 1
    needs: str | None = None
    multirun: bool = False
    stacked: bool = False
    seed_overrides: tuple[tuple[int, tuple[str, ...]], ...] = ()

    def __post_init__(self):
        if self.seed_overrides and self.stacked:
            raise ValueError(f"preset {self.name!r}: seed_overrides cannot be stacked (one command for all seeds)")
        listed = [s for s, _ in self.seed_overrides]
        if len(set(listed)) != len(listed):
            raise ValueError(f"preset {self.name!r}: seed_overrides lists a seed twice: {listed}")

    def overrides_for(self, seed: int) -> tuple[str, ...]:
        """The preset's overrides for ``seed``: the shared ones, then that seed's own."""
        if not self.seed_overrides:
            return self.overrides
        per_seed = dict(self.seed_overrides)
        if seed not in per_seed:
            raise SystemExit(f"preset {self.name!r} fixes settings per seed for seeds {sorted(per_seed)}; "
                             f"seed {seed} has none")
        return (*self.overrides, *per_seed[seed])


#: the planner settings of the plain ``MVR+RFVI`` / ``MVR+FVI`` rows of ``experiment=<env>`` before the
#: routes the report recommends became those experiments' defaults (``conf/algo/<env>.yaml``), with the
#: tag their rows carry now. Every preset run with them keeps them (so its keys stay the same), put
#: before its own overrides; the presets of the recommended routes do not (``default_route=True``).
FORMER_PLANNER_ROUTES: dict[str, tuple[str, dict[str, dict[str, object]]]] = {
    "cartpole": ("cem", {
        "mvr_rfvi": {"route": "cem", "target": "ksample", "rho": 0.1},
        "mvr_fvi": {"route": "cem", "num_samples": 16}}),
    "reacher": ("greedy", {
        "mvr_rfvi": {"route": "greedy", "target": "ksample", "rho": 0.1},
        "mvr_fvi": {"route": "greedy"}}),
}
#: the actor-critic settings those former routes had (the schema's defaults)
_FORMER_ACTOR_CRITIC = {"updates": 20000, "update_impl": "sacloss", "history": False, "gain_randomization": False}


def former_route(experiment: str, overrides: tuple[str, ...] | list[str] = ()) -> list[str]:
    """The overrides that put the planners a preset evaluates back on ``experiment``'s former default
    route, tagged with the route's name (empty for an experiment whose default did not change)."""
    if experiment not in FORMER_PLANNER_ROUTES:
        return []
    tag, planners = FORMER_PLANNER_ROUTES[experiment]
    methods = next((o.partition("=")[2] for o in overrides if o.startswith("eval.methods=")), None)
    labels = {"mvr_rfvi": "MVR+RFVI", "mvr_fvi": "MVR+FVI"}
    out = []
    for key, settings in planners.items():
        if methods is not None and labels[key] not in {m.split(" [")[0] for m in methods.strip("[]").split(",")}:
            continue  # a planner the preset does not evaluate is not trained: its settings do not matter
        def value(v: object) -> str:  # hydra's spelling of a bool
            return str(v).lower() if isinstance(v, bool) else str(v)

        out += [f"algo.{key}.{k}={value(v)}" for k, v in settings.items()]
        out += [f"algo.{key}.actor_critic.{k}={value(v)}" for k, v in _FORMER_ACTOR_CRITIC.items()]
        out.append(f"algo.{key}.tag={tag}")
    return out


#: the stages a stacked sweep stacked when the stacked presets' rows were made (every stage it could:
#: ``torchrl_dr.config.FORMER_STACK_STAGES``); those presets pin it, so their artefact keys stay the
#: same under the measured default ``stack_stages`` (which leaves the planners per run)
FORMER_STACKING = "stack_stages=[sac,offline,planner]"


def _p(experiment, name, overrides=(), doc="", default_route: bool = False, **kw) -> Preset:
    """A preset; on an experiment of :data:`FORMER_PLANNER_ROUTES` its planners keep the former route
    (:func:`former_route`) unless ``default_route``."""
    former = [] if default_route else former_route(experiment, tuple(overrides))
    return Preset(experiment, name, (*former, *overrides), doc, **kw)


def _paper_ablation(name: str, methods: str, overrides: list[str], doc: str, **kw) -> Preset:
    """A rerun of some methods of ``experiment=pendulum`` on the paper runs' artefacts."""
    return _p("pendulum", name, [PAPER_ARTEFACTS, f"eval.methods=[{methods}]", *overrides], doc,
              needs="pendulum_paper", **kw)


def _actor_critic_preset(env: str, label: str) -> tuple[str, Preset]:
    """Both planners by the actor-critic route (10^4 updates), tagged [actor-critic], on planners_<env>'s MVR model."""
    route = [f"algo.{k}.{o}" for k in ("mvr_rfvi", "mvr_fvi")
             for o in ("route=actor_critic", "tag=actor-critic", "actor_critic.updates=10000")]
    return (f"planners_{env}_ac", _p(env, f"planners_{env}_ac", [
        PLANNERS, f"artefact_dir=outputs/planners_{env}/seed_{{seed}}/artefacts", *route],
        f"MVR+RFVI / MVR+FVI on {label} by the actor-critic route (robust SAC on f_hat), tagged [actor-critic]",
        needs=f"planners_{env}"))


def _robust_set_preset(experiment: str, target: str, rule: str, rho: float = 0.1, name: str | None = None,
                       methods: str = "MVR+RFVI", **kw) -> tuple[str, Preset]:
    """MVR+RFVI with the ``action`` / ``delta`` / ``gain`` target, at a fixed rho or by the price rule, tagged ``<target>-<rho|price>``."""
    tag = f"{target}-{rho if rule == 'fixed' else 'price'}"
    if name is None:
        name = f"rfvi_{target}{'' if rule == 'fixed' else '_price'}{'' if rho == 0.1 else str(rho).replace('.', '')}_{experiment}"
    return name, _p(experiment, name, [
        f"eval.methods=[{methods}]", f"algo.mvr_rfvi.target={target}", f"algo.mvr_rfvi.radius_rule={rule}",
        f"algo.mvr_rfvi.rho={rho}", f"algo.mvr_rfvi.tag={tag}"],
        f"{methods} with the {target} target ({f'rho {rho}' if rule == 'fixed' else 'price rule on f_hat'})", **kw)


def _delta_actor_critic_preset(env: str) -> tuple[str, Preset]:
    """MVR+RFVI by the actor-critic route with the delta set at Pendulum's rho 0.5, on planners_<env>'s MVR model."""
    name = f"rfvi_delta05_{env}_ac"
    return name, _p(env, name, [
        "eval.methods=[MVR+RFVI]", f"artefact_dir=outputs/planners_{env}/seed_{{seed}}/artefacts",
        "algo.mvr_rfvi.route=actor_critic", "algo.mvr_rfvi.actor_critic.updates=10000", "algo.mvr_rfvi.target=delta",
        "algo.mvr_rfvi.rho=0.5", "algo.mvr_rfvi.tag=actor-critic-delta-0.5"], _delta_actor_critic_preset.__doc__.replace(
            "<env>", env), needs=f"planners_{env}")


def _cartpole_ac40k_preset(name: str, key: str, overrides: list[str], doc: str,
                           k: int | None = 4, default_route: bool = False) -> tuple[str, Preset]:
    """A planner ``key`` on Cartpole by the actor-critic route, 4 x 10^4 lean updates, 3 seeds stacked,
    on planners_cartpole's MVR models; ``k`` next-state atoms (None: the target's own atoms);
    ``default_route``: the experiment's default planner (the route is then its default)."""
    method = "MVR+FVI" if key == "mvr_fvi" else "MVR+RFVI"
    route = [] if default_route else [
        f"algo.{key}.route=actor_critic", f"algo.{key}.actor_critic.updates=40000",
        *([f"algo.{key}.num_samples={k}"] if k is not None else []), f"algo.{key}.actor_critic.update_impl=lean"]
    return name, _p("cartpole", name, [
        f"eval.methods=[{method}]", "artefact_dir=outputs/planners_cartpole/seed_{seed}/artefacts",
        *route, *overrides, "eval.plot=false", FORMER_STACKING], doc, needs="planners_cartpole", stacked=True,
        default_route=default_route)


_PRESETS: list[tuple[str, Preset]] = [
    # ---- the paper's settings (REPORT.md, results/<env>/) ----
    ("pendulum_paper", _p("pendulum", "pendulum_paper", [], (
        "Pendulum (length, Figure 1a / Table 3 top) at the paper's settings, nothing reduced "
        "(was run_pendulum_paper.sh; seed 0 ran alone with 2 threads, seeds 1-2 with 1 each)"), threads=2)),
    ("cartpole_paper", _p("cartpole", "cartpole_paper", ["artefact_dir=outputs/cartpole_paper/seed_{seed}/artefacts"], (
        "Cartpole (force, gravity; Figure 1b / Table 4) at the paper's settings: trains what the "
        "cartpole_paper_part_* presets left, evaluates, writes results (was run_cartpole_paper.sh <seed> <threads>)"))),
    *[(f"cartpole_paper_part_{m.replace('+', '_')}", _p("cartpole", f"cartpole_paper_part_{m.replace('+', '_')}", [
        "artefact_dir=outputs/cartpole_paper/seed_{seed}/artefacts", f"eval.methods=[{m}]"], (
        f"Cartpole paper settings, {m} only, into the shared artefact store of cartpole_paper "
        f"(the four methods train in parallel processes; was run_cartpole_paper.sh <seed> <threads> {m})")))
      for m in ("MVR+RFQI", "MVR+FQI", "RFQI", "FQI")],
    # ---- the 3-seed runs at reduced budgets ----
    ("cartpole_3s", _p("cartpole", "cartpole_3s", [
        "algo.mvr_rfqi.steps=1000", "algo.mvr_fqi.steps=3000", "algo.rfqi.steps=3000", "algo.fqi.steps=3000"], (
        "Cartpole, 3 seeds at reduced offline updates (MVR+RFQI 1000 x 500, the others 3000 x 100; "
        "results/archive/cartpole.tar.xz: cartpole_reduced_updates/; was run_cartpole_3seeds.sh)"))),
    ("reacher_3s", _p("reacher", "reacher_3s", [
        "behavior.sac.model_steps=10000", "behavior.sac.true_steps=10000", "behavior.dataset.num_transitions=100000",
        "algo.mvr_rfqi.steps=1000", "algo.mvr_fqi.steps=1000", "algo.rfqi.steps=1000", "algo.fqi.steps=1000",
        "algo.mvr_rfqi.batch_size=100", "algo.mvr_fqi.batch_size=100", "algo.rfqi.batch_size=100",
        "algo.fqi.batch_size=100"], (
        "Reacher (stiffness, Figure 1c / Table 5), 3 seeds: SAC 10^4 + 10^4 steps, 10^5 transitions, "
        "every offline method 1000 x 100 (results/reacher/; was run_reacher_3seeds.sh)"))),
    ("reacher_paper", _p("reacher", "reacher_paper", [
        "artefact_dir=outputs/planners_reacher/seed_{seed}/artefacts", "behavior.sac.update_impl=lean",
        "eval.methods=[MVR+RFQI,MVR+FQI,RFQI,FQI,SAC]"], (
        "Reacher at the paper's budgets: SAC 10^6 steps on f_hat and on P^o (the lean SAC maths, "
        "benchmarks/bench_reacher_sac.py), 10^6-transition datasets, the appendix's offline budgets; on "
        "planners_reacher's MVR model. Only the methods these budgets reach are evaluated: the planners "
        "train on f_hat alone, so their rows are planners_reacher's (the same keys). Most of a day of one "
        "core per seed here: it checkpoints every stage and resumes where it stopped when relaunched"),
        seeds=(0,))),
    # ---- the first reduced-budget runs (results/archive/<env>.tar.xz: session1_reduced/) ----
    ("pendulum_r", _p("pendulum", "pendulum_r", [
        *PENDULUM_R, "algo.mvr_rfqi.steps=2000", "algo.mvr_fqi.steps=1000", "algo.fqi.steps=1000",
        "algo.fqi.batch_size=100"], "Pendulum at the first reduced budgets (was run_pendulum.sh)")),
    ("pendulum_r_helper", _p("pendulum", "pendulum_r_helper", [
        "artefact_dir=outputs/pendulum_r/seed_{seed}/artefacts", *PENDULUM_R, "algo.mvr_rfqi.steps=2000",
        "algo.fqi.steps=2000", "algo.fqi.batch_size=100", "eval.methods=[RFQI,FQI]"], (
        "RFQI and FQI of pendulum_r's artefact store, trained beside the main run (its own "
        "evaluation is not used; was run_pendulum_helper.sh)"))),
    ("pendulum_random", _p("pendulum", "pendulum_random", [
        "collector=random", "collector.budget=60", *PENDULUM_R, "algo.mvr_rfqi.steps=2000", "algo.fqi.steps=2000",
        "algo.fqi.batch_size=100", "eval.methods=[MVR+RFQI]"], (
        "uniform random queries instead of MVR at budget 60, the first reduced budgets, MVR+RFQI only "
        "(was run_pendulum_random.sh)"))),
    ("pendulum_tau005", _p("pendulum", "pendulum_tau005", [
        "artefact_dir=outputs/pendulum_r/seed_{seed}/artefacts", *PENDULUM_R, "algo.mvr_rfqi.steps=2000",
        "algo.fqi.steps=2000", "algo.fqi.batch_size=100", "algo.tau=0.05", "eval.methods=[MVR+RFQI]"], (
        "MVR+RFQI with a 10x faster target (tau 0.05) on pendulum_r's data (was run_pendulum_tau.sh)"),
        seeds=(0,), needs="pendulum_r")),
    *[(f"pendulum_5000_tau{tau}", _p("pendulum", f"pendulum_5000_tau{tau}", [
        "artefact_dir=outputs/pendulum_r/seed_{seed}/artefacts", *PENDULUM_R, "algo.mvr_rfqi.steps=5000",
        f"algo.tau={tau}", "eval.methods=[MVR+RFQI]"], (
        f"MVR+RFQI 5000 x 100 at tau {tau} on pendulum_r's data (was run_pendulum_5000.sh {tau})"),
        seeds=(0,), needs="pendulum_r")) for tau in ("0.005", "0.05")],
    ("cartpole_r", _p("cartpole", "cartpole_r", [
        "behavior.dataset.num_transitions=5000", "behavior.dataset.num_envs=200", "algo.mvr_rfqi.steps=1000",
        "algo.mvr_rfqi.batch_size=100", "algo.mvr_fqi.steps=1000", "algo.rfqi.steps=1000", "algo.fqi.steps=1000",
        "eval.episodes=5"], "Cartpole at the first reduced budgets (was run_cartpole.sh)", seeds=(0,))),
    ("reacher_r", _p("reacher", "reacher_r", [
        "behavior.sac.model_steps=3000", "behavior.sac.true_steps=3000", "behavior.dataset.num_transitions=100000",
        "algo.mvr_rfqi.steps=500", "algo.mvr_fqi.steps=500", "algo.rfqi.steps=500", "algo.fqi.steps=500",
        "algo.mvr_rfqi.batch_size=100", "algo.mvr_fqi.batch_size=100", "algo.rfqi.batch_size=100",
        "algo.fqi.batch_size=100", "eval.episodes=10"], "Reacher at the first reduced budgets (was run_reacher.sh)",
        seeds=(0,))),
    # ---- ablations on the Pendulum paper runs' artefacts (REPORT "Additional comparisons") ----
    ("pendulum_div", _p("pendulum", "pendulum_div", [
        PAPER_ARTEFACTS, "eval.methods=[MVR+RFQI]", "algo.mvr_rfqi.k_samples=8",
        "+algo.loss_kwargs.num_target_actions_per_sample=3", "algo.mvr_rfqi.steps=2000", "algo.mvr_rfqi.rho=0.3",
        "algo.mvr_rfqi.divergence=tv,kl,chi2"], (
        "KL vs chi2 vs TV at rho 0.3, exact K = 8-sample targets, 2000 x 100 (hydra multirun; "
        "was run_pendulum_divergences.sh)"), seeds=(0, 1), needs="pendulum_paper", multirun=True)),
    ("pendulum_tv2000", _paper_ablation("pendulum_tv2000", "MVR+RFQI", ["algo.mvr_rfqi.steps=2000"], (
        "control for pendulum_div: the single-sample TV target at 2000 x 100 (was run_pendulum_tv2000.sh)"),
        seeds=(0,))),
    *[(f"pendulum_rho_{m}", _p("pendulum", f"pendulum_rho_{m}", [
        PAPER_ARTEFACTS, f"eval.methods=[{label}]", f"algo.{m}.rho={rhos}"], (
        f"radius sweep of {label} at rho {rhos} (hydra multirun; was run_pendulum_rho.sh <seed> {m})"),
        needs="pendulum_paper", multirun=True))
      for m, label, rhos in (("rfqi", "RFQI", "0.1,0.3,0.5"), ("mvr_rfqi", "MVR+RFQI", "0.1,0.9"))],
    # the script passed +algo.loss_kwargs.tv_floor=zero; the floor is now the method key algo.<m>.tv_floor
    # (the loss refuses it twice), and its default is no longer the batch minimum the main runs used
    *[(f"pendulum_floor0_{m}", _paper_ablation(f"pendulum_floor0_{m}", label, [f"algo.{m}.tv_floor=zero"], (
        f"{label} with the TV floor m = 0 (was run_pendulum_tvfloor.sh <seed> {m}, "
        "as +algo.loss_kwargs.tv_floor=zero)"), seeds=(0,)))
      for m, label in (("rfqi", "RFQI"), ("mvr_rfqi", "MVR+RFQI"))],
    ("pendulum_fqi2000", _paper_ablation("pendulum_fqi2000", "FQI", ["algo.fqi.steps=2000", "algo.fqi.batch_size=100"], (
        "FQI at MVR+FQI's budget 2000 x 100 (was run_pendulum_fqi_matched.sh)"))),
    ("pendulum_mvrfqi5000", _paper_ablation("pendulum_mvrfqi5000", "MVR+FQI", [
        "algo.mvr_fqi.steps=5000", "algo.mvr_fqi.batch_size=500"], (
        "MVR+FQI at FQI's budget 5000 x 500 (was run_pendulum_mvr_fqi_matched.sh)"), seeds=(0,))),
    ("pendulum_ps100", _paper_ablation("pendulum_ps100", "MVR+RFQI,MVR+FQI,RFQI,FQI", ["eval.policy_samples=100"], (
        "100 instead of 10 candidate actions in the offline policies, evaluation only "
        "(was run_pendulum_policy_samples.sh)"), seeds=(0,))),
    ("pendulum_random_paper", _p("pendulum", "pendulum_random_paper", [
        "collector=random", "collector.budget=60", "eval.methods=[MVR+RFQI]"], (
        "uniform random queries instead of MVR at budget 60, paper settings, MVR+RFQI only "
        "(was run_pendulum_random_paper.sh)"), seeds=(0, 1))),
    # ---- the offline-chain study (one seed, on one shared store; was the study's run_study.sh) ----
    *[(f"chain_mvr_fqi_soft{tau}", _p("pendulum", f"chain_mvr_fqi_soft{tau}", [
        CHAIN_ARTEFACTS, "eval.plot=false", "eval.methods=[MVR+FQI]", "algo.target_update=soft", f"algo.tau={tau}"],
        f"offline-chain study: MVR+FQI 2000 x 100 with a Polyak target, tau {tau}", seeds=(0,)))
      for tau in ("0.005", "0.02", "0.05")],
    *[(f"chain_mvr_fqi_hard{m}", _p("pendulum", f"chain_mvr_fqi_hard{m}", [
        CHAIN_ARTEFACTS, "eval.plot=false", "eval.methods=[MVR+FQI]", "algo.target_update=hard",
        f"algo.target_update_period={m}"], f"offline-chain study: MVR+FQI 2000 x 100, hard target copy every {m} updates",
        seeds=(0,))) for m in (50, 200)],
    ("chain_mvr_fqi_5000x100_hard200", _p("pendulum", "chain_mvr_fqi_5000x100_hard200", [
        CHAIN_ARTEFACTS, "eval.plot=false", "eval.methods=[MVR+FQI]", "algo.mvr_fqi.steps=5000", *HARD200],
        "offline-chain study: MVR+FQI 5000 x 100, hard target copy every 200 updates", seeds=(0,))),
    ("chain_fqi_5000x100_algo.target_update-hard_algo.target_update_period-200", _p(
        "pendulum", "chain_fqi_5000x100_algo.target_update-hard_algo.target_update_period-200", [
            CHAIN_ARTEFACTS, "eval.plot=false", "eval.methods=[FQI]", "algo.fqi.batch_size=100", *HARD200],
        "offline-chain study: FQI 5000 x 100, hard target copy every 200 updates", seeds=(0,))),
    *[(f"chain_mvr_rfqi_rho{rho}_algo.target_update-hard_algo.target_update_period-200", _p(
        "pendulum", f"chain_mvr_rfqi_rho{rho}_algo.target_update-hard_algo.target_update_period-200", [
            CHAIN_ARTEFACTS, "eval.plot=false", "eval.methods=[MVR+RFQI]", f"algo.mvr_rfqi.rho={rho}", *HARD200],
        f"offline-chain study: MVR+RFQI 5000 x 100 at rho {rho} with the repaired target, hard copy every 200", seeds=(0,)))
      for rho in ("0.02", "0.05", "0.1")],
    ("chain_rfqi_rho0.9_algo.target_update-hard_algo.target_update_period-200", _p(
        "pendulum", "chain_rfqi_rho0.9_algo.target_update-hard_algo.target_update_period-200", [
            CHAIN_ARTEFACTS, "eval.plot=false", "eval.methods=[RFQI]", *HARD200],
        "offline-chain study: RFQI 2000 x 100 at rho 0.9, hard target copy every 200", seeds=(0,))),
    ("chain_defaults_soft", _p("pendulum", "chain_defaults_soft", [
        CHAIN_ARTEFACTS, "eval.plot=false", "eval.methods=[SAC,MVR+RFQI,MVR+FQI,RFQI,FQI]",
        "algo.target_update=soft", "algo.tau=0.005"],
        "offline-chain study: the paper's Pendulum rows rerun with the defaults chosen on 3 seeds (Polyak 0.005, "
        "angle features, closed-form TV target, floor over S), on the study's artefacts; merge with "
        "merge.py pendulum chain_defaults_soft --keep-old-as unrepaired")),
    # the study's goal, MVR+FQI within 10 % of FQI on Pendulum (not met: -581.7 against -143.1, seed 1 at -1198): the
    # chain's two model-data methods with every backup's V(s') projected onto [0, 1 / (1 - gamma)]
    ("chain_value_clip_pendulum", _p("pendulum", "chain_value_clip_pendulum", [
        CHAIN_ARTEFACTS, "eval.plot=false", "eval.methods=[MVR+RFQI,MVR+FQI]", "algo.target_update=soft",
        "algo.tau=0.005", "algo.mvr_fqi.value_clip=true", "algo.mvr_rfqi.value_clip=true",
        "algo.mvr_fqi.tag=value-clip", "algo.mvr_rfqi.tag=value-clip"],
        "offline-chain study: MVR+FQI 2000 x 100 and MVR+RFQI (rho 0.3) with value_clip (V(s') projected onto "
        "[0, 1 / (1 - gamma)] in every backup), on the study's artefacts; compare with chain_defaults_soft's rows")),
    # the same goal: at the appendix's 2000 updates with Polyak 0.005 the critic gets about N * tau = 10 target
    # refreshes, a 10-step horizon of gamma's 100 (final Q 8.5-8.9, the study's prediction); H-step backups
    # through f_hat's mean propagate H steps per refresh, and H = 10 makes 10 refreshes span 1 / (1 - gamma)
    ("chain_mvr_fqi_horizon_pendulum", _p("pendulum", "chain_mvr_fqi_horizon_pendulum", [
        CHAIN_ARTEFACTS, "eval.plot=false", "eval.methods=[MVR+FQI]", "algo.target_update=soft", "algo.tau=0.005",
        "algo.mvr_fqi.model_horizon=10", "algo.mvr_fqi.tag=horizon-10"],
        "offline-chain study: MVR+FQI 2000 x 100 with 10-step backups through f_hat's mean (model_horizon=10), on the "
        "study's artefacts; compare with chain_defaults_soft's MVR+FQI rows and FQI")),
    ("chain_mvr_rfqi_price", _p("pendulum", "chain_mvr_rfqi_price", [
        CHAIN_ARTEFACTS, "eval.plot=false", "eval.methods=[MVR+RFQI]", "algo.mvr_rfqi.radius_rule=price",
        "algo.mvr_rfqi.radius_grid=[0.02,0.05,0.1,0.3]"],
        "offline-chain study: MVR+RFQI 5000 x 100 at the radius the price-of-robustness rule chooses on f_hat "
        "(20 %; nominal = the same budget at rho -> 0), the repaired defaults, on the study's artefacts", seeds=(0,))),
    # the K-sample ablation without its two confounds: 10 decoded candidates per atom (the
    # default; pendulum_div used 3) and the non-robust control on the same K = 8 atoms, at beta 0 (atoms
    # from N(mu_n, sigma^2) only) and beta 3 (N(mu_n, sigma^2 + 9 sigma_n^2), the epistemic spread);
    # KL at pendulum_div's rho 0.3, 2000 x 100 for both methods, on the study's MVR models and behaviour SACs
    *[(f"chain_ksample_beta{b}", _p("pendulum", f"chain_ksample_beta{b}", [
        CHAIN_ARTEFACTS, "eval.plot=false", "eval.methods=[MVR+RFQI,MVR+FQI]", "algo.mvr_rfqi.k_samples=8",
        "algo.mvr_fqi.k_samples=8", "algo.mvr_rfqi.divergence=kl", "algo.mvr_rfqi.rho=0.3", "algo.mvr_rfqi.steps=2000",
        *([] if b == 0 else ["behavior.dataset.include_model_std=true", f"behavior.dataset.model_std_scale={b}"])],
        f"offline-chain study: K = 8-sample KL MVR+RFQI (rho 0.3) against the K-sample MVR+FQI control on the same atoms, "
        f"10 candidates per atom, atom spread beta = {b}", seeds=(0, 1)))
      for b in (0, 3)],
    # the single-sample control on the same K = 8 datasets: MVR+FQI with k_samples = 0 reads only
    # ("next", "observation") of each transition, which the dataset's mean-mode f_hat sets to mu_n(s, a), so the
    # beta 0 and beta 3 datasets give it the same trajectories (to float rounding; only the atoms differ). MVR+RFQI stays
    # enabled at K = 8 so that the dataset stage keeps k_samples = 8 (same dataset artefact; its offline and
    # evaluation stages are found in the shared store and not rerun)
    *[(f"chain_ksample_single_beta{b}", _p("pendulum", f"chain_ksample_single_beta{b}", [
        CHAIN_ARTEFACTS, "eval.plot=false", "eval.methods=[MVR+RFQI,MVR+FQI]", "algo.mvr_rfqi.k_samples=8",
        "algo.mvr_fqi.k_samples=0", "algo.mvr_rfqi.divergence=kl", "algo.mvr_rfqi.rho=0.3", "algo.mvr_rfqi.steps=2000",
        *([] if b == 0 else ["behavior.dataset.include_model_std=true", f"behavior.dataset.model_std_scale={b}"])],
        f"offline-chain study: the single-sample MVR+FQI control (k_samples 0) on the K = 8 datasets of chain_ksample_beta{b}, "
        f"beside its K-sample KL MVR+RFQI (shared store: not retrained)", seeds=(0, 1, 2)))
      for b in (0, 3)],
    ("chain_defaults_cartpole", _p("cartpole", "chain_defaults_cartpole", [
        "artefact_dir=outputs/chain_defaults_cartpole/seed_{seed}/artefacts", "eval.plot=false",
        "eval.methods=[MVR+RFQI,MVR+FQI,RFQI,FQI]"],
        "offline-chain study: the paper's Cartpole offline rows rerun with the repaired defaults (Polyak 0.005, angle "
        "features, closed-form TV target, floor over S); MPC is unchanged; merge with "
        "merge.py cartpole chain_defaults_cartpole --keep-old-as unrepaired")),
    # on Cartpole: MVR+RFQI at the radius the price rule chooses on f_hat, with the goal's
    # 10 % as the allowed price (no true-environment query chooses rho), on chain_defaults_cartpole's artefacts (MVR
    # models and datasets); compare with the fixed rho = 0.5 rows of chain_defaults_cartpole
    ("chain_mvr_rfqi_price_cartpole", _p("cartpole", "chain_mvr_rfqi_price_cartpole", [
        "artefact_dir=outputs/chain_defaults_cartpole/seed_{seed}/artefacts", "eval.plot=false",
        "eval.methods=[MVR+RFQI]", "algo.mvr_rfqi.radius_rule=price", "algo.mvr_rfqi.radius_grid=[0.1,0.2,0.3,0.5]",
        "algo.mvr_rfqi.price_fraction=0.1", "algo.mvr_rfqi.tag=price-0.1"],
        "offline-chain study on Cartpole: MVR+RFQI 5000 x 500 at the radius the price-of-robustness rule chooses "
        "on f_hat (10 % of the return at rho -> 0), the repaired defaults, on chain_defaults_cartpole's artefacts")),
    # left from the Cartpole rerun: MVR+FQI's Cartpole critic ended at Q = 218-422, above the valid 1 / (1 - gamma)
    # = 100; the same method with every backup's V(s') projected onto [0, 100], on chain_defaults_cartpole's artefacts
    ("chain_mvr_fqi_value_clip_cartpole", _p("cartpole", "chain_mvr_fqi_value_clip_cartpole", [
        "artefact_dir=outputs/chain_defaults_cartpole/seed_{seed}/artefacts", "eval.plot=false",
        "eval.methods=[MVR+FQI]", "algo.mvr_fqi.value_clip=true", "algo.mvr_fqi.tag=value-clip"],
        "offline-chain study: MVR+FQI 50000 x 100 with value_clip (V(s') projected onto [0, 1 / (1 - gamma)] in every "
        "backup), on chain_defaults_cartpole's artefacts; compare with its MVR+FQI rows")),
    # the robust twin of the preset above: MVR+RFQI 5000 x 500 with value_clip, at the radius the 10 % price
    # rule chose on f_hat per seed for the unclipped learner (chain_mvr_rfqi_price_cartpole: 0.3 / 0.2 / 0.3)
    ("chain_mvr_rfqi_value_clip_cartpole", _p("cartpole", "chain_mvr_rfqi_value_clip_cartpole", [
        "artefact_dir=outputs/chain_defaults_cartpole/seed_{seed}/artefacts", "eval.plot=false",
        "eval.methods=[MVR+RFQI]", "algo.mvr_rfqi.value_clip=true", "algo.mvr_rfqi.tag=value-clip-price-rho"],
        "offline-chain study: MVR+RFQI 5000 x 500 with value_clip, at the per-seed radius the price rule (10 %) chose on "
        "f_hat for the unclipped learner; compare with MVR+FQI [value-clip] and MVR+FQI",
        seed_overrides=((0, ("algo.mvr_rfqi.rho=0.3",)), (1, ("algo.mvr_rfqi.rho=0.2",)),
                        (2, ("algo.mvr_rfqi.rho=0.3",))))),
    # ---- robust planning on the learned model, at the paper's MVR budgets (60 / 150 / 2000) ----
    ("planners_pendulum", _p("pendulum", "planners_pendulum", [PLANNERS], "MVR+RFVI / MVR+FVI, Pendulum length")),
    ("planners_pendulum_action", _p("pendulum_action", "planners_pendulum_action", [PLANNERS],
                                    "MVR+RFVI / MVR+FVI, Pendulum random action")),
    ("planners_cartpole", _p("cartpole", "planners_cartpole", [PLANNERS], "MVR+RFVI / MVR+FVI, Cartpole")),
    ("planners_reacher", _p("reacher", "planners_reacher", [PLANNERS], "MVR+RFVI / MVR+FVI, Reacher")),
    # the actor-critic route (robust SAC on f_hat), on the MVR models of planners_<env>
    _actor_critic_preset("cartpole", "Cartpole"),
    _actor_critic_preset("reacher", "Reacher"),
    # the three radius rules side by side (no true-environment query chooses rho)
    ("rfvi_calibrated_pendulum", _p("pendulum", "rfvi_calibrated_pendulum", [
        "eval.methods=[MVR+RFVI]", "algo.mvr_rfvi.radius_rule=calibrated", "algo.mvr_rfvi.tag=calibrated"],
        "MVR+RFVI with the calibrated radius rule")),
    ("rfvi_price_pendulum", _p("pendulum", "rfvi_price_pendulum", [
        "eval.methods=[MVR+RFVI]", "algo.mvr_rfvi.radius_rule=price", "algo.mvr_rfvi.tag=price"],
        "MVR+RFVI with the price radius rule")),
    # "robust, or just a shorter horizon?": TV over S at rho = 0.3 against the nominal planner at
    # gamma (1 - rho) = 0.98 * 0.7, and the epistemic KL set (beta = 3) against both
    ("horizon_control_pendulum", _p("pendulum", "horizon_control_pendulum", [
        PLANNERS, "algo.mvr_rfvi.target=tv_s", "algo.mvr_rfvi.rho=0.3", "algo.mvr_rfvi.tag=tv_s-0.3",
        "algo.mvr_fvi.gamma=0.686", "algo.mvr_fvi.tag=gamma-0.686"],
        "TV over S at rho 0.3 against the nominal planner at gamma (1 - rho)")),
    # sets that are not a shorter horizon: action-robust (PR-MDP) and model-error (delta) targets,
    # at the fixed rho = 0.1 of the other fixed rows and by the price rule on f_hat
    *[_robust_set_preset(exp, target, rule) for exp in ("pendulum", "pendulum_action")
      for target in ("action", "delta") for rule in ("fixed", "price")],
    *[_robust_set_preset("cartpole", target, "fixed") for target in ("action", "delta")],
    # the delta set at rho = 0.5 (the price rule's choice on 2 of seeds 0-2), then on held-out seeds 3-9
    # beside the nominal planner
    _robust_set_preset("pendulum", "delta", "fixed", 0.5),
    _robust_set_preset("pendulum_action", "delta", "fixed", 0.5),
    # sensitivity of the delta set's gain to rho (seeds 0-9, against MVR+FVI of planners_pendulum and
    # delta05_heldout_pendulum)
    _robust_set_preset("pendulum", "delta", "fixed", 0.3, seeds=tuple(range(10))),
    _robust_set_preset("pendulum", "delta", "fixed", 0.5, name="delta05_heldout_pendulum",
                       methods="MVR+FVI,MVR+RFVI", seeds=(3, 4, 5, 6, 7, 8, 9)),
    _robust_set_preset("cartpole", "delta", "fixed", 0.5),  # Pendulum's radius carried over, not re-chosen
    *[_delta_actor_critic_preset(env) for env in ("reacher", "cartpole")],
    # the actuator-gain set: the action's effect scaled by the worst gain of {1, 1 +- rho},
    # at the delta set's rho 0.5 (carried over, not re-chosen) and by the price rule on f_hat
    *[_robust_set_preset(exp, "gain", rule, 0.5 if rule == "fixed" else 0.1) for exp in ("pendulum", "pendulum_action")
      for rule in ("fixed", "price")],
    _robust_set_preset("cartpole", "gain", "fixed", 0.5),
    # the random-action gain of gain-0.5 (+25 +- 12 on the grid, 3/3 seeds) on held-out seeds 3-9,
    # beside the nominal planner on the same GPs and episodes
    _robust_set_preset("pendulum_action", "gain", "fixed", 0.5, name="gain05_heldout_pendulum_action",
                       methods="MVR+FVI,MVR+RFVI", seeds=(3, 4, 5, 6, 7, 8, 9)),
    # the CEM route at a larger budget (20 steps x 200 candidates x 6 rounds, 20 elites: 24000 model
    # queries a step), chosen on seed 0's f_hat model returns (experiments/probes/cartpole_cem_budget.py)
    ("planners_cartpole_cem200", _p("cartpole", "planners_cartpole_cem200", [
        PLANNERS, "artefact_dir=outputs/planners_cartpole/seed_{seed}/artefacts",
        *[f"algo.{k}.{o}" for k in ("mvr_rfvi", "mvr_fvi") for o in (
            "cem.horizon=20", "cem.num_candidates=200", "cem.top_k=20", "cem.iterations=6", "tag=cem-200")]],
        "MVR+RFVI / MVR+FVI on Cartpole by CEM at 24000 model queries a step (the budget chosen on f_hat), tagged [cem-200]",
        needs="planners_cartpole")),
    # scenario CEM at the radius the price rule takes on f_hat (rho 0.1: model return within 20 % of the
    # non-scenario CEM's; 0.2 is not, experiments/probes/cartpole_cem_budget.py), with its paired control:
    # the same delta-0.1 planner and CEM budget (15 x 100 x 5, 10 elites) without scenarios
    *[(f"rfvi_delta_{name}_cartpole", _p("cartpole", f"rfvi_delta_{name}_cartpole", [
        "eval.methods=[MVR+RFVI]", "artefact_dir=outputs/planners_cartpole/seed_{seed}/artefacts",
        "algo.mvr_rfvi.target=delta", "algo.mvr_rfvi.radius_rule=fixed", "algo.mvr_rfvi.rho=0.1",
        "algo.mvr_rfvi.cem.num_candidates=100", "algo.mvr_rfvi.cem.top_k=10", *extra, f"algo.mvr_rfvi.tag=delta-0.1-{name}"],
        f"MVR+RFVI (delta 0.1) by CEM 15 x 100 x 5{doc}", needs="planners_cartpole"))
      for name, extra, doc in (("cem100", [], ", nominal rollouts (the control)"),
                               ("scenario01", ["algo.mvr_rfvi.cem.scenario_rho=0.1"], ", worst rollout over the delta set at rho 0.1"))],
    # the nominal actor-critic on Reacher with 4x the updates (does the route's -6.1 at nominal move
    # with training on f_hat alone?), seed 0 first
    ("planners_reacher_ac40k", _p("reacher", "planners_reacher_ac40k", [
        "eval.methods=[MVR+FVI]", "artefact_dir=outputs/planners_reacher/seed_{seed}/artefacts",
        "algo.mvr_fvi.route=actor_critic", "algo.mvr_fvi.actor_critic.updates=40000", "algo.mvr_fvi.tag=actor-critic-40k"],
        "MVR+FVI on Reacher by the actor-critic route with 4 x 10^4 updates, tagged [actor-critic-40k]",
        needs="planners_reacher", seeds=(0,))),
    # Cartpole's actor-critic with 4x the updates (the Reacher lesson), K = 4 atoms, lean maths, the
    # 3 seeds in one stacked sweep; and its robust twin with the epistemic KL
    # set at Pendulum's beta 3, rho 0.3 (carried over, not re-chosen)
    _cartpole_ac40k_preset("planners_cartpole_ac40k", "mvr_fvi", ["algo.mvr_fvi.tag=actor-critic-40k"],
                           "MVR+FVI on Cartpole by the actor-critic route, 4 x 10^4 updates, K = 4, lean, seeds "
                           "stacked; tagged [actor-critic-40k]"),
    _cartpole_ac40k_preset("rfvi_epistemic_cartpole_ac40k", "mvr_rfvi", [
        "algo.mvr_rfvi.epistemic_beta=3.0", "algo.mvr_rfvi.rho=0.3", "algo.mvr_rfvi.tag=actor-critic-40k-epistemic-kl-0.3"],
        "MVR+RFVI on Cartpole by the actor-critic route, 4 x 10^4 updates, the epistemic KL set (beta 3, "
        "rho 0.3), K = 4, lean, seeds stacked: the robust twin of planners_cartpole_ac40k"),
    # "robust, or just a shorter horizon?" for that twin: the nominal target at the discount its
    # critics imply on f_hat, 1 - (1 - 0.95) * 9.54 / 4.28 = 0.89 (mean final critic targets of the
    # nominal / epistemic fits over the 3 seeds; no true-environment query picks it)
    _cartpole_ac40k_preset("horizon_control_cartpole_ac40k", "mvr_fvi", [
        "algo.mvr_fvi.gamma=0.89", "algo.mvr_fvi.tag=actor-critic-40k-gamma-0.89"],
        "MVR+FVI on Cartpole by the actor-critic route at gamma 0.89, the discount the epistemic twin's "
        "critics imply: the shorter-horizon control of rfvi_epistemic_cartpole_ac40k"),
    # the actuator-gain set (the action's effect scaled by the worst of {1, 1 +- rho}) at the delta
    # set's rho 0.5 from Pendulum (carried over, not re-chosen), same route and budget (its 3 atoms
    # are the gains, so no K)
    _cartpole_ac40k_preset("rfvi_gain05_cartpole_ac40k", "mvr_rfvi", [
        "algo.mvr_rfvi.target=gain", "algo.mvr_rfvi.rho=0.5", "algo.mvr_rfvi.tag=actor-critic-40k-gain-0.5"],
        "MVR+RFVI on Cartpole by the actor-critic route, 4 x 10^4 updates, the actuator-gain set at rho 0.5, "
        "lean, seeds stacked", k=None),
    # radius sensitivity (not a choice): the gain set at rho 0.75, the radius the price rule chose on f_hat
    # for seed 1 of rfvi_gain_price_cartpole_ac40k (seed 0 chose 0.5), on all 3 seeds
    _cartpole_ac40k_preset("rfvi_gain075_cartpole_ac40k", "mvr_rfvi", [
        "algo.mvr_rfvi.target=gain", "algo.mvr_rfvi.rho=0.75", "algo.mvr_rfvi.tag=actor-critic-40k-gain-0.75"],
        "MVR+RFVI on Cartpole by the actor-critic route, 4 x 10^4 updates, the actuator-gain set at rho 0.75 "
        "(gains 0.25 / 1 / 1.75), lean, seeds stacked: the radius sensitivity beside gain-0.5", k=None),
    # an adaptive policy over the gain set (beyond the robust MDP): each model episode holds one gain
    # c ~ U[0, 2] (rho 1: from a dead actuator to double, the whole set, fixed a priori), and the
    # networks see the last action and state change, so the policy can infer the gain and act for it
    _cartpole_ac40k_preset("rfvi_gain_dr_cartpole_ac40k", "mvr_rfvi", [],
        "MVR+RFVI on Cartpole as experiment=cartpole's default: the actor-critic route, 4 x 10^4 lean updates, "
        "seeds stacked, an adaptive policy (last action and state change as input) trained on episodes of gains "
        "drawn from [0, 2] (formerly tagged [actor-critic-40k-gain-dr-history])", k=None, default_route=True),
    # its control without the history input (the same gain draws, a Markov policy): what the memory buys
    _cartpole_ac40k_preset("rfvi_gain_dr_markov_cartpole_ac40k", "mvr_rfvi", [
        "algo.mvr_rfvi.target=gain", "algo.mvr_rfvi.rho=1.0",
        "algo.mvr_rfvi.actor_critic.gain_randomization=true", "algo.mvr_rfvi.tag=actor-critic-40k-gain-dr"],
        "the control of rfvi_gain_dr_cartpole_ac40k without the history input (a Markov policy on the same "
        "episodes of gains drawn from [0, 2])", k=None),
    # and the history input without the gain draws (the nominal target on nominal episodes): the
    # other corner of {Markov, history} x {nominal, gain draws}
    _cartpole_ac40k_preset("history_cartpole_ac40k", "mvr_fvi", [],
        "MVR+FVI on Cartpole as experiment=cartpole's default: the actor-critic route, 4 x 10^4 lean updates, "
        "K = 4, seeds stacked, with the history input (last action and state change) on nominal episodes "
        "(formerly tagged [actor-critic-40k-history])", default_route=True),
    # the gain radius by the price rule on f_hat instead of carried over (the default 20 %; candidates
    # stacked within each run with the lean maths; no true-environment query chooses rho)
    ("rfvi_gain_price_cartpole_ac40k", _p("cartpole", "rfvi_gain_price_cartpole_ac40k", [
        "eval.methods=[MVR+RFVI]", "artefact_dir=outputs/planners_cartpole/seed_{seed}/artefacts",
        "algo.mvr_rfvi.route=actor_critic", "algo.mvr_rfvi.actor_critic.updates=40000",
        "algo.mvr_rfvi.actor_critic.update_impl=lean", "algo.mvr_rfvi.target=gain", "algo.mvr_rfvi.radius_rule=price",
        "algo.mvr_rfvi.radius_grid=[0.25,0.5,0.75]", "algo.mvr_rfvi.tag=actor-critic-40k-gain-price", "eval.plot=false"],
        "MVR+RFVI on Cartpole by the actor-critic route, 4 x 10^4 lean updates, the actuator-gain set at the "
        "radius the price rule chooses on f_hat from {0.25, 0.5, 0.75} (20 %)", needs="planners_cartpole")),
    ("rfvi_delta05_reacher_ac40k", _p("reacher", "rfvi_delta05_reacher_ac40k", [
        "eval.methods=[MVR+RFVI]", "artefact_dir=outputs/planners_reacher/seed_{seed}/artefacts",
        "algo.mvr_rfvi.route=actor_critic", "algo.mvr_rfvi.actor_critic.updates=40000", "algo.mvr_rfvi.target=delta",
        "algo.mvr_rfvi.rho=0.5", "algo.mvr_rfvi.tag=actor-critic-40k-delta-0.5"],
        "MVR+RFVI on Reacher by the actor-critic route with 4 x 10^4 updates and the delta set at Pendulum's "
        "rho 0.5 (carried over, not re-chosen): the robust twin of planners_reacher_ac40k", needs="planners_reacher")),
    ("rfvi_gain05_reacher_ac40k", _p("reacher", "rfvi_gain05_reacher_ac40k", [
        "eval.methods=[MVR+RFVI]", "artefact_dir=outputs/planners_reacher/seed_{seed}/artefacts",
        "algo.mvr_rfvi.route=actor_critic", "algo.mvr_rfvi.actor_critic.updates=40000", "algo.mvr_rfvi.target=gain",
        "algo.mvr_rfvi.rho=0.5", "algo.mvr_rfvi.actor_critic.update_impl=lean",
        "algo.mvr_rfvi.tag=actor-critic-40k-gain-0.5", "eval.plot=false", FORMER_STACKING],
        "MVR+RFVI on Reacher by the actor-critic route, 4 x 10^4 lean updates, the actuator-gain set at rho 0.5 "
        "(Cartpole's, carried over, not re-chosen), seeds stacked: does a gentler policy stop the flailing "
        "under stiffness?", needs="planners_reacher", stacked=True)),
    # the adaptive policy over the gain set on Reacher (as rfvi_gain_dr_cartpole_ac40k): can a policy
    # that sees its last action and state change learn to stop pushing where pushing does not move the arm?
    ("rfvi_gain_dr_reacher_ac40k", _p("reacher", "rfvi_gain_dr_reacher_ac40k", [
        "eval.methods=[MVR+RFVI]", "artefact_dir=outputs/planners_reacher/seed_{seed}/artefacts", "eval.plot=false", FORMER_STACKING],
        "MVR+RFVI on Reacher as experiment=reacher's default: the actor-critic route, 4 x 10^4 lean updates, seeds "
        "stacked, an adaptive policy (last action and state change as input) trained on episodes of gains drawn "
        "from [0, 2] (formerly tagged [actor-critic-40k-gain-dr-history])",
        needs="planners_reacher", stacked=True, default_route=True)),
    ("rfvi_gain_dr_markov_reacher_ac40k", _p("reacher", "rfvi_gain_dr_markov_reacher_ac40k", [
        "eval.methods=[MVR+RFVI]", "artefact_dir=outputs/planners_reacher/seed_{seed}/artefacts",
        "algo.mvr_rfvi.route=actor_critic", "algo.mvr_rfvi.actor_critic.updates=40000", "algo.mvr_rfvi.target=gain",
        "algo.mvr_rfvi.rho=1.0", "algo.mvr_rfvi.actor_critic.update_impl=lean",
        "algo.mvr_rfvi.actor_critic.gain_randomization=true", "algo.mvr_rfvi.tag=actor-critic-40k-gain-dr",
        "eval.plot=false", FORMER_STACKING],
        "the control of rfvi_gain_dr_reacher_ac40k without the history input (a Markov policy on the same "
        "episodes of gains drawn from [0, 2])", needs="planners_reacher", stacked=True)),
    ("history_reacher_ac40k", _p("reacher", "history_reacher_ac40k", [
        "eval.methods=[MVR+FVI]", "artefact_dir=outputs/planners_reacher/seed_{seed}/artefacts", "eval.plot=false", FORMER_STACKING],
        "MVR+FVI on Reacher as experiment=reacher's default: the actor-critic route, 4 x 10^4 lean updates, seeds "
        "stacked, with the history input (last action and state change) on nominal episodes (formerly tagged "
        "[actor-critic-40k-history])", needs="planners_reacher", stacked=True, default_route=True)),
    # robust (scenario) CEM: the delta-0.5 planner's V as terminal value, and every candidate sequence
    # scored by its worst rollout over the delta set at the same rho (the rollouts, not only V, are robust)
    ("rfvi_delta05_scenario_cartpole", _p("cartpole", "rfvi_delta05_scenario_cartpole", [
        "eval.methods=[MVR+RFVI]", "algo.mvr_rfvi.target=delta", "algo.mvr_rfvi.radius_rule=fixed",
        "algo.mvr_rfvi.rho=0.5", "algo.mvr_rfvi.cem.scenario_rho=0.5", "algo.mvr_rfvi.tag=delta-0.5-scenario"],
        "MVR+RFVI by scenario CEM: worst rollout over the delta set at rho 0.5 (Pendulum's radius, carried over)")),
    ("epistemic_kl_pendulum", _p("pendulum", "epistemic_kl_pendulum", [
        "eval.methods=[MVR+RFVI]", "algo.mvr_rfvi.epistemic_beta=3.0", "algo.mvr_rfvi.rho=0.3",
        "algo.mvr_rfvi.tag=epistemic-kl-0.3"], "MVR+RFVI with the epistemic KL set (beta 3, rho 0.3)")),
]
#: preset name -> :class:`Preset`
PRESETS: dict[str, Preset] = dict(_PRESETS)
assert len(PRESETS) == len(_PRESETS), "duplicate preset names"


def run_dir(preset: Preset, seed: int) -> Path:
    """``outputs/<name>/seed_<seed>`` (the runner's layout; a multirun writes one dir per sweep point)."""
    return Path("outputs") / preset.name / f"seed_{seed}"


def command(preset: Preset, seed: int, threads: int, extra: list[str] = ()) -> list[str]:
    """The ``python -m torchrl_dr.run`` command line of one seed of ``preset``."""
    subst = [o.replace("{seed}", str(seed)) for o in (*preset.overrides_for(seed), *extra)]
    return [sys.executable, "-m", "torchrl_dr.run", *(["-m"] if preset.multirun else []),
            f"experiment={preset.experiment}", f"name={preset.name}", f"seed={seed}",
            f"num_threads={threads}", "progress=false", *subst]


def stacked_command(preset: Preset, seeds: list[int], threads: int, extra: list[str] = ()) -> list[str]:
    """The one ``python -m torchrl_dr.run -m ... stack=[seed]`` command of a stacked preset's seeds."""
    subst = [o.replace("{seed}", "${seed}") for o in (*preset.overrides, *extra)]
    return [sys.executable, "-m", "torchrl_dr.run", "-m", f"experiment={preset.experiment}", f"name={preset.name}",
            "seed=" + ",".join(str(s) for s in seeds), "stack=[seed]", f"num_threads={threads}", "progress=false",
            f"hydra.sweep.dir=outputs/{preset.name}", "hydra.sweep.subdir=seed_${seed}", *subst]


#: the hydra ``eval`` group of each experiment's released-code protocol (``--protocol released``).
RELEASED_EVAL: dict[str, str] = {"pendulum": "pendulum_released", "pendulum_action": "pendulum_action_released",
                                 "cartpole": "cartpole_released", "reacher": "reacher_released"}


def artefact_store(preset: Preset, seed: int) -> Path:
    """The artefact directory ``preset`` uses for ``seed``: its ``artefact_dir`` override, else the run's own."""
    given = [o.split("=", 1)[1] for o in preset.overrides_for(seed) if o.startswith("artefact_dir=")]
    return Path(given[-1].replace("{seed}", str(seed))) if given else run_dir(preset, seed) / "artefacts"


def released(preset: Preset) -> Preset:
    """``preset`` evaluated under the authors' released protocol, on its own training artefacts.

    The run is ``<name>_released``; its overrides are the preset's plus ``eval=<experiment>_released``
    and, where the preset trains into its run directory, ``artefact_dir`` pointing there. Every
    training stage is then found finished: only the evaluation (and the report) runs.

    Raises:
        SystemExit: the experiment has no released protocol, or the preset is a multirun without
            an ``artefact_dir`` (its run directories are hydra's sweep points).
    """
    if preset.experiment not in RELEASED_EVAL:
        raise SystemExit(f"preset {preset.name!r}: experiment {preset.experiment!r} has no released protocol; "
                         f"expected one of {sorted(RELEASED_EVAL)}")
    own = not any(o.startswith("artefact_dir=") for o in preset.overrides)
    if own and preset.multirun:
        raise SystemExit(f"preset {preset.name!r} is a multirun without artefact_dir: its artefacts live in hydra's "
                         "sweep directories; rerun it with an artefact_dir first")
    extra = [f"eval={RELEASED_EVAL[preset.experiment]}"]
    if own:
        extra.append(f"artefact_dir=outputs/{preset.name}/seed_{{seed}}/artefacts")
    return Preset(preset.experiment, f"{preset.name}_released", (*preset.overrides, *extra),
                  f"{preset.doc} [released-code protocol]", preset.seeds, preset.threads, preset.name, preset.multirun,
                  preset.stacked, preset.seed_overrides)


def missing_input(preset: Preset, seed: int) -> str | None:
    """Why ``preset`` cannot run for ``seed`` (its ``needs`` artefacts are absent), or None."""
    if preset.needs is None:
        return None
    if preset.needs == preset.name.removesuffix("_released") and any(o.startswith("artefact_dir=") for o in preset.overrides):
        store = artefact_store(preset, seed)  # a protocol rerun: the store its training run wrote
    else:
        store = run_dir(PRESETS[preset.needs] if preset.needs in PRESETS else Preset("", preset.needs), seed) / "artefacts"
    if store.is_dir():
        return None
    return (f"preset {preset.name!r} trains on the artefacts of {preset.needs!r}, and {store} does not exist: "
            f"run `python experiments/launch.py {preset.needs} --seeds {seed}` first")


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    extra: list[str] = []
    if "--" in argv:
        i = argv.index("--")
        argv, extra = argv[:i], argv[i + 1:]
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("preset", nargs="?", choices=sorted(PRESETS), metavar="preset")
    p.add_argument("--seeds", type=int, nargs="+", default=None, help="default: the preset's seeds")
    p.add_argument("--threads", type=int, default=None, help="default: the preset's threads (usually 1)")
    p.add_argument("--dry-run", action="store_true", help="print the commands only")
    p.add_argument("--list", action="store_true", help="list the presets")
    p.add_argument("--status", action="store_true",
                   help="print where each stage of each seed's run stands in its artefact store (nothing runs)")
    p.add_argument("--protocol", choices=["paper_text", "released"], default="paper_text",
                   help="released: evaluate the preset's finished training artefacts under the authors' released "
                        "protocol (eval=<experiment>_released) as run <name>_released; only the evaluation runs")
    args = p.parse_args(argv)
    if args.list or args.preset is None:
        for name, pr in sorted(PRESETS.items()):
            needs = f" [needs {pr.needs}]" if pr.needs else ""
            per_seed = "".join(f"\n    seed {s}: {' '.join(o)}" for s, o in pr.seed_overrides)
            print(f"{name}: {pr.doc}{needs}\n    experiment={pr.experiment} name={pr.name} "
                  f"seeds={list(pr.seeds)}{' -m' if pr.multirun else ''} {' '.join(pr.overrides)}{per_seed}")
        return
    preset = PRESETS[args.preset]
    if args.protocol == "released":
        preset = released(preset)
    threads = preset.threads if args.threads is None else args.threads
    if threads < 1:
        raise SystemExit(f"--threads must be >= 1, got {threads}")
    seeds = list(preset.seeds) if args.seeds is None else args.seeds
    for seed in seeds:
        preset.overrides_for(seed)  # a seed the preset has no per-seed settings for is refused up front
    if args.status:
        for seed in seeds:
            print(status(preset, seed, threads, extra), flush=True)
        return
    if not args.dry_run:
        problems = [m for m in (missing_input(preset, s) for s in seeds) if m]
        if problems:
            raise SystemExit("\n".join(problems))
    env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
    cmds = ([stacked_command(preset, seeds, threads, extra)] if preset.stacked else
            [command(preset, seed, threads, extra) for seed in seeds])
    for cmd in cmds:
        print(shlex.join(cmd), flush=True)  # quoted: ${seed} and brackets survive a copy into a shell
        if not args.dry_run:
            run_child(cmd, env)


def status(preset: Preset, seed: int, threads: int = 1, extra: list[str] = ()) -> str:
    """Where each stage of ``preset``'s run for ``seed`` stands (:mod:`torchrl_dr.pipeline.status`),
    as a titled table; the run's evaluation is done once its ``results.csv`` is written.

    Raises:
        SystemExit: the preset is a multirun or stacked (its runs' keys are not one run's plans).
    """
    if preset.multirun or preset.stacked:
        raise SystemExit(f"--status reads the plans of one run per seed; preset {preset.name!r} is "
                         f"{'a multirun' if preset.multirun else 'stacked'}: expected a preset of single runs")
    from hydra import compose, initialize_config_module

    from torchrl_dr.pipeline.status import format_status, run_status

    overrides = command(preset, seed, threads, extra)[3:]  # after "python -m torchrl_dr.run"
    with initialize_config_module(config_module="torchrl_dr.conf", version_base="1.3"):
        cfg = compose(config_name="config", overrides=overrides)
    where = run_dir(preset, seed)
    evaluated = (where / "results.csv").is_file()
    return (f"{preset.name} seed {seed} (store {artefact_store(preset, seed)}):\n{format_status(run_status(cfg, where))}\n"
            f"evaluation: {'done' if evaluated else 'not done'} ({where / 'results.csv'})")


#: the signals a launcher passes on to the run it started (SIGINT reaches the run from a terminal
#: by itself: a terminal signals the whole process group)
FORWARDED = (signal.SIGTERM, signal.SIGHUP)


def run_child(cmd: list[str], env: dict[str, str] | None = None) -> None:
    """Runs ``cmd`` and waits for it, passing SIGTERM / SIGHUP on to it: killing the launcher
    (``kill <pid>``, the end of a lease) stops the run it started instead of leaving it running
    without its launcher; the run resumes from its checkpoints when relaunched.

    Raises:
        subprocess.CalledProcessError: the run exited with a non-zero status (a run stopped by a
            forwarded signal included).
    """
    child = subprocess.Popen(cmd, env=env)
    previous = {sig: signal.getsignal(sig) for sig in FORWARDED}

    def forward(signum: int, _frame: object) -> None:
        child.send_signal(signum)

    try:
        if threading.current_thread() is threading.main_thread():  # handlers live in the main thread
            for sig in FORWARDED:
                signal.signal(sig, forward)
        returncode = child.wait()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if child.poll() is None:  # the launcher itself is stopping (an exception while waiting)
            child.terminate()
            child.wait()
    if returncode != 0:
        raise subprocess.CalledProcessError(returncode, cmd)


if __name__ == "__main__":
    main()
