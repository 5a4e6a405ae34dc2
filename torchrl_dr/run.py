"""Hydra entry point of the paper's experiments: ``python -m torchrl_dr.run experiment=<name>``.

Experiments (``torchrl_dr/conf/experiment/``, shipped in the package): ``default`` (a small Pendulum pipeline, what runs with no
arguments), ``smoke`` (every stage, tiny budgets), ``pendulum`` (length perturbation, Figure 1),
``pendulum_action`` (random-action perturbation), ``cartpole`` (force and gravity), ``reacher``
(stiffness with springref 50 and 100). Any key can be overridden (``seed=3``,
``algo.mvr_rfqi.rho=0.5``) and any simulator knob swept at evaluation
(``+eval.perturbations.mass={knob: m, values: [0, 0.5, 1]}``). The config schema is
:class:`torchrl_dr.config.Config`: unknown keys and wrong types fail before any work starts, and
:func:`torchrl_dr.config.validate` rejects invalid choices and ranges.

Outputs go to ``outputs/<name>/seed_<seed>/`` (``results.csv``, ``report.md``, plots,
``timings.json``); rerunning the same command skips finished stages. Sweeps: ``-m`` (multirun),
see the README; ``-m seed=0,1,2 stack=[seed]`` runs the three seeds as one job with their
offline FQI / RFQI-TV stages stacked (:mod:`torchrl_dr.sweeps`).

A refused config (an unknown key, a value of the wrong type, an override that does not parse, a
value :func:`~torchrl_dr.config.validate` rejects, an artefact directory that cannot be written)
is reported as one line naming the key (:func:`config_error_line`), on stderr, with exit status 2,
before any work; ``HYDRA_FULL_ERROR=1`` shows the full traceback instead. Other errors are reported
as hydra reports them.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from hydra.errors import HydraException, OverrideParseException
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

import torchrl_dr.conf  # noqa: F401  (registers the structured schemas)
from torchrl_dr.config import validate


class ConfigError(ValueError):
    """A config refused before any work; its message is one line that names the key."""


def _one_line(text: str) -> str:
    return " ".join(part.strip() for part in str(text).splitlines() if part.strip())


def config_error_line(err: BaseException) -> str | None:
    """The one line the CLI prints for a refused config, or None when ``err`` is not a config error.

    Config errors: hydra's composition errors (an unknown key, a value of the wrong type, an
    override that does not parse; the OmegaConf error they wrap names the key), OmegaConf errors,
    and :class:`ConfigError` (what :func:`~torchrl_dr.config.validate` rejects, its message
    starting with the key).

    Args:
        err: the exception.

    Returns:
        ``"config error: <key>: <what is wrong>"`` on one line, or None.
    """
    if isinstance(err, ConfigError):
        return f"config error: {_one_line(str(err))}"
    if isinstance(err, OverrideParseException):
        return f"config error: the override {err.override!r} does not parse: {_one_line(err.message)}"
    cause = err if isinstance(err, OmegaConfBaseException) else err.__cause__
    if isinstance(err, (HydraException, OmegaConfBaseException)):
        head = "" if cause is err else _one_line(str(err))
        if isinstance(cause, OmegaConfBaseException):
            key = getattr(cause, "full_key", None) or ""
            # the message without OmegaConf's trailer (full_key / reference_type / object_type lines)
            lines = [ln for ln in str(getattr(cause, "msg", None) or cause).splitlines()
                     if not ln.strip().startswith(("full_key:", "reference_type=", "object_type="))]
            where = f"{key}: " if key else ""
            return f"config error: {where}{_one_line(chr(10).join(lines))}" + (f" ({head})" if head else "")
        return f"config error: {head or _one_line(str(err))}"
    return None


def check_config(cfg: DictConfig) -> None:
    """What the CLI checks before any work: :func:`~torchrl_dr.config.validate` and a writable
    ``artefact_dir``.

    Raises:
        ConfigError: one line naming the key.
    """
    from torchrl_dr.pipeline.artefacts import check_artefact_root

    try:
        validate(cfg)
        if cfg.artefact_dir:
            check_artefact_root(cfg.artefact_dir)
    except OmegaConfBaseException:
        raise
    except ValueError as err:
        raise ConfigError(_one_line(str(err))) from None


# config_path is relative to this module: torchrl_dr/conf, inside the installed package.
@hydra.main(version_base="1.3", config_path="conf", config_name="config")
def main(cfg: DictConfig) -> None:
    """Validates ``cfg`` and runs (or resumes) the pipeline in hydra's output directory."""
    hydra_cfg = HydraConfig.get()
    try:
        check_config(cfg)
    except ConfigError as err:
        full = _FULL_ERROR[0] if _FULL_ERROR[0] is not None else os.environ.get("HYDRA_FULL_ERROR") == "1"
        if hydra_cfg.mode != RunMode.RUN or full:
            raise  # a job of a multirun: hydra reports it with the job's overrides; or the traceback was asked for
        print(config_error_line(err), file=sys.stderr, flush=True)
        raise SystemExit(2) from None
    if OmegaConf.select(hydra_cfg, "sweeper.group", default=""):
        # a job of a stacked sweep: S runs together, each in its own directory
        from torchrl_dr.sweeps import run_group_job

        for summary in run_group_job(cfg, hydra_cfg):
            print(f"\nresults: {summary['results']}\nwall time {summary['wall_s']:.1f} s (its share of the group)",
                  flush=True)
        return
    if len(cfg.stack) > 0:
        print(f"[stack] stack={list(cfg.stack)}: this job is a single run (no other run of the "
              "sweep differs from it only in those keys), nothing is stacked", flush=True)
    from torchrl_dr.pipeline.runner import run_pipeline

    run_dir = Path(hydra_cfg.runtime.output_dir)
    summary = run_pipeline(cfg, run_dir)
    print(f"\nresults: {summary['results']}\nwall time {summary['wall_s']:.1f} s, "
          f"peak RSS {summary['peak_rss_mb']:.0f} MB; timings: {run_dir / 'timings.json'}", flush=True)


#: whether the user asked for full tracebacks (HYDRA_FULL_ERROR=1), as :func:`cli` found it (None: not run by cli)
_FULL_ERROR: list = [None]


def cli() -> None:
    """``python -m torchrl_dr.run``: :func:`main`, with a refused config reported on one line (exit 2)."""
    asked = os.environ.get("HYDRA_FULL_ERROR")
    _FULL_ERROR[0] = asked == "1"
    os.environ["HYDRA_FULL_ERROR"] = "1"  # hydra re-raises what it would report: a config error becomes one line
    try:
        main()
    except Exception as err:
        _restore("HYDRA_FULL_ERROR", asked)
        line = None if asked == "1" else config_error_line(err)
        if line is None:
            from hydra._internal.utils import run_and_report

            run_and_report(lambda: _reraise(err))  # hydra's own report (and exit status) of other errors
            raise
        print(line, file=sys.stderr, flush=True)
        raise SystemExit(2) from None
    finally:
        _restore("HYDRA_FULL_ERROR", asked)


def _reraise(err: BaseException) -> None:
    raise err


def _restore(name: str, value: str | None) -> None:
    if value is None:
        os.environ.pop(name, None)
    else:
        os.environ[name] = value


if __name__ == "__main__":
    cli()
