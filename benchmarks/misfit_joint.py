"""False alarms of the misfit and tension checks on a joint design made by the model.

Two experiments of one material: the paper's shear scene, 30 readings with 1 % noise
(of the wall speed) and the wall stress with 1 % error bars each, A drawn from its prior,
mu_s and b known; a MAP + Laplace joint fit of both (1000 draws), whose tension check
fits each alone. Neither check should fire more often than its level: misfit 1 % per fit
(0.5 % per experiment, Bonferroni), tension 3 sd (0.27 % per compared quantity).

Run: `python benchmarks/misfit_joint.py [--datasets 100] [--out benchmarks/results/sbc_misfit]`.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import calib  # noqa: E402
from calib._inference.priors import default_priors  # noqa: E402

KNOWN = dict(mu_s=0.205, b=1.35)


def main(args):
    scene = calib.Shear()
    y = np.linspace(0.0, float(scene.H), 32)[1:-1]
    prior = default_priors()["A"]
    rng = np.random.default_rng(args.seed)
    key = jax.random.PRNGKey(args.seed)
    sigma = 0.01 * float(scene.U)
    rows, start = [], time.perf_counter()
    for i in range(args.datasets):
        A = float(prior.sample(jax.random.fold_in(key, i)))
        sol = calib.solve(scene, dict(KNOWN, A=A), jnp.asarray(np.append(y, scene.H)))
        u, tau = np.asarray(sol.u[:-1]), float(sol.tau[-1])
        data = [calib.Data(scene, y, u + sigma * rng.standard_normal(y.size), sigma=sigma,
                           wall_stress=tau * (1 + 0.01 * rng.standard_normal()),
                           wall_stress_sigma=0.01 * tau) for _ in range(2)]
        fit = calib.fit(data, known=KNOWN, method=calib.MAP(num_draws=1000), seed=i,
                        progress=False)
        compared = [e for e in fit.tension if e.get("sd") is not None]
        rows.append(dict(A=A, p=[m["p_value"] for m in fit.misfit],
                         misfit=any(m["flagged"] for m in fit.misfit),
                         tension_sd=max(e["sd"] for e in compared),
                         tension=any(e["flagged"] for e in compared)))
    p = np.array([r["p"] for r in rows]).ravel()
    sd = np.array([r["tension_sd"] for r in rows])
    summary = dict(datasets=args.datasets, misfit_alarms=int(sum(r["misfit"] for r in rows)),
                   tension_alarms=int(sum(r["tension"] for r in rows)),
                   p_below=[float(np.mean(p < q)) for q in (0.005, 0.05, 0.1)],
                   mean_p=float(p.mean()), tension_sd_mean=float(sd.mean()),
                   tension_sd_max=float(sd.max()), seconds=time.perf_counter() - start)
    print(json.dumps(summary, indent=1))
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        with open(os.path.join(args.out, "joint.json"), "w") as f:
            json.dump(dict(summary=summary, rows=rows), f, indent=1)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", type=int, default=100)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--out", default="benchmarks/results/sbc_misfit")
    main(parser.parse_args())
