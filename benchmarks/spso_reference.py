"""SPSO on the reference scenario (``spso-christmas``) against the reference Octave runs.

Runs our SPSO (``companion/planning/spso.py``, synchronous global-best update) with the
reference budget (nPop 500, MaxIt 200) on the ``spso`` cost profile over several seeds and
compares the final-cost distribution and the wall time per run with the reference Octave runs
of ``reference/spso.md`` section 9 (final costs 4702.19, 4741.02, 4686.30; about 480-500 s CPU
per run).

    python benchmarks/spso_reference.py --out results/spso_reference.json [--seeds 10]
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
from _common import command_line, machine_info, parse_seeds, summary, write_json

REFERENCE_COSTS = [4702.19, 4741.02, 4686.30]
REFERENCE_CPU_S_PER_RUN = (480.0, 500.0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="JSON output file")
    ap.add_argument("--seeds", type=int, default=10, help="number of seeds (default 10)")
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--population", type=int, default=500)
    ap.add_argument("--iterations", type=int, default=200)
    args = ap.parse_args(argv)

    from scipy.stats import mannwhitneyu

    from companion.config import struct_to_dict
    from companion.planning.optimize import load_params, run_optimizer
    from companion.planning.problem_builder import build_problem
    from companion.world.model import load_world

    world = load_world("spso-christmas")
    problem = build_problem(world, "reference", encoding="spherical", profile="spso", init="spso")
    params = load_params("spso", "reference")
    runs = []
    for seed in parse_seeds(args.seeds, args.first_seed):
        res = run_optimizer(
            "spso",
            problem,
            seed=seed,
            population=args.population,
            iterations=args.iterations,
            params=params,
        )
        runs.append(
            {
                "seed": seed,
                "final_cost": res.best_cost,
                "init_passes": res.init_passes,
                "init_cost": res.init_cost,
                "evaluations": res.evaluations,
                "wall_time_s": res.wall_time_s,
                "cpu_time_s": res.extra["cpu_time_s"],
                "objective_time_s": res.extra["objective_time_s"],
                "cost_history": res.cost_history,
                "best_x": res.best_x,
            }
        )
        print(
            f"seed {seed}: final {res.best_cost:.2f}  T={res.init_passes}  "
            f"evals {res.evaluations}  wall {res.wall_time_s:.2f} s",
            file=sys.stderr,
        )
    finals = [r["final_cost"] for r in runs]
    mw = mannwhitneyu(finals, REFERENCE_COSTS, alternative="two-sided") if len(finals) > 1 else None
    ref = summary(REFERENCE_COSTS)
    ours = summary(finals)
    payload = {
        "benchmark": "spso_reference",
        "command": command_line(),
        "machine": machine_info(),
        "world": "spso-christmas",
        "scenario": "reference",
        "profile": "spso",
        "params": {
            **struct_to_dict(params),
            "population": args.population,
            "iterations": args.iterations,
        },
        "seeds": [r["seed"] for r in runs],
        "final_cost": ours,
        "wall_time_s": summary(r["wall_time_s"] for r in runs),
        "cpu_time_s": summary(r["cpu_time_s"] for r in runs),
        "objective_share": float(
            np.median([r["objective_time_s"] / r["wall_time_s"] for r in runs])
        ),
        "reference": {
            "final_costs": REFERENCE_COSTS,
            "final_cost": ref,
            "cpu_s_per_run": REFERENCE_CPU_S_PER_RUN,
            "source": "reference/spso.md section 9 (GNU Octave 7.3.0, nPop 500, MaxIt 200)",
        },
        "comparison": {
            "mannwhitney_u_two_sided": None
            if mw is None
            else {"U": float(mw.statistic), "p": float(mw.pvalue)},
            "median_difference": ours.get("median", float("nan")) - ref["median"],
            "reference_inside_our_range": bool(
                ours.get("min", np.inf) <= min(REFERENCE_COSTS)
                and max(REFERENCE_COSTS) <= ours.get("max", -np.inf)
            ),
            "speedup_vs_reference_cpu": float(np.mean(REFERENCE_CPU_S_PER_RUN))
            / float(np.median([r["cpu_time_s"] for r in runs])),
        },
        "runs": runs,
    }
    write_json(args.out, payload)
    print(
        f"final cost median {ours.get('median', float('nan')):.2f} "
        f"(IQR {ours.get('q1', float('nan')):.2f}-{ours.get('q3', float('nan')):.2f}), "
        f"reference {REFERENCE_COSTS}; wall median {payload['wall_time_s'].get('median'):.3f} s"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
