//! Image and depth I/O: RGB PNG/JPEG, 16-bit depth PNG, float `.npy` depth, colour-mapped PNG.

use super::sample::{DepthMap, Frame};
use crate::error::{Error, Result};
use std::path::Path;

fn img_err(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::Image { path: path.to_path_buf(), message: e.to_string() }
}

/// Reads a text file of at most `max` bytes.
pub fn read_bounded(path: &Path, max: u64) -> Result<String> {
    let m = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if m.len() > max {
        return Err(Error::data(path, format!("{} bytes, more than the {max} a file of this kind may have", m.len())));
    }
    let b = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    String::from_utf8(b).map_err(|_| Error::data(path, "not UTF-8 text"))
}

/// Loads an image as RGB (grey images are replicated to three channels).
pub fn load_rgb(path: &Path) -> Result<Frame> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    decode_rgb(&bytes, path)
}

/// Decodes image bytes (PNG/JPEG, 8 or 16 bit, grey or colour) to RGB; `path` names the source
/// in errors.
pub fn decode_rgb(bytes: &[u8], path: &Path) -> Result<Frame> {
    let img = image::load_from_memory(bytes).map_err(|e| img_err(path, e))?;
    let rgb = img.to_rgb8();
    Ok(Frame { width: rgb.width(), height: rgb.height(), data: rgb.into_raw() })
}

/// Saves RGB as PNG or JPEG (by extension; JPEG at quality 95).
pub fn save_rgb(frame: &Frame, path: &Path) -> Result<()> {
    let img = image::RgbImage::from_raw(frame.width, frame.height, frame.data.clone())
        .ok_or_else(|| Error::data(path, "frame buffer does not match its size"))?;
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("png").to_ascii_lowercase();
    if ext == "jpg" || ext == "jpeg" {
        let f = std::fs::File::create(path).map_err(|e| Error::io(path, e))?;
        let mut enc = image::codecs::jpeg::JpegEncoder::new_with_quality(std::io::BufWriter::new(f), 95);
        enc.encode_image(&img).map_err(|e| img_err(path, e))
    } else {
        img.save(path).map_err(|e| img_err(path, e))
    }
}

/// Largest PFM image read, pixels (a 2021 Middlebury view at full size is ~6 M).
const MAX_PFM_PIXELS: usize = 64 << 20;

/// Reads a PFM image (`Pf` grey or `PF` colour, first channel kept), the Middlebury and
/// SceneFlow format of float disparities: `(width, height, row-major values top row first)`.
/// The file stores rows bottom to top, little-endian when its scale is negative. Errors name
/// the file; a header that promises more data than the file holds is an error, not a panic.
pub fn load_pfm(path: &Path) -> Result<(u32, u32, Vec<f32>)> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    // Three whitespace-separated header tokens after the magic, then one whitespace byte.
    let mut pos = 0usize;
    let mut token = || -> Option<String> {
        while pos < bytes.len() && bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        let start = pos;
        while pos < bytes.len() && !bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        (pos > start).then(|| String::from_utf8_lossy(&bytes[start..pos]).to_string())
    };
    let magic = token().ok_or_else(|| Error::data(path, "empty PFM file"))?;
    let channels = match magic.as_str() {
        "Pf" => 1,
        "PF" => 3,
        m => return Err(Error::data(path, format!("not a PFM file (magic '{m}')"))),
    };
    let mut num = |what: &str| -> Result<f64> {
        token().and_then(|t| t.parse::<f64>().ok()).ok_or_else(|| Error::data(path, format!("PFM header: bad {what}")))
    };
    let (w, h, scale) = (num("width")?, num("height")?, num("scale")?);
    if !(w >= 1.0 && h >= 1.0 && w.fract() == 0.0 && h.fract() == 0.0 && (w * h) as usize <= MAX_PFM_PIXELS && scale != 0.0) {
        return Err(Error::data(path, format!("PFM header: {w}x{h}, scale {scale}")));
    }
    let (w, h) = (w as usize, h as usize);
    let data = &bytes[(pos + 1).min(bytes.len())..];
    let need = w * h * channels * 4;
    if data.len() < need {
        return Err(Error::data(path, format!("PFM data: {} bytes, {w}x{h}x{channels} floats need {need}", data.len())));
    }
    let little = scale < 0.0;
    let mut out = vec![0f32; w * h];
    for y in 0..h {
        // File row y is image row h − 1 − y.
        for x in 0..w {
            let o = ((y * w + x) * channels) * 4;
            let b = [data[o], data[o + 1], data[o + 2], data[o + 3]];
            out[(h - 1 - y) * w + x] = if little { f32::from_le_bytes(b) } else { f32::from_be_bytes(b) };
        }
    }
    Ok((w as u32, h as u32, out))
}

