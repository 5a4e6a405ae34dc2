"""Evaluation harness and report: batched perturbation rollouts, results.csv, plots, Table 2."""

from __future__ import annotations

import math
import statistics

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from torchrl_dr.modules import MPCPolicy
from torchrl_dr.envs import make_simulator
from torchrl_dr.envs.torchrl_env import SimulatorEnv
from torchrl_dr.eval.harness import (
    RESULT_COLUMNS,
    EvalMethod,
    Perturbation,
    evaluate,
    evaluation_sims,
    point_seed,
    read_results,
    rollout_returns,
    write_results,
)
from torchrl_dr.eval.report import aggregate, make_report, queries_table


class _Linear(torch.nn.Module):
    """A fixed linear feedback law u = clip(-k . s) (a deterministic test policy)."""

    def __init__(self, gains):
        super().__init__()
        self.k = torch.tensor(gains)

    def forward(self, obs):
        return (-(obs * self.k).sum(-1, keepdim=True)).clamp(-2.0, 2.0)


def _policy(gains=(3.0, 0.5)):
    return TensorDictModule(_Linear(gains), in_keys=["observation"], out_keys=["action"])


def test_evaluation_sims_modes_and_knobs():
    sim = make_simulator("pendulum")
    rel = evaluation_sims(sim, Perturbation("length", "l", [-0.5, 0.0, 1.0]))
    assert [s.params["l"] for _, s, _ in rel] == [0.5, 1.0, 2.0]
    ab = evaluation_sims(sim, Perturbation("mass", "m", [0.3, 3.0], mode="absolute", fixed={"g": 9.0}))
    assert [s.params["m"] for _, s, _ in ab] == [0.3, 3.0]
    assert all(s.params["g"] == 9.0 for _, s, _ in ab)
    both = evaluation_sims(sim, Perturbation("lm", "l, m", [1.0]))
    assert (both[0][1].params["l"], both[0][1].params["m"]) == (2.0, 2.0)
    ra = evaluation_sims(sim, Perturbation("ra", "random_action", [0.0, 0.7]))
    assert [e for _, _, e in ra] == [0.0, 0.7] and ra[1][1].params == sim.params
    # the nominal simulator is never mutated and each point gets a fresh counter
    assert sim.params["l"] == 1.0 and all(s is not sim for _, s, _ in rel)


@pytest.mark.parametrize(
    "pert, match",
    [
        (lambda: Perturbation("x", "length", [0.1]), "unknown knob"),
        (lambda: Perturbation("x", "random_action", [1.5]), r"\[0, 1\]"),
        (lambda: Perturbation("x", "l", []), "empty"),
        (lambda: Perturbation("x", "l", [float("nan")]), "not finite"),
        (lambda: Perturbation("x", "l", [0.1], mode="log"), "mode"),
    ],
)
def test_bad_perturbations_raise(pert, match):
    with pytest.raises(ValueError, match=match):
        evaluation_sims(make_simulator("pendulum"), pert())


def test_non_physical_perturbation_raises():
    with pytest.raises(ValueError, match="must be > 0"):
        evaluation_sims(make_simulator("pendulum"), Perturbation("x", "l", [-1.0]))


def test_batched_rollout_equals_episode_by_episode_oracle():
    sim = make_simulator("pendulum").perturbed("l", 0.3)
    policy = _policy()
    gen = torch.Generator().manual_seed(5)
    batched = rollout_returns(sim, policy, 6, gen)
    # oracle: same initial states, one episode at a time, scalar python accumulation
    s0 = sim.sample_initial_state(6, generator=torch.Generator().manual_seed(5))
    law = _Linear((3.0, 0.5))
    for i in range(6):
        s, ret = s0[i], 0.0
        for _ in range(sim.horizon):
            a = law(s[None])[0]
            s_next = sim.query(s, a)
            ret += float(sim.reward(s, a, s_next))
            s = s_next
        assert batched[i].item() == pytest.approx(ret, rel=1e-5, abs=1e-3)


def test_random_action_probability_one_ignores_the_policy():
    sim = make_simulator("pendulum")
    a = rollout_returns(sim, _policy((3.0, 0.5)), 4, torch.Generator().manual_seed(1), random_action_prob=1.0)
    b = rollout_returns(sim, _policy((-5.0, 2.0)), 4, torch.Generator().manual_seed(1), random_action_prob=1.0)
    torch.testing.assert_close(a, b)
    c = rollout_returns(sim, _policy((3.0, 0.5)), 4, torch.Generator().manual_seed(1), random_action_prob=0.0)
    assert not torch.allclose(a, c)


