"""The trainer's domain exception: one line saying what is wrong and what to do. A subclass of
uniskill-data's, so the CLI answers it with exit 2 and no traceback."""

from __future__ import annotations

from uniskill_data.errors import UniskillError


class TrainError(UniskillError):
    """A run, config, manifest or weights file the trainer cannot use."""
