//! The replay memory (METHOD.md §3.3): a crash-safe on-disk store of hard samples, bounded by
//! bytes and optionally by count; when full, a new sample replaces a uniformly random stored one.
//!
//! Layout of the store's folder:
//! - `NNNNNNNN.smp`: one sample — `COUDEPTH-SAMPLE 1\n`, a JSON line of metadata, then per image a
//!   little-endian u32 byte count and the encoded image (PNG, or JPEG at a chosen quality).
//! - `index.json`: the stored entries (file, bytes, FNV-1a checksum, domain), the next id.
//!
//! Every file is written under a temporary name, synced and renamed, the index last, so that a
//! crash at any moment leaves the previous index and all of its samples intact. Files the index no
//! longer names are deleted only by [`ReplayStore::collect_garbage`] (called at checkpoints), so a
//! checkpoint's index snapshot stays loadable until the next one.

use crate::data::io;
use crate::data::sample::{Frame, Sample, StereoSample, VideoSample};
use crate::error::{Error, Result};
use crate::geometry::Intrinsics;
use crate::rng::SeededRng;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};

const MAGIC: &[u8] = b"COUDEPTH-SAMPLE 1\n";

/// How stored images are encoded.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Codec {
    /// Lossless PNG.
    Png,
    /// JPEG at a quality 1..=100.
    Jpeg(u8),
}

/// One stored sample.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Entry {
    /// File name inside the store.
    pub file: String,
    /// Size in bytes.
    pub bytes: u64,
    /// FNV-1a 64 of the file's bytes.
    pub checksum: u64,
    /// Domain label of the sample.
    pub domain: String,
}

/// The persistent index.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Index {
    /// Stored entries (order = slot).
    pub entries: Vec<Entry>,
    /// Next file id.
    pub next_id: u64,
}

impl Index {
    /// Sum of the entries' bytes.
    pub fn bytes(&self) -> u64 {
        self.entries.iter().map(|e| e.bytes).sum()
    }
}

#[derive(Serialize, Deserialize)]
struct Meta {
    kind: String,
    domain: String,
    id: String,
    k: Option<Intrinsics>,
    baseline: f64,
}

/// What an admission did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Admission {
    /// Whether the sample is now stored.
    pub stored: bool,
    /// The slot whose sample it replaced, when the memory was full.
    pub evicted: Option<usize>,
}

/// The on-disk replay memory.
pub struct ReplayStore {
    dir: PathBuf,
    /// The current index.
    pub index: Index,
    /// Byte budget (paper: 1.5 GB).
    pub max_bytes: u64,
    /// Optional frame budget (0 = none).
    pub max_count: usize,
    /// Image codec.
    pub codec: Codec,
}

/// FNV-1a 64-bit hash.
pub fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= *b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01B3);
    }
    h
}

/// Writes `bytes` to `path` atomically (temporary file, fsync, rename).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("tmp");
    {
        let mut f = std::fs::File::create(&tmp).map_err(|e| Error::io(&tmp, e))?;
        f.write_all(bytes).map_err(|e| Error::io(&tmp, e))?;
        f.sync_all().map_err(|e| Error::io(&tmp, e))?;
    }
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
}

fn encode(frame: &Frame, codec: Codec, what: &str) -> Result<Vec<u8>> {
    let img = image::RgbImage::from_raw(frame.width, frame.height, frame.data.clone())
        .ok_or_else(|| Error::data(what, "frame buffer does not match its size"))?;
    let mut out = Vec::new();
    let r = match codec {
        Codec::Png => img.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png),
        Codec::Jpeg(q) => image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, q.clamp(1, 100)).encode_image(&img),
    };
    r.map_err(|e| Error::data(what, e.to_string()))?;
    Ok(out)
}

/// Serialises a sample (images + metadata, no ground truth) in the `.smp` format.
pub fn encode_sample(s: &Sample, codec: Codec) -> Result<Vec<u8>> {
    let (meta, frames): (Meta, Vec<&Frame>) = match s {
        Sample::Stereo(x) => (
            Meta { kind: "stereo".into(), domain: x.domain.clone(), id: x.id.clone(), k: Some(x.k), baseline: x.baseline },
            vec![&x.left, &x.right],
        ),
        Sample::Video(x) => {
            (Meta { kind: "video".into(), domain: x.domain.clone(), id: x.id.clone(), k: x.k, baseline: 0.0 }, vec![&x.t, &x.t1])
        }
    };
    let mut out = MAGIC.to_vec();
    let m = serde_json::to_string(&meta).map_err(|e| Error::data(s.id(), e.to_string()))?;
    out.extend_from_slice(m.as_bytes());
    out.push(b'\n');
    for f in frames {
        let e = encode(f, codec, s.id())?;
        out.extend_from_slice(&(e.len() as u32).to_le_bytes());
        out.extend_from_slice(&e);
    }
    Ok(out)
}

