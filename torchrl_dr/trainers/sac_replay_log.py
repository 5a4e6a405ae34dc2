"""Compact SAC checkpoints: the replay buffer kept as its actions and rebuilt by replaying them.

A SAC checkpoint of :func:`~torchrl_dr.trainers.sac.train_sac` holds its whole replay buffer: about
90 MB at 10^6 Reacher transitions. That is too large to carry through a commit to the next machine
(``experiments/carry.py``), so a long SAC run could only resume on the machine that wrote it.

The buffer is, however, a function of what the checkpoint already holds. Every transition comes
from ``env.step_and_maybe_reset`` on the action the run took, and the env draws its initial states
and noise from its own generator, which a freshly built env of the same settings starts from. So
the actions (8 bytes per Reacher transition) determine the buffer. :func:`compact_sac_checkpoint`
writes the checkpoint with the buffer's storage replaced by its actions, in the order they were
taken, and a digest of every stored entry. :func:`replay_into` rebuilds the storage on resume, by
stepping a fresh env through the recorded actions, and then checks it:
- **exact**: every entry's sha256 equals the recorded one (the same machine and libraries: the
  resumed run then equals the uninterrupted one bit for bit);
- **within rounding**: another machine's arithmetic (other SIMD kernels in torch or MuJoCo) may
  round differently. The rebuilt buffer is accepted when each entry's float64 sum differs from the
  recorded one by at most ``1e-6`` of its absolute sum, when the env ends in the checkpoint's
  state (``1e-5`` relative), and when its generator ends in the same state exactly (the same
  episodes were cut at the same steps). The run's info then says so (``replay_regenerated``).
- anything else is refused with a ``ValueError``: the checkpoint belongs to another env.

The env queries the replay makes are not the run's: the simulator's counter is put back to its
value before the replay, so the stage's true queries stay those of the uninterrupted run.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import EnvBase

from torchrl_dr.checkpointing import load_checkpoint_dict, save_atomic, tensordict_from_plain
from torchrl_dr.data.keys import TRANSITION_KEYS

__all__ = ["compact_sac_checkpoint", "replay_into", "storage_digest", "REPLAY_LOG_VERSION", "SUM_RTOL", "TD_RTOL"]

REPLAY_LOG_VERSION = 1
#: the largest relative difference of an entry's float64 sum accepted as another machine's rounding
SUM_RTOL = 1e-6
#: the largest relative difference of the env's final state accepted as another machine's rounding
TD_RTOL = 1e-5
_FULL_KEYS = ("settings", "steps", "replay_buffer", "td", "env_rng")


def storage_digest(storage: dict[str, torch.Tensor], n: int) -> dict[str, dict[str, Any]]:
    """Per entry of a replay buffer's storage: the sha256 of its first ``n`` rows and their float64 sums.

    Args:
        storage: the buffer state's ``_storage._storage`` (entry name -> tensor of capacity rows).
        n: the rows in use.

    Returns:
        ``{name: {"sha256", "sum", "abs_sum", "shape", "dtype"}}``.
    """
    out = {}
    for name in sorted(storage):
        rows = storage[name][:n].contiguous()
        as_f64 = rows.to(torch.float64).numpy()  # numpy's sum: the same order whatever torch's threads
        out[name] = {"sha256": hashlib.sha256(rows.view(torch.uint8).numpy().tobytes()
                                              if rows.numel() else b"").hexdigest(),
                     "sum": float(as_f64.sum()), "abs_sum": float(abs(as_f64).sum()),
                     "shape": list(rows.shape), "dtype": str(rows.dtype)}
    return out


def compact_sac_checkpoint(src: str | os.PathLike, dst: str | os.PathLike) -> dict[str, Any]:
    """Writes the SAC checkpoint ``src`` to ``dst`` with its replay buffer's storage replaced by the actions.

    Args:
        src: a checkpoint written by :func:`~torchrl_dr.trainers.sac.train_sac` (full or compact).
        dst: the compact checkpoint (written with :func:`~torchrl_dr.checkpointing.save_atomic`,
            so it has its sha256 record beside it); may not be ``src``.

    Returns:
        ``{"steps", "transitions", "bytes"}``: the run's steps, the transitions the log replays and
        the size of ``dst``.

    Raises:
        ValueError: ``src`` is not a SAC checkpoint, ``dst`` is ``src``, or the buffer no longer
            holds every transition since step 0 in order (it evicted some: ``buffer_size`` below
            the steps taken), so its actions cannot rebuild it.
    """
    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise ValueError(f"compact_sac_checkpoint: dst {dst} is the checkpoint itself; write it elsewhere")
    ck = load_checkpoint_dict(src, ("settings", "steps", "td", "env_rng"), "SAC checkpoint")
    if "replay_log" in ck:  # already compact
        save_atomic(ck, dst)
        return {"steps": int(ck["steps"]), "transitions": int(ck["replay_log"]["transitions"]),
                "bytes": dst.stat().st_size}
    missing = [k for k in _FULL_KEYS if k not in ck]
    if missing:
        raise ValueError(f"SAC checkpoint {src} lacks the entries {missing}; it holds {sorted(ck)}")
    state, settings, steps = ck["replay_buffer"], ck["settings"], int(ck["steps"])
    try:
        storage, n = state["_storage"]["_storage"], int(state["_storage"]["_len"])
        write_count = int(state["_writer"]["_write_count"])
    except (KeyError, TypeError) as err:
        raise ValueError(f"SAC checkpoint {src}: its replay buffer state has no storage ({err!r})") from None
    if not (n == steps == write_count):
        raise ValueError(f"SAC checkpoint {src}: its replay buffer holds {n} of the {write_count} transitions written "
                         f"in {steps} steps (buffer_size {settings.get('buffer_size')}); only a buffer holding every "
                         "transition since step 0 can be rebuilt from its actions")
    num_envs = int(settings["num_envs"])
    actions = storage["action"][:n].clone()
    log = {"version": REPLAY_LOG_VERSION, "transitions": n, "num_envs": num_envs,
           "actions": actions.reshape(n // num_envs, num_envs, *actions.shape[1:]),
           "digest": storage_digest(storage, n),
           "buffer_state": {**state, "_storage": {k: v for k, v in state["_storage"].items() if k != "_storage"}}}
    compact = {k: v for k, v in ck.items() if k != "replay_buffer"}
    compact["replay_log"] = log
    save_atomic(compact, dst)
    return {"steps": steps, "transitions": n, "bytes": dst.stat().st_size}


def _step_log(env: EnvBase, td: TensorDict, actions: torch.Tensor, rb: TensorDictReplayBuffer) -> TensorDict:
    """Steps ``env`` from ``td`` through ``actions`` (``[steps, num_envs, ...]``) as ``train_sac`` does."""
    for action in actions:
        td.set("action", action.to(td.device) if td.device is not None else action)
        td, next_td = env.step_and_maybe_reset(td)
        step_td = td.select(*TRANSITION_KEYS).to_tensordict()
        rb.extend(step_td if step_td.device in (None, torch.device("cpu")) else step_td.to("cpu"))
        td = next_td
    return td


def replay_into(env: EnvBase, td: TensorDict, ck: dict[str, Any], capacity: int, batch_size: int,
                where: str | os.PathLike) -> tuple[dict[str, Any], dict[str, Any]]:
    """Rebuilds the replay buffer state of a compact checkpoint by replaying its actions on ``env``.

    Args:
        env: the run's env, freshly built with the run's settings and reset once to ``td`` (its
            generator where the uninterrupted run's stood after that reset).
        td: that first reset's tensordict.
        ck: the compact checkpoint (its ``replay_log``, ``td`` and ``env_rng`` are used).
        capacity, batch_size: the run's replay buffer's.
        where: the checkpoint file, for error messages.

    Returns:
        ``(buffer_state, provenance)``: the state dict to load into the run's buffer, and
        ``{"transitions", "exact", "max_rel_sum_diff"}``.

    Raises:
        ValueError: the log is of another version or shape, or the rebuilt buffer is not the
            recorded one, even up to rounding (see the module docstring).
    """
    log = ck["replay_log"]
    if not isinstance(log, dict) or log.get("version") != REPLAY_LOG_VERSION:
        got = log.get("version") if isinstance(log, dict) else type(log).__name__
        raise ValueError(f"SAC checkpoint {where}: replay log version {got!r}, expected {REPLAY_LOG_VERSION}")
    actions, n = log["actions"], int(log["transitions"])
    if actions.ndim < 2 or actions.shape[1] != td.batch_size[0] or actions.shape[0] * actions.shape[1] != n:
        raise ValueError(f"SAC checkpoint {where}: replay log holds actions of shape {list(actions.shape)} for {n} "
                         f"transitions; expected [{n} / num_envs, num_envs={td.batch_size[0]}, ...]")
    sim = getattr(env, "simulator", None)
    queries = getattr(sim, "num_queries", None)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(capacity), batch_size=batch_size)
    end = _step_log(env, td, actions, rb)
    if queries is not None:
        sim.num_queries = queries  # the replay's queries are not the run's
    state = rb.state_dict()
    storage = state["_storage"]["_storage"]
    got = storage_digest(storage, n)
    want = log["digest"]
    if sorted(got) != sorted(want):
        raise ValueError(f"SAC checkpoint {where}: the replayed buffer has entries {sorted(got)}, the recorded one "
                         f"{sorted(want)}; the checkpoint belongs to another env")
    exact = all(got[k]["sha256"] == want[k]["sha256"] for k in want)
    rel = max((abs(got[k]["sum"] - want[k]["sum"]) / max(want[k]["abs_sum"], 1e-300) for k in want), default=0.0)
    if not exact:
        ck_td = tensordict_from_plain(ck["td"], f"td of SAC checkpoint {where}")
        end_cpu = end.to("cpu") if end.device not in (None, torch.device("cpu")) else end
        same_rng = ck["env_rng"] is None or (isinstance(getattr(env, "rng", None), torch.Generator)
                                            and torch.equal(env.rng.get_state(), ck["env_rng"]))
        close_td = all(torch.allclose(end_cpu.get(k).double(), ck_td.get(k).double(), rtol=TD_RTOL, atol=1e-8)
                       for k in ck_td.keys(include_nested=True, leaves_only=True)
                       if k in end_cpu.keys(include_nested=True, leaves_only=True)
                       and end_cpu.get(k).is_floating_point())
        if rel > SUM_RTOL or not same_rng or not close_td:
            raise ValueError(f"SAC checkpoint {where}: replaying its {n} actions does not rebuild its replay buffer "
                             f"(largest relative difference of an entry's sum {rel:.3g}, more than {SUM_RTOL:g} allows, "
                             f"or the env ends elsewhere: same generator state {same_rng}, same state {close_td}); "
                             "the checkpoint belongs to another env or settings: delete it to start over")
    buffer_state = dict(log["buffer_state"])
    buffer_state["_storage"] = {**buffer_state["_storage"], "_storage": storage}
    return buffer_state, {"transitions": n, "exact": exact, "max_rel_sum_diff": rel}
