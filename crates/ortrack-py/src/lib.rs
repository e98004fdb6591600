//! `ortrack._ortrack`: the native half of the Python package `ortrack`.
//!
//! It binds the library, not the CLI: [`PyTracker`] holds an
//! [`ortrack::tracker::Tracker`] over the network the CLI's `track` would build
//! (the bundled demo model with its guards when no checkpoint is given), and
//! `analyze` / `synth` call the library functions behind `ortrack analyze --json`
//! and `ortrack synth`.
//!
//! Frames are numpy `uint8` arrays of shape `(H, W, 3)`. An RGB array whose
//! pixels are packed (channel stride 1, pixel stride 3: any C-contiguous array,
//! and any row or column slice of one) is passed to the tracker without a copy,
//! with its row stride; anything else (BGR, a channel-reversed view, a
//! Fortran-ordered array) is packed into a buffer the tracker keeps and reuses.
//! The GIL is released for the whole step, so trackers in different Python
//! threads run in parallel.

use std::path::PathBuf;
use std::sync::{Mutex, MutexGuard, TryLockError};

use numpy::ndarray::{ArrayView3, Axis};
use numpy::{PyArray3, PyArrayDescrMethods, PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::exceptions::{
    PyFileNotFoundError, PyKeyboardInterrupt, PyMemoryError, PyOverflowError, PyRuntimeError,
    PyTypeError, PyValueError,
};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyByteArray, PyBytes, PyDict, PyList, PyString, PyTuple};

use ortrack::backend::EngineKind;
use ortrack::data::Frame;
use ortrack::eval::analysis::TrackerResults;
use ortrack::network::TrackingNetwork;
use ortrack::tracker::{Tracker, TrackerError, TrackerParams};

/// A `ValueError` with `msg`.
fn value_err(msg: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(msg.to_string())
}

/// The Python exception for a tracker error: `ValueError` for what the caller
/// passed (frames, boxes, parameters, call order), `RuntimeError` for a failure
/// of the network itself.
fn tracker_err(e: TrackerError) -> PyErr {
    match e {
        TrackerError::Network(_) | TrackerError::BadMaps(_) => {
            PyRuntimeError::new_err(e.to_string())
        }
        _ => value_err(e),
    }
}

/// A `[x, y, w, h]` box from any sequence of four real numbers, refusing
/// text and byte strings (whose items are characters or byte values, not
/// coordinates), bools, non-numbers, non-finite values and empty sizes with a
/// message naming `what` (and the element at fault).
fn extract_box(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<[f64; 4]> {
    let py = obj.py();
    if obj.is_instance_of::<PyString>()
        || obj.is_instance_of::<PyBytes>()
        || obj.is_instance_of::<PyByteArray>()
    {
        return Err(PyTypeError::new_err(format!(
            "{what} must be 4 numbers [x, y, w, h], got a {}",
            type_name(obj)
        )));
    }
    // SAFETY: `obj` is a live object (the GIL is held); PySequence_Check only
    // reads its type. It is the check PyO3's own `Vec` extraction makes: lists,
    // tuples and numpy arrays pass, dicts and sets do not.
    let is_sequence = unsafe { pyo3::ffi::PySequence_Check(obj.as_ptr()) } != 0;
    if !is_sequence {
        return Err(PyTypeError::new_err(format!(
            "{what} must be a sequence of 4 numbers [x, y, w, h], got {}",
            type_name(obj)
        )));
    }
    let n = obj.len()?;
    if n != 4 {
        return Err(value_err(format!(
            "{what} must have 4 values [x, y, w, h], got {n}"
        )));
    }
    let numpy_bool = py.import("numpy")?.getattr("bool_")?;
    let mut b = [0.0f64; 4];
    for (i, v) in b.iter_mut().enumerate() {
        let e = obj.get_item(i)?;
        if e.is_instance_of::<PyBool>() || e.is_instance(&numpy_bool)? {
            return Err(PyTypeError::new_err(format!(
                "{what}[{i}] is a bool ({e}), not a number; {what} must be 4 numbers \
                 [x, y, w, h]"
            )));
        }
        *v = e.extract::<f64>().map_err(|err| {
            if err.is_instance_of::<PyOverflowError>(py) {
                value_err(format!(
                    "{what}[{i}] ({}) is too large for a float: {}",
                    type_name(&e),
                    err.value(py)
                ))
            } else {
                PyTypeError::new_err(format!(
                    "{what}[{i}] must be a number, got {} {}; {what} must be 4 numbers \
                     [x, y, w, h]",
                    type_name(&e),
                    e.repr().map_or_else(|_| "?".into(), |r| r.to_string())
                ))
            }
        })?;
    }
    if !b.iter().all(|x| x.is_finite()) {
        return Err(value_err(format!(
            "{what} {b:?} has a NaN or infinite value"
        )));
    }
    if b[2] <= 0.0 || b[3] <= 0.0 {
        return Err(value_err(format!(
            "{what} {b:?} has zero or negative width/height"
        )));
    }
    Ok(b)
}

/// The Python type name of `obj`, for messages.
fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type()
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "?".into())
}