def test_policy_with_wrong_action_shape_raises():
    bad = TensorDictModule(lambda obs: obs, in_keys=["observation"], out_keys=["action"])
    with pytest.raises(ValueError, match="action of shape"):
        rollout_returns(make_simulator("pendulum"), bad, 2, torch.Generator().manual_seed(0))


def test_evaluate_rows_columns_and_common_random_numbers(tmp_path):
    sim = make_simulator("pendulum")
    methods = [EvalMethod("A", _policy((3.0, 0.5)), queries=60), EvalMethod("B", _policy((1.0, 0.1)), queries=10**4)]
    perts = [Perturbation("length", "l", [0.0, 0.5]), Perturbation("random_action", "random_action", [0.0, 1.0])]
    rows = evaluate(sim, methods, perts, episodes=3, seed=7)
    assert len(rows) == 2 * 4 * 3
    assert all(set(r) == set(RESULT_COLUMNS) for r in rows)
    assert {r["queries"] for r in rows if r["method"] == "A"} == {60}
    # at e = 1 both methods see the same uniform actions and initial states: equal returns
    at_one = [r["return"] for r in rows if r["perturbation"] == "random_action" and r["value"] == 1.0]
    assert at_one[:3] == pytest.approx(at_one[3:])
    # evaluation queries of the perturbed simulators are not charged to the nominal one
    assert sim.num_queries == 0
    path = write_results(rows, tmp_path / "results.csv")
    back = read_results(path)
    assert [(r["method"], r["value"], r["episode"]) for r in back] == [(r["method"], r["value"], r["episode"]) for r in rows]
    assert [r["return"] for r in back] == [r["return"] for r in rows]  # repr round trip is exact


def test_mpc_planning_queries_are_counted_per_episode():
    sim = make_simulator("cartpole")
    plan_sim = make_simulator("cartpole")
    mpc = MPCPolicy(SimulatorEnv(plan_sim, seed=0), num_candidates=6, planning_horizon=3, top_k=2, optim_steps=2)
    torch.manual_seed(0)
    rows = evaluate(sim, [EvalMethod("MPC", mpc, queries=0, planning_counter=lambda: plan_sim.num_queries)],
                    [Perturbation("force_mag", "force_mag", [0.0])], episodes=2, seed=0)
    per_step = 6 * 2 * 3
    assert plan_sim.num_queries == 2 * sim.horizon * per_step
    assert {r["queries"] for r in rows} == {sim.horizon * per_step}
    assert {r["queries_per_step"] for r in rows} == {per_step}
    assert "36/step" in queries_table(rows)


def test_mpc_plans_better_than_zero_action():
    """CEM with the true dynamics beats doing nothing on the swing-up (a sanity oracle)."""
    sim = make_simulator("cartpole")
    torch.manual_seed(0)
    mpc = MPCPolicy(SimulatorEnv(make_simulator("cartpole"), seed=0), num_candidates=30, planning_horizon=15,
                    top_k=6, optim_steps=3)
    zero = TensorDictModule(lambda obs: torch.zeros(obs.shape[0], 1), in_keys=["observation"], out_keys=["action"])
    r_mpc = rollout_returns(sim, mpc, 2, torch.Generator().manual_seed(0))
    r_zero = rollout_returns(sim, zero, 2, torch.Generator().manual_seed(0))
    assert r_mpc.mean() > r_zero.mean() + 1.0


def _rows():
    rows = []
    for m, q in (("MVR+RFQI", 60), ("SAC", 10000), ("RFQI", 1010000)):
        for v in (0.0, 0.5):
            for ep in range(4):
                rows.append({"method": m, "env": "pendulum", "perturbation": "length", "value": v, "episode": ep,
                             "return": -100.0 * (1 + v) - 7.0 * ep - len(m), "seed": 0, "queries": q,
                             "queries_per_step": 0.0, "diverged": 0})
    return rows


