"""Stacked hydra sweeps: ``python -m torchrl_dr.run -m experiment=smoke seed=0,1,2 stack=[seed]``.

The sweeper (:class:`hydra_plugins.torchrl_dr_sweeper.StackedSweeper`, its logic in
:class:`StackedSweepMixin`) is hydra's basic sweeper (the cartesian product of the swept values)
plus one step: when the config's ``stack`` names keys (:data:`torchrl_dr.config.STACKABLE_KEYS`:
``seed``, ``algo.gamma``, ``algo.<method>.rho``), the jobs that differ only in those keys are
merged into one job, which runs its S runs together (:func:`torchrl_dr.pipeline.runner.run_group`:
the stackable stages of the kinds ``stack_stages`` names are stacked, every other stage runs per run). Each
run still writes the directory the plain multirun would give it (``hydra.sweep.dir`` /
``hydra.sweep.subdir`` of that run, ``.hydra/`` included), so the outputs of a stacked sweep
are laid out as those of the plain one. Keys not named in ``stack`` give separate jobs, as
before; a ``stack`` entry that is not stackable, or a ``stack_stages`` entry that is not a
stage of :data:`torchrl_dr.config.STACK_STAGES`, fails before any job starts. Without
``stack`` the sweeper is hydra's basic sweeper, unchanged.

It is a hydra plugin (``hydra_plugins.torchrl_dr_sweeper``, shipped in the wheel), registered
as ``hydra/sweeper: stacked`` and the default of ``conf/config.yaml``. The merged
job learns its runs from ``hydra.sweeper.group`` (set by the sweeper, not by users: the runs'
overrides of the stacked keys and their directories, JSON in urlsafe base64 so no override
grammar applies to it).

This module imports only hydra and omegaconf at the top (hydra imports every plugin module of
every hydra app in the environment).
"""

from __future__ import annotations

import base64
import copy
import json
import logging
import os
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.utils import JobReturn
from omegaconf import DictConfig, OmegaConf, open_dict

__all__ = ["StackedSweepMixin", "StackedSweeperConf", "register_sweeper_config", "encode_group", "decode_group",
           "group_members", "run_group_job"]

log = logging.getLogger(__name__)

#: ``_target_`` of the sweeper: hydra instantiates plugins from the ``hydra_plugins`` package only.
TARGET = "hydra_plugins.torchrl_dr_sweeper.StackedSweeper"


@dataclass
class StackedSweeperConf:
    """Config of ``hydra/sweeper: stacked`` (hydra's ``BasicSweeperConf`` plus ``group``).

    Attributes:
        max_batch_size: jobs launched per batch (None: all), as the basic sweeper.
        params: sweep parameters from the config, as the basic sweeper.
        group: set by the sweeper on a merged job (its runs); empty on every other job.
    """

    _target_: str = TARGET
    max_batch_size: Optional[int] = None
    params: Optional[Dict[str, str]] = None
    group: str = ""


def register_sweeper_config() -> None:
    """Stores :class:`StackedSweeperConf` in hydra's ``ConfigStore`` as ``hydra/sweeper/stacked``.

    Called by the plugin module (``hydra_plugins.torchrl_dr_sweeper``, which hydra imports on
    start) and by :mod:`torchrl_dr.conf`, so the default sweeper of ``conf/config.yaml``
    is known wherever the schemas are.
    """
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(group="hydra/sweeper", name="stacked", node=StackedSweeperConf,
                                 provider="torchrl_dr")


def _key(override: str) -> str:
    return override.split("=", 1)[0].lstrip("+~")


def encode_group(members: Sequence[Dict[str, Any]]) -> str:
    """The inverse of :func:`decode_group`: the runs of a merged job as one URL-safe override value."""
    return base64.urlsafe_b64encode(json.dumps(list(members), sort_keys=True).encode()).decode().rstrip("=")


def decode_group(text: str) -> List[Dict[str, Any]]:
    """The runs of a merged job: ``[{"set": [overrides of the stacked keys], "dir": ..., "task": [...]}]``."""
    pad = "=" * (-len(text) % 4)
    return json.loads(base64.urlsafe_b64decode(text + pad).decode())


