"""`prefmoe report DIR`: tables (Markdown, LaTeX, CSV), paired comparisons and plots of a sweep folder."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "report", help="tables, paired comparisons and plots of a `prefmoe bench` sweep folder",
        description="Write DIR/report/: report.md, table.tex, table.csv, cells.csv, paired.csv and plots/*.png, "
                    "from the results, failures and missing cells of a sweep folder.",
    )
    p.add_argument("dir", help="the sweep folder (the --out of `prefmoe bench`)")
    p.add_argument("--out", default=None, help="report folder (default DIR/report)")
    p.add_argument("--no-plots", action="store_true", help="tables only")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from prefmoe.experiments.report import write_report

    written = write_report(args.dir, args.out, plots=not args.no_plots)
    print(f"prefmoe report: wrote {len(written)} files to {written['report.md'].parent}")
    for name in written:
        print(f"  {name}")
    return 0
