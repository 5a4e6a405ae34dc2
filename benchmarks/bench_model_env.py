"""Transitions/s of GPModelEnv (n = 2000 training points, batch 1024) vs the true Reacher simulator.

The GP is trained on ``--train`` uniform random Reacher transitions (shipped Reacher hyperparameters)
and stepped through TorchRL (``env.step`` on a [1024] TensorDict) in ``mean`` mode, ``sample`` mode
and with K = 8 next-state samples; the simulator is stepped the same way through ``SimulatorEnv``,
and also called raw (``Simulator.query`` + ``reward``).

It also times the GP's mean path alone (``posterior(x, return_var=False)``: float64 tiles of
addmm + exp + mv, see ``GPDynamicsModel._posterior_mean_tiled``) against the direct float64 kernel
contraction K(x, X) w it replaces, and measures the error a float32 evaluation of the same tiles
would make, relative to each output's training-target std (the reason the path stays float64),
and the floor of any exact float64 mean: the exponentials alone (one per kernel group, query point
and training point, on tiles of the mean path's size), as milliseconds and as transitions/s. It
also bounds every float32 route: ``float32_floor_*`` times addmm + exp + mv in float32 on the same
tiles (the least any float32 mean path costs), ``float32_best_kernel_*`` is the error left when only
the exponentials are float32 (exponent in float64 from centred inputs, its rounding compensated,
contraction in float64), and ``mean_cancellation_max`` is max sum_i |w_i k_i| / std, the factor
by which K^{-1} y's cancellation amplifies float32 exp's own rounding.

The same env and mean path also run through the fused C kernel (``GPDynamicsModel(mean_kernel=
"native")``, :mod:`torchrl_dr.models.gp_mean_native`: exponent, 2^y and contraction with w in
registers, no kernel tile in memory): ``model_env_native_tps`` and ``model_env_native_over_simulator``
beside the tiled path's, ``mean_path_native_ms`` and its error against the direct float64 kernel,
``native_mean_max_err_over_target_std`` (the bar: 1e-4). They are null on a GPU (the kernel is
CPU-only).

``--device cuda`` puts the GP, and so the learned env and the mean paths, on the GPU (the true
simulator's env stays on the CPU, as in the pipeline); it is refused up front without CUDA. The
JSON names the device (and the GPU's name off the CPU).

Prints one JSON object::

    {"model_env_tps", "model_env_sample_tps", "model_env_k8_tps", "simulator_tps",
     "simulator_query_tps", "model_env_over_simulator", "goal_model_env_ge_simulator",
     "mean_path_ms", "direct_mean_ms", "kernel_groups", "float64_exp_floor_ms", "float64_exp_floor_tps",
     "float32_floor_ms", "float32_floor_tps", "float32_mean_max_err_over_target_std",
     "float32_best_kernel_max_err_over_target_std", "mean_cancellation_max", "model_env_native_tps",
     "model_env_native_over_simulator", "goal_model_env_native_ge_simulator", "mean_path_native_ms",
     "native_mean_max_err_over_target_std", "native_vectorized", "native_openmp", "train_points", "batch", ...}
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import platform
import time

import torch
from tensordict import TensorDict

from torchrl_dr.config import validate_device
from torchrl_dr.envs import GPModelEnv, SimulatorEnv, make_simulator
from torchrl_dr.models import GPDynamicsModel
from torchrl_dr.loggers import library_logs_to_stderr


_ON_CUDA = {"device": None}  # set by main for --device cuda


def _sync() -> None:
    """Waits for queued GPU work (a no-op on the CPU), so that wall times are the work's."""
    if _ON_CUDA["device"] is not None:
        torch.cuda.synchronize(_ON_CUDA["device"])


def _cpu_model() -> str:
    """The CPU's model name (Linux ``/proc/cpuinfo``; ``platform.processor()`` elsewhere)."""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _tps(step, batch: int, min_time: float, repeats: int) -> float:
    step()  # warm-up
    best = 0.0
    for _ in range(repeats):
        _sync()
        calls, t0 = 0, time.perf_counter()
        while True:
            step()
            calls += 1
            _sync()
            el = time.perf_counter() - t0
            if el >= min_time:
                break
        best = max(best, calls * batch / el)
    return best