/// How to convert a frame of numpy dtype kind `kind` (`b'f'`, `b'u'`, ...) and
/// `itemsize` bytes to `uint8`, for the dtype error.
fn dtype_hint(kind: u8, itemsize: usize) -> String {
    match kind {
        b'f' => {
            "for values in [0, 1], convert with (frame * 255).round().astype(numpy.uint8)".into()
        }
        b'u' if itemsize > 1 => format!(
            "for the full {}-bit range, keep the high byte: (frame >> {}).astype(numpy.uint8)",
            8 * itemsize,
            8 * itemsize - 8
        ),
        b'i' | b'u' => {
            "for values in 0..=255, convert with numpy.clip(frame, 0, 255).astype(numpy.uint8)"
                .into()
        }
        b'b' => "for a mask, convert with (frame * 255).astype(numpy.uint8)".into(),
        _ => "convert it to uint8 RGB first".into(),
    }
}

/// Checks that `obj` is a `uint8` array of shape `(H, W, 3)` and returns it as
/// such; every other input gets a `TypeError` (not an array, another dtype) or a
/// `ValueError` (another shape) that says what was expected.
fn frame_array<'py>(obj: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArray3<u8>>> {
    let arr = obj.cast::<PyUntypedArray>().map_err(|_| {
        PyTypeError::new_err(format!(
            "frame must be a numpy.ndarray of dtype uint8 and shape (H, W, 3), got {} \
             (convert with numpy.asarray(image))",
            type_name(obj)
        ))
    })?;
    let py = obj.py();
    let dtype = arr.dtype();
    if !dtype.is_equiv_to(&numpy::dtype::<u8>(py)) {
        return Err(PyTypeError::new_err(format!(
            "frame must have dtype uint8, got {dtype} ({})",
            dtype_hint(dtype.kind(), dtype.itemsize())
        )));
    }
    let shape = arr.shape();
    let grey = "grayscale frames are not supported: the network takes colour; \
                stack the channel (numpy.dstack([f, f, f])) or convert to RGB";
    match shape {
        [_, _] => Err(value_err(format!("frame has shape {shape:?}: {grey}"))),
        [_, _, 1] => Err(value_err(format!("frame has shape {shape:?}: {grey}"))),
        [_, _, 4] => Err(value_err(format!(
            "frame has shape {shape:?}: RGBA/BGRA frames are not supported; drop the alpha \
             channel (frame[..., :3])"
        ))),
        [_, _, 3] => Ok(arr.cast::<PyArray3<u8>>()?.clone()),
        _ => Err(value_err(format!(
            "frame must have shape (H, W, 3), got {shape:?}"
        ))),
    }
}

/// The row stride in bytes when `view`'s pixels are packed RGB (channel stride
/// 1, pixel stride 3, rows at a positive stride of at least one row), so the
/// tracker can read it in place.
fn packed_row_stride(view: &ArrayView3<'_, u8>) -> Option<usize> {
    let (h, w) = (view.shape()[0], view.shape()[1]);
    let s = view.strides();
    let packed_pixels = (w == 1 || s[1] == 3) && s[2] == 1;
    if !packed_pixels {
        return None;
    }
    if h == 1 {
        return Some(3 * w);
    }
    usize::try_from(s[0]).ok().filter(|&r| r >= 3 * w)
}

/// Packs `view` into `buf` as RGB rows (`bgr`: swapping the first and third
/// channel). A buffer that cannot be allocated (a huge frame, e.g. a broadcast
/// view that takes no memory itself) is a `MemoryError` naming the frame's size
/// and the bytes needed; `buf` is then left empty.
fn pack_rgb(view: &ArrayView3<'_, u8>, bgr: bool, buf: &mut Vec<u8>) -> PyResult<()> {
    let (h, w) = (view.shape()[0], view.shape()[1]);
    let too_big = |bytes: String| {
        PyMemoryError::new_err(format!(
            "frame of {w}x{h} pixels cannot be read in place, and packing it into an RGB \
             buffer needs {bytes} bytes, which cannot be allocated"
        ))
    };
    let len = w
        .checked_mul(h)
        .and_then(|n| n.checked_mul(3))
        .ok_or_else(|| too_big(format!("3 * {w} * {h} = {}", 3 * w as u128 * h as u128)))?;
    buf.clear();
    buf.try_reserve_exact(len).map_err(|_| {
        *buf = Vec::new();
        too_big(len.to_string())
    })?;
    buf.resize(len, 0);
    for (row, dst) in view.axis_iter(Axis(0)).zip(buf.chunks_exact_mut(3 * w)) {
        match row.as_slice() {
            Some(src) if bgr => {
                for (d, s) in dst.chunks_exact_mut(3).zip(src.chunks_exact(3)) {
                    d[0] = s[2];
                    d[1] = s[1];
                    d[2] = s[0];
                }
            }
            Some(src) => dst.copy_from_slice(src),
            None => {
                for (d, p) in dst.chunks_exact_mut(3).zip(row.axis_iter(Axis(0))) {
                    let (r, g, b) = (p[0], p[1], p[2]);
                    d.copy_from_slice(&if bgr { [b, g, r] } else { [r, g, b] });
                }
            }
        }
    }
    Ok(())
}

