"""Write a run's report (paper §VI: Figs. 12–14, 16, 17, Tables II, III) into its run directory.

    python tools/report.py runs/<id> [--CLt 0.35 0.5 0.65 0.8] [--json]

Prints where report.md went; --json prints the summary as one JSON line instead.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from processes.optimiser.report import TABLE3_CLTS, write_report  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir", help="the run directory, runs/<id>/")
    ap.add_argument("--CLt", type=float, nargs="+", default=list(TABLE3_CLTS),
                    help="target lift coefficients of Table III and Fig. 17")
    ap.add_argument("--json", action="store_true", help="print the summary as one JSON line")
    args = ap.parse_args(argv)
    try:
        summary = write_report(args.run_dir, args.CLt)
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(summary, allow_nan=False))
    else:
        print(f"report: {Path(args.run_dir) / 'report.md'} ({len(summary['figures'])} figures, summary.json)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
