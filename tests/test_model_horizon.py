"""``model_horizon``: FQI's H-step backups through f̂'s mean (model-based value expansion)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from torchrl_dr.modules import ActionVAE, PerturbationActor, TwinCritic
from torchrl_dr.objectives import FQILoss, RFQILoss
from torchrl_dr.trainers import OfflineTrainer, StackedOfflineTrainer
from torchrl_dr.trainers.offline import memmap_replay_buffer

# Pendulum's boxes, rewards in R_BOUNDS = [0, 1] (tests/ is on sys.path under pytest)
from test_offline_repairs import A_BOUNDS, R_BOUNDS, S_BOUNDS, _batch, _compose  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore:No target network updater")

GAMMA = 0.9


def _nets(seed: int = 0, zero_critic: bool = False) -> dict:
    torch.manual_seed(seed)
    critic = TwinCritic(2, 1, hidden=(16, 16))
    if zero_critic:  # V = 0 everywhere: the backup is the discounted model rewards alone
        with torch.no_grad():
            critic.layers[-1].weight.zero_()
            critic.layers[-1].bias.zero_()
    return {"vae_network": ActionVAE(2, 1, hidden=(16, 16)), "actor_network": PerturbationActor(2, 1, hidden=(16, 16)),
            "qvalue_network": critic}


def _loss(h: int = 1, model_step=None, seed: int = 0, zero_critic: bool = False, **kw) -> FQILoss:
    return FQILoss(2, 1, action_bounds=A_BOUNDS, observation_bounds=S_BOUNDS, reward_bounds=R_BOUNDS, gamma=GAMMA,
                   num_target_actions=4, seed=seed, model_horizon=h, model_step=model_step,
                   **_nets(seed, zero_critic), **kw)


def _shrink(state: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """A model that ignores the action: s' = 0.5 s, r = the share of |theta| left, in [0, 1]."""
    nxt = 0.5 * state
    return nxt, 1.0 - nxt[..., 0].abs() / torch.pi


def test_h_step_backup_is_the_discounted_model_return_plus_the_tail_value() -> None:
    batch = _batch(32)
    batch["next", "terminated"][:4] = True
    y = _loss(3, _shrink, zero_critic=True).backup_target(batch)
    s1 = batch["next", "observation"]
    s2, r1 = _shrink(s1, None)
    _, r2 = _shrink(s2, None)
    alive = (~batch["next", "terminated"].squeeze(-1)).float()
    want = batch["next", "reward"].squeeze(-1) + alive * (GAMMA * r1 + GAMMA**2 * r2)
    assert torch.allclose(y, want, atol=1e-6)
    assert torch.equal(y[:4], batch["next", "reward"][:4, 0])  # terminated: r_0 alone

    # with a live critic the tail is gamma^H V(s_H), V the one-step backup's V (same decoder draws)
    live, one = _loss(3, _shrink), _loss(1)
    s3, _ = _shrink(s2, None)
    tail_batch = batch.clone()
    tail_batch["next", "observation"] = s3
    tail_batch["next", "reward"] = torch.zeros(32, 1)
    # the H-step loss draws latents twice (two greedy actions) before V(s_3): skip as many draws
    for _ in range(2):
        one._next_state_value(one._obs(s1), one.num_target_actions)
    v3 = one.backup_target(tail_batch) / GAMMA
    assert torch.allclose(live.backup_target(batch), want + alive * GAMMA**3 * v3, atol=1e-5)


def test_rollouts_step_the_greedy_action_of_the_target_networks() -> None:
    seen = []

    def record(state, action):
        seen.append((state.clone(), action.clone()))
        return _shrink(state, action)

    loss = _loss(2, record)
    batch = _batch(16)
    probe = _loss(1)  # same nets and generator: its first draw is the rollout's
    value, greedy = probe._next_state_value(probe._obs(batch["next", "observation"]), 4, return_action=True)
    loss.backup_target(batch)
    (state, action), = seen
    assert torch.equal(state, batch["next", "observation"])
    assert torch.allclose(action, probe.action_box.unnormalize(greedy))
    assert ((action >= -2) & (action <= 2)).all()
    # the greedy action attains V: the target critics' lmbda-mix at it is the max over candidates
    feats = probe._obs(state)
    with probe.target_qvalue_network_params.to_module(probe.qvalue_network):
        q = probe.qvalue_network(feats, greedy)
    assert torch.allclose(probe.lmbda * q.min(-1).values + (1 - probe.lmbda) * q.max(-1).values, value, atol=1e-6)