def test_aggregate_mean_and_standard_error_match_statistics():
    agg = aggregate(_rows())
    for (env, pert, method), pts in agg.items():
        for value, mean, se, n in pts:
            rets = [r["return"] for r in _rows() if r["method"] == method and r["value"] == value]
            assert n == 4
            assert mean == pytest.approx(statistics.fmean(rets))
            assert se == pytest.approx(statistics.stdev(rets) / math.sqrt(4))


def test_table2_formats_like_the_paper():
    table = queries_table(_rows())
    assert table.splitlines()[0] == "| env | MVR+RFQI | SAC | RFQI |"
    assert "| pendulum | 60 | 10^4 | 1,010,000 |" in table


def test_make_report_writes_plots_and_markdown_from_csv_alone(tmp_path, capsys):
    write_results(_rows(), tmp_path / "results.csv")
    text = make_report(tmp_path)
    assert (tmp_path / "plot_pendulum_length.png").stat().st_size > 1000
    assert (tmp_path / "report.md").read_text().strip() == text.strip()
    assert "Table 2" in capsys.readouterr().out
    # MVR+RFQI at length 0: returns -108, -115, -122, -129 -> mean -118.5, s.e. stdev / 2 = 4.5
    assert "| 0 | -118.5 ± 4.5 |" in text


def test_report_rejects_a_csv_without_required_columns(tmp_path):
    (tmp_path / "results.csv").write_text("method,env\nA,pendulum\n")
    with pytest.raises(ValueError, match="missing columns"):
        make_report(tmp_path)


def test_diverging_episode_is_reported_and_earns_the_reward_floor(tmp_path):
    """Cartpole at +300 % force under random actions leaves float range: flagged, not hidden."""
    sim = make_simulator("cartpole").perturbed("force_mag", 3.0)
    zero = TensorDictModule(lambda obs: torch.zeros(obs.shape[0], 1), in_keys=["observation"], out_keys=["action"])
    returns, diverged = rollout_returns(sim, zero, 50, torch.Generator().manual_seed(0), random_action_prob=1.0,
                                        return_diverged=True)
    assert diverged.any() and torch.isfinite(returns).all()
    r_min = sim.reward_bounds[0]
    assert (returns[diverged] >= r_min * sim.horizon).all()
    rows = evaluate(make_simulator("cartpole"), [EvalMethod("zero", zero)],
                    [Perturbation("force_mag", "force_mag", [3.0])], episodes=4, seed=0)
    assert {r["diverged"] for r in rows} <= {0, 1}
    write_results(rows, tmp_path / "results.csv")
    assert [r["diverged"] for r in read_results(tmp_path / "results.csv")] == [r["diverged"] for r in rows]


def test_planning_env_survives_diverging_candidates():
    from torchrl.envs.utils import check_env_specs

    from torchrl_dr.envs import PlanningSimulatorEnv

    plan_sim = make_simulator("cartpole").perturbed("force_mag", 3.0)
    env = PlanningSimulatorEnv(plan_sim, seed=0)
    check_env_specs(env, tensordict=env.reset(TensorDict({}, [3])))
    mpc = MPCPolicy(env, num_candidates=30, planning_horizon=25, top_k=3, optim_steps=2)
    before = plan_sim.num_queries
    torch.manual_seed(0)
    td = TensorDict({"observation": torch.tensor([[0.0, 5.0, 1.0, 20.0]] * 2)}, [2])
    action = mpc(td)["action"]
    assert action.shape == (2, 1) and torch.isfinite(action).all()
    assert plan_sim.num_queries - before == 2 * 30 * 25 * 2


def test_one_point_replays_from_its_point_seed():
    # a point's episodes depend only on (seed, sweep, value): rerolling one point alone, with
    # its point_seed stream, gives the evaluation's returns (what the mechanism probes rely on)
    sim = make_simulator("pendulum")
    pert = Perturbation("length", "l", [0.0, 0.5])
    rows = evaluate(sim, [EvalMethod("lin", _policy())], [pert], episodes=3, seed=7)
    for value, psim, e in evaluation_sims(sim, pert):
        gen = torch.Generator().manual_seed(point_seed(7, "length", value))
        again = rollout_returns(psim, _policy(), 3, gen, random_action_prob=e).tolist()
        assert again == [r["return"] for r in rows if r["value"] == value]
    assert point_seed(7, "length", 0.5) != point_seed(7, "length", 0.0) != point_seed(8, "length", 0.0)
