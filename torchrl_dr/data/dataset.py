"""Offline datasets D: epsilon-greedy rollouts written to a memory-mapped replay buffer.

The paper generates 10^6 transitions with an epsilon-greedy non-robust policy, on the learned
model f_hat_n (MVR+RFQI, MVR+FQI) or on the true simulator P^o (RFQI, FQI). Rollouts run as
``num_envs`` parallel episodes of batched tensors; each step is written to a TorchRL
``LazyMemmapStorage`` in the artefact directory, so D lives on disk and is memory-mapped (not
copied into RAM) when a trainer reads it back with :func:`load_dataset`.

Layout (docs/CONTRACTS.md, "Offline transition data"): ``observation`` [N, ds], ``action``
[N, da], ``("next", "observation" | "reward" | "done" | "terminated" | "truncated")``, and with
K-sample data ``("next", "observation_samples")`` [N, K, ds] and ``("next", "reward_samples")``
[N, K, 1]: K next states drawn from the nominal learned model P_f_hat(s, a) at the same (s, a).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer, TensorStorage
from torchrl.envs import EnvBase

from torchrl_dr.data.keys import K_SAMPLE_KEYS, TRANSITION_KEYS

__all__ = ["generate_dataset", "load_dataset", "K_SAMPLE_KEYS"]


@torch.no_grad()
def generate_dataset(
    env: EnvBase,
    policy: Callable[[TensorDictBase], TensorDictBase],
    num_transitions: int,
    out_dir: Path | str,
    *,
    num_envs: int = 1000,
    k_samples: int = 0,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Rolls ``policy`` in ``env`` and writes ``num_transitions`` transitions to ``out_dir``.

    Episodes run in parallel (``num_envs`` of them) and restart when done (at the horizon H).

    Args:
        env: batch-unlocked TorchRL env (``SimulatorEnv`` on P^o or ``GPModelEnv`` on f_hat_n).
        policy: the data policy (e.g. :class:`torchrl_dr.modules.EpsilonGreedy`).
        num_transitions: |D|.
        out_dir: artefact directory; the buffer goes to ``out_dir/storage``.
        num_envs: parallel episodes.
        k_samples: K next-state samples per (s, a) to store as well (0 = none); the env must
            write them (``GPModelEnv(num_samples=K)``: :data:`K_SAMPLE_KEYS`).
        progress: optional callable receiving a line per 10 %.

    Returns:
        ``{"transitions": N, "mean_reward": ..., "k_samples": K}``.

    Raises:
        ValueError: on non-positive sizes, or K-sample entries missing or of the wrong shape.
    """
    if num_transitions <= 0 or num_envs <= 0:
        raise ValueError(f"num_transitions and num_envs must be > 0, got {num_transitions} and {num_envs}")
    if k_samples < 0:
        raise ValueError(f"k_samples must be >= 0, got {k_samples}")
    out_dir = Path(out_dir)
    num_envs = min(num_envs, num_transitions)
    rb = TensorDictReplayBuffer(storage=LazyMemmapStorage(num_transitions, scratch_dir=out_dir / "storage"))
    td = env.reset(TensorDict({}, batch_size=[num_envs]))
    written = 0
    reward_sum = 0.0
    steps = math.ceil(num_transitions / num_envs)
    horizon = getattr(getattr(env, "simulator", None), "horizon", None)
    if horizon is not None and steps < int(horizon):
        # all num_envs episodes start at t = 0: no stored state lies beyond step `steps` of an episode
        warnings.warn(
            f"generate_dataset: {num_transitions} transitions over num_envs={num_envs} parallel episodes "
            f"are {steps} steps per episode, fewer than the horizon H={int(horizon)}: D holds no state "
            f"visited after step {steps} (use num_envs <= {max(1, num_transitions // int(horizon))} "
            f"for full episodes)",
            RuntimeWarning,
            stacklevel=2,
        )
    next_report = 0.1
    for _ in range(steps):
        td = policy(td)
        td, next_td = env.step_and_maybe_reset(td)
        keys = TRANSITION_KEYS + (K_SAMPLE_KEYS if k_samples > 0 else ())
        missing = [k for k in keys if k not in td.keys(include_nested=True)]
        if missing:
            raise ValueError(f"the env's step output lacks {missing} (k_samples={k_samples})")
        take = min(num_envs, num_transitions - written)
        chunk = td.select(*keys)[:take].to_tensordict()
        if k_samples > 0:
            obs_k = chunk.get(K_SAMPLE_KEYS[0])
            if tuple(obs_k.shape[:2]) != (take, k_samples):
                raise ValueError(
                    f"observation_samples has shape {tuple(obs_k.shape)}, expected ({take}, {k_samples}, ds)"
                )
        reward_sum += chunk.get(("next", "reward")).double().sum().item()
        rb.extend(chunk)
        written += take
        td = next_td
        if progress is not None and written >= next_report * num_transitions:
            progress(f"dataset {written}/{num_transitions} transitions")
            next_report += 0.1
    rb.dumps(out_dir)  # zero-copy: the storage already lives in out_dir/storage
    return {"transitions": written, "mean_reward": reward_sum / written, "k_samples": k_samples}


def load_dataset(path: Path | str, batch_size: int | None = None) -> TensorDictReplayBuffer:
    """Opens a dataset written by :func:`generate_dataset`, memory-mapped (no copy into RAM).

    Args:
        path: the dataset artefact directory.
        batch_size: default minibatch size of ``sample()``.

    Returns:
        A ``TensorDictReplayBuffer`` over a ``TensorStorage`` of memory-mapped tensors.

    Raises:
        ValueError: if ``path`` holds no dataset, or its storage holds pickled (non-tensor) data,
            which is refused rather than unpickled.
    """
    storage_dir = Path(path) / "storage"
    if not (storage_dir / "meta.json").exists():
        raise ValueError(f"{path} holds no dataset (expected {storage_dir}/meta.json)")
    try:
        data = TensorDict.load_memmap(storage_dir, allow_pickle=False)
    except RuntimeError as err:
        if "pickle" not in str(err).lower():
            raise
        raise ValueError(f"dataset {storage_dir} was refused: it holds pickled non-tensor data ({err})") from None
    return TensorDictReplayBuffer(storage=TensorStorage(data), batch_size=batch_size)