def test_horizon_one_is_the_one_step_backup_bit_for_bit() -> None:
    batch = _batch(64)
    assert torch.equal(_loss(1, _shrink).backup_target(batch), FQILoss(
        2, 1, action_bounds=A_BOUNDS, observation_bounds=S_BOUNDS, reward_bounds=R_BOUNDS, gamma=GAMMA,
        num_target_actions=4, seed=0, **_nets(0)).backup_target(batch))


def test_training_with_the_h_step_backup_runs_and_resumes_its_policy(tmp_path) -> None:
    rb = memmap_replay_buffer(tmp_path / "data", max_size=256, data=_batch(256))
    loss = _loss(3, _shrink)
    trainer = OfflineTrainer(loss, rb, total_updates=20, batch_size=32, progress_bar=False, seed=0)
    trainer.train()
    assert trainer.updates == 20
    out = loss(_batch(32))
    assert torch.isfinite(out["loss_qvalue"]) and torch.isfinite(out["target_value"])
    rebuilt = _loss(3)  # a trained loss rebuilt for its policy needs no model
    rebuilt.load_state_dict(loss.state_dict())
    obs = TensorDict({"observation": _batch(8)["observation"]}, [8])
    assert torch.equal(rebuilt.policy(seed=1)(obs.clone())["action"], loss.policy(seed=1)(obs.clone())["action"])
    with pytest.raises(ValueError, match="needs model_step"):
        rebuilt(_batch(8))


def _bad_model(state, action):
    return state[:, :1], torch.zeros(state.shape[0])


@pytest.mark.parametrize("kw, message", [
    (dict(model_horizon=0), "model_horizon must be an integer >= 1, got 0"),
    (dict(model_horizon=2.5), "model_horizon must be an integer >= 1, got 2.5"),
    (dict(model_horizon=True), "model_horizon must be an integer >= 1, got True"),
    (dict(model_horizon=2, sample_mode="k_samples"), "single-sample backups only"),
    (dict(model_horizon=2, reward_bounds=None), "needs reward_bounds"),
    (dict(model_horizon=2, model_step="f"), "model_step must be callable"),
])
def test_bad_settings_are_refused(kw, message) -> None:
    args = dict(action_bounds=A_BOUNDS, observation_bounds=S_BOUNDS, reward_bounds=R_BOUNDS, gamma=GAMMA)
    args.update(kw)
    with pytest.raises(ValueError, match=message):
        FQILoss(2, 1, **args)


def test_robust_stacked_and_bad_model_are_refused(tmp_path) -> None:
    with pytest.raises(ValueError, match="robust targets are one-step operators"):
        RFQILoss(2, 1, action_bounds=A_BOUNDS, observation_bounds=S_BOUNDS, reward_bounds=R_BOUNDS,
                 divergence="tv", rho=0.3, tv_target="closed_form", tv_floor="zero", model_horizon=2)
    with pytest.raises(ValueError, match="model_step returned next states"):
        _loss(2, _bad_model).backup_target(_batch(8))
    with pytest.raises(ValueError, match="model_horizon=2: the stacked trainer has the one-step backup only"):
        StackedOfflineTrainer([_loss(1), _loss(2, _shrink)], _batch(64), [0, 1], batch_size=16)


def test_config_key_validation_and_stacking_rule() -> None:
    from torchrl_dr.config import offline_method_key, validate

    cfg = _compose(["experiment=pendulum", "algo.mvr_fqi.model_horizon=10"])
    validate(cfg)
    assert offline_method_key({"robust": False, "model_horizon": 10})["model_horizon"] == 10
    assert "model_horizon" not in offline_method_key({"robust": False, "model_horizon": 1})
    for override, message in (("algo.fqi.model_horizon=3", "data='simulator'"),
                              ("algo.mvr_rfqi.model_horizon=3", "robust=True"),
                              ("algo.mvr_fqi.model_horizon=0", "algo.mvr_fqi.model_horizon=0 must be an integer >= 1")):
        with pytest.raises(ValueError, match=message):
            validate(_compose(["experiment=pendulum", override]))
