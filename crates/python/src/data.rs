//! `fusiondepth.data.KittiTriplets`: fd-data's stage-1 training samples as dicts of numpy arrays
//! with the official trainer's keys, for a PyTorch `DataLoader` (torch itself is not needed).
//!
//! Each sample is written by `TrainDataset::sample_into` straight into freshly allocated numpy
//! arrays while the GIL is released; the per-thread scratch space is pooled, so Python threads
//! (or a thread-based loader) can build samples in parallel.

use crate::{arrays, errors, lidar};
use fd_data::{
    DataConfig, Intrinsics, JitterConfig, PerFrame, SampleBuffers, SampleScratch, TrainDataset,
};
use fd_kitti::{ImageExt, ImagePolicy, KittiRaw};
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray2, PyArray3, PyArrayMethods};
use pyo3::exceptions::{PyIndexError, PyRuntimeError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, PoisonError};

/// The frame ids of a triplet, in `PerFrame` order (prev, cur, next).
const FRAME_IDS: [i64; 3] = [-1, 0, 1];

/// The `cache_mib` default written in the signature below; a signature default must be a
/// literal to show in `inspect.signature`, so the build fails if fd-data's default moves.
const CACHE_MIB_DEFAULT: i64 = 2048;
const _: () = assert!(CACHE_MIB_DEFAULT as usize == fd_data::DEFAULT_CACHE_MIB);

/// What one sample build needs besides the output arrays.
struct Worker {
    scratch: SampleScratch,
    /// Pyramid level 0, which fd-data writes but the dict does not return: it equals
    /// `("color", 0, 0)`, which has its own array.
    level0: Vec<f32>,
}

/// The constructor's arguments as given, for pickling (a `DataLoader` whose workers are spawned
/// rather than forked pickles its dataset).
struct Args {
    root: PathBuf,
    split: PathBuf,
    size: (i64, i64),
    image_ext: Option<String>,
    flip_prob: f64,
    jitter_prob: f64,
    cache_mib: i64,
    beams: Option<Py<PyAny>>,
    alignment: String,
}

/// FusionDepth's stage-1 training samples from a KITTI raw folder and a monodepth2 split file:
/// a sequence of dicts of numpy arrays with the keys the official trainer reads, usable as a
/// map-style ``torch.utils.data.Dataset`` in place of the official ``KITTIRAWDataset``.
///
/// ``ds[i]`` builds sample ``i``: frames -1, 0, +1 of the split line's camera resized to
/// ``size`` (H, W, multiples of 32), flipped together with probability ``flip_prob`` and
/// colour-jittered (network inputs only) with probability ``jitter_prob``. The draws come from
/// (``seed``, ``epoch``, ``i``), so a sample is the same in any thread, worker or process;
/// ``set_epoch(e)`` before each epoch gives new draws, like ``DistributedSampler.set_epoch``
/// (the workers of a ``DataLoader`` with ``persistent_workers=True`` keep the epoch they started
/// with). The LiDAR input is built from each frame's velodyne scan: the ``beams`` rows of the
/// 64x1024 angular grid (default the official 4 beams, rows 2, 7, 12, 16; or a name as
/// ``sparsify`` takes), projected and brought to ``size`` as ``lidar_map`` does, and its PDR.
/// ``alignment="pad"`` (official: pad to twice ``size``, 2x2 max-pool) needs twice ``size`` to
/// hold the native image, i.e. at least 192x640 for KITTI; use ``"aligned"`` below that.
/// ``image_ext``: ``"png"`` or ``"jpg"`` reads only that extension, ``None`` tries ``.jpg`` then
/// ``.png``. Resized frames and LiDAR maps are cached in memory up to ``cache_mib`` MiB per
/// process (0 = no cache).
///
/// Keys (float32 unless said otherwise):
///
/// - ``("color", f, 0)``, ``("color_aug", f, 0)`` for f in (-1, 0, 1): (3, H, W) RGB in [0, 1],
///   as read and as fed to the networks (jittered or equal to ``("color", f, 0)``).
/// - ``("color", 0, s)`` for s in 1..3: frame 0 at (3, H/2^s, W/2^s).
/// - ``("2channel", f, 0)`` for f in (-1, 0, 1): (2, H, W) PDR, depth in metres/100 then the
///   confidence; ``"2channel"`` is the same array as ``("2channel", 0, 0)``.
/// - ``"4beam"``: (1, H, W) frame 0's sparse LiDAR map, metres/100 (camera z), 0 = no return.
/// - ``("K", s)``, ``("inv_K", s)`` for s in 0..3: (4, 4) pixel intrinsics at scale s (KITTI's
///   normalised average, principal point mirrored on a flip) and their inverse.
/// - ``"index"`` (int), ``"flipped"``, ``"jittered"`` (bool).
///
/// Left out of monodepth2's dict: ``("color", f, s)`` of frames -1 and +1 and ``("color_aug",
/// f, s)`` at s > 0, since the networks and losses read only scale 0 of them (the per-scale
/// smoothness term reads frame 0's pyramid, which is here; monodepth2's ``--v1_multiscale``
/// and its TensorBoard image log would need them); and ``"depth_gt"``, which the trainer only
/// uses for logged metrics and skips when it is absent.
///
/// A missing file raises ``FileNotFoundError`` and a malformed one ``ValueError``, each naming
/// the file; bad settings raise ``ValueError``; an index past the end ``IndexError``.
#[pyclass(name = "KittiTriplets", module = "fusiondepth.data", frozen, sequence)]
pub(crate) struct KittiTriplets {
    ds: TrainDataset,
    seed: u64,
    epoch: AtomicU64,
    workers: Mutex<Vec<Worker>>,
    args: Args,
}

