"""Terminal logging for our commands: our logger at INFO (DEBUG with -v, errors only with -q),
third-party loggers at WARNING, and the known noise of robosuite, datasets and old packages'
SyntaxWarnings filtered out. Library use of uniskill_data is not affected: this runs only in
``uniskill-data`` itself."""

from __future__ import annotations

import logging
import os
import sys
import warnings

OURS = "uniskill_data"


class _Noise(logging.Filter):
    """Drops records we know to be noise:

    - the build's per-input "skipping ..." lines (kept with -v): the final summary lists the same
      skips, grouped by reason, and the manifest keeps every one;
    - robosuite's import-time warnings (no private macro file, optional robot packages), which it
      also prints through its own handler, so each appeared twice."""

    def __init__(self, verbose: bool):
        super().__init__()
        self.verbose = verbose

    def filter(self, record: logging.LogRecord) -> bool:
        if record.name == "uniskill_data.build" and str(record.msg).startswith("skipping "):
            return self.verbose
        if record.name.startswith("robosuite") and record.levelno < logging.ERROR:
            return False
        return True


def setup_logging(verbose: bool = False, quiet: bool = False) -> None:
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    handler._uniskill = True
    root = logging.getLogger()
    for old in list(root.handlers):  # ours from an earlier main() in this process; others stay
        if getattr(old, "_uniskill", False):
            root.removeHandler(old)
    root.addHandler(handler)
    root.setLevel(logging.ERROR if quiet else logging.WARNING)
    logging.getLogger(OURS).setLevel(logging.DEBUG if verbose else logging.ERROR if quiet else logging.INFO)
    noise = _Noise(verbose)
    handler.addFilter(noise)
    # robosuite logs through its own console handler too: filter at the logger, before any handler.
    robosuite = logging.getLogger("robosuite_logs")
    for old in [f for f in robosuite.filters if isinstance(f, _Noise)]:
        robosuite.removeFilter(old)
    robosuite.addFilter(noise)
    warnings.filterwarnings("ignore", category=SyntaxWarning)  # invalid escapes in robosuite's docstrings
    # datasets' "Map: 100%|..." bars while lerobot writes a dataset; read when datasets is imported.
    os.environ.setdefault("HF_DATASETS_DISABLE_PROGRESS_BARS", "1")