def _mean_paths(model: GPDynamicsModel, x: torch.Tensor, min_time: float) -> dict[str, object]:
    """ms of the tiled mean path vs the direct contraction, and the float32 error of the tiles."""
    w, (a, _), c = model._mean_weights()

    def direct():
        return (model.kernel(x, model.train_inputs) @ w[:, :, None])[..., 0].mT

    def ms(fn) -> float:
        fn()
        _sync()
        calls, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < min_time:
            fn()
            _sync()
            calls += 1
        return round(1e3 * (time.perf_counter() - t0) / max(calls, 1), 2)

    ref = direct()
    b = x.float()[None] / model.lengthscales.float()[:, None, :]
    e = torch.baddbmm(c.float()[:, None, :], b, a.float().mT).exp_()
    mean32 = ((e @ w.float()[:, :, None])[..., 0] * torch.exp(-0.5 * (b * b).sum(-1))).mT.double()
    std = model.train_targets.std(0)
    err = ((mean32 - ref).abs().max(0).values / std).max().item()
    # the best a float32 kernel can do: the exponent in float64 (centred inputs, no cancellation in
    # ‖x - x_i‖²), rounded to float32 for exp, the rounding of the exponent compensated to first
    # order, and the contraction with w in float64; what is left is float32 exp's own rounding,
    # amplified by the cancellation sum_i |w_i k_i| / |sum_i w_i k_i| of K^{-1} y
    x_tr = model.train_inputs
    centre = x_tr.mean(0)
    best32, amplification = torch.empty_like(ref), 0.0
    for l in range(model.output_dim):
        at = (x_tr - centre) / model.lengthscales[l]
        bt = (x - centre) / model.lengthscales[l]
        u = (2 * torch.log(model.signal_std[l]) - 0.5 * (at * at).sum(-1)[None] - 0.5 * (bt * bt).sum(-1)[:, None]
             + bt @ at.mT)
        u32 = u.float()
        k = u32.exp().double() * (1 + (u - u32.double()))
        best32[:, l] = k @ w[l]
        amplification = max(amplification, float(((k.abs() @ w[l].abs()) / std[l]).max()))
    err_best = ((best32 - ref).abs().max(0).values / std).max().item()
    tiled = model.posterior(x, return_var=False)[0]
    # the floor of any exact float64 evaluation: one exp per (kernel group, query, training point),
    # timed alone on tiles of the mean path's size (no addmm, no contraction)
    _, groups = model._mean_tiles()
    n, bsz = model.train_inputs.shape[0], x.shape[0]
    tile = model._mean_tile_rows(n)  # the mean path's own tile
    src = -torch.rand(tile, n, dtype=torch.float64, device=x.device)
    buf = torch.empty_like(src)

    def exps():
        for _ in groups:
            for _s in range(0, bsz, tile):
                torch.exp(src, out=buf)

    exp_ms = ms(exps)
    # the floor of any float32 tiled path: addmm + exp + mv in float32 on the same tiles
    a32, c32, w32 = a.float().mT.contiguous(), c.float(), w.float()
    b32 = b.float()
    buf32 = torch.empty(min(tile, bsz), n, dtype=torch.float32, device=x.device)
    out32 = torch.empty(bsz, dtype=torch.float32, device=x.device)

    def tiles32():
        for group in groups:
            l = group[0]
            for s in range(0, bsz, tile):
                e32 = torch.addmm(c32[l], b32[l, s : s + tile], a32[l], out=buf32[: min(tile, bsz - s)]).exp_()
                for m in group:
                    torch.mv(e32, w32[m], out=out32[s : s + tile])

    f32_ms = ms(tiles32)
    return {
        "mean_path_ms": ms(lambda: model.posterior(x, return_var=False)),
        "direct_mean_ms": ms(direct),
        "kernel_groups": len(groups),
        "float64_exp_floor_ms": exp_ms,
        "float64_exp_floor_tps": round(1e3 * bsz / exp_ms, 1) if exp_ms else None,
        "mean_path_max_abs_diff_vs_direct": float((tiled - ref).abs().max()),
        "float32_floor_ms": f32_ms,
        "float32_floor_tps": round(1e3 * bsz / f32_ms, 1) if f32_ms else None,
        "float32_mean_max_err_over_target_std": float(f"{err:.3g}"),
        "float32_best_kernel_max_err_over_target_std": float(f"{err_best:.3g}"),
        "mean_cancellation_max": float(f"{amplification:.3g}"),
    }


