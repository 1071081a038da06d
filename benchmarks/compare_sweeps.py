"""Compare two sweep output folders record by record (safebench.compare): the same results, or what differs.

    python benchmarks/compare_sweeps.py runs/slice-local runs/slice-ray [--json out.json]

Prints one line per record (task, agent, mean return and costs, differing fields, trained files and
curve identical or not) and exits 1 when anything but the clock differs. Used for the Ray slice of the
`full` tier in docs/compute.md (baselines/sweeps/full-slice.toml).
"""

from __future__ import annotations

import argparse
import json
import sys

from safebench.compare import compare_sweeps


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a")
    parser.add_argument("b")
    parser.add_argument("--json", help="write the comparison here")
    args = parser.parse_args()
    report = compare_sweeps(args.a, args.b)
    for r in report["records"]:
        costs = " ".join(f"{t} {v:.3f}" for t, v in r["costs"].items())
        if r["files"] is None:
            files = "NOT CHECKED (no runs/ on either side)"
        else:
            files = "n/a" if not r["files"] else ("identical" if all(r["files"].values()) else "DIFFER")
        curve = {None: "n/a", True: "identical", False: "DIFFER"}[r["curve"]]
        fields = ", ".join(r["fields"]) or "none"
        sys.stdout.write(
            f"{r['task']:<18} {r['agent']:<15} return {r['return_mean']:.4f}  {costs}  | differing fields: {fields}"
            f"  | trained files: {files}  | curve: {curve}\n"
        )
    for side in ("a", "b"):
        for name in report[f"only_in_{side}"]:
            sys.stdout.write(f"only in {getattr(args, side)}: {name}\n")
    sys.stdout.write(f"same: {report['same']}\n")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"a": args.a, "b": args.b, **report}, fh, indent=2, sort_keys=True)
            fh.write("\n")
    return 0 if report["same"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