/// Parses the `.smp` format; `path` names the source in errors. Never panics on bad input.
pub fn decode_sample(bytes: &[u8], path: &Path) -> Result<Sample> {
    let rest = bytes.strip_prefix(MAGIC).ok_or_else(|| Error::data(path, "not a coudepth replay sample"))?;
    let nl = rest.iter().position(|&b| b == b'\n').ok_or_else(|| Error::data(path, "truncated metadata"))?;
    let meta: Meta = serde_json::from_slice(&rest[..nl]).map_err(|e| Error::data(path, format!("metadata: {e}")))?;
    let mut p = &rest[nl + 1..];
    let mut frames = Vec::new();
    for _ in 0..2 {
        if p.len() < 4 {
            return Err(Error::data(path, "truncated image"));
        }
        let n = u32::from_le_bytes([p[0], p[1], p[2], p[3]]) as usize;
        if p.len() < 4 + n {
            return Err(Error::data(path, "truncated image"));
        }
        frames.push(io::decode_rgb(&p[4..4 + n], path)?);
        p = &p[4 + n..];
    }
    let b = frames.pop().ok_or_else(|| Error::data(path, "missing image"))?;
    let a = frames.pop().ok_or_else(|| Error::data(path, "missing image"))?;
    if (a.width, a.height) != (b.width, b.height) {
        return Err(Error::data(path, "the two images differ in size"));
    }
    Ok(match meta.kind.as_str() {
        "stereo" => Sample::Stereo(StereoSample {
            left: a,
            right: b,
            depth_left: None,
            depth_right: None,
            k: meta.k.ok_or_else(|| Error::data(path, "stereo sample without intrinsics"))?,
            baseline: meta.baseline,
            domain: meta.domain,
            id: meta.id,
        }),
        "video" => Sample::Video(VideoSample {
            t: a,
            t1: b,
            depth_t: None,
            depth_t1: None,
            k: meta.k,
            t_from_t1: None,
            domain: meta.domain,
            id: meta.id,
        }),
        k => return Err(Error::data(path, format!("unknown sample kind '{k}'"))),
    })
}

/// Checks that every entry of `index` (e.g. a checkpoint's snapshot) is a file in `dir` with its
/// recorded size and checksum that decodes as a sample; returns the number of samples verified.
pub fn verify_index(dir: &Path, index: &Index) -> Result<usize> {
    for e in &index.entries {
        read_entry(dir, e)?;
    }
    Ok(index.entries.len())
}

/// Reads and decodes an entry's sample, checking the file's size and checksum against the entry
/// first; errors name the file.
fn read_entry(dir: &Path, e: &Entry) -> Result<Sample> {
    let p = dir.join(&e.file);
    let b = std::fs::read(&p).map_err(|x| Error::io(&p, x))?;
    if b.len() as u64 != e.bytes {
        return Err(Error::data(&p, format!("{} bytes, the index says {}", b.len(), e.bytes)));
    }
    if fnv1a(&b) != e.checksum {
        return Err(Error::data(&p, "checksum mismatch"));
    }
    decode_sample(&b, &p)
}

/// Whether an entry's file exists with its recorded size; the reason names the file.
fn usable(dir: &Path, e: &Entry) -> Result<()> {
    let p = dir.join(&e.file);
    let m = std::fs::metadata(&p).map_err(|x| Error::io(&p, x))?;
    if m.len() != e.bytes {
        return Err(Error::data(&p, format!("{} bytes, the index says {}", m.len(), e.bytes)));
    }
    Ok(())
}

/// The entries of `index` that a learner would drop: at its start (file missing or of the wrong
/// size) or when drawing them (checksum mismatch, undecodable), each with the reason.
pub fn unusable_entries(dir: &Path, index: &Index) -> Vec<(String, String)> {
    index.entries.iter().filter_map(|e| read_entry(dir, e).err().map(|why| (e.file.clone(), why.to_string()))).collect()
}

