//! Frame sources for deployment (`coudepth stream`): a folder of images (or `left/` + `right/`
//! folders, e.g. the `synth` layout), a synthetic-world sequence rendered on the fly, and raw
//! frames on a byte stream such as standard input.
//!
//! A source yields [`Item`]s in order. An item that cannot be used — undecodable, wrong size or
//! channel count, non-finite pixel values, a stereo view without its partner — is an item whose
//! `input` is `Err(reason)`, naming the file or frame, so the caller can skip and count it; a
//! source never panics on what it reads.
//!
//! **Raw format** (standard input, `ffmpeg -f rawvideo`): frames of a fixed `W×H` given on the
//! command line, row-major, channel-last, no header and no padding; `rgb24` is 3 bytes a pixel
//! (0–255), `rgbf32` is 3 little-endian `f32` a pixel in [0, 1]. A stereo item is the left frame
//! immediately followed by the right frame.

use super::sample::{Frame, Sample, StereoSample, VideoSample};
use super::synthetic::{Domain, Sequence};
use crate::config::Mode;
use crate::error::{Error, Result};
use crate::geometry::Intrinsics;
use std::io::Read;
use std::path::{Path, PathBuf};

/// The image(s) of one item.
#[derive(Clone, Debug)]
pub enum Input {
    /// One camera.
    Mono(Frame),
    /// A rectified stereo pair (left, right).
    Stereo(Frame, Frame),
}

/// One item of a source.
#[derive(Clone, Debug)]
pub struct Item {
    /// Position in the source (0-based, counting unusable items too).
    pub index: u64,
    /// A name for logs (file name, or `stdin#N`).
    pub name: String,
    /// The images, or why the item cannot be used.
    pub input: std::result::Result<Input, String>,
}

/// Calibration of a stream: intrinsics at the source resolution and the stereo baseline (metres,
/// 0 when unknown or monocular).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Calibration {
    /// Intrinsics, pixels, at the source's native resolution.
    pub k: Intrinsics,
    /// Baseline, metres.
    pub baseline: f64,
}

/// An ordered source of frames.
pub trait FrameSource: Send {
    /// A one-line description for logs.
    fn describe(&self) -> String;
    /// Skips to position `n` (resuming); returns false when the source cannot seek (a pipe), in
    /// which case it continues from where it is.
    fn seek(&mut self, n: u64) -> bool;
    /// The next item, or `None` at the end.
    fn next_item(&mut self) -> Option<Item>;
    /// Calibration, when the source carries one.
    fn calibration(&self) -> Option<Calibration>;
    /// Whether frames arrive on their own clock and are lost if not taken (a camera, a pipe on
    /// standard input). A recording (a folder, a rendered sequence) waits for its reader, so a
    /// deployment never drops its frames unless it is paced like a camera (`stream.fps`).
    fn live(&self) -> bool {
        false
    }
}

const IMAGE_EXT: [&str; 5] = ["png", "jpg", "jpeg", "ppm", "pnm"];

/// Sorted image file names of `dir` (by name; PNG, JPEG, PPM).
pub fn list_images(dir: &Path) -> Result<Vec<String>> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .map_err(|e| Error::io(dir, e))?
        .filter_map(|e| e.ok())
        .filter(|e| e.file_type().map(|t| t.is_file()).unwrap_or(false))
        .map(|e| e.file_name().to_string_lossy().to_string())
        .filter(|n| n.rsplit_once('.').is_some_and(|(_, x)| IMAGE_EXT.contains(&x.to_ascii_lowercase().as_str())))
        .collect();
    v.sort();
    Ok(v)
}

