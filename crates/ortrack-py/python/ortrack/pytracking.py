"""ortrack as a pytracking / OSTrack tracker.

Those toolkits construct a tracker from a parameter object and drive it with
``initialize(image, info) -> dict`` and ``track(image, info) -> dict``, where
``info["init_bbox"]`` is the first box ``[x, y, w, h]`` and the output's
``"target_bbox"`` the box of each frame (see pytracking's
``evaluation/tracker.py``, ``Tracker._track_sequence``). Images are RGB numpy
arrays, as their ``_read_image`` returns them.

>>> from ortrack.pytracking import Tracker
>>> tracker = Tracker(params)      # or Tracker(checkpoint="ortrack_deit.pth.tar")
>>> tracker.initialize(image, {"init_bbox": [x, y, w, h]})
>>> tracker.track(image)["target_bbox"]

Options (``checkpoint``, ``engine``, ``threads``, ``hold_below``,
``keep_size_below``, ``max_size_step``, ``reference_tracker``, ``bgr``,
``precision``) are read from the parameter object's attributes of the same
names, then from keyword arguments.
"""

from collections import OrderedDict
from collections.abc import Mapping
from types import SimpleNamespace

import numpy as np

from ._ortrack import Tracker as _Tracker

_OPTIONS = (
    "checkpoint",
    "engine",
    "threads",
    "hold_below",
    "keep_size_below",
    "max_size_step",
    "reference_tracker",
    "bgr",
    "precision",
)


class Tracker:
    """A pytracking-style tracker backed by :class:`ortrack.Tracker`."""

    multiobj_mode = "default"

    def __init__(self, params=None, **options):
        opts = {k: getattr(params, k) for k in _OPTIONS if hasattr(params, k)}
        opts.update(options)
        unknown = sorted(set(opts) - set(_OPTIONS))
        if unknown:
            raise TypeError(
                "unknown option(s) %s; expected some of %s" % (unknown, list(_OPTIONS))
            )
        self.params = params if params is not None else SimpleNamespace()
        for name, default in (("visualization", False), ("debug", 0)):
            if not hasattr(self.params, name):
                setattr(self.params, name, default)
        self.visdom = None
        self.tracker = _Tracker(**opts)
        self._object_id = None

    def initialize(self, image, info):
        """Starts on ``info["init_bbox"]`` (``[x, y, w, h]``, or ``{id: box}``
        with one object); returns ``{"target_bbox": box}`` in the same form."""
        if not isinstance(info, Mapping) or "init_bbox" not in info:
            raise ValueError('info must be a dict with "init_bbox": [x, y, w, h]')
        box = info["init_bbox"]
        self._object_id = None
        if isinstance(box, Mapping):
            if len(box) != 1:
                raise ValueError(
                    "ortrack tracks one object; init_bbox has %d" % len(box)
                )
            ((self._object_id, box),) = box.items()
        self.tracker.initialize(np.asarray(image), box)
        return {"target_bbox": self._wrap([float(v) for v in box])}

    def track(self, image, info=None):
        """Tracks into ``image``: ``{"target_bbox": [x, y, w, h], "score": s}``."""
        box, score = self.tracker.track(np.asarray(image))
        return {"target_bbox": self._wrap(list(box)), "score": score}

    def _wrap(self, box):
        if self._object_id is None:
            return box
        return OrderedDict({self._object_id: box})