/// A seed or epoch argument: an integer in `[0, 2**64)`, the range of torch's seeds.
fn u64_arg(name: &str, value: i128) -> PyResult<u64> {
    u64::try_from(value).map_err(|_| {
        errors::value_error(format!(
            "{name} must be an integer in [0, 2**64), got {value}"
        ))
    })
}

/// The image policy of an `image_ext` argument.
fn image_policy(ext: Option<&str>) -> PyResult<ImagePolicy> {
    let only = |prefer| ImagePolicy {
        prefer,
        fallback: false,
    };
    match ext {
        None => Ok(ImagePolicy::default()),
        Some("png") => Ok(only(ImageExt::Png)),
        Some("jpg") => Ok(only(ImageExt::Jpg)),
        Some(other) => Err(errors::value_error(format!(
            "image_ext must be \"png\", \"jpg\" or None (.jpg, else .png), got {other:?}"
        ))),
    }
}

/// A `RuntimeError` for a state of freshly made arrays that cannot happen.
fn internal(what: impl std::fmt::Display) -> PyErr {
    PyRuntimeError::new_err(format!("sample arrays: {what}"))
}

/// A row-major 4×4 matrix as a float32 array.
fn matrix4<'py>(py: Python<'py>, m: &[f32; 16]) -> Bound<'py, PyArray2<f32>> {
    Array2::from_shape_fn((4, 4), |(r, c)| m[4 * r + c]).into_pyarray(py)
}

impl KittiTriplets {
    /// A pooled worker, or a new one when every pooled one is in use.
    fn take_worker(&self) -> PyResult<Worker> {
        let pooled = self
            .workers
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .pop();
        match pooled {
            Some(w) => Ok(w),
            None => Ok(Worker {
                scratch: self.ds.scratch().map_err(errors::data)?,
                level0: vec![0.0; self.ds.layout().pyramid(0)],
            }),
        }
    }

    fn return_worker(&self, worker: Worker) {
        self.workers
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .push(worker);
    }

    /// The sample index of a Python index (negative counts from the end).
    fn resolve(&self, index: isize) -> PyResult<usize> {
        let len = self.ds.len();
        let resolved = if index < 0 {
            len.checked_sub(index.unsigned_abs())
        } else {
            Some(index.unsigned_abs()).filter(|&i| i < len)
        };
        resolved.ok_or_else(|| {
            PyIndexError::new_err(format!(
                "sample index {index} is out of range for {len} samples"
            ))
        })
    }
}