/// Reads a regular file whole; anything else (a FIFO, a socket, a device, a folder) is refused
/// by name before it is opened, since reading a FIFO blocks until a writer comes.
pub fn read_regular(p: &Path) -> std::result::Result<Vec<u8>, String> {
    let m = std::fs::metadata(p).map_err(|e| format!("{}: {e}", p.display()))?;
    if !m.is_file() {
        use std::os::unix::fs::FileTypeExt;
        let t = m.file_type();
        let kind = if t.is_fifo() {
            "a FIFO"
        } else if t.is_socket() {
            "a socket"
        } else if t.is_block_device() || t.is_char_device() {
            "a device"
        } else if t.is_dir() {
            "a folder"
        } else {
            "not a file"
        };
        return Err(format!("{}: not a regular file ({kind})", p.display()));
    }
    std::fs::read(p).map_err(|e| format!("{}: {e}", p.display()))
}

/// Decodes one image file for a stream: RGB (or RGBA, alpha dropped) at 8 or 16 bits; grey or
/// other channel counts, and undecodable bytes, are reasons naming the file.
pub fn decode_frame(bytes: &[u8], path: &Path) -> std::result::Result<Frame, String> {
    let img = image::load_from_memory(bytes).map_err(|e| format!("{}: cannot decode: {e}", path.display()))?;
    let ch = img.color().channel_count();
    if ch != 3 && ch != 4 {
        return Err(format!("{}: {ch} channel(s), the stream needs RGB", path.display()));
    }
    let rgb = img.to_rgb8();
    Ok(Frame { width: rgb.width(), height: rgb.height(), data: rgb.into_raw() })
}

/// Parses an intrinsics file: `fx fy cx cy [baseline]` (pixels, metres), or a 3×3 K matrix
/// (9 numbers, row-major, as in SC-SfMLearner's `cam.txt`) optionally followed by the baseline.
/// Numbers may be separated by spaces, commas, semicolons or newlines; `#` starts a comment.
/// `width` × `height` is the resolution the file is valid for.
pub fn parse_intrinsics(text: &str, width: u32, height: u32, path: &Path) -> Result<Calibration> {
    let mut v = Vec::new();
    for (ln, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("");
        for tok in line.split(|c: char| c.is_whitespace() || c == ',' || c == ';').filter(|t| !t.is_empty()) {
            if v.len() >= 10 {
                return Err(Error::data(path, "more than 10 numbers: expected fx fy cx cy [baseline] or a 3×3 matrix [baseline]"));
            }
            let x: f64 = tok.parse().map_err(|_| Error::data(path, format!("line {}: '{tok}' is not a number", ln + 1)))?;
            if !x.is_finite() {
                return Err(Error::data(path, format!("line {}: '{tok}' is not finite", ln + 1)));
            }
            v.push(x);
        }
    }
    let (fx, fy, cx, cy, b) = match v.len() {
        4 | 5 => (v[0], v[1], v[2], v[3], v.get(4).copied().unwrap_or(0.0)),
        9 | 10 => {
            if v[1] != 0.0 || v[3] != 0.0 || v[6] != 0.0 || v[7] != 0.0 || v[8] != 1.0 {
                return Err(Error::data(path, "the 3×3 matrix is not of the form [[fx 0 cx] [0 fy cy] [0 0 1]]"));
            }
            (v[0], v[4], v[2], v[5], v.get(9).copied().unwrap_or(0.0))
        }
        n => return Err(Error::data(path, format!("{n} numbers: expected 4 (fx fy cx cy), 5 (+ baseline), 9 (K) or 10 (K + baseline)"))),
    };
    if fx == 0.0 || fy == 0.0 || b < 0.0 {
        return Err(Error::data(path, "fx and fy must be non-zero and the baseline ≥ 0"));
    }
    Ok(Calibration { k: Intrinsics { fx, fy, cx, cy, width, height }, baseline: b })
}

/// A folder of images: `DIR/*.png…` (monocular), or `DIR/left/` + `DIR/right/` (stereo, paired by
/// file name). `DIR/sequence.toml` (the `synth` layout) gives the calibration, or an intrinsics
/// file passed to [`FolderSource::open`].
pub struct FolderSource {
    dir: PathBuf,
    stereo: bool,
    names: Vec<String>,
    next: usize,
    calib: Option<Calibration>,
}

