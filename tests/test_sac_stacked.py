"""train_sac_stacked: S SAC runs with one StackedSAC update per step against sequential train_sac runs.

* Run s draws the random numbers of a sequential ``train_sac(update_impl="lean")`` run with seed
  s, so on a short horizon it tracks that run to float rounding (the batched matmuls and the
  acting path round differently; a long run amplifies the difference, so only short horizons
  are compared number by number).
* A small batch of stacked runs and a batch of sequential runs with other seeds are compared
  statistically: the runs of each batch are independent (their actions are uncorrelated) and
  their returns and policies have the same mean to a few standard errors.
* A killed and resumed stacked training ends bit-identical to an uninterrupted one.
"""

from __future__ import annotations

import math
import statistics

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import ProbabilisticActor

from torchrl_dr.envs import SimulatorEnv, make_simulator
from torchrl_dr.trainers.sac import train_sac
from torchrl_dr.trainers.sac_stacked import train_sac_stacked

KW = dict(num_envs=2, init_random_steps=40, frames_per_batch=20, batch_size=32, hidden=(32, 32))
PROBE = torch.linspace(-1, 1, 20).reshape(10, 2)  # pendulum observations (angle, velocity)


class RecordingEnv(SimulatorEnv):
    """A SimulatorEnv that keeps the actions it is stepped with."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.actions: list[torch.Tensor] = []

    def _step(self, tensordict):
        self.actions.append(tensordict.get("action").detach().clone())
        return super()._step(tensordict)


def _env(seed: int, cls=SimulatorEnv, **kwargs) -> SimulatorEnv:
    return cls(make_simulator("pendulum", **kwargs), seed=seed)


def _act(actor) -> torch.Tensor:
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        return actor(TensorDict({"observation": PROBE}, [10]))["action"]


def _sequential(seed: int, steps: int, env=None, **kw):
    torch.manual_seed(seed)
    env = env if env is not None else _env(seed)
    actor, info = train_sac(env, steps, update_impl="lean", **{**KW, **kw})
    return actor, info, env


@pytest.mark.parametrize("runs", [1, 2])
def test_stacked_run_s_tracks_the_sequential_lean_run_with_seed_s(runs: int) -> None:
    steps = 120
    seeds = [3, 11][:runs]
    envs = [_env(s) for s in seeds]
    rng_before = torch.get_rng_state()
    out = train_sac_stacked(envs, steps, seeds=seeds, **KW)
    assert torch.equal(torch.get_rng_state(), rng_before)  # the caller's global stream is untouched
    assert len(out) == runs
    for (actor, info), env, seed in zip(out, envs, seeds):
        ref_actor, ref_info, ref_env = _sequential(seed, steps)
        assert isinstance(actor, ProbabilisticActor) and type(actor) is type(ref_actor)
        assert set(info) == set(ref_info) == {"updates", "update_s", "env_steps", "final_return"}
        assert info["updates"] == ref_info["updates"] == 100 and info["env_steps"] == ref_info["env_steps"] == steps
        assert env.simulator.num_queries == ref_env.simulator.num_queries == steps  # one query per transition
        assert {k: v.shape for k, v in actor.state_dict().items()} == {
            k: v.shape for k, v in ref_actor.state_dict().items()}
        # the same random numbers: the same policy to float rounding (measured <= 1e-6 here)
        torch.testing.assert_close(_act(actor), _act(ref_actor), rtol=0, atol=1e-4)
        for key, value in ref_actor.state_dict().items():
            torch.testing.assert_close(actor.state_dict()[key], value, rtol=1e-4, atol=1e-4)
    if runs == 2:  # the runs are their seeds' runs, not copies of each other
        assert (_act(out[0][0]) - _act(out[1][0])).abs().max() > 1e-2


def _corr(x: torch.Tensor, y: torch.Tensor) -> float:
    x, y = x - x.mean(), y - y.mean()
    return float((x * y).sum() / (x.norm() * y.norm()))


def _eval_return(actor) -> float:
    env = _env(1234)
    td = env.reset(TensorDict({}, batch_size=[16]))
    total = torch.zeros(16)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(100):
            actor(td)
            td, nxt = env.step_and_maybe_reset(td)
            total += td.get(("next", "reward")).reshape(-1)
            td = nxt
    return float(total.mean())


def _batch_statistics(actors, envs) -> dict[str, list[float]]:
    warmup = 100  # init_random_steps below, num_envs=1
    actions = [torch.cat(e.actions).reshape(-1) for e in envs]
    pairs = [(i, j) for i in range(len(envs)) for j in range(i + 1, len(envs))]
    return {
        "eval_return": [_eval_return(a) for a in actors],
        "mean_action": [float(_act(a).mean()) for a in actors],
        "warmup_corr": [abs(_corr(actions[i][:warmup], actions[j][:warmup])) for i, j in pairs],
        "learned_corr": [abs(_corr(actions[i][warmup:], actions[j][warmup:])) for i, j in pairs],
    }


@pytest.mark.timeout(300)
def test_a_batch_of_stacked_runs_matches_a_batch_of_sequential_runs_in_distribution() -> None:
    """8 stacked runs (seeds 0..7) against 8 sequential lean runs with other seeds (100..107).

    Each run alone is a correct SAC run even if the runs shared their noise; what stacking could
    break is their independence, so the batch compares (i) the pairwise correlation of the runs'
    action sequences (independent runs: |corr| ~ 1 / sqrt(T); runs sharing their random stream:
    the warm-up actions are equal, corr = 1) and (ii) the means of the evaluated returns and of the
    deterministic actions on fixed observations, to 4 standard errors of the difference.
    """
    kw = dict(num_envs=1, init_random_steps=100, frames_per_batch=50, batch_size=64)
    steps, S = 400, 8
    envs = [_env(s, RecordingEnv) for s in range(S)]
    stacked = [a for a, _ in train_sac_stacked(envs, steps, seeds=list(range(S)), **{**KW, **kw})]
    st = _batch_statistics(stacked, envs)
    seq_envs = [_env(100 + s, RecordingEnv) for s in range(S)]
    sequential = [_sequential(100 + s, steps, env, **kw)[0] for s, env in enumerate(seq_envs)]
    sq = _batch_statistics(sequential, seq_envs)
    # (i) independent runs, as the sequential ones are
    for name in ("warmup_corr", "learned_corr"):
        assert max(sq[name]) < 0.6, (name, sq[name])  # the check holds for independent runs
        assert max(st[name]) < 0.6, (name, st[name])
    # (ii) the same means
    for name in ("eval_return", "mean_action"):
        a, b = st[name], sq[name]
        se = math.sqrt((statistics.variance(a) + statistics.variance(b)) / S)
        assert abs(statistics.mean(a) - statistics.mean(b)) <= 4 * se + 1e-6, (name, a, b)
        assert statistics.stdev(a) > 0  # the stacked runs differ from each other


def test_killed_and_resumed_stacked_training_equals_uninterrupted(tmp_path) -> None:
    class Killed(RuntimeError):
        pass

    def kill(line: str) -> None:
        if line.startswith("SAC 120/"):
            raise Killed(line)

    ck = tmp_path / "stacked.pt"
    ref_envs = [_env(s) for s in (0, 1)]
    ref = train_sac_stacked(ref_envs, 200, seeds=[0, 1], **KW)
    envs = [_env(s) for s in (0, 1)]
    with pytest.raises(Killed):
        train_sac_stacked(envs, 200, seeds=[0, 1], checkpoint_path=ck, checkpoint_every=50, progress=kill, **KW)
    assert torch.load(ck, weights_only=False)["steps"] == 100
    envs = [_env(s) for s in (0, 1)]  # a fresh process: fresh envs, their counters at 0
    out = train_sac_stacked(envs, 200, seeds=[0, 1], checkpoint_path=ck, checkpoint_every=50, **KW)
    for (actor, info), (ref_actor, ref_info), env, ref_env in zip(out, ref, envs, ref_envs):
        torch.testing.assert_close(_act(actor), _act(ref_actor), rtol=0, atol=0)
        assert {k: v for k, v in info.items() if k != "update_s"} == {
            k: v for k, v in ref_info.items() if k != "update_s"}
        assert env.simulator.num_queries == ref_env.simulator.num_queries == 200
    with pytest.raises(ValueError, match=r"written with settings .*'seeds': \[0, 1\]"):
        train_sac_stacked([_env(s) for s in (0, 2)], 200, seeds=[0, 2], checkpoint_path=ck, checkpoint_every=50, **KW)


def test_bad_input_raises_naming_the_value() -> None:
    from torchrl_dr.envs import SimulatorEnv as Env

    with pytest.raises(ValueError, match="at least one env"):
        train_sac_stacked([], 10, seeds=[])
    with pytest.raises(ValueError, match="one seed per env: got 1 seeds for 2 envs"):
        train_sac_stacked([_env(0), _env(1)], 10, seeds=[0])
    with pytest.raises(ValueError, match="one logger .* got 3 loggers for 2 envs"):
        train_sac_stacked([_env(0), _env(1)], 10, seeds=[0, 1], loggers=[None] * 3)
    with pytest.raises(ValueError, match="batch_size must be > 0, got 0"):
        train_sac_stacked([_env(0)], 10, seeds=[0], batch_size=0)
    with pytest.raises(ValueError, match="utd_ratio must be > 0, got -1"):
        train_sac_stacked([_env(0)], 10, seeds=[0], utd_ratio=-1)
    cartpole = Env(make_simulator("cartpole"), seed=0)
    with pytest.raises(ValueError, match=r"env 1 has observation dim 4 .*expected env 0's 2"):
        train_sac_stacked([_env(0), cartpole], 10, seeds=[0, 1])


def test_settings_object_and_keyword_overrides_are_one_and_the_same():
    """train_sac and train_sac_stacked take one SACSettings, or keyword overrides of its fields."""
    import dataclasses

    from torchrl_dr.trainers.sac import SAC_DEFAULTS, SACSettings

    settings = SACSettings(**KW)
    assert SAC_DEFAULTS.with_overrides(KW) == settings and SAC_DEFAULTS.with_overrides({}) is SAC_DEFAULTS
    assert settings.hidden == tuple(KW["hidden"]) and settings.record()["hidden"] == list(KW["hidden"])
    assert set(settings.record()) == {f.name for f in dataclasses.fields(SACSettings)} - {"checkpoint_every"}
    by_object = train_sac_stacked([_env(0), _env(1)], 60, settings, seeds=[0, 1])
    by_keywords = train_sac_stacked([_env(0), _env(1)], 60, seeds=[0, 1], **KW)
    for (a, ia), (b, ib) in zip(by_object, by_keywords):
        assert ia == {**ib, "update_s": ia["update_s"]}
        for pa, pb in zip(a.parameters(), b.parameters()):
            assert torch.equal(pa, pb)
    torch.manual_seed(5)
    actor_a, info_a = train_sac(_env(0), 60, settings, update_impl="lean")
    torch.manual_seed(5)
    actor_b, info_b = train_sac(_env(0), 60, update_impl="lean", **KW)
    assert info_a["updates"] == info_b["updates"] and info_a["final_return"] == info_b["final_return"]
    assert all(torch.equal(pa, pb) for pa, pb in zip(actor_a.parameters(), actor_b.parameters()))
    with pytest.raises(TypeError, match=r"unknown SAC setting\(s\) \['batchsize'\]; expected fields of SACSettings"):
        train_sac_stacked([_env(0)], 10, seeds=[0], batchsize=8)
    with pytest.raises(TypeError, match=r"unknown SAC setting\(s\) \['batchsize'\]"):
        train_sac(_env(0), 10, batchsize=8)
    with pytest.raises(ValueError, match="batch_size must be > 0, got 0"):
        SACSettings(batch_size=0)