/// Locks `m` from a thread holding the GIL. A thread that holds one of these locks
/// while the GIL is released (a tracking step, a video decode) re-takes the GIL
/// before it unlocks, so a thread that waited for the lock with the GIL held would
/// deadlock with it; here the wait runs with the GIL released, and the lock is only
/// ever taken with the GIL held by `try_lock`.
fn lock_attached<'a, T: Send>(py: Python<'_>, m: &'a Mutex<T>) -> MutexGuard<'a, T> {
    loop {
        match m.try_lock() {
            Ok(g) => return g,
            // A panic inside the library has been reported already (a tracker's
            // state is rewritten by the next `initialize`; a video source is
            // closed on error).
            Err(TryLockError::Poisoned(e)) => return e.into_inner(),
            Err(TryLockError::WouldBlock) => py.detach(|| drop(m.lock())),
        }
    }
}

/// The tracker and the buffer it packs frames into when they cannot be read in
/// place.
struct State {
    tracker: Tracker<Box<dyn TrackingNetwork>>,
    packed: Vec<u8>,
}

/// ORTrack on numpy frames.
///
/// ``Tracker(checkpoint=None, engine="fast", threads=1, hold_below=None,
/// keep_size_below=None, max_size_step=None, reference_tracker=False, bgr=False,
/// precision="fp32")``
///
/// Without a checkpoint it runs the bundled demo model (trained on synthetic
/// scenes only) with the state-update guards tuned for it, exactly as
/// ``ortrack track`` does without ``--checkpoint``; with one (official
/// ``.pth.tar`` / ``.pth`` or ortrack ``.safetensors``) the guards are off, which
/// is the reference tracker. ``hold_below``, ``keep_size_below`` and
/// ``max_size_step`` override single guards; ``reference_tracker=True`` turns
/// all three off. ``threads`` is the engine's thread count (0: every core).
/// ``precision="int8"`` runs the fast engine's linear layers in int8 (weights
/// per output channel, activations per token; README "int8").
///
/// Frames are numpy ``uint8`` arrays of shape ``(H, W, 3)``, RGB, or BGR (as
/// OpenCV reads them) with ``bgr=True``. Packed RGB arrays, slices included,
/// are read in place, with the GIL held while the frame is read (the search
/// crop); the GIL is released for the network, so other Python threads run
/// during most of a step. Do not write a frame from another thread while it
/// is being tracked: Python code cannot (the GIL is held), but numpy
/// operations that release the GIL (large copies) can, and the box then comes
/// from a half-written frame.
#[pyclass(name = "Tracker", module = "ortrack", frozen)]
struct PyTracker {
    state: Mutex<State>,
    model: String,
    engine: EngineKind,
    precision: ortrack::Precision,
    threads: usize,
    params: TrackerParams,
    bgr: bool,
}

