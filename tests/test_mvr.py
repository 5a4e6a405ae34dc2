"""Tests of MVRCollector (Algorithm 1): argmax oracle, budget, determinism, batch mode, resume."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer

from torchrl_dr.collectors import MVRCollector
from torchrl_dr.envs import make_simulator
from torchrl_dr.models import GPDynamicsModel


def _setup(name="pendulum", noise_std=0.0, **kw):
    sim = make_simulator(name, noise_std=noise_std)
    model = GPDynamicsModel.from_simulator(sim)
    kw.setdefault("num_candidates", 256)
    kw.setdefault("progress", False)
    return sim, model, MVRCollector(sim, model, **kw)


def _brute_force_scores(sim, transitions, pool, weights=None):
    """σ² of every pool point from a model refitted from scratch on ``transitions``."""
    ref = GPDynamicsModel.from_simulator(sim)
    if transitions:
        td = torch.cat(transitions)
        x = ref.normalize_input(td["observation"], td["action"])
        ref.set_data(x, ref.normalize_delta(td["observation"], td["next", "observation"]))
    var = ref.posterior(pool)[1]
    w = torch.ones(var.shape[-1], dtype=torch.float64) if weights is None else weights
    return (var * w).sum(-1), var


@pytest.mark.parametrize("weights,dtype", [(None, torch.float64), ("prior", torch.float64), (None, torch.float32)])
def test_mvr_picks_true_argmax_of_pool(weights, dtype):
    sim, model, col = _setup(budget=15, seed=3, output_weights=weights, pool_dtype=dtype, model_sync_every=4)
    tol = 1e-9 if dtype == torch.float64 else 1e-5  # on σ² (float32 V: ~1e-5 of α² after cancellation)
    rel = 1e-8 if dtype == torch.float64 else 1e-3  # on the recorded max σ
    seen = []
    for batch in col:
        # the point queried in this round is the argmax of the brute-force σ² before it
        scores, _ = _brute_force_scores(sim, seen, col.pool, col.weights)
        x = model.normalize_input(batch["observation"], batch["action"])
        j = int(torch.argmax(scores))
        assert torch.equal(x[0], col.pool[j])
        assert batch["max_sigma"][0].item() == pytest.approx(scores[j].sqrt().item(), rel=rel)
        seen.append(batch)
        # the incrementally tracked variance of the pool equals the brute-force one
        _, var = _brute_force_scores(sim, seen, col.pool)
        assert torch.allclose(col.candidate_variance, var, atol=tol)
    # the model is the same as a full refit on the same data
    ref = GPDynamicsModel.from_simulator(sim)
    ref.set_data(model.train_inputs.clone(), model.train_targets.clone())
    assert torch.allclose(model.cholesky, ref.cholesky, atol=1e-10)
    assert torch.allclose(model.posterior(col.pool)[0], ref.posterior(col.pool)[0], atol=1e-9)


@pytest.mark.parametrize("q", [1, 4])
def test_query_count_equals_budget_and_buffer_keys(q):
    sim, model, col = _setup("cartpole", budget=10, queries_per_batch=q, seed=0)
    sizes = [b.shape[0] for b in col]
    assert sizes == ([1] * 10 if q == 1 else [4, 4, 2])
    assert sim.num_queries == 10 and col.num_queries == 10 and model.num_train == 10
    assert len(col.replay_buffer) == 10 and len(col.max_sigma_trace) == 10
    data = col.replay_buffer[:]
    assert data["observation"].shape == (10, 4) and data["action"].shape == (10, 1)
    assert data["next", "observation"].shape == (10, 4) and data["next", "reward"].shape == (10, 1)
    for k in ("done", "terminated", "truncated"):
        assert data["next", k].dtype == torch.bool and data["next", k].shape == (10, 1)
    lo, hi = sim.action_bounds
    assert (data["action"] >= lo).all() and (data["action"] <= hi).all()
    # rewards are the simulator's known reward of the stored transition
    r = sim.reward(data["observation"], data["action"], data["next", "observation"])
    assert torch.equal(data["next", "reward"][:, 0], r)


def test_same_seed_same_queries_other_seed_other_queries():
    runs = []
    for seed in (1, 1, 2):
        _, _, col = _setup(budget=12, seed=seed, noise_std=0.05)
        col.run()
        runs.append(col.transitions)
    assert torch.equal(runs[0]["observation"], runs[1]["observation"])
    assert torch.equal(runs[0]["next", "observation"], runs[1]["next", "observation"])
    assert not torch.equal(runs[0]["observation"], runs[2]["observation"])


def test_batch_mode_equals_sequential_greedy():
    # the variance does not depend on the observations: q picks per round = q sequential picks
    _, m1, c1 = _setup("cartpole", budget=9, seed=4, queries_per_batch=1)
    _, m3, c3 = _setup("cartpole", budget=9, seed=4, queries_per_batch=3)
    c1.run()
    c3.run()
    assert torch.equal(c1.transitions["observation"], c3.transitions["observation"])
    assert torch.allclose(m1.cholesky, m3.cholesky, atol=1e-12)


def test_random_strategy_same_interface_uniform_in_box():
    sim, model, col = _setup(budget=40, strategy="random", seed=0)
    col.run()
    obs = col.transitions["observation"]
    lo, hi = sim.state_bounds
    assert (obs >= lo).all() and (obs <= hi).all()
    assert sim.num_queries == 40 and len(col.max_sigma_trace) == 40
    _, _, mvr = _setup(budget=40, strategy="mvr", seed=0)
    mvr.run()
    # MVR reduces the max σ over the pool faster than random queries
    assert mvr.max_sigma_trace[-1] < col.max_sigma_trace[-1]


def test_gradient_refinement_beats_or_matches_pool():
    sim, model, col = _setup(budget=6, seed=2, refine_top=4, refine_steps=15, refine_lr=0.1, num_candidates=64)
    seen = []
    for batch in col:
        ref = GPDynamicsModel.from_simulator(sim)
        if seen:
            td = torch.cat(seen)
            ref.set_data(ref.normalize_input(td["observation"], td["action"]),
                         ref.normalize_delta(td["observation"], td["next", "observation"]))
        x = ref.normalize_input(batch["observation"], batch["action"])
        chosen = ref.posterior(x)[1].sum(-1)
        pool_best = ref.posterior(col.pool)[1].sum(-1).max()
        assert chosen.item() >= pool_best.item() - 1e-12
        seen.append(batch)
    assert sim.num_queries == 6


@pytest.mark.parametrize("strategy", ["mvr", "random"])
def test_float32_pool_storage_keeps_float64_model(strategy):
    sim, model, col = _setup("cartpole", budget=20, seed=0, pool_dtype=torch.float32, strategy=strategy,
                             model_sync_every=6)
    seen = 0
    for _ in col:
        seen += 1
        if strategy == "mvr":  # the model lags by fewer than model_sync_every picks
            assert seen - 6 < model.num_train <= seen
    assert model.num_train == 20
    ref = GPDynamicsModel.from_simulator(sim)
    ref.set_data(model.train_inputs.clone(), model.train_targets.clone())
    assert torch.allclose(model.cholesky, ref.cholesky, atol=1e-10)
    assert model.cholesky.dtype == torch.float64


def test_pool_refresh_keeps_variance_exact():
    sim, model, col = _setup(budget=10, seed=0, pool_refresh_every=3, num_candidates=128, pool_dtype=torch.float64)
    pools = []
    for _ in col:
        pools.append(col.pool.clone())
    assert not torch.equal(pools[0], pools[-1])
    _, var = _brute_force_scores(sim, [col.transitions], col.pool)
    assert torch.allclose(col.candidate_variance, var, atol=1e-9)


def _final_state(model):
    return model.train_inputs.clone(), model.train_targets.clone(), model.cholesky.clone()


@pytest.mark.parametrize("q,dtype", [(1, torch.float32), (2, torch.float32), (2, torch.float64)])
def test_resume_after_kill_equals_uninterrupted(tmp_path, q, dtype):
    kw = dict(budget=11, seed=5, queries_per_batch=q, noise_std=0.02, num_candidates=128, pool_dtype=dtype,
              model_sync_every=3)
    _, full_model, full = _setup(**kw)
    full.run()
    ckpt = tmp_path / "mvr.pt"
    sim1, m1, c1 = _setup(**kw, checkpoint_path=ckpt, checkpoint_every=2)
    for i, _ in enumerate(c1):
        if i == 2:  # "killed" after 3 rounds (checkpoint written after round 2)
            break
    del c1
    sim2, m2, c2 = _setup(**kw, checkpoint_path=ckpt, resume=True)
    c2.run()
    assert sim2.num_queries == 11 - 2 * q  # only the queries not in the checkpoint
    for a, b in zip(_final_state(full_model), _final_state(m2), strict=True):
        assert torch.equal(a.nan_to_num(), b.nan_to_num())
    assert c2.max_sigma_trace == full.max_sigma_trace
    assert len(c2.replay_buffer) == 11
    assert torch.equal(c2.replay_buffer[:]["next", "observation"], full.replay_buffer[:]["next", "observation"])
    # a different configuration refuses the checkpoint
    _, _, bad = _setup(**{**kw, "seed": 6}, checkpoint_path=ckpt, resume=True)
    with pytest.raises(ValueError, match="another configuration"):
        next(iter(bad))


def test_bad_arguments_raise():
    sim = make_simulator("pendulum")
    model = GPDynamicsModel.from_simulator(sim)
    with pytest.raises(ValueError, match="strategy"):
        MVRCollector(sim, model, 5, strategy="ucb")
    with pytest.raises(ValueError, match="budget"):
        MVRCollector(sim, model, 0)
    with pytest.raises(ValueError, match="output_weights"):
        MVRCollector(sim, model, 5, output_weights=torch.tensor([1.0, -1.0]))
    with pytest.raises(ValueError, match="dims"):
        MVRCollector(make_simulator("cartpole"), model, 5)
    rb = ReplayBuffer(storage=LazyTensorStorage(5))
    col = MVRCollector(sim, model, 5, replay_buffer=rb, progress=False, num_candidates=32)
    col.run()
    assert col.replay_buffer is rb and len(rb) == 5


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_negligible_output_not_tracked_but_model_complete(dtype):
    sim = make_simulator("cartpole")
    model = GPDynamicsModel.from_simulator(sim)
    alpha = model.signal_std.clone()
    alpha[0] = 1e-7  # a (near-)constant output, like Reacher's target deltas
    model.set_hyperparameters(model.lengthscales, alpha, model.noise_std)
    col = MVRCollector(sim, model, 12, num_candidates=128, seed=1, pool_dtype=dtype, progress=False)
    seen = []
    for batch in col:
        scores, _ = _brute_force_scores_model(model, seen, col.pool)
        x = model.normalize_input(batch["observation"], batch["action"])
        assert torch.equal(x[0], col.pool[int(torch.argmax(scores))])
        seen.append(batch)
    assert col._V.shape[0] == 3
    ref = GPDynamicsModel.from_simulator(sim)
    ref.set_hyperparameters(model.lengthscales, alpha, model.noise_std)
    ref.set_data(model.train_inputs.clone(), model.train_targets.clone())
    assert torch.allclose(model.cholesky, ref.cholesky, atol=1e-10)


def _brute_force_scores_model(model, transitions, pool):
    ref = GPDynamicsModel(model.state_low, model.state_high, model.action_low, model.action_high,
                          angle_dims=model.angle_dims, lengthscales=model.lengthscales,
                          signal_std=model.signal_std, noise_std=model.noise_std)
    if transitions:
        td = torch.cat(transitions)
        ref.set_data(ref.normalize_input(td["observation"], td["action"]),
                     ref.normalize_delta(td["observation"], td["next", "observation"]))
    var = ref.posterior(pool)[1]
    return var.sum(-1), var


def test_from_simulator_builds_model_with_paper_hyperparameters():
    sim = make_simulator("pendulum")
    col = MVRCollector.from_simulator(sim, 5, num_candidates=32, progress=False)
    assert torch.allclose(col.model.signal_std, torch.tensor([0.54, 0.22], dtype=torch.float64))
    assert col.run().num_train == 5


def test_corrupt_checkpoint_raises(tmp_path):
    ckpt = tmp_path / "mvr.pt"
    _, _, c1 = _setup(budget=4, seed=1, checkpoint_path=ckpt, checkpoint_every=1)
    c1.run()
    data = ckpt.read_bytes()
    ckpt.write_bytes(data[: len(data) // 2])
    _, _, c2 = _setup(budget=4, seed=1, checkpoint_path=ckpt, resume=True)
    with pytest.raises(ValueError, match=r"mvr.pt is corrupt \(truncated\)"):  # its size / sha256 record
        c2.run()
    ckpt.with_name("mvr.pt.sha256").unlink()  # without the record, torch.load itself fails
    _, _, c2 = _setup(budget=4, seed=1, checkpoint_path=ckpt, resume=True)
    with pytest.raises(ValueError, match="could not be read"):
        c2.run()
    torch.save({"version": 1}, ckpt)
    _, _, c3 = _setup(budget=4, seed=1, checkpoint_path=ckpt, resume=True)
    with pytest.raises(ValueError, match="lacks the entries"):
        c3.run()
    # a checkpoint claiming more queries than it holds transitions
    ckpt.write_bytes(data)
    state = torch.load(ckpt, weights_only=True)
    stored = TensorDict(state["transitions"]["data"], batch_size=state["transitions"]["batch_size"])
    state["transitions"] = {"batch_size": [2], "data": stored[:2].to_dict()}
    torch.save(state, ckpt)
    _, _, c4 = _setup(budget=4, seed=1, checkpoint_path=ckpt, resume=True)
    with pytest.raises(ValueError, match="records 4 queries but holds 2 transitions"):
        c4.run()
