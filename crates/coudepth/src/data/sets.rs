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
/// on demand ([`LazySet`]), or rendered on demand (`train::pretrain::SyntheticSet`). Sets are
/// shared with the thread that learns on them (`Send + Sync`): `coudepth stream`'s async learner
/// replays from its pre-training set on a thread of its own.
pub trait SampleSet: Send + Sync {
    /// Number of samples.
    fn count(&self) -> usize;
    /// Sample `i` (`i < count()`); an error names the file at fault.
    fn sample(&self, i: usize) -> Result<Sample>;
    /// The domain label of sample `i` (cheap where the set knows it without loading).
    fn domain(&self, i: usize) -> Result<String> {
        Ok(self.sample(i)?.domain().to_string())
    }
    /// The sizes of the set's parts (dataset groups), in index order; they sum to `count()`.
    /// One part unless the set was built from several groups.
    fn parts(&self) -> Vec<usize> {
        vec![self.count()]
    }
}

/// An index of `set` drawn by `pool`: uniform over all samples (`Proportional`: each group in
/// proportion to its size), or a part chosen uniformly first and a sample uniformly within it
/// (`Balanced`: each group equally often, as the authors interleave their two datasets). A set
/// of one part draws the same way under both (one RNG draw). `None` for an empty set.
pub fn draw_index(set: &dyn SampleSet, pool: crate::config::ReplayPool, rng: &mut crate::rng::SeededRng) -> Option<usize> {
    let n = set.count();
    if n == 0 {
        return None;
    }
    let parts: Vec<usize> = set.parts().into_iter().filter(|&p| p > 0).collect();
    if pool == crate::config::ReplayPool::Proportional || parts.len() < 2 {
        return Some(rng.below(n));
    }
    let k = rng.below(parts.len());
    let start: usize = parts[..k].iter().sum();
    Some(start + rng.below(parts[k]))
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
    fn parts(&self) -> Vec<usize> {
        self.0.iter().flat_map(|s| s.parts()).collect()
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ReplayPool;
    use crate::rng::SeededRng;

    /// A set of `n` samples that are never read (draws only look at sizes).
    struct Sized(usize);
    impl SampleSet for Sized {
        fn count(&self) -> usize {
            self.0
        }
        fn sample(&self, i: usize) -> Result<Sample> {
            Err(out_of_range(i, self.0))
        }
    }

    #[test]
    fn a_balanced_pool_draws_each_group_equally_a_proportional_one_by_size() {
        // Groups of 1 and 9 samples (the synthetic weather group is 3× outdoor; here 9×).
        let pool = Chain(vec![Box::new(Sized(1)), Box::new(Sized(9))]);
        assert_eq!(pool.parts(), vec![1, 9]);
        let n = 4000;
        for (mode, expected) in [(ReplayPool::Balanced, 0.5), (ReplayPool::Proportional, 0.1)] {
            let mut rng = SeededRng::new(3);
            let first = (0..n).filter(|_| draw_index(&pool, mode, &mut rng) == Some(0)).count();
            // Binomial(4000, p): 5 standard deviations are at most 0.04 of n.
            let share = first as f64 / n as f64;
            assert!((share - expected).abs() < 0.04, "{mode}: first group drawn {share:.3}, expected {expected}");
        }
        // Every index of the second group is reachable, none outside the set.
        let mut rng = SeededRng::new(4);
        let seen: std::collections::BTreeSet<usize> = (0..2000).filter_map(|_| draw_index(&pool, ReplayPool::Balanced, &mut rng)).collect();
        assert_eq!(seen, (0..10).collect());
        // One part, or an empty one beside it: a plain uniform draw; an empty set: none.
        let one = Chain(vec![Box::new(Sized(5)), Box::new(Sized(0))]);
        let (mut a, mut b) = (SeededRng::new(5), SeededRng::new(5));
        for _ in 0..50 {
            assert_eq!(draw_index(&one, ReplayPool::Balanced, &mut a), Some(b.below(5)));
        }
        assert_eq!(draw_index(&Sized(0), ReplayPool::Balanced, &mut a), None);
    }
}