impl PyTracker {
    /// One step on `frame`: `read`, the part that reads the frame, then `rest`
    /// with the GIL released. A packed RGB array is read in place by `read` with
    /// the GIL held, so no Python code can write to it meanwhile (the rest of the
    /// step does not touch it); any other layout is first packed into the
    /// tracker's buffer, with the GIL held, and then the whole step runs with the
    /// GIL released.
    fn with_frame<T: Send>(
        &self,
        py: Python<'_>,
        frame: &Bound<'_, PyAny>,
        read: impl FnOnce(&mut Tracker<Box<dyn TrackingNetwork>>, &Frame<'_>) -> Result<(), TrackerError>
            + Send,
        rest: impl FnOnce(&mut Tracker<Box<dyn TrackingNetwork>>) -> Result<T, TrackerError> + Send,
    ) -> PyResult<T> {
        let arr = frame_array(frame)?;
        let ro = arr
            .try_readonly()
            .map_err(|e| value_err(format!("frame cannot be read: {e}")))?;
        let view = ro.as_array();
        let (h, w) = (view.shape()[0], view.shape()[1]);
        if h == 0 || w == 0 {
            return Err(value_err(format!("frame of {w}x{h} pixels is empty")));
        }
        let in_place = if self.bgr {
            None
        } else {
            packed_row_stride(&view)
        };
        let mut st = lock_attached(py, &self.state);
        let State { tracker, packed } = &mut *st;
        match in_place {
            Some(stride) => {
                {
                    let len = stride * (h - 1) + 3 * w;
                    // SAFETY: the array's pixels are packed RGB rows `stride` bytes
                    // apart (checked above), so the `len` bytes from its first
                    // element are inside its buffer; `ro` keeps the array alive and
                    // borrowed read-only (no Rust writer), and the GIL is held for
                    // as long as this slice lives (this block), so no Python code
                    // writes to the array meanwhile. Native code that writes it
                    // with the GIL released (numpy's large copies in another
                    // thread) races with this read as with any reader of the
                    // array, numpy's own included: that is a data race of the
                    // caller's program, which no extension can exclude (documented
                    // on the class and in the README).
                    let data = unsafe { std::slice::from_raw_parts(view.as_ptr(), len) };
                    let f = Frame::new(data, w, h, stride).map_err(value_err)?;
                    read(tracker, &f).map_err(tracker_err)?;
                }
                py.detach(|| rest(tracker)).map_err(tracker_err)
            }
            None => {
                pack_rgb(&view, self.bgr, packed)?;
                let packed: &[u8] = packed;
                py.detach(|| {
                    let f = Frame::packed(packed, w, h)?;
                    read(tracker, &f)?;
                    rest(tracker)
                })
                .map_err(tracker_err)
            }
        }
    }
}

#[pymethods]
impl PyTracker {
    #[new]
    #[pyo3(signature = (checkpoint=None, engine="fast", threads=1, hold_below=None,
                        keep_size_below=None, max_size_step=None, reference_tracker=false,
                        bgr=false, precision="fp32"))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        checkpoint: Option<PathBuf>,
        engine: &str,
        threads: i64,
        hold_below: Option<f32>,
        keep_size_below: Option<f32>,
        max_size_step: Option<f64>,
        reference_tracker: bool,
        bgr: bool,
        precision: &str,
    ) -> PyResult<Self> {
        let kind: EngineKind = engine.parse().map_err(value_err)?;
        let precision: ortrack::Precision = precision.parse().map_err(value_err)?;
        let threads = usize::try_from(threads).map_err(|_| {
            value_err(format!(
                "threads must be >= 0 (0: every core), got {threads}"
            ))
        })?;
        let threads = if threads == 0 {
            std::thread::available_parallelism().map_or(1, |n| n.get())
        } else {
            threads
        };
        if let Some(p) = &checkpoint {
            if !p.exists() {
                return Err(PyFileNotFoundError::new_err(format!(
                    "checkpoint {} not found",
                    p.display()
                )));
            }
        }
        let mut params = if checkpoint.is_none() && !reference_tracker {
            ortrack::bundled::tracker_params()
        } else {
            TrackerParams::default()
        };
        if reference_tracker
            && (hold_below.is_some() || keep_size_below.is_some() || max_size_step.is_some())
        {
            return Err(value_err(
                "reference_tracker=True turns every guard off; do not also set hold_below, \
                 keep_size_below or max_size_step",
            ));
        }
        if let Some(v) = hold_below {
            params.hold_below = v;
        }
        if let Some(v) = keep_size_below {
            params.keep_size_below = v;
        }
        if let Some(v) = max_size_step {
            params.max_size_step = v;
        }
        let ckpt = checkpoint.clone();
        let (network, model) = py
            .detach(move || -> Result<_, String> {
                let weights = match &ckpt {
                    Some(p) => ortrack::checkpoint::Weights::load(p)
                        .map_err(|e| format!("loading checkpoint: {e}"))?,
                    None => ortrack::bundled::weights()
                        .map_err(|e| format!("the bundled demo model: {e}"))?,
                };
                let net =
                    ortrack::backend::network_from_weights(&weights, kind, precision, threads)
                        .map_err(|e| {
                            format!("building the {kind} network from {}: {e}", weights.source())
                        })?;
                Ok((net, weights.source().to_string()))
            })
            .map_err(value_err)?;
        let tracker = Tracker::new(network, params).map_err(tracker_err)?;
        Ok(Self {
            state: Mutex::new(State {
                tracker,
                packed: Vec::new(),
            }),
            model,
            engine: kind,
            precision,
            threads,
            params,
            bgr,
        })
    }

    /// Starts tracking the target in ``box`` (``[x, y, w, h]`` in pixels,
    /// top-left corner) of ``frame``. The frame's size becomes the sequence's.
    #[pyo3(signature = (frame, r#box))]
    fn initialize(
        &self,
        py: Python<'_>,
        frame: &Bound<'_, PyAny>,
        r#box: &Bound<'_, PyAny>,
    ) -> PyResult<()> {
        let b = extract_box(r#box, "box")?;
        self.with_frame(py, frame, |t, f| t.initialize(f, b), |_| Ok(()))
    }

    /// Tracks the target into ``frame``: returns ``((x, y, w, h), score)``, the
    /// new box in pixels and the confidence in (0, 1).
    fn track(
        &self,
        py: Python<'_>,
        frame: &Bound<'_, PyAny>,
    ) -> PyResult<((f64, f64, f64, f64), f32)> {
        let p = self.with_frame(py, frame, |t, f| t.crop_search(f), |t| t.predict())?;
        let [x, y, w, h] = p.bbox;
        Ok(((x, y, w, h), p.score))
    }

    /// The current box ``(x, y, w, h)``, or None before ``initialize``.
    #[getter]
    fn state(&self, py: Python<'_>) -> Option<(f64, f64, f64, f64)> {
        let st = lock_attached(py, &self.state);
        st.tracker.state().map(|[x, y, w, h]| (x, y, w, h))
    }

    /// Seconds the library spent in the last ``track`` call:
    /// ``{"preprocess", "network", "postprocess", "total"}``.
    #[getter]
    fn last_timing<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let t = lock_attached(py, &self.state).tracker.last_timing();
        let d = PyDict::new(py);
        d.set_item("preprocess", t.preprocess.as_secs_f64())?;
        d.set_item("network", t.network.as_secs_f64())?;
        d.set_item("postprocess", t.postprocess.as_secs_f64())?;
        d.set_item("total", t.total().as_secs_f64())?;
        Ok(d)
    }

    /// The tracker parameters in use (crop factors and the three guards).
    #[getter]
    fn params<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let p = &self.params;
        let d = PyDict::new(py);
        d.set_item("template_factor", p.template_factor)?;
        d.set_item("search_factor", p.search_factor)?;
        d.set_item("clip_margin", p.clip_margin)?;
        d.set_item("hold_below", p.hold_below)?;
        d.set_item("keep_size_below", p.keep_size_below)?;
        d.set_item("max_size_step", p.max_size_step)?;
        Ok(d)
    }

    /// Where the weights came from (a path, or the bundled model's name).
    #[getter]
    fn model(&self) -> &str {
        &self.model
    }

    /// The engine's name (``"fast"`` or ``"candle"``).
    #[getter]
    fn engine(&self) -> String {
        self.engine.to_string()
    }

    /// The linear layers' arithmetic (``"fp32"`` or ``"int8"``).
    #[getter]
    fn precision(&self) -> String {
        self.precision.to_string()
    }

    /// The engine's thread count.
    #[getter]
    fn threads(&self) -> usize {
        self.threads
    }

    /// Whether frames are read as BGR.
    #[getter]
    fn bgr(&self) -> bool {
        self.bgr
    }

    fn __repr__(&self) -> String {
        format!(
            "ortrack.Tracker(model={:?}, engine={:?}, precision={:?}, threads={}, bgr={})",
            self.model,
            self.engine.to_string(),
            self.precision.to_string(),
            self.threads,
            if self.bgr { "True" } else { "False" }
        )
    }
}

