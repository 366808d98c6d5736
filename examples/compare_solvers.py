"""Compare QP solvers and controllers on the same synthetic stream: error and step time.

Usage:
    python examples/compare_solvers.py [--model shadow_hand] [--duration 5]
"""

from __future__ import annotations

import argparse

from qpretarget import Retargeter
from qpretarget.metrics import summarize
from qpretarget.solvers import installed_solvers
from qpretarget.synth import fast_trajectory, sample_hpe


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="shadow_hand")
    parser.add_argument("--duration", type=float, default=5.0)
    parser.add_argument("--headless", action="store_true", help="accepted for symmetry")
    args = parser.parse_args()

    hpe_t, frames = sample_hpe(fast_trajectory(duration=args.duration), rate=30.0)
    print(f"{'controller':14s} {'solver':9s} {'tips mm':>8s} {'DIPs mm':>8s} "
          f"{'median us':>10s} {'p99 us':>8s} {'violations':>10s}")
    for controller in ("qp-weighted", "qp-hierarchy"):
        for solver in installed_solvers():
            if solver not in ("daqp", "osqp", "proxqp", "quadprog"):
                continue
            retargeter = Retargeter(args.model, controller=controller, solver=solver)
            summary = summarize(retargeter.run(hpe_t, frames))
            print(f"{controller:14s} {solver:9s} {summary.fingertips_mm:8.3f} "
                  f"{summary.dips_mm:8.3f} {summary.step_median_us:10.0f} "
                  f"{summary.step_p99_us:8.0f} {summary.joint_limit_violations:10d}")


if __name__ == "__main__":
    main()
