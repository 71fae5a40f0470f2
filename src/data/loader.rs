//! Batching: decode, resize and augment frames in parallel, in a background thread that keeps
//! the next batches ready while the model trains.
//!
//! Determinism: every random choice of an epoch (order, input size, each image's augmentation)
//! is drawn on the producer thread, in order, before any decoding starts; the decode threads only
//! carry out those choices. A seed therefore fixes every batch, whatever the thread count.

use anchordist_kernels::aligned::AlignedVec;
use std::collections::HashMap;
use std::sync::mpsc::{sync_channel, Receiver};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use rayon::prelude::*;

use super::augment::{AugmentConfig, Augmentation, InputSize};
use super::dataset::{
    BadFrames, Dataset, FrameLabels, IgnoreKind, IgnoreRegion, DEFAULT_MAX_BAD_FRAMES,
};
use super::kitti::{Calib, DataError};
use super::resize::resize_into;
use crate::boxes::{BBox, Dimensions, ObjectClass};
use crate::camera::{
    depth, mirror_angle, mirror_bbox, mirror_point, mirror_projection, object_distance,
    scale_coordinate, scale_projection, DistanceTo, Intrinsics, Mount,
};
use crate::rng::Rng;
use crate::tensor::Tensor;

/// The share of an object's box that a zoom must leave in view for it to stay a target (less
/// and it becomes a region to ignore).
pub const MIN_VISIBLE: f64 = 0.5;

/// How batches are made.
#[derive(Debug, Clone, PartialEq)]
pub struct LoaderConfig {
    /// Images per batch (the last batch of an epoch may be smaller, and bad frames are left
    /// out). Default 8.
    pub batch_size: usize,
    /// Input sizes; each batch uses one, drawn uniformly (multi-resolution training). Default:
    /// 416x128, the small real-time setting of docs/method.md §2.
    pub sizes: Vec<InputSize>,
    /// Photometric augmentation. Default: [`AugmentConfig::default`].
    pub augment: AugmentConfig,
    /// Shuffle the frames each epoch. Default true.
    pub shuffle: bool,
    /// Seed of every random choice.
    pub seed: u64,
    /// Threads that decode the images of a batch; 1 decodes on the prefetch thread itself.
    /// Default 2.
    pub decode_threads: usize,
    /// Batches kept ready ahead of the consumer. Default 2.
    pub prefetch: usize,
    /// Which point of an object its target distance is measured to.
    pub distance_to: DistanceTo,
    /// Bytes of resized frames to keep in memory between epochs (0: none). Decoding a
    /// KITTI-sized PNG and resizing it costs about as much as a training step's share of the
    /// image, so a dataset that fits is read once. Frames past the budget are read each time.
    /// Batches are the same with or without it. Default 0.
    pub cache_bytes: usize,
    /// The fraction of the frames that may be bad (skipped, see
    /// [`Dataset::policy`]); one more, or every frame, ends the epoch with
    /// [`DataError::TooManyBadFrames`]. Default [`DEFAULT_MAX_BAD_FRAMES`].
    pub max_bad_frames: f64,
}

impl Default for LoaderConfig {
    fn default() -> Self {
        LoaderConfig {
            batch_size: 8,
            sizes: vec![InputSize::new(416, 128).expect("multiple of 32")],
            augment: AugmentConfig::default(),
            shuffle: true,
            seed: 0,
            decode_threads: 2,
            prefetch: 2,
            distance_to: DistanceTo::default(),
            cache_bytes: 0,
            max_bad_frames: DEFAULT_MAX_BAD_FRAMES,
        }
    }
}

/// A loader that cannot be built as configured.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LoaderError {
    /// `batch_size` is 0.
    #[error("batch size must be at least 1")]
    BatchSize,
    /// `sizes` is empty.
    #[error("at least one input size is needed")]
    NoSizes,
    /// The decode threads could not be started.
    #[error("starting {threads} decode threads: {error}")]
    Threads {
        /// Threads asked for.
        threads: usize,
        /// The reason.
        error: rayon::ThreadPoolBuildError,
    },
    /// The prefetch thread could not be started.
    #[error("starting the prefetch thread: {0}")]
    Spawn(std::io::Error),
}