impl FolderSource {
    /// Opens `dir` for a `stereo` or monocular stream. `intrinsics` is an optional file for
    /// [`parse_intrinsics`] at the images' resolution (read from the first decodable image).
    pub fn open(dir: &Path, stereo: bool, intrinsics: Option<&Path>) -> Result<Self> {
        let has_lr = dir.join("left").is_dir();
        let names = if has_lr {
            let mut n = list_images(&dir.join("left"))?;
            if stereo {
                // Right views missing a left one are skipped items too.
                for r in list_images(&dir.join("right"))? {
                    if !n.contains(&r) {
                        n.push(r);
                    }
                }
                n.sort();
            }
            n
        } else if stereo {
            return Err(Error::data(dir, "a stereo stream needs left/ and right/ folders"));
        } else {
            list_images(dir)?
        };
        let mut calib = None;
        let meta = dir.join("sequence.toml");
        if meta.exists() {
            let text = std::fs::read_to_string(&meta).map_err(|e| Error::io(&meta, e))?;
            let m: super::folder::SequenceMeta = toml::from_str(&text).map_err(|e| Error::data(&meta, e.to_string()))?;
            calib = Some(Calibration { k: m.intrinsics(), baseline: m.baseline });
        }
        let view = if has_lr { dir.join("left") } else { dir.to_path_buf() };
        if let Some(p) = intrinsics {
            let text = std::fs::read_to_string(p).map_err(|e| Error::io(p, e))?;
            let (w, h) = names
                .iter()
                .find_map(|n| {
                    let p = view.join(n);
                    std::fs::metadata(&p).is_ok_and(|m| m.is_file()).then(|| image::image_dimensions(&p).ok()).flatten()
                })
                .ok_or_else(|| Error::data(&view, "no readable image to take the intrinsics' resolution from"))?;
            calib = Some(parse_intrinsics(&text, w, h, p)?);
        }
        Ok(FolderSource { dir: dir.to_path_buf(), stereo, names, next: 0, calib })
    }

    /// Number of items.
    pub fn len(&self) -> usize {
        self.names.len()
    }

    /// Whether the folder holds no image.
    pub fn is_empty(&self) -> bool {
        self.names.is_empty()
    }

    fn load(&self, sub: Option<&str>, name: &str) -> std::result::Result<Frame, String> {
        let p = match sub {
            Some(s) => self.dir.join(s).join(name),
            None => self.dir.join(name),
        };
        let bytes = read_regular(&p)?;
        decode_frame(&bytes, &p)
    }
}

impl FrameSource for FolderSource {
    fn describe(&self) -> String {
        format!("folder {} ({} {} items)", self.dir.display(), self.names.len(), if self.stereo { "stereo" } else { "monocular" })
    }
    fn seek(&mut self, n: u64) -> bool {
        self.next = (n as usize).min(self.names.len());
        true
    }
    fn next_item(&mut self) -> Option<Item> {
        let name = self.names.get(self.next)?.clone();
        let index = self.next as u64;
        self.next += 1;
        let has_lr = self.dir.join("left").is_dir();
        let input = if self.stereo {
            self.load(Some("left"), &name).and_then(|l| {
                let r = self.load(Some("right"), &name)?;
                if (l.width, l.height) != (r.width, r.height) {
                    return Err(format!("{name}: left {}x{} and right {}x{} differ", l.width, l.height, r.width, r.height));
                }
                Ok(Input::Stereo(l, r))
            })
        } else {
            self.load(has_lr.then_some("left"), &name).map(Input::Mono)
        };
        Some(Item { index, name, input })
    }
    fn calibration(&self) -> Option<Calibration> {
        self.calib
    }
}

/// A synthetic-world sequence rendered on the fly: `synthetic:DOMAIN[:SEED[:FRAMES]]`.
pub struct SyntheticSource {
    seq: Sequence,
    stereo: bool,
    width: u32,
    height: u32,
    next: usize,
    frames: usize,
}