/// A `serde_json` value as the Python object `json.loads` makes of it.
fn json_to_py<'py>(py: Python<'py>, v: &serde_json::Value) -> PyResult<Bound<'py, PyAny>> {
    let s = serde_json::to_string(v).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
    py.import("json")?.call_method1("loads", (s,))
}

/// The results folders of `results`: a path, a list of them, or a dict
/// ``{name: dir}``. A str is ``DIR`` or ``DIR=NAME``, unless the whole str is an
/// existing folder (whose name may hold a `=`); an `os.PathLike` (a
/// `pathlib.Path`) is always a folder, never split.
fn tracker_results(results: &Bound<'_, PyAny>) -> PyResult<Vec<TrackerResults>> {
    let spec = |o: &Bound<'_, PyAny>| -> PyResult<TrackerResults> {
        if o.is_instance_of::<PyString>() {
            let s: String = o.extract()?;
            return Ok(if std::path::Path::new(&s).is_dir() {
                TrackerResults::from_dir(PathBuf::from(s))
            } else {
                TrackerResults::parse(&s)
            });
        }
        let p: PathBuf = o.extract().map_err(|_| {
            PyTypeError::new_err(format!(
                "results entries must be paths (a folder, or a str \"DIR=NAME\"), got {}",
                type_name(o)
            ))
        })?;
        Ok(TrackerResults::from_dir(p))
    };
    if let Ok(d) = results.cast::<PyDict>() {
        return d
            .iter()
            .map(|(k, v)| {
                Ok(TrackerResults {
                    name: k.extract::<String>().map_err(|_| {
                        PyTypeError::new_err("results dict keys must be tracker names (str)")
                    })?,
                    dir: v.extract::<PathBuf>().map_err(|_| {
                        PyTypeError::new_err("results dict values must be results folders (paths)")
                    })?,
                })
            })
            .collect();
    }
    if results.is_instance_of::<PyList>() || results.is_instance_of::<PyTuple>() {
        return results.try_iter()?.map(|o| spec(&o?)).collect();
    }
    Ok(vec![spec(results)?])
}

/// Scores raw tracking results on a benchmark, as ``ortrack analyze --json``.
///
/// ``results``: a results folder (``<seq>.txt`` per sequence; ``"DIR=NAME"``
/// names the tracker), a list of them, or a dict ``{name: folder}``. The
/// ground truth comes from ``benchmark`` (e.g. ``"uav123"``) under ``root``, or
/// from ``anno``, a folder of ``<seq>.txt`` files. ``protocol``: ``"ortrack"``,
/// ``"pytracking-uav"`` or ``"got10k"``. ``attributes``: attribute subsets to
/// report (a list, a comma-separated str, or ``"all"``). Returns the JSON
/// document as a dict.
#[pyfunction]
#[pyo3(signature = (results, *, benchmark=None, root=None, anno=None, protocol="ortrack",
                    attributes=None, skip_missing=false))]