def _native(model: GPDynamicsModel, sim, td: TensorDict, x: torch.Tensor, args, simulator_tps: float) -> dict:
    """The learned env and the mean path through the fused C kernel (``mean_kernel="native"``), CPU only."""
    keys = ("model_env_native_tps", "model_env_native_over_simulator", "goal_model_env_native_ge_simulator",
            "mean_path_native_ms", "native_mean_max_err_over_target_std", "native_vectorized", "native_openmp")
    if x.device.type != "cpu":
        return dict.fromkeys(keys)
    from torchrl_dr.models.gp_mean_native import load_native_mean

    native = copy.deepcopy(model)
    native.mean_kernel = "native"
    ref = model.posterior(x)[0]  # the direct float64 kernel (the variance forces it)
    err = ((native.posterior(x, return_var=False)[0] - ref).abs().max(0).values / model.train_targets.std(0)).max()
    env = GPModelEnv(native, sim, seed=0, mode="mean")
    tps = round(_tps(lambda: env.step(td.clone()), args.batch, args.min_time, args.repeats), 1)
    fn = lambda: native.posterior(x, return_var=False)  # noqa: E731
    fn()
    calls, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < args.min_time:
        fn()
        calls += 1
    return {"model_env_native_tps": tps, "model_env_native_over_simulator": round(tps / simulator_tps, 3),
            "goal_model_env_native_ge_simulator": tps >= simulator_tps,
            "mean_path_native_ms": round(1e3 * (time.perf_counter() - t0) / calls, 2),
            "native_mean_max_err_over_target_std": float(f"{float(err):.3g}"),
            "native_vectorized": bool(load_native_mean().gp_mean_vectorized()),
            "native_openmp": bool(load_native_mean().gp_mean_openmp())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--train", type=int, default=2000)
    parser.add_argument("--batch", type=int, default=1024)
    parser.add_argument("--min-time", type=float, default=2.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--device", default="cpu", help="where the GP and the learned env compute (cpu, cuda, ...)")
    args = parser.parse_args()
    device = validate_device(args.device, "--device")  # refused before any work when absent
    load_before = os.getloadavg()[0]
    sim = make_simulator("reacher")
    g = torch.Generator().manual_seed(0)
    lo, hi = sim.state_bounds
    alo, ahi = sim.action_bounds
    s = lo + (hi - lo) * torch.rand(args.train, sim.state_dim, generator=g)
    a = alo + (ahi - alo) * torch.rand(args.train, sim.action_dim, generator=g)
    model = GPDynamicsModel.from_simulator(sim, hyperparams="reacher")
    model.add_transitions(s, a, sim.query(s, a))
    if device.type != "cpu":
        model = model.to(device)  # the learned env then steps there (GPModelEnv's device: the GP's)
    init = sim.sample_initial_state(args.batch, generator=g)
    act = alo + (ahi - alo) * torch.rand(args.batch, sim.action_dim, generator=g)
    td = TensorDict({"observation": init, "action": act, "step_count": torch.zeros(args.batch, 1, dtype=torch.int64)},
                    [args.batch])
    td_model = td if device.type == "cpu" else td.to(device)
    res: dict[str, object] = {"train_points": args.train, "batch": args.batch, "device": str(device)}
    if device.type == "cuda":
        res["gpu"] = torch.cuda.get_device_name(device)
        _ON_CUDA["device"] = device
    for key, kw in (("model_env_tps", dict(mode="mean")), ("model_env_sample_tps", dict(mode="sample")),
                    ("model_env_k8_tps", dict(mode="mean", num_samples=8))):
        env = GPModelEnv(model, sim, seed=0, **kw)
        res[key] = round(_tps(lambda env=env: env.step(td_model.clone()), args.batch, args.min_time, args.repeats), 1)
    senv = SimulatorEnv(sim, seed=0)
    res["simulator_tps"] = round(_tps(lambda: senv.step(td.clone()), args.batch, args.min_time, args.repeats), 1)

    def raw():
        nxt = sim.query(init, act)
        sim.reward(init, act, nxt)

    res["simulator_query_tps"] = round(_tps(raw, args.batch, args.min_time, args.repeats), 1)
    res["model_env_over_simulator"] = round(res["model_env_tps"] / res["simulator_tps"], 3)
    res["goal_model_env_ge_simulator"] = res["model_env_tps"] >= res["simulator_tps"]
    x = model.normalize_input(init.to(device), act.to(device))
    res.update(_mean_paths(model, x, args.min_time))
    res.update(_native(model, sim, td_model, x, args, res["simulator_tps"]))
    res["load_avg_1min_before_after"] = [round(load_before, 2), round(os.getloadavg()[0], 2)]
    res["torch_threads"] = torch.get_num_threads()
    res["cpu_capability"] = torch.backends.cpu.get_cpu_capability()
    res["cpu_model"] = _cpu_model()
    print(json.dumps(res))


if __name__ == "__main__":
    library_logs_to_stderr()  # stdout is exactly one JSON object
    main()
