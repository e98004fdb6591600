"""ORTrack (CVPR 2025) on the CPU: numpy frames in, boxes out.

>>> import ortrack
>>> tracker = ortrack.Tracker()            # the bundled demo model
>>> tracker.initialize(frame0, [x, y, w, h])
>>> box, score = tracker.track(frame1)

``Tracker`` takes numpy ``uint8`` frames of shape ``(H, W, 3)``, RGB by default
(``bgr=True`` for OpenCV frames). ``VideoReader`` decodes a video (MP4/MOV
H.264, Y4M, a frames directory) into such frames:

>>> for index, timestamp, frame in ortrack.VideoReader("flight.mp4"):
...     ...

``analyze`` scores results folders as
``ortrack analyze --json`` does; ``synth`` writes the synthetic occlusion
benchmark. Adapters for existing toolkits: ``ortrack.pytracking.Tracker``
(pytracking / OSTrack style) and ``ortrack.got10k.Tracker`` (a
``got10k.trackers.Tracker``).
"""

from ._ortrack import BUNDLED_MODEL, Tracker, VideoReader, analyze, synth

__all__ = ["BUNDLED_MODEL", "Tracker", "VideoReader", "analyze", "synth"]