#[allow(clippy::too_many_arguments)]
fn analyze<'py>(
    py: Python<'py>,
    results: &Bound<'py, PyAny>,
    benchmark: Option<String>,
    root: Option<PathBuf>,
    anno: Option<PathBuf>,
    protocol: &str,
    attributes: Option<&Bound<'py, PyAny>>,
    skip_missing: bool,
) -> PyResult<Bound<'py, PyAny>> {
    use ortrack::eval::datasets::{self, BenchmarkKind, LoadOptions};
    let protocol: ortrack::eval::metrics::Protocol = protocol.parse().map_err(value_err)?;
    let trackers = tracker_results(results)?;
    if trackers.is_empty() {
        return Err(value_err(
            "results is empty: give a results folder, a list of them or a dict {name: folder}",
        ));
    }
    if anno.is_some() && root.is_some() {
        return Err(value_err(
            "root= is the folder of benchmark=; with anno= (the ground truth's folder) \
             give no root=",
        ));
    }
    let attributes: Vec<String> = match attributes {
        None => Vec::new(),
        Some(a) if a.is_instance_of::<PyString>() => a
            .extract::<String>()?
            .split(',')
            .map(|s| s.trim().to_string())
            .filter(|s| !s.is_empty())
            .collect(),
        Some(a) => a.extract().map_err(|_| {
            PyTypeError::new_err(
                "attributes must be a list of names, a comma-separated str or \"all\"",
            )
        })?,
    };
    let doc = py
        .detach(move || -> Result<serde_json::Value, String> {
            let sequences = match (&benchmark, &anno) {
                (Some(_), Some(_)) => {
                    return Err("give benchmark= with root=, or anno=, not both".into())
                }
                (Some(b), None) => {
                    let kind: BenchmarkKind = b.parse().map_err(|e| format!("{e}"))?;
                    let root = root
                        .as_ref()
                        .ok_or("benchmark= needs root=, the benchmark's folder")?;
                    datasets::load(kind, root, &LoadOptions::annotations_only())
                        .map_err(|e| e.to_string())?
                        .sequences
                }
                (None, Some(a)) => datasets::read_anno_dir(a).map_err(|e| e.to_string())?,
                (None, None) => return Err("give benchmark= and root=, or anno=".into()),
            };
            let analysis =
                ortrack::eval::analysis::analyze(&sequences, &trackers, protocol, skip_missing)
                    .map_err(|e| e.to_string())?;
            let known = analysis.attribute_names();
            let attributes = if attributes.iter().any(|a| a == "all") {
                known
            } else {
                if let Some(a) = attributes.iter().find(|a| !known.contains(a)) {
                    return Err(if known.is_empty() {
                        format!(
                            "attributes: no sequence carries attribute {a:?}; these sequences \
                             carry no attributes"
                        )
                    } else {
                        format!(
                            "attributes: no sequence carries attribute {a:?}; known: {} \
                             (or \"all\")",
                            known.join(", ")
                        )
                    });
                }
                attributes
            };
            Ok(analysis.to_json(&attributes))
        })
        .map_err(value_err)?;
    json_to_py(py, &doc)
}

/// The int argument `name` of a Python call, in `lo..=hi`: a `TypeError` for
/// a non-int, a `ValueError` naming the argument and its range for an int out
/// of it (however large).
fn int_arg(obj: &Bound<'_, PyAny>, name: &str, lo: u64, hi: u64) -> PyResult<u64> {
    let range = || {
        value_err(format!(
            "{name} must be in {lo}..={hi}, got {}",
            obj.str().map_or_else(|_| "?".into(), |s| s.to_string())
        ))
    };
    if obj.is_instance_of::<PyBool>() {
        return Err(PyTypeError::new_err(format!(
            "{name} must be an int in {lo}..={hi}, got a bool"
        )));
    }
    let v = obj.extract::<i128>().map_err(|e| {
        if e.is_instance_of::<PyOverflowError>(obj.py()) {
            range()
        } else {
            PyTypeError::new_err(format!(
                "{name} must be an int in {lo}..={hi}, got {}",
                type_name(obj)
            ))
        }
    })?;
    u64::try_from(v)
        .ok()
        .filter(|v| (lo..=hi).contains(v))
        .ok_or_else(range)
}

/// The Python exception for a generator error, in the Python API's terms:
/// the not-empty refusal names ``force=True``.
fn synth_err(e: ortrack::data::synth::SynthError, out: &std::path::Path) -> PyErr {
    use ortrack::data::synth::SynthError;
    match e {
        SynthError::NotEmpty(p) => value_err(format!(
            "{} is not empty: choose an empty folder, or pass force=True to clear it first",
            p.display()
        )),
        SynthError::EmptyOutPath | SynthError::Config(_) => value_err(e),
        SynthError::Interrupted(i) => PyKeyboardInterrupt::new_err(i.to_string()),
        e => value_err(format!("generating into {}: {e}", out.display())),
    }
}