/// One object as the network sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct Target {
    /// Its class.
    pub class: ObjectClass,
    /// 2D box in input pixels.
    pub bbox: BBox,
    /// 2D box as fractions of the input, 0 at the left/top image edge and 1 at the
    /// right/bottom edge: `(u + 0.5) / width` for a pixel-centre coordinate `u`.
    pub bbox_normalised: BBox,
    /// Distance in metres, measured as [`LoaderConfig::distance_to`] says.
    pub distance: f32,
    /// Camera depth (z) in metres.
    pub depth: f32,
    /// Bottom centre in camera coordinates, metres (unchanged by resizing; x negated by a
    /// flip).
    pub location: [f32; 3],
    /// 3D size in metres.
    pub dimensions: Dimensions,
    /// Yaw about the camera's y axis (mirrored by a flip).
    pub rotation_y: f32,
    /// KITTI truncation, 0..1.
    pub truncated: f32,
    /// KITTI occlusion level, 0..3.
    pub occluded: i32,
}

/// The targets of one image of a batch.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageTargets {
    /// The frame id.
    pub frame: String,
    /// The objects of the selected classes.
    pub objects: Vec<Target>,
    /// Regions to ignore (DontCare, neighbour classes), in input pixels.
    pub ignore: Vec<IgnoreRegion>,
    /// The same regions as fractions of the input.
    pub ignore_normalised: Vec<IgnoreRegion>,
    /// The camera intrinsics of the resized (and possibly flipped) input.
    pub intrinsics: Intrinsics,
    /// `P2` of the resized (and possibly flipped) input: it projects [`Target::location`]
    /// points into input pixels.
    pub projection: [f64; 12],
    /// Width and height of the original image.
    pub original_size: (u32, u32),
    /// Where the camera is mounted, if the frame's calibration says ([`Calib::mount`]).
    pub mount: Option<Mount>,
    /// The photometric changes applied.
    pub augmentation: Augmentation,
}

/// One image of a batch, made ready: planar RGB `[3, h, w]` in [0, 1] and its targets.
struct Sample {
    /// The pixels, `3 * h * w` values.
    pixels: Vec<f32>,
    /// The objects and camera of this image.
    targets: ImageTargets,
}

/// A batch: images `[n, 3, h, w]`, RGB in [0, 1], and their targets in the same order.
#[derive(Debug, Clone, PartialEq)]
pub struct Batch {
    /// The images.
    pub images: Tensor,
    /// One entry per image.
    pub targets: Vec<ImageTargets>,
    /// The input size of this batch.
    pub size: InputSize,
    /// The epoch it belongs to.
    pub epoch: u64,
    /// Its position in the epoch, counting batches that were left out for bad frames.
    pub index: usize,
}

/// Makes batches from a dataset.
pub struct Loader {
    dataset: Arc<Dataset>,
    config: LoaderConfig,
    pool: Option<Arc<rayon::ThreadPool>>,
    bad: Arc<Mutex<BadFrames>>,
    cache: Arc<Mutex<FrameCache>>,
}

/// A frame read and resized to one input size, before augmentation.
struct Resized {
    pixels: Vec<f32>,
    original_size: (u32, u32),
    calib: Calib,
    labels: FrameLabels,
}

/// Resized frames by input size and id, up to a byte budget.
#[derive(Default)]
struct FrameCache {
    budget: usize,
    used: usize,
    /// Keyed by size first, so that a lookup borrows the id instead of building a key.
    frames: HashMap<InputSize, HashMap<String, Arc<Resized>>>,
}

impl FrameCache {
    fn get(&self, id: &str, size: InputSize) -> Option<Arc<Resized>> {
        self.frames.get(&size)?.get(id).cloned()
    }

    fn offer(&mut self, id: &str, size: InputSize, frame: &Arc<Resized>) {
        let bytes = frame.pixels.len() * std::mem::size_of::<f32>();
        if self.used + bytes > self.budget {
            return;
        }
        // Two decode threads may offer the same frame; it counts once.
        let frames = self.frames.entry(size).or_default();
        if frames.insert(id.to_string(), Arc::clone(frame)).is_none() {
            self.used += bytes;
        }
    }
}

/// The planned content of one batch: which frames, at which size, with which generators.
struct Plan {
    index: usize,
    size: InputSize,
    samples: Vec<(String, Rng)>,
}

/// A seed for stream `k` of `seed`, decorrelated by SplitMix64's finaliser: plain `seed + k`
/// would give overlapping streams, SplitMix64's state being a counter.
fn stream_seed(seed: u64, k: u64) -> u64 {
    Rng::new(Rng::new(seed).next_u64() ^ k).next_u64()
}