class StackedSweepMixin:
    """What :class:`hydra_plugins.torchrl_dr_sweeper.StackedSweeper` adds to hydra's
    ``BasicSweeper``: the jobs differing only in ``stack`` keys are merged (module docstring).

    (Hydra instantiates plugin classes defined in the ``hydra_plugins`` package only, so the
    sweeper class itself lives there: ``class StackedSweeper(StackedSweepMixin, BasicSweeper)``.)
    """

    def __init__(self, max_batch_size: Optional[int] = None, params: Optional[Dict[str, str]] = None,
                 group: str = "") -> None:
        super().__init__(max_batch_size=max_batch_size, params=params)

    def _stack_keys(self, overrides: Sequence[Any]) -> List[str]:
        from torchrl_dr.config import DEFAULT_STACK_STAGES, validate_stack, validate_stack_stages

        # a bad stage name fails here, before any job starts
        validate_stack_stages(OmegaConf.select(self.config, "stack_stages", default=list(DEFAULT_STACK_STAGES)))
        for o in overrides:
            if o.get_key_element().lstrip("+~") == "stack" and o.is_sweep_override():
                raise ValueError(f"stack cannot be swept ({o.input_line}): it says how the sweep runs, "
                                 "not what a run computes")
        return validate_stack(OmegaConf.select(self.config, "stack", default=[]) or [])

    def sweep(self, arguments: List[str]) -> Any:
        assert self.config is not None and self.launcher is not None and self.hydra_context is not None
        params_conf = self._parse_config()
        params_conf.extend(arguments)
        parser = OverridesParser.create(config_loader=self.hydra_context.config_loader)
        overrides = parser.parse_overrides(params_conf)
        keys = self._stack_keys(overrides)
        if not keys:
            return super().sweep(arguments)
        jobs = self.split_arguments(overrides, None)[0]
        merged = self.merge_jobs(jobs, keys)
        log.info(f"stack={keys}: {len(jobs)} runs in {len(merged)} job(s)")
        batch_size = self.max_batch_size or len(merged)
        self.overrides = [merged[i:i + batch_size] for i in range(0, len(merged), batch_size)]
        returns: List[Sequence[JobReturn]] = []
        sweep_dir = Path(self.config.hydra.sweep.dir)
        sweep_dir.mkdir(parents=True, exist_ok=True)
        OmegaConf.save(self.config, sweep_dir / "multirun.yaml")
        initial_job_idx = 0
        while not self.is_done():
            batch = self.get_job_batch()
            tic = time.perf_counter()
            self.validate_batch_is_legal(batch)
            log.debug(f"Validated configs of {len(batch)} jobs in {time.perf_counter() - tic:0.2f} seconds")
            results = self.launcher.launch(batch, initial_job_idx=initial_job_idx)
            for r in results:
                _ = r.return_value  # raises when a job failed
            initial_job_idx += len(batch)
            returns.append(results)
        return returns

    def merge_jobs(self, jobs: Sequence[Sequence[str]], keys: Sequence[str]) -> List[List[str]]:
        """One job per set of jobs equal but for the ``keys``; a merged job carries its runs in
        ``hydra.sweeper.group`` (each run's stacked overrides, directory and task overrides)."""
        groups: "OrderedDict[tuple, list]" = OrderedDict()
        for idx, job in enumerate(jobs):
            fixed = tuple(o for o in job if _key(o) not in keys)
            groups.setdefault(fixed, []).append((idx, list(job)))
        merged = []
        for members in groups.values():
            if len(members) == 1:
                merged.append(members[0][1])
                continue
            runs = []
            for idx, job in members:
                cfg = self.hydra_context.config_loader.load_sweep_config(self.config, list(job))
                with open_dict(cfg):
                    cfg.hydra.job.num = idx  # what the plain multirun's launcher would set
                out = os.path.join(str(cfg.hydra.sweep.dir), str(cfg.hydra.sweep.subdir))
                runs.append({"set": [o for o in job if _key(o) in keys], "dir": os.path.abspath(out),
                             "task": list(OmegaConf.to_container(cfg.hydra.overrides.task))})
            merged.append(members[0][1] + [f"hydra.sweeper.group={encode_group(runs)}"])
        return merged


def group_members(cfg: DictConfig, members: Sequence[Dict[str, Any]]) -> List[DictConfig]:
    """The root config of each run of a merged job: ``cfg`` with the run's stacked overrides
    applied and ``stack`` cleared (each run is then a plain run of the pipeline)."""
    parser = OverridesParser.create()
    out = []
    for m in members:
        c = copy.deepcopy(cfg)
        for text in m["set"]:
            o = parser.parse_override(text)
            OmegaConf.update(c, o.key_or_group.lstrip("+~"), o.value(), merge=False)
        c.stack = []
        out.append(c)
    return out


def run_group_job(cfg: DictConfig, hydra_cfg: DictConfig) -> List[Dict[str, Any]]:
    """Runs a merged job (``hydra.sweeper.group`` set): each run in its own directory, with the
    ``.hydra/`` files hydra writes for a job (for the runs other than the job's own directory)."""
    from torchrl_dr.pipeline.runner import run_group

    members = decode_group(str(hydra_cfg.sweeper.group))
    cfgs = group_members(cfg, members)
    own = os.path.abspath(str(hydra_cfg.runtime.output_dir))
    for m, c in zip(members, cfgs):
        if os.path.abspath(m["dir"]) == own:
            continue
        meta = Path(m["dir"]) / str(hydra_cfg.output_subdir or ".hydra")
        meta.mkdir(parents=True, exist_ok=True)
        OmegaConf.save(c, meta / "config.yaml")
        OmegaConf.save(OmegaConf.create(m["task"]), meta / "overrides.yaml")
        hc = copy.deepcopy(hydra_cfg)
        OmegaConf.set_readonly(hc, False)
        with open_dict(hc):
            hc.runtime.output_dir = m["dir"]
            hc.overrides.task = m["task"]
            hc.sweeper.group = ""
        OmegaConf.save(OmegaConf.create({"hydra": OmegaConf.to_container(hc)}), meta / "hydra.yaml")
        log_file = Path(own) / f"{hydra_cfg.job.name}.log"
        if log_file.exists():  # hydra's job log lives in the merged job's directory
            (Path(m["dir"]) / log_file.name).write_text(f"run of the stacked job logged in {log_file}\n")
    log.info(f"stacked job: {len(cfgs)} runs: {[m['set'] for m in members]}")
    return run_group(cfgs, [m["dir"] for m in members])