/// Writes a grey PFM (`Pf`, little-endian, rows bottom to top) of `values` (row-major, top row
/// first): the inverse of [`load_pfm`], for fixtures and exports.
pub fn save_pfm(path: &Path, width: u32, height: u32, values: &[f32]) -> Result<()> {
    let (w, h) = (width as usize, height as usize);
    if values.len() != w * h {
        return Err(Error::data(path, format!("{} values for a {w}x{h} PFM", values.len())));
    }
    let mut out = format!("Pf\n{w} {h}\n-1.0\n").into_bytes();
    for y in (0..h).rev() {
        for v in &values[y * w..(y + 1) * w] {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    std::fs::write(path, out).map_err(|e| Error::io(path, e))
}

/// Saves depth as a 16-bit PNG with `value = round(depth_m · scale)` (0 = invalid; values above
/// 65535 are saturated). KITTI uses scale 256, ICL-NUIM 5000, Kinect data 1000.
pub fn save_depth_png16(depth: &DepthMap, scale: f32, path: &Path) -> Result<()> {
    let data: Vec<u16> =
        depth.data.iter().map(|&d| if DepthMap::valid(d) { (d * scale).round().clamp(1.0, 65535.0) as u16 } else { 0 }).collect();
    let img = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(depth.width, depth.height, data)
        .ok_or_else(|| Error::data(path, "depth buffer does not match its size"))?;
    img.save(path).map_err(|e| img_err(path, e))
}

/// Loads a 16-bit (or 8-bit) single-channel depth PNG/PGM: `depth_m = value / scale`, 0 invalid.
pub fn load_depth_png16(path: &Path, scale: f32) -> Result<DepthMap> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let img = image::load_from_memory(&bytes).map_err(|e| img_err(path, e))?;
    let color = img.color();
    if color.channel_count() != 1 {
        return Err(Error::data(path, format!("depth image must have one channel, found {:?}", color)));
    }
    let g = img.to_luma16();
    // 8-bit images are widened by to_luma16 (×257); undo that so values are the stored ones.
    let widen = if color.bytes_per_pixel() == 1 { 257.0 } else { 1.0 };
    let data = g.as_raw().iter().map(|&v| if v == 0 { 0.0 } else { v as f32 / widen / scale }).collect();
    Ok(DepthMap { width: g.width(), height: g.height(), data })
}

/// Saves float depth (metres) as a 2-D `.npy` array of shape (H, W), f32.
pub fn save_depth_npy(depth: &DepthMap, path: &Path) -> Result<()> {
    let f = std::fs::File::create(path).map_err(|e| Error::io(path, e))?;
    use npyz::WriterBuilder;
    let mut w = npyz::WriteOptions::new()
        .default_dtype()
        .shape(&[depth.height as u64, depth.width as u64])
        .writer(std::io::BufWriter::new(f))
        .begin_nd()
        .map_err(|e| Error::io(path, e))?;
    w.extend(depth.data.iter().copied()).map_err(|e| Error::io(path, e))?;
    w.finish().map_err(|e| Error::io(path, e))
}

/// Loads a 2-D float `.npy` depth map (f32 or f64, shape (H, W)), metres.
pub fn load_depth_npy(path: &Path) -> Result<DepthMap> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let npy = npyz::NpyFile::new(&bytes[..]).map_err(|e| Error::data(path, format!("not a .npy file: {e}")))?;
    let shape = npy.shape().to_vec();
    let (h, w) = match shape.as_slice() {
        [h, w] => (*h, *w),
        [h, w, 1] => (*h, *w),
        _ => {
            return Err(Error::data(path, format!("depth .npy must have shape (H, W), found {shape:?}")));
        }
    };
    if h == 0 || w == 0 || h > 1 << 15 || w > 1 << 15 {
        return Err(Error::data(path, format!("implausible depth size {h}x{w}")));
    }
    let dtype = npy.dtype();
    let descr = dtype.descr();
    // The header's shape must be backed by data before anything of that size is allocated.
    let item = if descr.contains("f8") { 8 } else { 4 };
    if (bytes.len() as u64) < h * w * item {
        return Err(Error::data(path, format!("npy shape {h}x{w} needs {} bytes of data, the file has {}", h * w * item, bytes.len())));
    }
    let data: Vec<f32> = match descr.trim_matches('\'') {
        "<f4" => npy.into_vec::<f32>().map_err(|e| Error::data(path, e.to_string()))?,
        "<f8" => npy.into_vec::<f64>().map_err(|e| Error::data(path, e.to_string()))?.into_iter().map(|v| v as f32).collect(),
        d => {
            return Err(Error::data(path, format!("depth .npy must be float32 or float64, found {d}")));
        }
    };
    if data.len() as u64 != h * w {
        return Err(Error::data(path, "npy data shorter than its shape"));
    }
    Ok(DepthMap { width: w as u32, height: h as u32, data })
}