impl Loader {
    /// A loader over `dataset`; checks the configuration and starts the decode threads.
    pub fn new(dataset: Dataset, config: LoaderConfig) -> Result<Loader, LoaderError> {
        if config.batch_size == 0 {
            return Err(LoaderError::BatchSize);
        }
        if config.sizes.is_empty() {
            return Err(LoaderError::NoSizes);
        }
        let threads = config.decode_threads;
        let pool = if threads > 1 {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .thread_name(|i| format!("anchordist-decode-{i}"))
                .build()
                .map_err(|source| LoaderError::Threads {
                    threads,
                    error: source,
                })?;
            Some(Arc::new(pool))
        } else {
            None
        };
        let cache = FrameCache {
            budget: config.cache_bytes,
            ..FrameCache::default()
        };
        Ok(Loader {
            dataset: Arc::new(dataset),
            config,
            pool,
            bad: Arc::default(),
            cache: Arc::new(Mutex::new(cache)),
        })
    }

    /// How it makes batches.
    pub fn config(&self) -> &LoaderConfig {
        &self.config
    }

    /// Batches in each epoch (before bad frames are left out): the length of a progress bar.
    pub fn batches_per_epoch(&self) -> usize {
        self.dataset.frames().len().div_ceil(self.config.batch_size)
    }

    /// Frames in each epoch (before bad frames are left out).
    pub fn frames_per_epoch(&self) -> usize {
        self.dataset.frames().len()
    }

    /// The frames skipped so far, each once however many epochs met it.
    pub fn bad_frames(&self) -> BadFrames {
        self.bad.lock().map(|b| b.clone()).unwrap_or_default()
    }

    fn plan(&self, epoch: u64) -> Vec<Plan> {
        let mut rng = Rng::new(stream_seed(self.config.seed, epoch));
        let mut order: Vec<usize> = (0..self.dataset.frames().len()).collect();
        if self.config.shuffle {
            for i in (1..order.len()).rev() {
                order.swap(i, rng.below(i + 1));
            }
        }
        order
            .chunks(self.config.batch_size)
            .enumerate()
            .map(|(index, chunk)| Plan {
                index,
                size: self.config.sizes[rng.below(self.config.sizes.len())],
                samples: chunk
                    .iter()
                    .map(|&i| (self.dataset.frames()[i].clone(), rng.fork()))
                    .collect(),
            })
            .collect()
    }

    /// Starts producing the batches of `epoch` in the background; iterate to receive them.
    /// Dropping the iterator early stops the producer.
    pub fn epoch(&self, epoch: u64) -> Result<Batches, LoaderError> {
        let plans = self.plan(epoch);
        let (tx, rx) = sync_channel(self.config.prefetch.max(1));
        let (dataset, config, pool, bad, cache) = (
            Arc::clone(&self.dataset),
            self.config.clone(),
            self.pool.clone(),
            Arc::clone(&self.bad),
            Arc::clone(&self.cache),
        );
        let handle = std::thread::Builder::new()
            .name("anchordist-prefetch".into())
            .spawn(move || {
                for plan in plans {
                    let sources = Sources {
                        dataset: &dataset,
                        config: &config,
                        cache: &cache,
                    };
                    match make_batch(&sources, pool.as_deref(), &bad, plan, epoch) {
                        Ok(None) => {}
                        Ok(Some(batch)) => {
                            if tx.send(Ok(batch)).is_err() {
                                return; // the consumer is gone
                            }
                        }
                        Err(e) => {
                            // Strict mode: the error ends the epoch.
                            let _ = tx.send(Err(e));
                            return;
                        }
                    }
                }
            });
        Ok(Batches {
            rx: Some(rx),
            handle: Some(handle.map_err(LoaderError::Spawn)?),
        })
    }
}

/// Where a batch's frames come from.
struct Sources<'a> {
    dataset: &'a Dataset,
    config: &'a LoaderConfig,
    cache: &'a Mutex<FrameCache>,
}

