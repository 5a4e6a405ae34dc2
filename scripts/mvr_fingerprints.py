"""Fingerprints (sha256 prefixes) of GP / MVR outputs, to compare two checkouts bit for bit.

Usage: ``PYTHONPATH=<checkout> python scripts/mvr_fingerprints.py out.json`` for each checkout,
then ``cmp`` the two JSON files. Covers MVR in float32 / float64, with refinement, batch mode,
random strategy, pool refresh and Reacher; per run: the max-sigma trace, inputs, Cholesky factor,
state-dict bytes, posterior mean / variance (direct and tiled), predict mean / std, the tracked
candidate variances and the queried observations. Used to check that splitting the GP
module (models/linalg.py, models/transition.py) changed no number.
"""
import hashlib, io, json, sys
import torch
from torchrl_dr.envs import make_simulator
from torchrl_dr.models import GPDynamicsModel
from torchrl_dr.collectors.mvr import MVRCollector

def h(t):
    return hashlib.sha256(t.detach().contiguous().numpy().tobytes()).hexdigest()[:16]

def sd_hash(m):
    buf = io.BytesIO(); torch.save(m.state_dict(), buf)
    return hashlib.sha256(buf.getvalue()).hexdigest()[:16]

out = {}
cfgs = {
  "pend_f32": ("pendulum", 60, dict()),
  "pend_f64_refine": ("pendulum", 40, dict(pool_dtype=torch.float64, refine_top=4, refine_steps=5)),
  "pend_batch": ("pendulum", 40, dict(queries_per_batch=5, num_candidates=512)),
  "cart_random": ("cartpole", 50, dict(strategy="random")),
  "cart_f64": ("cartpole", 80, dict(pool_dtype=torch.float64, pool_refresh_every=30, num_candidates=1024)),
  "reacher_f32": ("reacher", 300, dict(num_candidates=1024, model_sync_every=32)),
}
for name, (env, budget, kw) in cfgs.items():
    sim = make_simulator(env, noise_std=0.01)
    model = GPDynamicsModel.from_simulator(sim)
    col = MVRCollector(sim, model, budget, seed=3, progress=False, **kw)
    col.run()
    g = torch.Generator().manual_seed(0)
    x = torch.rand(64, model.input_dim, generator=g, dtype=torch.float64) * 2 - 1
    mean, var = model.posterior(x)
    mean2, _ = model.posterior(x, return_var=False)
    s = sim.sample_initial_state(8, generator=g); a = torch.zeros(8, sim.action_dim, dtype=s.dtype)
    nxt, std = model.predict(s, a)
    out[name] = dict(trace=h(torch.tensor(col.max_sigma_trace, dtype=torch.float64)),
                     x=h(model.train_inputs), L=h(model.cholesky), sd=sd_hash(model),
                     mean=h(mean), var=h(var), mean_tiled=h(mean2), pred=h(nxt), std=h(std),
                     sigma2=h(col.candidate_variance), obs=h(col.transitions["observation"]))
json.dump(out, open(sys.argv[1], "w"), indent=1)
print("done", sys.argv[1])