impl SyntheticSource {
    /// Parses `DOMAIN[:SEED[:FRAMES]]` (the part after `synthetic:`); frames are rendered at
    /// `width` × `height`.
    pub fn parse(spec: &str, stereo: bool, width: u32, height: u32) -> Result<Self> {
        let mut it = spec.split(':');
        let domain = Domain::parse(it.next().unwrap_or(""))?;
        let num = |s: Option<&str>, what: &str, default: u64| -> Result<u64> {
            match s {
                None | Some("") => Ok(default),
                Some(x) => x.parse().map_err(|_| Error::config("--input", format!("synthetic {what} '{x}' is not a number"))),
            }
        };
        let seed = num(it.next(), "seed", 0)?;
        let frames = num(it.next(), "frame count", 100)?;
        if !(1..=1_000_000).contains(&frames) {
            return Err(Error::config("--input", format!("synthetic frame count {frames}: must be in 1..=1000000")));
        }
        let frames = frames as usize;
        Ok(SyntheticSource { seq: Sequence::new(domain, seed, frames), stereo, width, height, next: 0, frames })
    }
}

impl FrameSource for SyntheticSource {
    fn describe(&self) -> String {
        format!("synthetic {} ({} frames at {}x{})", self.seq.domain.name(), self.frames, self.width, self.height)
    }
    fn seek(&mut self, n: u64) -> bool {
        self.next = (n as usize).min(self.frames);
        true
    }
    fn next_item(&mut self) -> Option<Item> {
        if self.next >= self.frames {
            return None;
        }
        let i = self.next;
        self.next += 1;
        let s = self.seq.stereo(i, self.width, self.height);
        let input = if self.stereo { Input::Stereo(s.left, s.right) } else { Input::Mono(s.left) };
        Some(Item { index: i as u64, name: format!("{}#{i}", self.seq.domain.name()), input: Ok(input) })
    }
    fn calibration(&self) -> Option<Calibration> {
        let s = self.seq.stereo(0, 32, 32);
        let k = s.k.resized(self.width, self.height);
        Some(Calibration { k, baseline: s.baseline })
    }
}

crate::config::choice!(
    /// Pixel format of raw frames.
    RawFormat, "raw pixel format" {
        /// 3 bytes a pixel.
        Rgb24 = "rgb24",
        /// 3 little-endian f32 a pixel, in [0, 1].
        RgbF32 = "rgbf32",
    }
);

impl RawFormat {
    fn bytes_per_pixel(self) -> usize {
        match self {
            RawFormat::Rgb24 => 3,
            RawFormat::RgbF32 => 12,
        }
    }
}

/// Raw frames read from a byte stream (see the module documentation).
pub struct RawSource {
    reader: Box<dyn Read + Send>,
    name: String,
    width: u32,
    height: u32,
    format: RawFormat,
    stereo: bool,
    next: u64,
    done: bool,
    calib: Option<Calibration>,
}

impl RawSource {
    /// Frames of `width` × `height` in `format` from `reader` (named `name` in logs).
    pub fn new(
        reader: Box<dyn Read + Send>,
        name: &str,
        width: u32,
        height: u32,
        format: RawFormat,
        stereo: bool,
        calib: Option<Calibration>,
    ) -> Result<Self> {
        if width == 0 || height == 0 || (width as u64) * (height as u64) > (1 << 26) {
            return Err(Error::config("--raw-size", format!("{width}x{height} is not a usable frame size")));
        }
        Ok(RawSource { reader, name: name.into(), width, height, format, stereo, next: 0, done: false, calib })
    }

