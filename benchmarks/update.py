"""Run the full benchmark and copy its figures and summary tables here.

    python benchmarks/update.py [--out DIR] [--from DIR]

runs ``lcp-basal bench --out DIR`` (default ``lcp-basal-bench``; about 32 minutes on a 2-core
machine) and copies the PNGs and the small CSV tables into ``benchmarks/``; the per-run
``runs.csv`` and ``steps.npz`` stay in ``DIR``. ``--from DIR`` copies from a finished run
without running it. ``benchmarks/README.md`` is written by hand from ``DIR/report.md``.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
TABLES = ("costs", "warm", "profiles", "scaling", "work_precision", "targets", "breakdown",
          "prediction_agreement", "prediction_breakdown", "floors", "adaptive")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="lcp-basal-bench", help="output directory of the run")
    p.add_argument("--from", dest="source", default=None,
                   help="copy from this finished run's directory instead of running")
    args = p.parse_args(argv)
    out = Path(args.source or args.out)
    if args.source is None:
        from lcp_basal.cli import main as cli
        status = cli(["bench", "--out", str(out)])
        if status:
            return status
    if not (out / "report.md").exists():
        print(f"no report.md in {out}: not a finished benchmark run", file=sys.stderr)
        return 2
    for png in sorted(out.glob("*.png")):
        shutil.copy2(png, HERE / png.name)
    (HERE / "tables").mkdir(exist_ok=True)
    for name in TABLES:
        if (out / f"{name}.csv").exists():
            shutil.copy2(out / f"{name}.csv", HERE / "tables" / f"{name}.csv")
    shutil.copy2(out / "report.md", HERE / "report.md")  # next to the figures it links
    print(f"copied figures and tables to {HERE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
