"""The progress contract of ffls, in one place.

Long functions of the library take ``progress(done, total)`` and call it as work completes; they
never draw anything themselves.  Only `ffls.cli.common.progress` turns it into a bar.
"""

from __future__ import annotations

from collections.abc import Callable

ProgressCallback = Callable[[int, int], None]