/// Runs the generation on a thread of its own while this one waits with the
/// GIL released, 20 ms at a time, running Python's signal handlers between
/// waits: Ctrl-C (a `KeyboardInterrupt`, or any exception a handler raises)
/// asks the generation to stop, waits for it to finish the frames in progress
/// (written whole) and is raised.
fn generate_interruptibly(
    py: Python<'_>,
    cfg: &ortrack::data::synth::SynthConfig,
    out: &std::path::Path,
) -> PyResult<ortrack::data::synth::SynthSummary> {
    let stop = ortrack::cancel::StopFlag::new();
    std::thread::scope(|s| {
        let worker =
            s.spawn(|| ortrack::data::synth::generate_with_progress(cfg, out, &|_| {}, &stop));
        let mut raised = None;
        while !worker.is_finished() {
            py.detach(|| std::thread::sleep(std::time::Duration::from_millis(20)));
            if raised.is_none() {
                if let Err(e) = py.check_signals() {
                    stop.request();
                    raised = Some(e);
                }
            }
        }
        match (raised, py.detach(|| worker.join())) {
            (Some(e), _) => Err(e),
            (None, Ok(r)) => r.map_err(|e| synth_err(e, out)),
            (None, Err(_)) => Err(PyRuntimeError::new_err(format!(
                "generating into {}: the generator panicked",
                out.display()
            ))),
        }
    })
}

/// Writes the synthetic occlusion benchmark into ``out``, as ``ortrack synth``:
/// returns its summary (sequences, frames, occlusion counts) as a dict.
///
/// ``preset``: ``"tiny"`` or ``"bench"`` (other arguments override its values);
/// ``sequences`` and ``frames`` (per sequence): 1 to 100000; ``seed``: 0 to
/// 2**64 - 1; ``layout``: ``"uav123"`` or ``"got10k"``; ``size``:
/// ``"WIDTHxHEIGHT"``; ``occlusion``: ``"none"``, ``"light"``, ``"moderate"``,
/// ``"heavy"`` or ``"mixed"``; ``quality``: the JPEG quality, 1 to 100.
///
/// ``out`` must be empty or absent; ``force=True`` clears it first. Ctrl-C
/// stops the generation after the frames in progress (the frames written are
/// whole; the folder is then partial) and raises ``KeyboardInterrupt``.
#[pyfunction]
#[pyo3(signature = (out, *, preset=None, sequences=None, frames=None, seed=None, layout=None,
                    size=None, occlusion=None, motion_blur=false, out_of_view=true, quality=None,
                    force=false))]
#[allow(clippy::too_many_arguments)]
fn synth<'py>(
    py: Python<'py>,
    out: PathBuf,
    preset: Option<&str>,
    sequences: Option<&Bound<'py, PyAny>>,
    frames: Option<&Bound<'py, PyAny>>,
    seed: Option<&Bound<'py, PyAny>>,
    layout: Option<&str>,
    size: Option<&str>,
    occlusion: Option<&str>,
    motion_blur: bool,
    out_of_view: bool,
    quality: Option<&Bound<'py, PyAny>>,
    force: bool,
) -> PyResult<Bound<'py, PyAny>> {
    use ortrack::data::synth::{self, SynthConfig};
    let mut cfg = match preset {
        Some(p) => SynthConfig::preset(p.parse().map_err(value_err)?),
        None => SynthConfig::default(),
    };
    if let Some(v) = sequences {
        cfg.sequences = int_arg(v, "sequences", 1, SynthConfig::MAX_SEQUENCES as u64)? as usize;
    }
    if let Some(v) = frames {
        cfg.frames = int_arg(v, "frames", 1, SynthConfig::MAX_FRAMES as u64)? as usize;
    }
    if let Some(v) = seed {
        cfg.seed = int_arg(v, "seed", 0, u64::MAX)?;
    }
    if let Some(v) = layout {
        cfg.layout = v.parse().map_err(value_err)?;
    }
    if let Some(s) = size {
        (cfg.width, cfg.height) = synth::parse_size(s).map_err(value_err)?;
    }
    if let Some(v) = occlusion {
        cfg.occlusion = v.parse().map_err(value_err)?;
    }
    cfg.motion_blur |= motion_blur;
    if !out_of_view {
        cfg.out_of_view = false;
    }
    if let Some(q) = quality {
        cfg.jpeg_quality = int_arg(q, "quality", 1, 100)? as u8;
    }
    cfg.validate().map_err(value_err)?;
    if force {
        synth::clear_output_dir(&cfg, &out).map_err(|e| synth_err(e, &out))?;
    }
    let summary = generate_interruptibly(py, &cfg, &out)?;
    let v = serde_json::to_value(&summary).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
    json_to_py(py, &v)
}

