"""Type stubs of the native module (re-exported by ``ortrack``)."""

import os
from typing import Any, Dict, Iterator, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt

Box = Tuple[float, float, float, float]
BoxLike = Union[Sequence[float], npt.NDArray[Any]]
PathLike = Union[str, "os.PathLike[str]"]

#: The repository path of the bundled demo model (its name in messages).
BUNDLED_MODEL: str

class Tracker:
    """ORTrack on numpy frames.

    Without ``checkpoint``: the bundled demo model with its tuned state-update
    guards (as ``ortrack track`` without ``--checkpoint``); with one: the
    reference tracker (guards off). ``threads=0`` uses every core. Frames are
    ``uint8`` arrays of shape ``(H, W, 3)``, RGB, or BGR with ``bgr=True``.
    ``precision="int8"`` runs the fast engine's linear layers in int8.

    Raises ``FileNotFoundError`` for a missing checkpoint and ``ValueError`` for
    an unreadable one or a bad parameter.
    """

    def __init__(
        self,
        checkpoint: Optional[PathLike] = None,
        engine: str = "fast",
        threads: int = 1,
        hold_below: Optional[float] = None,
        keep_size_below: Optional[float] = None,
        max_size_step: Optional[float] = None,
        reference_tracker: bool = False,
        bgr: bool = False,
        precision: str = "fp32",
    ) -> None: ...
    def initialize(self, frame: npt.NDArray[np.uint8], box: BoxLike) -> None:
        """Starts tracking the target in ``box`` (``[x, y, w, h]`` pixels).

        Raises ``TypeError`` (not a uint8 array) or ``ValueError`` (shape not
        ``(H, W, 3)``, box with NaN or zero size, box outside the frame).
        """
    def track(self, frame: npt.NDArray[np.uint8]) -> Tuple[Box, float]:
        """Tracks into ``frame``: ``((x, y, w, h), score)``.

        Raises ``ValueError`` before ``initialize``, or for a frame of another
        size than the first, and as ``initialize`` for bad frames.
        """
    @property
    def state(self) -> Optional[Box]:
        """The current box, or None before ``initialize``."""
    @property
    def last_timing(self) -> Dict[str, float]:
        """Seconds of the last step: preprocess, network, postprocess, total."""
    @property
    def params(self) -> Dict[str, float]:
        """Crop factors and the three guards in use."""
    @property
    def model(self) -> str:
        """The checkpoint path, or the bundled model's name."""
    @property
    def engine(self) -> str: ...
    @property
    def precision(self) -> str: ...
    @property
    def threads(self) -> int: ...
    @property
    def bgr(self) -> bool: ...

class VideoReader:
    """The frames of a video, decoded in process (the reader of
    ``ortrack track --video``): an MP4/MOV file with H.264 video, a ``.y4m``
    file, ``"-"`` for a Y4M stream on standard input, or a directory of
    numbered frames. Iterating gives ``(index, timestamp, frame)``: the index,
    the presentation time in seconds (``None`` where the source has none) and a
    new ``(H, W, 3)`` ``uint8`` array, RGB (BGR with ``bgr=True``).
    ``FileNotFoundError`` for a missing file; ``ValueError`` naming the file
    (and the frame) for one that cannot be read or decoded, after the frames
    before it. Usable as a context manager (``close`` on exit)."""

    def __init__(self, path: PathLike, *, bgr: bool = False) -> None: ...
    def __iter__(self) -> "VideoReader": ...
    def __next__(self) -> Tuple[int, Optional[float], npt.NDArray[np.uint8]]: ...
    def close(self) -> None: ...
    def __enter__(self) -> "VideoReader": ...
    def __exit__(self, *args: Any) -> bool: ...
    @property
    def path(self) -> str: ...
    @property
    def bgr(self) -> bool: ...
    @property
    def frame_rate(self) -> Optional[float]:
        """The frame rate the source declares, or ``None``."""
    @property
    def frame_count(self) -> Optional[int]:
        """The number of frames where the source knows it before decoding."""

def analyze(
    results: Union[PathLike, Sequence[PathLike], Mapping[str, PathLike]],
    *,
    benchmark: Optional[str] = None,
    root: Optional[PathLike] = None,
    anno: Optional[PathLike] = None,
    protocol: str = "ortrack",
    attributes: Union[None, str, List[str]] = None,
    skip_missing: bool = False,
) -> Dict[str, Any]:
    """The document of ``ortrack analyze --json`` as a dict."""

def synth(
    out: PathLike,
    *,
    preset: Optional[str] = None,
    sequences: Optional[int] = None,
    frames: Optional[int] = None,
    seed: Optional[int] = None,
    layout: Optional[str] = None,
    size: Optional[str] = None,
    occlusion: Optional[str] = None,
    motion_blur: bool = False,
    out_of_view: bool = True,
    quality: Optional[int] = None,
    force: bool = False,
) -> Dict[str, Any]:
    """Writes the synthetic benchmark into ``out`` (empty or absent; ``force=True``
    clears it first); returns its summary. Ctrl-C raises ``KeyboardInterrupt``."""
