"""ortrack as a GOT-10k toolkit tracker (``pip install got10k``).

:class:`Tracker` subclasses ``got10k.trackers.Tracker``, so the toolkit's
experiments run it as they run any tracker:

>>> from got10k.experiments import ExperimentGOT10k
>>> from ortrack.got10k import Tracker
>>> ExperimentGOT10k("data/GOT-10k", subset="val").run(Tracker())

The toolkit hands ``init`` and ``update`` PIL images (converted to RGB by its
``track`` loop); numpy RGB arrays work too.
"""

import numpy as np
from got10k.trackers import Tracker as _Got10kTracker

from ._ortrack import Tracker as _Tracker


class Tracker(_Got10kTracker):
    """A ``got10k.trackers.Tracker`` backed by :class:`ortrack.Tracker`.

    ``name`` is the name results are recorded under; the other keyword
    arguments are :class:`ortrack.Tracker`'s. The tracker is deterministic, so
    the toolkit runs each sequence once.
    """

    def __init__(self, name="ORTrack", **options):
        super().__init__(name=name, is_deterministic=True)
        self.tracker = _Tracker(**options)
        #: The confidence of the last ``update``.
        self.score = None

    def init(self, image, box):
        """Starts tracking the target in ``box`` ``[x, y, w, h]``."""
        # Passed as given: the native tracker checks it (a str or bytes is
        # refused there, not read character by character).
        self.tracker.initialize(_rgb(image), box)

    def update(self, image):
        """The box ``[x, y, w, h]`` of the target in ``image`` (numpy array)."""
        box, self.score = self.tracker.track(_rgb(image))
        return np.array(box)


def _rgb(image):
    if hasattr(image, "mode") and image.mode != "RGB":
        image = image.convert("RGB")
    return np.asarray(image)
