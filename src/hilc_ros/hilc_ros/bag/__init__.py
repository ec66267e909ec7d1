"""Trial bags: one rosbag2 directory per trial (MCAP, metadata version 9), written and read.

* :mod:`.layout`: the directory, the recorded topics, the custom metadata;
* :mod:`.writer`: the recorder's :class:`TrialBagWriter`, and :func:`write_trial`;
* :mod:`.reader`: :func:`read_trial`, every signal aligned by sample index, the storage's
  SHA-256 verified;
* :mod:`.mcap`: the MCAP storage, written as a stream a crash leaves readable.
"""

from . import layout, mcap, reader, writer
from .errors import BagError, GapsError
from .layout import *  # noqa: F403
from .reader import *  # noqa: F403
from .writer import *  # noqa: F403

__all__ = ["BagError", "GapsError", "mcap", *layout.__all__, *reader.__all__, *writer.__all__]
