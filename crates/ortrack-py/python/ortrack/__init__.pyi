from ._ortrack import BUNDLED_MODEL as BUNDLED_MODEL
from ._ortrack import Tracker as Tracker
from ._ortrack import VideoReader as VideoReader
from ._ortrack import analyze as analyze
from ._ortrack import synth as synth

__all__ = ["BUNDLED_MODEL", "Tracker", "VideoReader", "analyze", "synth"]