#[pymethods]
impl KittiTriplets {
    #[new]
    #[pyo3(signature = (
        root, split, size=(192, 640), *, seed=0, epoch=0, image_ext=None, flip_prob=0.5,
        jitter_prob=0.5, cache_mib=2048, beams=None, alignment="pad"
    ))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        root: PathBuf,
        split: PathBuf,
        size: (i64, i64),
        seed: i128,
        epoch: i128,
        image_ext: Option<String>,
        flip_prob: f64,
        jitter_prob: f64,
        cache_mib: i64,
        beams: Option<&Bound<'_, PyAny>>,
        alignment: &str,
    ) -> PyResult<Self> {
        let net = arrays::size_hw("size", size)?;
        let seed = u64_arg("seed", seed)?;
        let epoch = u64_arg("epoch", epoch)?;
        let policy = image_policy(image_ext.as_deref())?;
        let cache = usize::try_from(cache_mib).map_err(|_| {
            errors::value_error(format!(
                "cache_mib must be a non-negative number of MiB, got {cache_mib}"
            ))
        })?;
        let cfg = DataConfig {
            input_hw: [net.height, net.width],
            flip_prob,
            jitter: JitterConfig {
                prob: jitter_prob,
                ..JitterConfig::default()
            },
            beams: lidar::selection(beams, None, 0)?,
            lidar_alignment: lidar::lidar_alignment(alignment)?,
            cache_mib: cache,
            ..DataConfig::default()
        };
        let raw = KittiRaw::new(&root).with_image_policy(policy);
        let ds = py
            .detach(|| TrainDataset::from_split_file(raw, &split, cfg))
            .map_err(errors::data)?;
        Ok(Self {
            ds,
            seed,
            epoch: AtomicU64::new(epoch),
            workers: Mutex::default(),
            args: Args {
                root,
                split,
                size,
                image_ext,
                flip_prob,
                jitter_prob,
                cache_mib,
                beams: beams.map(|b| b.clone().unbind()),
                alignment: alignment.to_string(),
            },
        })
    }

    fn __len__(&self) -> usize {
        self.ds.len()
    }

    /// Sample `index` (negative counts from the end) as a dict of numpy arrays.
    fn __getitem__<'py>(&self, py: Python<'py>, index: isize) -> PyResult<Bound<'py, PyDict>> {
        let index = self.resolve(index)?;
        let epoch = self.epoch.load(Ordering::Relaxed);
        let layout = self.ds.layout();
        let [h, w] = layout.input_hw;
        let planes = |c: usize, s: usize| PyArray3::<f32>::zeros(py, [c, h >> s, w >> s], false);
        let color: [_; 3] = std::array::from_fn(|_| planes(3, 0));
        let color_aug: [_; 3] = std::array::from_fn(|_| planes(3, 0));
        let pdr: [_; 3] = std::array::from_fn(|_| planes(2, 0));
        let pyramid: [_; 3] = std::array::from_fn(|i| planes(3, i + 1));
        let lidar = planes(1, 0);

        let mut worker = self.take_worker()?;
        let built = {
            let mut guards = color
                .iter()
                .chain(&color_aug)
                .chain(&pdr)
                .chain(&pyramid)
                .chain([&lidar])
                .map(|a| a.try_readwrite())
                .collect::<Result<Vec<_>, _>>()
                .map_err(internal)?;
            let slices = guards
                .iter_mut()
                .map(|g| g.as_slice_mut())
                .collect::<Result<Vec<_>, _>>()
                .map_err(internal)?;
            let Ok([c0, c1, c2, a0, a1, a2, p0, p1, p2, l1, l2, l3, lidar_out]) =
                <[&mut [f32]; 13]>::try_from(slices)
            else {
                return Err(internal("expected 13 arrays"));
            };
            let Worker { scratch, level0 } = &mut worker;
            let buffers = SampleBuffers {
                color: PerFrame::from_array([c0, c1, c2]),
                color_pyramid: [level0.as_mut_slice(), l1, l2, l3],
                color_aug: PerFrame::from_array([a0, a1, a2]),
                pdr: PerFrame::from_array([p0, p1, p2]),
                lidar_div100: lidar_out,
            };
            let (ds, seed) = (&self.ds, self.seed);
            py.detach(move || ds.sample_into(index, seed, epoch, scratch, buffers))
        };
        self.return_worker(worker);
        let info = built.map_err(errors::data)?;

        let out = PyDict::new(py);
        for (f, (c, a)) in FRAME_IDS.iter().zip(color.iter().zip(&color_aug)) {
            out.set_item(("color", f, 0), c)?;
            out.set_item(("color_aug", f, 0), a)?;
        }
        for (s, level) in (1..).zip(&pyramid) {
            out.set_item(("color", 0, s), level)?;
        }
        for (f, p) in FRAME_IDS.iter().zip(&pdr) {
            out.set_item(("2channel", f, 0), p)?;
        }
        out.set_item("2channel", &pdr[1])?;
        out.set_item("4beam", &lidar)?;
        let k = Intrinsics::from_normalised(info.k_normalised);
        for s in 0..4 {
            let (k, inv_k) = k.pixel_matrices(layout.input_hw, s);
            out.set_item(("K", s), matrix4(py, &k))?;
            out.set_item(("inv_K", s), matrix4(py, &inv_k))?;
        }
        out.set_item("index", index)?;
        out.set_item("flipped", info.flipped)?;
        out.set_item("jittered", info.jittered)?;
        Ok(out)
    }

    /// Sets the epoch the augmentation is drawn from (with `seed` and the index).
    fn set_epoch(&self, epoch: i128) -> PyResult<()> {
        self.epoch
            .store(u64_arg("epoch", epoch)?, Ordering::Relaxed);
        Ok(())
    }

    /// The epoch the augmentation is drawn from.
    #[getter]
    fn epoch(&self) -> u64 {
        self.epoch.load(Ordering::Relaxed)
    }

    /// The seed the augmentation is drawn from.
    #[getter]
    fn seed(&self) -> u64 {
        self.seed
    }

    /// The network input size (H, W).
    #[getter]
    fn size(&self) -> (usize, usize) {
        let [h, w] = self.ds.layout().input_hw;
        (h, w)
    }

    /// The frame cache's counters: hits, misses, frames and bytes held, hit_rate.
    #[getter]
    fn cache_stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let stats = self.ds.cache_stats();
        let out = PyDict::new(py);
        out.set_item("hits", stats.hits)?;
        out.set_item("misses", stats.misses)?;
        out.set_item("frames", stats.frames)?;
        out.set_item("bytes", stats.bytes)?;
        out.set_item("hit_rate", stats.hit_rate())?;
        Ok(out)
    }

    /// The constructor's arguments (with the current epoch), so pickling rebuilds the set.
    fn __getnewargs_ex__<'py>(
        &self,
        py: Python<'py>,
    ) -> PyResult<(Bound<'py, PyTuple>, Bound<'py, PyDict>)> {
        let a = &self.args;
        let args = (&a.root, &a.split, a.size).into_pyobject(py)?;
        let kwargs = PyDict::new(py);
        kwargs.set_item("seed", self.seed)?;
        kwargs.set_item("epoch", self.epoch())?;
        kwargs.set_item("image_ext", &a.image_ext)?;
        kwargs.set_item("flip_prob", a.flip_prob)?;
        kwargs.set_item("jitter_prob", a.jitter_prob)?;
        kwargs.set_item("cache_mib", a.cache_mib)?;
        kwargs.set_item("beams", &a.beams)?;
        kwargs.set_item("alignment", &a.alignment)?;
        Ok((args, kwargs))
    }

    fn __repr__(&self) -> String {
        let (h, w) = self.size();
        format!(
            "KittiTriplets(len={}, size=({h}, {w}), seed={}, epoch={}, split='{}')",
            self.ds.len(),
            self.seed,
            self.epoch(),
            self.args.split.display()
        )
    }
}