    /// Reads one frame: `Ok(None)` at a clean end, `Err` for a truncated frame.
    fn read_frame(&mut self) -> std::result::Result<Option<Frame>, String> {
        let n = self.width as usize * self.height as usize * self.format.bytes_per_pixel();
        let mut buf = vec![0u8; n];
        let mut got = 0;
        while got < n {
            match self.reader.read(&mut buf[got..]) {
                Ok(0) => break,
                Ok(k) => got += k,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(format!("{}: read error: {e}", self.name)),
            }
        }
        if got == 0 {
            return Ok(None);
        }
        if got < n {
            return Err(format!("{}#{}: truncated frame ({got} of {n} bytes)", self.name, self.next));
        }
        let data = match self.format {
            RawFormat::Rgb24 => buf,
            RawFormat::RgbF32 => {
                let mut out = Vec::with_capacity(n / 4);
                for c in buf.chunks_exact(4) {
                    let x = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
                    if !x.is_finite() {
                        // The frame's bytes are consumed whole; an empty frame marks it unusable.
                        return Ok(Some(Frame { width: 0, height: 0, data: Vec::new() }));
                    }
                    out.push((x.clamp(0.0, 1.0) * 255.0).round() as u8);
                }
                out
            }
        };
        Ok(Some(Frame { width: self.width, height: self.height, data }))
    }
}

impl FrameSource for RawSource {
    fn describe(&self) -> String {
        format!("raw {:?} {}x{} frames from {}", self.format, self.width, self.height, self.name)
    }
    fn seek(&mut self, n: u64) -> bool {
        // A pipe cannot seek: count on from the saved position.
        self.next = n;
        false
    }
    fn next_item(&mut self) -> Option<Item> {
        if self.done {
            return None;
        }
        let index = self.next;
        let name = format!("{}#{index}", self.name);
        let views = if self.stereo { 2 } else { 1 };
        let mut frames = Vec::new();
        for _ in 0..views {
            match self.read_frame() {
                Ok(Some(f)) => frames.push(f),
                Ok(None) if frames.is_empty() => {
                    self.done = true;
                    return None;
                }
                Ok(None) => {
                    self.done = true;
                    return Some(Item { index, name: name.clone(), input: Err(format!("{name}: the right view is missing")) });
                }
                Err(reason) => {
                    self.done = true;
                    return Some(Item { index, name, input: Err(reason) });
                }
            }
        }
        self.next += 1;
        if frames.iter().any(|f| f.width == 0) {
            return Some(Item { index, name: name.clone(), input: Err(format!("{name}: NaN or infinite pixel values")) });
        }
        let input = if self.stereo {
            let r = frames.pop();
            let l = frames.pop();
            match (l, r) {
                (Some(l), Some(r)) => Ok(Input::Stereo(l, r)),
                _ => Err(format!("{name}: incomplete stereo item")),
            }
        } else {
            frames.pop().map(Input::Mono).ok_or_else(|| format!("{name}: no frame"))
        };
        Some(Item { index, name, input })
    }
    fn live(&self) -> bool {
        true
    }
    fn calibration(&self) -> Option<Calibration> {
        self.calib
    }
}

/// Opens `SOURCE`: `synthetic:DOMAIN[:SEED[:FRAMES]]` (rendered at `width` × `height`), `-` for
/// raw frames on standard input (`raw` = (width, height, format) required), or a folder.
pub fn open_source(
    spec: &str,
    stereo: bool,
    width: u32,
    height: u32,
    raw: Option<(u32, u32, RawFormat)>,
    intrinsics: Option<&Path>,
) -> Result<Box<dyn FrameSource>> {
    if let Some(rest) = spec.strip_prefix("synthetic:") {
        return Ok(Box::new(SyntheticSource::parse(rest, stereo, width, height)?));
    }
    if spec == "-" {
        let (w, h, f) = raw.ok_or_else(|| Error::config("--raw-size", "standard input needs --raw-size WxH"))?;
        let calib = match intrinsics {
            Some(p) => {
                let text = std::fs::read_to_string(p).map_err(|e| Error::io(p, e))?;
                Some(parse_intrinsics(&text, w, h, p)?)
            }
            None => None,
        };
        return Ok(Box::new(RawSource::new(Box::new(std::io::stdin()), "stdin", w, h, f, stereo, calib)?));
    }
    let p = Path::new(spec);
    if !p.is_dir() {
        return Err(Error::data(p, "not a folder (sources: a folder, synthetic:DOMAIN[:SEED[:FRAMES]], or - for standard input)"));
    }
    Ok(Box::new(FolderSource::open(p, stereo, intrinsics)?))
}

