"""`phri export --subject sub-01 [--data DIR] [--out FILE]`: one subject's BIDS-like zip.

The layout is documented in data/study/export.py. Progress is printed per trial; trials whose file
cannot be exported (unfinished, missing, corrupt) are listed and left out.
"""

from __future__ import annotations

import argparse

from .common import fail


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the subcommand."""
    p = subparsers.add_parser(
        "export",
        help="export one subject's trials as a BIDS-like zip",
        description="Write one zip per subject: sourcedata/ MCAP files, sub-XX/ses-YY/beh/ time "
        "series, events and metrics TSVs with JSON sidecars, phenotype/nasatlx.tsv, "
        "participants.tsv and dataset_description.json. Pseudonyms only.",
    )
    p.add_argument("--subject", required=True, help="subject pseudonym, e.g. sub-01")
    p.add_argument(
        "--data",
        default=None,
        help="data folder with the ledger (default: $PHRI_DATA_DIR or ./phri-data)",
    )
    p.add_argument("--out", default=None, help="zip to write (default DATA/exports/SUBJECT.zip)")


def run(args: argparse.Namespace) -> int:
    """Export; exit code 2 on bad input (unsafe id, no ledger, unknown subject)."""
    from data.study.export import ExportError, export_subject
    from data.study.ledger import default_data_dir

    data = args.data or default_data_dir()
    try:
        result = export_subject(data, args.subject, args.out)
    except ExportError as exc:
        return fail(str(exc))
    except OSError as exc:
        return fail(f"cannot write the export: {exc}")
    for why in result.skipped:
        print(f"left out: {why}")
    print(f"{result.path}: {len(result.trials)} trials, {len(result.files)} files")
    return 0