/// Makes one batch; `Ok(None)` when every frame of it was bad (and skipped).
fn make_batch(
    sources: &Sources,
    pool: Option<&rayon::ThreadPool>,
    bad: &Mutex<BadFrames>,
    plan: Plan,
    epoch: u64,
) -> Result<Option<Batch>, DataError> {
    let size = plan.size;
    let one = |(id, mut rng): (String, Rng)| {
        let r = load_sample(sources, &id, size, &mut rng);
        (id, r)
    };
    // `collect` on an indexed parallel iterator keeps the input order, so the batch is the same
    // whichever thread finished first.
    let results: Vec<(String, Result<Sample, DataError>)> = match pool {
        Some(pool) => pool.install(|| plan.samples.into_par_iter().map(one).collect()),
        None => plan.samples.into_iter().map(one).collect(),
    };
    let mut data = AlignedVec::new();
    let mut targets = Vec::new();
    for (id, r) in results {
        let mut b = bad.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(sample) = sources.dataset.policy(&id, r, &mut b)? {
            data.extend_from_slice(&sample.pixels);
            targets.push(sample.targets);
        }
        b.check(
            sources.dataset.frames().len(),
            sources.config.max_bad_frames,
        )?;
    }
    if targets.is_empty() {
        return Ok(None);
    }
    let shape = [
        targets.len(),
        3,
        size.height() as usize,
        size.width() as usize,
    ];
    let images = Tensor::from_aligned(shape, data).expect("each sample holds 3 * h * w values");
    Ok(Some(Batch {
        images,
        targets,
        size,
        epoch,
        index: plan.index,
    }))
}

/// Frame `id` resized to `size`, from the cache or read (and offered to the cache).
fn resized(sources: &Sources, id: &str, size: InputSize) -> Result<Arc<Resized>, DataError> {
    let lock = || sources.cache.lock().unwrap_or_else(|p| p.into_inner());
    if let Some(hit) = lock().get(id, size) {
        return Ok(hit);
    }
    let frame = sources.dataset.load(id)?;
    let (w, h) = (size.width() as usize, size.height() as usize);
    let mut pixels = vec![0.0f32; 3 * w * h];
    resize_into(&frame.image, size, &mut pixels);
    let resized = Arc::new(Resized {
        pixels,
        original_size: frame.image.dimensions(),
        calib: frame.calib,
        labels: frame.labels,
    });
    lock().offer(id, size, &resized);
    Ok(resized)
}