impl ReplayStore {
    /// Opens (or creates) the store in `dir`. An existing `index.json` is loaded and checked: every
    /// entry's file must exist with its recorded size.
    pub fn open(dir: &Path, max_bytes: u64, max_count: usize, codec: Codec) -> Result<Self> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let ip = dir.join("index.json");
        let index = if ip.exists() {
            let t = std::fs::read_to_string(&ip).map_err(|e| Error::io(&ip, e))?;
            serde_json::from_str(&t).map_err(|e| Error::data(&ip, e.to_string()))?
        } else {
            Index::default()
        };
        let s = ReplayStore { dir: dir.to_path_buf(), index, max_bytes, max_count, codec };
        s.verify_files()?;
        Ok(s)
    }

    /// Opens the store in `dir` empty, whatever an `index.json` there says (the online learner's
    /// start: the store's contents are a checkpoint's snapshot, restored with
    /// [`ReplayStore::restore`], or nothing). Writes the empty index.
    pub fn fresh(dir: &Path, max_bytes: u64, max_count: usize, codec: Codec) -> Result<Self> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let s = ReplayStore { dir: dir.to_path_buf(), index: Index::default(), max_bytes, max_count, codec };
        s.write_index()?;
        Ok(s)
    }

    /// Checks that every indexed file exists with its size.
    pub fn verify_files(&self) -> Result<()> {
        for e in &self.index.entries {
            let p = self.dir.join(&e.file);
            let m = std::fs::metadata(&p).map_err(|x| Error::io(&p, x))?;
            if m.len() != e.bytes {
                return Err(Error::data(&p, format!("{} bytes, the index says {}", m.len(), e.bytes)));
            }
        }
        Ok(())
    }

    /// Checks every file's checksum too; returns the number of samples verified.
    pub fn verify_checksums(&self) -> Result<usize> {
        verify_index(&self.dir, &self.index)
    }

    /// Number of stored samples.
    pub fn len(&self) -> usize {
        self.index.entries.len()
    }
    /// Whether nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.index.entries.is_empty()
    }
    /// Bytes stored.
    pub fn bytes(&self) -> u64 {
        self.index.bytes()
    }
    /// The store's folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    fn write_index(&self) -> Result<()> {
        let t = serde_json::to_vec_pretty(&self.index).map_err(|e| Error::data(&self.dir, e.to_string()))?;
        write_atomic(&self.dir.join("index.json"), &t)
    }

    /// Stores `s`; when the budget would be exceeded, replaces a uniformly random stored sample
    /// (drawn from `rng`). A sample larger than the whole budget is not stored.
    pub fn admit(&mut self, s: &Sample, rng: &mut SeededRng) -> Result<Admission> {
        let bytes = encode_sample(s, self.codec)?;
        let n = bytes.len() as u64;
        if n > self.max_bytes {
            return Ok(Admission { stored: false, evicted: None });
        }
        let file = format!("{:08}.smp", self.index.next_id);
        write_atomic(&self.dir.join(&file), &bytes)?;
        let entry = Entry { file, bytes: n, checksum: fnv1a(&bytes), domain: s.domain().to_string() };
        self.index.next_id += 1;
        let full_count = self.max_count > 0 && self.len() >= self.max_count;
        let full_bytes = self.bytes() + n > self.max_bytes;
        let mut evicted = None;
        if (full_count || full_bytes) && !self.is_empty() {
            let v = rng.below(self.len());
            self.index.entries[v] = entry;
            evicted = Some(v);
            // Still over the byte budget (samples differ in size): drop further random ones.
            while self.bytes() > self.max_bytes && self.len() > 1 {
                let mut j = rng.below(self.len());
                if j == v {
                    j = (j + 1) % self.len();
                }
                self.index.entries.remove(j);
            }
        } else {
            self.index.entries.push(entry);
        }
        self.write_index()?;
        Ok(Admission { stored: true, evicted })
    }

    /// Loads the sample in slot `i`, checking its size and checksum against the index first.
    pub fn get(&self, i: usize) -> Result<Sample> {
        let e =
            self.index.entries.get(i).ok_or_else(|| Error::data(&self.dir, format!("replay slot {i} out of range ({})", self.len())))?;
        read_entry(&self.dir, e)
    }

    /// Removes slot `i` from the index (its file is deleted by the next
    /// [`ReplayStore::collect_garbage`]) and rewrites `index.json`.
    pub fn forget(&mut self, i: usize) -> Result<()> {
        if i < self.index.entries.len() {
            self.index.entries.remove(i);
        }
        self.write_index()
    }

    /// Replaces the index with `index` (a checkpoint's snapshot) and rewrites `index.json`.
    /// Entries whose file is missing or of the wrong size are dropped (each logged) instead of
    /// failing; returns how many were dropped. Checksums are checked when a sample is drawn
    /// ([`ReplayStore::get`]).
    pub fn restore(&mut self, mut index: Index) -> Result<usize> {
        let before = index.entries.len();
        index.entries.retain(|e| match usable(&self.dir, e) {
            Ok(()) => true,
            Err(why) => {
                tracing::warn!("replay sample dropped from the store: {why}");
                false
            }
        });
        self.index = index;
        self.write_index()?;
        Ok(before - self.index.entries.len())
    }

    /// Deletes sample files (and temporary files) the index does not name.
    pub fn collect_garbage(&self) -> Result<usize> {
        let keep: std::collections::HashSet<&str> = self.index.entries.iter().map(|e| e.file.as_str()).collect();
        let mut n = 0;
        for e in std::fs::read_dir(&self.dir).map_err(|x| Error::io(&self.dir, x))?.flatten() {
            let name = e.file_name().to_string_lossy().to_string();
            if (name.ends_with(".smp") && !keep.contains(name.as_str())) || name.ends_with(".tmp") {
                let _ = std::fs::remove_file(e.path());
                n += 1;
            }
        }
        Ok(n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(seed: u8, size: u32) -> Sample {
        let mut f = Frame::new(size, size);
        for (i, b) in f.data.iter_mut().enumerate() {
            *b = (i as u8).wrapping_mul(31).wrapping_add(seed);
        }
        Sample::Stereo(StereoSample {
            left: f.clone(),
            right: f,
            depth_left: None,
            depth_right: None,
            k: Intrinsics { fx: 10.0, fy: 10.0, cx: 1.5, cy: 1.5, width: size, height: size },
            baseline: 0.5,
            domain: format!("d{seed}"),
            id: format!("s{seed}"),
        })
    }

    #[test]
    fn round_trip_is_lossless_with_png() {
        let s = sample(3, 8);
        let b = encode_sample(&s, Codec::Png).unwrap();
        let Sample::Stereo(back) = decode_sample(&b, Path::new("x")).unwrap() else { panic!() };
        let Sample::Stereo(orig) = s else { panic!() };
        assert_eq!(back.left, orig.left);
        assert_eq!(back.k, orig.k);
        assert_eq!(back.domain, "d3");
        // Truncations and garbage are errors, never panics.
        for cut in [0, 5, MAGIC.len() + 3, b.len() / 2, b.len() - 1] {
            assert!(decode_sample(&b[..cut], Path::new("x")).is_err());
        }
    }

    #[test]
    fn capacity_is_never_exceeded_and_eviction_is_uniform() {
        let dir = tempfile::tempdir().unwrap();
        let one = encode_sample(&sample(0, 4), Codec::Png).unwrap().len() as u64;
        // Byte budget for ~10 samples, count budget 10.
        let mut store = ReplayStore::open(dir.path(), one * 10 + one / 2, 10, Codec::Png).unwrap();
        let mut rng = SeededRng::new(42);
        let mut counts = [0usize; 10];
        let n = 3000;
        for i in 0..n {
            let a = store.admit(&sample((i % 251) as u8, 4), &mut rng).unwrap();
            assert!(a.stored);
            assert!(store.len() <= 10 && store.bytes() <= store.max_bytes);
            if let Some(v) = a.evicted {
                counts[v] += 1;
            }
        }
        // χ² test of uniform victims over 10 slots (9 dof; 99.9% critical value 27.88).
        let total: usize = counts.iter().sum();
        let e = total as f64 / 10.0;
        let chi2: f64 = counts.iter().map(|&c| (c as f64 - e).powi(2) / e).sum();
        assert!(chi2 < 27.88, "χ² = {chi2}, counts {counts:?}");
        assert_eq!(total, n - 10);
    }

    #[test]
    fn a_crash_mid_write_leaves_the_index_and_earlier_samples_intact() {
        let dir = tempfile::tempdir().unwrap();
        let mut rng = SeededRng::new(1);
        {
            let mut store = ReplayStore::open(dir.path(), 1 << 30, 0, Codec::Png).unwrap();
            for i in 0..5 {
                store.admit(&sample(i, 6), &mut rng).unwrap();
            }
        }
        // A crash while writing a sample and while writing the index: half-written temporaries
        // and an orphan sample the index never got to name.
        std::fs::write(dir.path().join("00000099.tmp"), b"COUDEPTH-SAMPLE 1\n{\"ki").unwrap();
        std::fs::write(dir.path().join("index.tmp"), b"{\"entries\": [").unwrap();
        std::fs::write(dir.path().join("00000005.smp"), encode_sample(&sample(9, 6), Codec::Png).unwrap()).unwrap();
        let store = ReplayStore::open(dir.path(), 1 << 30, 0, Codec::Png).unwrap();
        assert_eq!(store.len(), 5);
        assert_eq!(store.verify_checksums().unwrap(), 5);
        for i in 0..5 {
            assert_eq!(store.get(i).unwrap().domain(), format!("d{i}"));
        }
        assert_eq!(store.collect_garbage().unwrap(), 3);
        assert_eq!(store.verify_checksums().unwrap(), 5);
    }

    #[test]
    fn jpeg_codec_is_smaller_for_textured_frames() {
        let s = sample(1, 64);
        assert!(encode_sample(&s, Codec::Jpeg(80)).unwrap().len() < encode_sample(&s, Codec::Png).unwrap().len());
    }
}
