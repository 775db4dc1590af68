"""Fitting the VBLL heads (eq. (12) `eq:vbll_loss`): the closed-form solver against Adam.

Definitions.
- Data: N features of dimension d (the profile's `models.encoder.d`) drawn N(0, I) with seeded weights, K = 3
  experts in turn, rewards r = phi^T beta_k + noise (a linear truth per head, so the fit has something to
  find), the profile's `selectors.vbll` and `selectors.standardization` otherwise.
- closed form: `selectors.vbll.solver = 'closed_form'`, coordinate ascent in (q, sigma_eta^2) to the
  profile's tolerance (`components/selectors/vbll.py::closed_form_head`).
- Adam: `solver = 'adam'` for `--adam-epochs` epochs of the profile's batch size and learning rate; its CPU
  time per epoch times the profile's `epochs` estimates a full fit (the pipeline's setting before the closed
  form became the default), since every epoch costs the same.
- Both are timed by the process's CPU time (one torch and one BLAS thread). That the closed form reaches
  the optimum of eq. (12) is tested (tests/components/selectors/test_vbll_closed_form.py), not measured here.

Prints (`name: value unit`): n, d, cpu_s of each, adam_full_fit_estimate_s, speedup (Adam's full-fit
estimate over the closed form's CPU time), the closed form's mean noise variance, machine.

Run: `python benchmarks/bench_vbll_fit.py [--profile paper] [--n 40000] [--adam-epochs 5]`.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # see bench_inference.py

import numpy as np  # noqa: E402
import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from harness import machine_description, report  # noqa: E402

from components.selectors.vbll import fit_vbll_heads  # noqa: E402
from params.profile import load_profile, profile_path  # noqa: E402


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", default="paper", choices=["paper", "paper_v1", "smoke", "paper_full"])
    parser.add_argument("--n", type=int, default=40_000, help="samples N")
    parser.add_argument("--adam-epochs", type=int, default=5, help="Adam epochs timed (>= 1)")
    args = parser.parse_args(argv)
    if args.adam_epochs < 1 or args.n < 30:
        raise SystemExit("--adam-epochs must be >= 1 and --n >= 30")
    torch.set_num_threads(1)
    profile = load_profile(profile_path(args.profile))
    d, K = profile.models.encoder.d, 3
    rng = np.random.default_rng(0)
    phi = rng.standard_normal((args.n, d)).astype(np.float32)
    k = np.arange(args.n) % K
    beta = rng.standard_normal((K, d)) / np.sqrt(d)
    r = -12.0 + 2.0 * np.einsum("nd,nd->n", phi, beta[k]) + rng.standard_normal(args.n)
    vbll, std = profile.selectors.vbll, profile.selectors.standardization
    report("n", args.n, "samples")
    report("d", d, "features")

    fitted, cpu = {}, {}
    for name, update in (
        ("closed form", {"solver": "closed_form"}),
        ("adam", {"solver": "adam", "epochs": args.adam_epochs}),
    ):
        p = vbll.model_copy(update=update)
        t0 = time.process_time()
        fitted[name] = fit_vbll_heads(phi, r, k, p, seed=0, standardization=std)
        cpu[name] = time.process_time() - t0
        report(f"{name} cpu_s", cpu[name], "s")
    adam_full = cpu["adam"] / args.adam_epochs * vbll.epochs
    report(f"adam_full_fit_estimate_s ({vbll.epochs} epochs)", adam_full, "s")
    report("speedup", adam_full / cpu["closed form"], "x")
    report(
        "closed form mean sigma_eta2", float(fitted["closed form"].sigma_eta2.mean()), "standardized units"
    )
    print(f"machine: {machine_description()}", flush=True)


if __name__ == "__main__":
    main()