/// The turbo colour map (polynomial approximation), x in [0, 1] → RGB u8.
pub fn turbo(x: f64) -> [u8; 3] {
    let x = x.clamp(0.0, 1.0);
    let r = 0.13572138 + x * (4.61539260 + x * (-42.66032258 + x * (132.13108234 + x * (-152.94239396 + x * 59.28637943))));
    let g = 0.09140261 + x * (2.19418839 + x * (4.84296658 + x * (-14.18503333 + x * (4.27729857 + x * 2.82956604))));
    let b = 0.10667330 + x * (12.64194608 + x * (-60.58204836 + x * (110.36276771 + x * (-89.90310912 + x * 27.34824973))));
    let q = |c: f64| (c.clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
    [q(r), q(g), q(b)]
}

/// Colour-maps depth for people to look at: inverse depth normalised between `min_m` and `max_m`
/// (near = red, far = blue), invalid pixels black.
pub fn colorize_depth(depth: &DepthMap, min_m: f32, max_m: f32) -> Frame {
    let (lo, hi) = (1.0 / max_m.max(1e-3) as f64, 1.0 / min_m.max(1e-3) as f64);
    let mut f = Frame::new(depth.width, depth.height);
    for (i, &d) in depth.data.iter().enumerate() {
        if DepthMap::valid(d) {
            let x = ((1.0 / d as f64) - lo) / (hi - lo).max(1e-12);
            let c = turbo(x);
            f.data[i * 3..i * 3 + 3].copy_from_slice(&c);
        }
    }
    f
}

/// Colour-maps depth with a robust range: the 2nd and 98th percentiles of the valid depths.
pub fn colorize_depth_auto(depth: &DepthMap) -> Frame {
    let mut v: Vec<f32> = depth.data.iter().copied().filter(|&d| DepthMap::valid(d)).collect();
    if v.is_empty() {
        return Frame::new(depth.width, depth.height);
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let lo = v[v.len() * 2 / 100];
    let hi = v[(v.len() * 98 / 100).min(v.len() - 1)];
    colorize_depth(depth, lo.max(1e-3), hi.max(lo * 1.01 + 1e-3))
}

/// Tiles frames of equal size into a grid `cols` wide (missing cells black).
pub fn contact_sheet(frames: &[Frame], cols: usize) -> Frame {
    let Some(first) = frames.first() else {
        return Frame::new(1, 1);
    };
    let (w, h) = (first.width as usize, first.height as usize);
    let cols = cols.max(1);
    let rows = frames.len().div_ceil(cols);
    let mut out = Frame::new((w * cols) as u32, (h * rows) as u32);
    let ow = w * cols;
    for (n, f) in frames.iter().enumerate() {
        let f = if f.width as usize != w || f.height as usize != h { f.resized(w as u32, h as u32) } else { f.clone() };
        let (cx, cy) = ((n % cols) * w, (n / cols) * h);
        for y in 0..h {
            let src = &f.data[y * w * 3..(y + 1) * w * 3];
            let dst = ((cy + y) * ow + cx) * 3;
            out.data[dst..dst + w * 3].copy_from_slice(src);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pfm_round_trip_orientation_and_bad_headers() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("disp0.pfm");
        // 3×2, top row 1 2 3, bottom row 4 5 inf (inf = unknown in Middlebury's files).
        let v = [1.0, 2.0, 3.0, 4.0, 5.0, f32::INFINITY];
        save_pfm(&p, 3, 2, &v).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        // The file's first stored row is the image's bottom row: 4.0 little-endian.
        let header = b"Pf\n3 2\n-1.0\n".len();
        assert_eq!(&bytes[header..header + 4], &4.0f32.to_le_bytes());
        assert_eq!(load_pfm(&p).unwrap(), (3, 2, v.to_vec()));
        // Big-endian (positive scale), written by hand.
        let mut be = b"Pf\n1 2\n1.0\n".to_vec();
        for x in [7.5f32, -2.0] {
            be.extend_from_slice(&x.to_be_bytes());
        }
        std::fs::write(&p, &be).unwrap();
        assert_eq!(load_pfm(&p).unwrap(), (1, 2, vec![-2.0, 7.5]));
        for bad in [&b"P6\n1 1\n255\n"[..], b"Pf\n0 2\n-1\n", b"Pf\n4 4\n-1\n\0\0\0\0", b"Pf\nx 2\n-1\n", b""] {
            std::fs::write(&p, bad).unwrap();
            assert!(load_pfm(&p).unwrap_err().to_string().contains("disp0.pfm"));
        }
    }

    #[test]
    fn png16_and_npy_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let d = DepthMap { width: 3, height: 2, data: vec![0.0, 1.0, 2.5, 80.0, f32::NAN, 0.004] };
        let p = dir.path().join("d.png");
        save_depth_png16(&d, 256.0, &p).unwrap();
        let back = load_depth_png16(&p, 256.0).unwrap();
        assert_eq!(back.data[0], 0.0);
        assert_eq!(back.data[1], 1.0);
        assert_eq!(back.data[2], 2.5);
        assert_eq!(back.data[3], 80.0);
        assert_eq!(back.data[4], 0.0);
        // 0.004 m · 256 = 1.02 -> stored as 1 -> 1/256 m.
        assert_eq!(back.data[5], 1.0 / 256.0);
        let q = dir.path().join("d.npy");
        save_depth_npy(&d, &q).unwrap();
        let n = load_depth_npy(&q).unwrap();
        assert_eq!((n.width, n.height), (3, 2));
        assert_eq!(n.data[3], 80.0);
        assert!(n.data[4].is_nan());
    }

    #[test]
    fn bad_files_give_errors_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("broken.png");
        std::fs::write(&p, b"\x89PNG\r\n\x1a\nnot really").unwrap();
        let e = load_rgb(&p).unwrap_err().to_string();
        assert!(e.contains("broken.png"), "{e}");
        let e = load_depth_npy(&p).unwrap_err().to_string();
        assert!(e.contains("broken.png"), "{e}");
    }

    #[test]
    fn turbo_endpoints() {
        // Turbo starts dark, is green in the middle and ends red.
        let (a, m, b) = (turbo(0.0), turbo(0.5), turbo(1.0));
        assert!(a.iter().all(|&c| c < 80), "{a:?}");
        assert!(m[1] > m[0] && m[1] > m[2], "{m:?}");
        assert!(b[0] > b[1] && b[0] > b[2], "{b:?}");
    }
}
