"""``python -m torchrl_dr.theory``: the sample-complexity table of the paper's environments.

For every environment (Pendulum, Cartpole, Reacher with the paper's GP kernels) and every
uncertainty set (KL: Theorem 1, chi^2: Proposition 2, TV: Proposition 3) it prints the N that
the bound requires, with beta_N(delta) and Gamma_{Nd} at that N, and Lemma 1's model-error
bound at the paper's MVR budget. Gamma comes from :class:`InformationGainEstimate` (greedy,
a (1 - 1/e)-approximation of the pool maximum, where computed; the certified spectral upper
bound of the pool beyond). All constants hidden by O(.) are flags.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence

import torch

from torchrl_dr.registry import DIVERGENCES
from torchrl_dr.theory.bounds import LEMMA1_CONSTANT, beta_n, lemma1_model_error_bound, sample_complexity
from torchrl_dr.theory.information_gain import InformationGainEstimate, uniform_pool
from torchrl_dr.theory.settings import PAPER_SETTINGS, paper_kernels

__all__ = ["build_parser", "compute_table", "main"]


def build_parser() -> argparse.ArgumentParser:
    """The CLI's argument parser."""
    p = argparse.ArgumentParser(prog="python -m torchrl_dr.theory", description=__doc__.splitlines()[0])
    p.add_argument("--envs", nargs="+", default=list(PAPER_SETTINGS), choices=list(PAPER_SETTINGS))
    p.add_argument("--divergences", nargs="+", default=list(DIVERGENCES), choices=list(DIVERGENCES))
    p.add_argument("--discount", type=float, default=0.99, help="gamma")
    p.add_argument("--rho", type=float, default=0.1, help="radius rho of the uncertainty set")
    p.add_argument("--epsilon", type=float, default=1.0, help="precision epsilon in (0, 1/(1-gamma))")
    p.add_argument("--delta", type=float, default=0.05, help="failure probability delta")
    p.add_argument("--B", type=float, default=1.0, help="RKHS norm bound B")
    p.add_argument("--sigma", type=float, default=None, help="noise std sigma (default: the env's GP noise, 0.01)")
    p.add_argument("--disc-constant", type=float, default=1.0, help="C of the discretisation assumption")
    p.add_argument("--constant", type=float, default=1.0, help="leading constant C_O hidden by O(.)")
    p.add_argument("--lemma-constant", type=float, default=LEMMA1_CONSTANT, help="c_L of Lemma 1 (2e)")
    p.add_argument("--alpha-kl", type=float, default=None, help="alpha_kl (default 1/(2(1-gamma)rho))")
    p.add_argument("--kl-exponent", choices=("theorem", "proof"), default="theorem")
    p.add_argument("--pool-size", type=int, default=512, help="candidate pool size m for Gamma")
    p.add_argument("--max-greedy", type=int, default=16384, help="greedy steps computed for Gamma")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=str, default=None, help="also write the rows to this JSON file")
    return p


def compute_table(args: argparse.Namespace) -> tuple[list[dict], list[dict]]:
    """Computes the rows of the N table and of the Lemma 1 table."""
    rows, lemma_rows = [], []
    for name in args.envs:
        s = PAPER_SETTINGS[name]
        sigma = s.noise_std if args.sigma is None else args.sigma
        lam = sigma**2
        gen = torch.Generator().manual_seed(args.seed)
        est = InformationGainEstimate(paper_kernels(s), uniform_pool(args.pool_size, s.input_dim, gen), lam,
                                      max_greedy=args.max_greedy)
        for div in args.divergences:
            res = sample_complexity(
                div, info_gain=est, info_gain_source=est.source, state_dim=s.state_dim, input_dim=s.input_dim,
                discount=args.discount, rho=args.rho, epsilon=args.epsilon, delta=args.delta, B=args.B,
                sigma=sigma, noise_var=lam, disc_constant=args.disc_constant, constant=args.constant,
                lemma_constant=args.lemma_constant, alpha_kl=args.alpha_kl, kl_exponent=args.kl_exponent,
            )
            rows.append(dict(env=name, d=s.state_dim, p=s.input_dim, divergence=div, rho=args.rho,
                             n=res.n, beta_n=res.beta, gamma_nd=res.info_gain, gamma_source=res.info_gain_source,
                             paper_budget=s.budget))
        n = s.budget
        b = beta_n(n, args.delta, args.B, sigma, lam, s.input_dim, s.state_dim, args.disc_constant)
        g = est(n * s.state_dim)
        lemma_rows.append(dict(env=name, n=n, beta_n=b, gamma_nd=g, gamma_source=est.source(n * s.state_dim),
                               bound=lemma1_model_error_bound(n, b, s.state_dim, g, args.lemma_constant)))
    return rows, lemma_rows


def _fmt(x: float) -> str:
    return "inf" if math.isinf(x) else f"{x:.3e}"


def main(argv: Sequence[str] | None = None) -> int:
    """Prints the tables; returns the exit code."""
    args = build_parser().parse_args(argv)
    rows, lemma_rows = compute_table(args)
    print(f"Sample complexity N (gamma={args.discount}, rho={args.rho}, epsilon={args.epsilon}, "
          f"delta={args.delta}, B={args.B}, C_O={args.constant}, c_L={args.lemma_constant:.4g})")
    head = f"{'env':<9} {'d':>2} {'p':>3} {'set':<5} {'N':>11} {'beta_N':>10} {'Gamma_Nd':>10} {'Gamma from':<15} {'paper N':>7}"
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r['env']:<9} {r['d']:>2} {r['p']:>3} {r['divergence']:<5} {_fmt(r['n']):>11} {_fmt(r['beta_n']):>10} "
              f"{_fmt(r['gamma_nd']):>10} {r['gamma_source']:<15} {r['paper_budget']:>7}")
    print("\nLemma 1 at the paper's MVR budget: sup ||mu_n - f|| <= c_L beta_n d sqrt(Gamma_nd / n) + 2d / sqrt(n)")
    for r in lemma_rows:
        print(f"{r['env']:<9} n={r['n']:<5} beta_n={_fmt(r['beta_n'])} Gamma_nd={_fmt(r['gamma_nd'])} "
              f"({r['gamma_source']}) bound={_fmt(r['bound'])}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)
    return 0