/// Decodes an image file's bytes for tests and tools (see [`decode_frame`]); an error names it.
pub fn load_frame(path: &Path) -> Result<Frame> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    decode_frame(&bytes, path).map_err(|m| Error::Image { path: path.to_path_buf(), message: m })
}

/// Per-frame preparation of a stream: size checks (every frame the size of the first),
/// resizing to the network's input, the samples to infer and to learn on (for SfM, consecutive
/// frames (t−1, t)), with the source's calibration or, without one, fx = fy = W at the network's
/// resolution (a 90° field of view) and stereo depth in units of the baseline.
pub struct FramePrep {
    mode: Mode,
    width: u32,
    height: u32,
    native: Option<(u32, u32)>,
    calib: Option<Calibration>,
    prev: Option<Frame>,
}

/// A usable item: the sample to learn on (none for the first SfM frame) and the one to infer on.
pub struct Prepared {
    /// Position of the item in the source.
    pub index: u64,
    /// Its name (file name, or `frame N`).
    pub name: String,
    /// The sample to infer depth for (its target frame is the item's frame).
    pub infer: Sample,
    /// The sample to learn on, if any.
    pub learn: Option<Sample>,
}

impl FramePrep {
    /// Preparation for `mode` at the network's `width` × `height`, pixels.
    pub fn new(mode: Mode, width: u32, height: u32, calib: Option<Calibration>) -> FramePrep {
        FramePrep { mode, width, height, native: None, calib, prev: None }
    }

    fn k(&self) -> Intrinsics {
        match self.calib {
            Some(c) => c.k.resized(self.width, self.height),
            // Unknown: fx = W (a 90° field of view) at the network's resolution.
            None => Intrinsics {
                fx: self.width as f64,
                fy: self.width as f64,
                cx: (self.width as f64 - 1.0) / 2.0,
                cy: (self.height as f64 - 1.0) / 2.0,
                width: self.width,
                height: self.height,
            },
        }
    }

    fn check(&mut self, name: &str, f: &Frame) -> std::result::Result<(), String> {
        if f.data.len() != f.width as usize * f.height as usize * 3 || f.width == 0 {
            return Err(format!("{name}: frame buffer does not match its size"));
        }
        match self.native {
            None => {
                self.native = Some((f.width, f.height));
                Ok(())
            }
            Some((w, h)) if (w, h) != (f.width, f.height) => Err(format!("{name}: {}x{} frame, the stream is {w}x{h}", f.width, f.height)),
            Some(_) => Ok(()),
        }
    }