/// Reads frame `id` resized to `size`, draws and applies its augmentation, and maps its
/// labels and projection into the input's pixels (mirrored when the augmentation flips).
fn load_sample(
    sources: &Sources,
    id: &str,
    size: InputSize,
    rng: &mut Rng,
) -> Result<Sample, DataError> {
    let config = sources.config;
    let frame = resized(sources, id, size)?;
    let (w0, h0) = frame.original_size;
    let (w, h) = (size.width() as usize, size.height() as usize);
    let mut pixels = frame.pixels.clone();
    let mut augmentation = config.augment.draw(rng);
    let (sx, sy) = (w as f64 / w0 as f64, h as f64 / h0 as f64);
    let resized_projection = scale_projection(frame.calib.p2(), sx, sy);
    // A zoom keeps the horizon: a lens of another focal length on the same mount.
    augmentation.zoom = augmentation
        .zoom
        .map(|z| z.keeping_row(resized_projection[6], h));
    augmentation.apply(&mut pixels, w, h);
    let flip = augmentation.flip;
    // A box in the input's pixels: resized, zoomed (and clipped), mirrored; and the share of
    // it that the zoom left in view.
    let place = |b: &BBox| {
        let scaled = BBox {
            left: scale_coordinate(b.left.into(), sx) as f32,
            top: scale_coordinate(b.top.into(), sy) as f32,
            right: scale_coordinate(b.right.into(), sx) as f32,
            bottom: scale_coordinate(b.bottom.into(), sy) as f32,
        };
        let (placed, visible) = match augmentation.zoom {
            Some(zoom) => {
                let z = zoom.place(&scaled, w, h);
                (z.clipped, z.visible)
            }
            None => (scaled, 1.0),
        };
        let placed = if flip {
            mirror_bbox(&placed, w as f64)
        } else {
            placed
        };
        (placed, visible)
    };
    let normalise = |b: &BBox| BBox {
        left: (b.left + 0.5) / w as f32,
        top: (b.top + 0.5) / h as f32,
        right: (b.right + 0.5) / w as f32,
        bottom: (b.bottom + 0.5) / h as f32,
    };
    // Objects that a zoom cut to less than MIN_VISIBLE of their box become regions to
    // ignore: too little of them is left to be found, too much to count as background.
    let mut cut = Vec::new();
    let objects = frame
        .labels
        .objects
        .iter()
        .filter_map(|o| {
            let class = o.object_class()?;
            let mut location = o.location.map(f64::from);
            let mut rotation_y = f64::from(o.rotation_y);
            if flip {
                location = mirror_point(location);
                rotation_y = mirror_angle(rotation_y);
            }
            let (bbox, visible) = place(&o.bbox);
            if visible < MIN_VISIBLE {
                if visible > 0.0 {
                    cut.push(IgnoreRegion {
                        bbox,
                        kind: IgnoreKind::DontCare,
                    });
                }
                return None;
            }
            Some(Target {
                class,
                bbox,
                bbox_normalised: normalise(&bbox),
                distance: object_distance(location, o.dimensions.height.into(), config.distance_to)
                    as f32,
                depth: depth(location) as f32,
                location: location.map(|x| x as f32),
                dimensions: o.dimensions,
                rotation_y: rotation_y as f32,
                // What a zoom cut off adds to what the frame's edge did.
                truncated: if visible < 1.0 {
                    1.0 - (1.0 - o.truncated.clamp(0.0, 1.0)) * visible as f32
                } else {
                    o.truncated
                },
                occluded: o.occluded,
            })
        })
        .collect();
    let ignore: Vec<IgnoreRegion> = frame
        .labels
        .ignore
        .iter()
        .filter_map(|r| {
            let (bbox, visible) = place(&r.bbox);
            (visible > 0.0).then_some(IgnoreRegion { bbox, ..*r })
        })
        .chain(cut)
        .collect();
    let mut projection = resized_projection;
    if let Some(zoom) = augmentation.zoom {
        projection = zoom.projection(&projection, w, h);
    }
    if flip {
        projection = mirror_projection(&projection, w as f64);
    }
    let targets = ImageTargets {
        frame: id.to_string(),
        objects,
        ignore_normalised: ignore
            .iter()
            .map(|r| IgnoreRegion {
                bbox: normalise(&r.bbox),
                ..*r
            })
            .collect(),
        ignore,
        intrinsics: Intrinsics::from_projection(&projection),
        projection,
        original_size: (w0, h0),
        mount: frame.calib.mount,
        augmentation,
    };
    Ok(Sample { pixels, targets })
}

/// The batches of one epoch, made ahead in a background thread.
pub struct Batches {
    rx: Option<Receiver<Result<Batch, DataError>>>,
    handle: Option<JoinHandle<()>>,
}

impl Iterator for Batches {
    type Item = Result<Batch, DataError>;

    fn next(&mut self) -> Option<Self::Item> {
        self.rx.as_ref()?.recv().ok()
    }
}

impl Drop for Batches {
    fn drop(&mut self) {
        // Closing the channel first makes a producer blocked on a full channel return.
        self.rx.take();
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(pixels: usize) -> Arc<Resized> {
        Arc::new(Resized {
            pixels: vec![0.0; pixels],
            original_size: (1, 1),
            calib: Calib {
                p: [[0.0; 12]; 4],
                r0_rect: [0.0; 9],
                tr_velo_to_cam: [0.0; 12],
                tr_imu_to_velo: [0.0; 12],
                mount: None,
            },
            labels: FrameLabels {
                objects: Vec::new(),
                ignore: Vec::new(),
                all: Vec::new(),
            },
        })
    }

    #[test]
    fn frame_cache_keys_by_id_and_size_and_counts_a_frame_once() {
        let small = InputSize::new(32, 32).unwrap();
        let large = InputSize::new(64, 32).unwrap();
        let mut cache = FrameCache {
            budget: 3 * 100 * 4,
            ..FrameCache::default()
        };
        let a = frame(100);
        cache.offer("000001", small, &a);
        cache.offer("000001", small, &a);
        assert_eq!(cache.used, 400, "a frame offered twice counts once");
        cache.offer("000001", large, &frame(100));
        cache.offer("000002", small, &frame(100));
        assert_eq!(cache.used, 1200);
        cache.offer("000003", small, &frame(1));
        assert!(cache.get("000003", small).is_none(), "past the budget");
        assert!(Arc::ptr_eq(&cache.get("000001", small).unwrap(), &a));
        assert!(!Arc::ptr_eq(&cache.get("000001", large).unwrap(), &a));
        assert!(cache.get("000002", large).is_none());
    }
}
