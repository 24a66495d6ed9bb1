//! Sets of samples: the [`SampleSet`] abstraction, in memory or read from disk on demand, chained;
//! and the one reader every real dataset shares (SC-SfMLearner dump folders). Which set backs a
//! split of a group is [`super::groups`]' business; each dataset's split lives with its dataset.
//!
//! Real splits are [`LazySet`]s: listing a split reads the folder structure and calibration only,
//! and each sample is read from disk when it is asked for, so a paper-size split never has to fit
//! in memory.

use super::sample::{Sample, VideoSample};
use crate::config::DataConfig;
use crate::error::{Error, Result};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// An ordered, indexable set of samples: a split held in memory (`Vec<Sample>`), read from disk
/// on demand ([`LazySet`]), or rendered on demand (`train::pretrain::SyntheticSet`).
pub trait SampleSet {
    /// Number of samples.
    fn count(&self) -> usize;
    /// Sample `i` (`i < count()`); an error names the file at fault.
    fn sample(&self, i: usize) -> Result<Sample>;
    /// The domain label of sample `i` (cheap where the set knows it without loading).
    fn domain(&self, i: usize) -> Result<String> {
        Ok(self.sample(i)?.domain().to_string())
    }
}

fn out_of_range(i: usize, n: usize) -> Error {
    Error::config("data", format!("sample index {i} out of range ({n} samples)"))
}

impl SampleSet for Vec<Sample> {
    fn count(&self) -> usize {
        self.len()
    }
    fn sample(&self, i: usize) -> Result<Sample> {
        self.get(i).cloned().ok_or_else(|| out_of_range(i, self.len()))
    }
    fn domain(&self, i: usize) -> Result<String> {
        self.get(i).map(|s| s.domain().to_string()).ok_or_else(|| out_of_range(i, self.len()))
    }
}

type Loader = Box<dyn Fn() -> Result<Sample> + Send + Sync>;

/// Samples read from disk when asked for: (domain, loader) per sample.
#[derive(Default)]
pub struct LazySet {
    items: Vec<(String, Loader)>,
}

impl LazySet {
    /// Appends a sample of `domain` that `load` reads.
    pub fn push(&mut self, domain: &str, load: impl Fn() -> Result<Sample> + Send + Sync + 'static) {
        self.items.push((domain.to_string(), Box::new(load)));
    }
    /// Appends all of `other`.
    pub fn extend(&mut self, other: LazySet) {
        self.items.extend(other.items);
    }
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.items.len()
    }
    /// Whether the set is empty.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }
}

impl SampleSet for LazySet {
    fn count(&self) -> usize {
        self.items.len()
    }
    fn sample(&self, i: usize) -> Result<Sample> {
        (self.items.get(i).ok_or_else(|| out_of_range(i, self.items.len()))?.1)()
    }
    fn domain(&self, i: usize) -> Result<String> {
        self.items.get(i).map(|x| x.0.clone()).ok_or_else(|| out_of_range(i, self.items.len()))
    }
}

/// Several sets one after the other.
pub struct Chain(pub Vec<Box<dyn SampleSet>>);

impl Chain {
    fn locate(&self, mut i: usize) -> Result<(&dyn SampleSet, usize)> {
        let n = self.count();
        for s in &self.0 {
            if i < s.count() {
                return Ok((s.as_ref(), i));
            }
            i -= s.count();
        }
        Err(out_of_range(i, n))
    }
}

impl SampleSet for Chain {
    fn count(&self) -> usize {
        self.0.iter().map(|s| s.count()).sum()
    }
    fn sample(&self, i: usize) -> Result<Sample> {
        let (s, j) = self.locate(i)?;
        s.sample(j)
    }
    fn domain(&self, i: usize) -> Result<String> {
        let (s, j) = self.locate(i)?;
        s.domain(j)
    }
}

/// Every sample of `set`, read into memory.
pub fn collect(set: &dyn SampleSet) -> Result<Vec<Sample>> {
    (0..set.count()).map(|i| set.sample(i)).collect()
}

/// The path of an optional root, or an error naming its key.
pub fn required<'a>(v: &'a Option<PathBuf>, key: &str) -> Result<&'a Path> {
    v.as_deref().ok_or_else(|| Error::config(key, "is empty: set it to the dataset's root folder"))
}

/// At most `data.max_frames_per_sequence` of a sequence's `n` frames (0 = all).
pub fn cap(n: usize, data: &DataConfig) -> usize {
    if data.max_frames_per_sequence > 0 { n.min(data.max_frames_per_sequence) } else { n }
}

/// Monocular pairs (i, i + gap) of an SC-SfMLearner dump folder (`*.jpg` + `cam.txt`, K at the
/// folder's image size), resized to `width` × `height`, read when asked for. The folder listing,
/// `cam.txt` and the first image's size are read now; an image of another size is an error
/// naming it when it is loaded.
pub fn dump_pairs(dir: &Path, gap: usize, width: u32, height: u32, domain: &str, data: &DataConfig) -> Result<LazySet> {
    let names = super::stream::list_images(dir)?;
    let mut out = LazySet::default();
    let Some(first) = names.first() else { return Ok(out) };
    let fp = dir.join(first);
    let size = image::image_dimensions(&fp).map_err(|e| Error::Image { path: fp.clone(), message: e.to_string() })?;
    let cam = dir.join("cam.txt");
    let k = super::stream::parse_intrinsics(&super::io::read_bounded(&cam, 1 << 16)?, size.0, size.1, &cam)?.k.resized(width, height);
    let names = Arc::new(names);
    let n = cap(names.len(), data);
    for i in 0..n {
        if i + gap >= names.len() {
            break;
        }
        let (names, dir, dom) = (names.clone(), dir.to_path_buf(), domain.to_string());
        out.push(domain, move || {
            let load = |name: &str| -> Result<super::Frame> {
                let p = dir.join(name);
                let f = super::io::load_rgb(&p)?;
                if (f.width, f.height) != size {
                    return Err(Error::data(&p, format!("{}x{} image in a folder of {}x{} images", f.width, f.height, size.0, size.1)));
                }
                Ok(f)
            };
            Ok(Sample::Video(VideoSample {
                t: load(&names[i])?.resized(width, height),
                t1: load(&names[i + gap])?.resized(width, height),
                depth_t: None,
                depth_t1: None,
                k: Some(k),
                t_from_t1: None,
                domain: dom.clone(),
                id: format!("{}/{}", dir.display(), names[i]),
            }))
        });
    }
    Ok(out)
}