    /// Prepares `item`; the error (a frame of another size, a mono frame in a stereo stream, a
    /// read error of the source) names the item and says why it is unusable.
    pub fn prepare(&mut self, item: Item) -> std::result::Result<Prepared, String> {
        let input = item.input?;
        let (w, h) = (self.width, self.height);
        let k = self.k();
        let baseline = self.calib.map(|c| c.baseline).filter(|b| *b > 0.0);
        match (self.mode, input) {
            (Mode::Stereo, Input::Stereo(l, r)) => {
                self.check(&item.name, &l)?;
                self.check(&item.name, &r)?;
                let s = Sample::Stereo(StereoSample {
                    left: l.resized(w, h),
                    right: r.resized(w, h),
                    depth_left: None,
                    depth_right: None,
                    k,
                    // Unknown baseline: depth in units of the baseline.
                    baseline: baseline.unwrap_or(1.0),
                    domain: "stream".into(),
                    id: item.name.clone(),
                });
                Ok(Prepared { index: item.index, name: item.name, infer: s.clone(), learn: Some(s) })
            }
            (Mode::Sfm, Input::Mono(f)) => {
                self.check(&item.name, &f)?;
                let cur = f.resized(w, h);
                let known_k = self.calib.map(|_| k);
                let video = |t: Frame, t1: Frame| VideoSample {
                    t,
                    t1,
                    depth_t: None,
                    depth_t1: None,
                    k: known_k,
                    t_from_t1: None,
                    domain: "stream".into(),
                    id: item.name.clone(),
                };
                let learn = self.prev.take().map(|p| Sample::Video(video(p, cur.clone())));
                self.prev = Some(cur.clone());
                Ok(Prepared { index: item.index, name: item.name.clone(), infer: Sample::Video(video(cur.clone(), cur)), learn })
            }
            (Mode::Stereo, Input::Mono(_)) => Err(format!("{}: a single image in a stereo stream", item.name)),
            (Mode::Sfm, Input::Stereo(..)) => Err(format!("{}: a stereo pair in a monocular stream", item.name)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::io;
    use super::*;

    fn write_png(p: &Path, w: u32, h: u32, v: u8) {
        io::save_rgb(&Frame { width: w, height: h, data: vec![v; (w * h * 3) as usize] }, p).unwrap();
    }

    #[test]
    fn intrinsics_files_in_both_forms() {
        let p = Path::new("cam.txt");
        let c = parse_intrinsics("718.856 718.856 607.19 185.21 0.54\n", 1242, 375, p).unwrap();
        assert_eq!((c.k.fx, c.k.fy, c.k.cx, c.k.cy, c.baseline), (718.856, 718.856, 607.19, 185.21, 0.54));
        let m = parse_intrinsics("# K\n241.67 0 204.17\n0 246.28 59.0\n0 0 1\n", 416, 128, p).unwrap();
        assert_eq!((m.k.fx, m.k.fy, m.k.cx, m.k.cy, m.baseline), (241.67, 246.28, 204.17, 59.0, 0.0));
        assert_eq!((m.k.width, m.k.height), (416, 128));
        for bad in ["", "1 2 3", "1 0 2 0 3 4 0 0 0", "a b c d", "1 2 3 nan", "0 1 2 3", "1 1 1 1 -2", &"1 ".repeat(11)] {
            let e = parse_intrinsics(bad, 10, 10, p).unwrap_err().to_string();
            assert!(e.contains("cam.txt"), "{bad:?}: {e}");
        }
    }

    #[test]
    fn a_fifo_among_the_frames_is_skipped_by_name_without_blocking() {
        let d = tempfile::tempdir().unwrap();
        for s in ["left", "right"] {
            std::fs::create_dir_all(d.path().join(s)).unwrap();
        }
        for i in 0..3 {
            write_png(&d.path().join(format!("left/{i:06}.png")), 8, 6, 10);
            write_png(&d.path().join(format!("right/{i:06}.png")), 8, 6, 10);
        }
        std::fs::remove_file(d.path().join("left/000001.png")).unwrap();
        let fifo = d.path().join("left/000001.png");
        let made = std::process::Command::new("mkfifo").arg(&fifo).status();
        if !made.is_ok_and(|s| s.success()) {
            eprintln!("skipped: mkfifo is not available here");
            return;
        }
        // Reading the FIFO would block this thread for ever: run the source on another one and
        // give it a deadline.
        let dir = d.path().to_path_buf();
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let mut src = FolderSource::open(&dir, true, None).unwrap();
            let items: Vec<Item> = std::iter::from_fn(|| src.next_item()).collect();
            let _ = tx.send(items.into_iter().map(|i| i.input.err()).collect::<Vec<_>>());
        });
        let errs = rx.recv_timeout(std::time::Duration::from_secs(20)).expect("the source blocked on the FIFO");
        assert_eq!(errs.len(), 3);
        assert!(errs[0].is_none() && errs[2].is_none(), "{errs:?}");
        let e = errs[1].as_ref().unwrap();
        assert!(e.contains("000001.png") && e.contains("not a regular file (a FIFO)"), "{e}");
    }

    #[test]
    fn a_synthetic_source_of_zero_frames_is_refused() {
        let e = SyntheticSource::parse("city:1:0", true, 64, 32).err().unwrap().to_string();
        assert!(e.contains("frame count 0"), "{e}");
        assert!(SyntheticSource::parse("city:1:2", true, 64, 32).is_ok());
    }

    #[test]
    fn folder_source_skips_unusable_files_by_name() {
        let d = tempfile::tempdir().unwrap();
        for s in ["left", "right"] {
            std::fs::create_dir_all(d.path().join(s)).unwrap();
        }
        for i in 0..4 {
            write_png(&d.path().join(format!("left/{i:03}.png")), 8, 6, 10 * i as u8);
            write_png(&d.path().join(format!("right/{i:03}.png")), 8, 6, 10 * i as u8);
        }
        std::fs::write(d.path().join("left/001.png"), b"\x89PNG\r\n\x1a\n truncated").unwrap();
        std::fs::remove_file(d.path().join("right/002.png")).unwrap();
        write_png(&d.path().join("right/004.png"), 8, 6, 0);
        let mut src = FolderSource::open(d.path(), true, None).unwrap();
        assert_eq!(src.len(), 5);
        let items: Vec<Item> = std::iter::from_fn(|| src.next_item()).collect();
        let ok: Vec<bool> = items.iter().map(|i| i.input.is_ok()).collect();
        assert_eq!(ok, [true, false, false, true, false]);
        assert!(items[1].input.as_ref().unwrap_err().contains("001.png"));
        assert!(items[2].input.as_ref().unwrap_err().contains("002.png"));
        // Seeking resumes at a position.
        assert!(src.seek(3));
        assert_eq!(src.next_item().unwrap().index, 3);
        // Monocular: the left folder (or the folder itself).
        let mut mono = FolderSource::open(d.path(), false, None).unwrap();
        assert_eq!(mono.len(), 4);
        assert!(mono.next_item().unwrap().input.is_ok());
        assert!(FolderSource::open(&d.path().join("left"), true, None).is_err());
    }

    #[test]
    fn raw_frames_truncation_and_non_finite_values() {
        let (w, h) = (4u32, 2u32);
        let mut bytes = Vec::new();
        for i in 0..3u8 {
            bytes.extend(std::iter::repeat_n(i * 50, (w * h * 3) as usize));
        }
        bytes.extend([1, 2, 3]);
        let mut src = RawSource::new(Box::new(std::io::Cursor::new(bytes)), "pipe", w, h, RawFormat::Rgb24, false, None).unwrap();
        let items: Vec<Item> = std::iter::from_fn(|| src.next_item()).collect();
        assert_eq!(items.len(), 4);
        match &items[2].input {
            Ok(Input::Mono(f)) => assert_eq!(f.get(3, 1), [100, 100, 100]),
            _ => panic!("frame 2 should decode"),
        }
        assert!(items[3].input.as_ref().unwrap_err().contains("truncated"));
        // f32 frames: one with a NaN is skipped, the next one decodes.
        let mut fb = Vec::new();
        for k in 0..2 {
            for p in 0..(w * h * 3) {
                let x = if k == 0 && p == 5 { f32::NAN } else { 0.5 };
                fb.extend(x.to_le_bytes());
            }
        }
        let mut src = RawSource::new(Box::new(std::io::Cursor::new(fb)), "pipe", w, h, RawFormat::RgbF32, false, None).unwrap();
        assert!(src.next_item().unwrap().input.unwrap_err().contains("NaN"));
        match src.next_item().unwrap().input {
            Ok(Input::Mono(f)) => assert_eq!(f.get(0, 0), [128, 128, 128]),
            _ => panic!("frame 1 should decode"),
        }
        assert!(src.next_item().is_none());
        assert!(RawSource::new(Box::new(std::io::empty()), "x", 0, 5, RawFormat::Rgb24, false, None).is_err());
    }

    #[test]
    fn grey_images_are_refused_with_their_name() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("g.png");
        image::GrayImage::new(4, 4).save(&p).unwrap();
        assert!(load_frame(&p).unwrap_err().to_string().contains("g.png"));
    }
}
