"""Python API of campaigns (docs/design.md §7): ``load(path)``, ``run(spec, workers=…, backend=…)``, ``report(dir, …)``.

    from darc_cli import campaign
    spec = campaign.load("campaigns/paper.toml")
    table = campaign.run(spec, workers=2)          # a pyarrow.Table, one row per run
    campaign.report(table.schema.metadata[b"folder"].decode(), html="report.html")
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pyarrow as pa

from darc_cli.campaigns.expand import Run, expand
from darc_cli.campaigns.run import run_campaign
from darc_cli.campaigns.spec import CampaignSpec, load_spec, parse_spec
from darc_cli.campaigns.table import read_table

__all__ = ["CampaignSpec", "Run", "expand", "load", "parse_spec", "report", "run"]


def load(path: str | Path) -> CampaignSpec:
    """Read and validate a campaign spec TOML (``DarcError`` with one line if it is wrong)."""
    return load_spec(path)


def run(spec: CampaignSpec | str | Path, *, workers: int = 1, backend: str | None = None,
        address: str | None = None, resume: bool = False, out: str | Path | None = None,
        record: str = "summary", yes: bool = False) -> pa.Table:
    """Run the campaign and return its ``runs.parquet`` as a ``pyarrow.Table`` (``.to_pandas()`` for pandas).

    ``backend`` None: in this process for one worker, a process pool for more. The campaign
    folder is in the table's schema metadata under ``b"folder"``.
    """
    if not isinstance(spec, CampaignSpec):
        spec = load(spec)
    backend = backend or ("inline" if workers == 1 else "process")
    result = run_campaign(spec, workers=workers, backend=backend, address=address, resume=resume, out=out,
                          record=record, yes=yes, command=f"python -c \"from darc_cli import campaign; "
                          f"campaign.run(campaign.load('{spec.source}'), workers={workers}, backend='{backend}')\"")
    table = read_table(result.folder)
    return table.replace_schema_metadata({**(table.schema.metadata or {}), b"folder": str(result.folder).encode()})


def report(folder: str | Path, *, html: str | Path | None = None, markdown: str | Path | None = None,
           latex: str | Path | None = None) -> dict[str, Any]:
    """Write the campaign report (default: ``<folder>/report.html`` and ``report.md``); returns its data."""
    from darc_cli.campaigns.report import write_report

    return write_report(Path(folder), html=html, markdown=markdown, latex=latex)