/// What [`PyVideoReader`] holds: the source, or nothing once it is closed,
/// exhausted or failed.
struct VideoState {
    source: Option<ortrack::data::FrameSource>,
}

/// `ortrack.VideoReader`: the frames of a video, decoded in process by the
/// library's [`ortrack::data::FrameSource`] (the reader of `ortrack track
/// --video`): an MP4/MOV file with H.264 video, a `.y4m` file, `"-"` for a
/// Y4M stream on standard input, or a directory of numbered frames.
///
/// Iterating gives `(index, timestamp, frame)`: the frame's index, its
/// presentation time in seconds (`None` where the source has none) and a new
/// `(H, W, 3)` `uint8` array, RGB, or BGR with `bgr=True`. Decoding runs with
/// the GIL released. A file that is not there raises `FileNotFoundError`; one
/// that cannot be read, or a frame that cannot be decoded, `ValueError` naming
/// the file (and the frame); the frames before a failing one are delivered
/// first.
#[pyclass(name = "VideoReader", module = "ortrack")]
struct PyVideoReader {
    state: Mutex<VideoState>,
    path: String,
    bgr: bool,
    frame_rate: Option<f64>,
    len_hint: Option<usize>,
}

#[pymethods]
impl PyVideoReader {
    #[new]
    #[pyo3(signature = (path, *, bgr=false))]
    fn new(py: Python<'_>, path: PathBuf, bgr: bool) -> PyResult<Self> {
        if path.as_os_str() != "-" && !path.exists() {
            return Err(PyFileNotFoundError::new_err(format!(
                "video not found: {}",
                path.display()
            )));
        }
        let source = py
            .detach(|| ortrack::data::FrameSource::open(&path))
            .map_err(value_err)?;
        Ok(Self {
            frame_rate: source.frame_rate(),
            len_hint: source.len_hint(),
            state: Mutex::new(VideoState {
                source: Some(source),
            }),
            path: path.display().to_string(),
            bgr,
        })
    }

    fn __iter__(slf: PyRef<'_, Self>) -> PyRef<'_, Self> {
        slf
    }

    fn __next__<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyTuple>>> {
        let bgr = self.bgr;
        let mut state = lock_attached(py, &self.state);
        let Some(source) = state.source.as_mut() else {
            return Ok(None);
        };
        // Decode and copy out with the GIL released; the frame is borrowed
        // from the source until the next call.
        let next = py.detach(|| {
            source.next_frame().map(|f| {
                f.map(|f| {
                    let (w, h) = (f.image.width(), f.image.height());
                    let mut px = f.image.as_raw().to_vec();
                    if bgr {
                        px.chunks_exact_mut(3).for_each(|p| p.swap(0, 2));
                    }
                    (f.index, f.timestamp, h, w, px)
                })
            })
        });
        match next {
            Ok(Some((index, timestamp, h, w, px))) => {
                let a = numpy::ndarray::Array3::from_shape_vec((h, w, 3), px)
                    .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
                let frame = PyArray3::from_owned_array(py, a);
                Ok(Some(PyTuple::new(
                    py,
                    [
                        index.into_pyobject(py)?.into_any(),
                        timestamp.into_pyobject(py)?.into_any(),
                        frame.into_any(),
                    ],
                )?))
            }
            Ok(None) => {
                state.source = None;
                Ok(None)
            }
            Err(e) => {
                state.source = None;
                Err(value_err(e))
            }
        }
    }

    /// Closes the source (later iteration ends at once).
    fn close(&self, py: Python<'_>) {
        lock_attached(py, &self.state).source = None;
    }

    fn __enter__(slf: PyRef<'_, Self>) -> PyRef<'_, Self> {
        slf
    }

    #[pyo3(signature = (*_args))]
    fn __exit__(&self, py: Python<'_>, _args: &Bound<'_, PyTuple>) -> bool {
        self.close(py);
        false
    }

    /// The path given.
    #[getter]
    fn path(&self) -> &str {
        &self.path
    }

    /// Whether frames come as BGR.
    #[getter]
    fn bgr(&self) -> bool {
        self.bgr
    }

    /// The frame rate the source declares, or `None`.
    #[getter]
    fn frame_rate(&self) -> Option<f64> {
        self.frame_rate
    }

    /// The number of frames, where the source knows it before decoding (an
    /// MP4's sample table, a directory's files), else `None`.
    #[getter]
    fn frame_count(&self) -> Option<usize> {
        self.len_hint
    }

    fn __repr__(&self) -> String {
        format!(
            "VideoReader({:?}, bgr={})",
            self.path,
            if self.bgr { "True" } else { "False" }
        )
    }
}

/// The native module; `ortrack/__init__.py` re-exports it.
#[pymodule]
fn _ortrack(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyTracker>()?;
    m.add_class::<PyVideoReader>()?;
    m.add_function(wrap_pyfunction!(analyze, m)?)?;
    m.add_function(wrap_pyfunction!(synth, m)?)?;
    m.add("BUNDLED_MODEL", ortrack::bundled::MODEL_PATH)?;
    Ok(())
}
