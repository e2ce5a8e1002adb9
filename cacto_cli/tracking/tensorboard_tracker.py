"""TensorBoard: event files in the run's ``tensorboard/`` (the updates axis) and ``tensorboard/by_episode/``.

The two axes are two event streams because a resume purges each stream at its own step: events a
killed run wrote after its last checkpoint are dropped when the resumed run writes them again.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from cacto_cli.tracking.base import BY_EPISODE, scalars_of, steps_of

EVENTS_DIR = "tensorboard"


class TensorBoardTracker:
    """A :class:`~cacto_cli.tracking.base.Tracker` writing TensorBoard event files."""

    def __init__(self, log_dir: Path, resume_from: tuple[int, int] | None = None) -> None:
        from torch.utils.tensorboard import SummaryWriter

        updates, episodes = resume_from if resume_from is not None else (None, None)
        self.log_dir = log_dir
        # purge_step: everything at or past it in the existing stream is discarded by readers.
        self.writer = SummaryWriter(str(log_dir), purge_step=None if updates is None else updates + 1)
        self.episodes = SummaryWriter(
            str(log_dir / BY_EPISODE), purge_step=None if episodes is None else episodes + 1
        )

    def log_row(self, record: Mapping[str, Any]) -> None:
        """Every scalar at ``updates`` and as ``by_episode/<key>`` at ``to_episodes``."""
        updates, episodes = steps_of(record)
        for key, value in scalars_of(record).items():
            self.writer.add_scalar(key, value, updates)
            self.episodes.add_scalar(f"{BY_EPISODE}/{key}", value, episodes)
        self.writer.flush()
        self.episodes.flush()

    def log_config(self, text: str, step: int = 0) -> None:
        """The config as a text summary (indented: TensorBoard renders the text as Markdown)."""
        self.writer.add_text("config", "\n".join("    " + line for line in text.splitlines()), step)
        self.writer.flush()

    def log_image(self, tag: str, path: Path, step: int) -> None:
        """A PNG as an image summary."""
        import matplotlib.image

        image = np.asarray(matplotlib.image.imread(str(path)))
        if image.dtype != np.uint8:
            image = (np.clip(image, 0.0, 1.0) * 255).astype(np.uint8)
        if image.ndim == 2:
            image = image[:, :, None]
        self.writer.add_image(tag, image[:, :, :3], step, dataformats="HWC")
        self.writer.flush()

    def close(self) -> None:
        """Flush and close both streams."""
        self.writer.close()
        self.episodes.close()
