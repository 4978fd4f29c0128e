"""The report of a capture: figures (matplotlib Agg) and a self-contained ``report.html``.

`gather_inputs` reads what the pipeline wrote, `ffls.report.relit` relights for the gallery and
the 50-photo comparison through `ffls.relight`, and `build_report` draws and writes the page.
"""

from ffls.report.build import (
    REPORT_NAME,
    RelitResult,
    ReportInputs,
    SubsetResult,
    build_report,
    gather_inputs,
    relit_gallery_picture,
)

__all__ = [
    "REPORT_NAME",
    "RelitResult",
    "ReportInputs",
    "SubsetResult",
    "build_report",
    "gather_inputs",
    "relit_gallery_picture",
]
