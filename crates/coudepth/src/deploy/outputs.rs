//! Where predicted depth goes: 16-bit and colour PNGs written whole, raw f32 to a byte stream.

use super::*;

/// Where predicted depth goes.
#[derive(Default)]
pub struct Outputs {
    /// Folder for `depth/NNNNNN.png` (16-bit, value = depth · 256) and/or `color/NNNNNN.png`.
    pub dir: Option<PathBuf>,
    /// Write 16-bit depth PNGs.
    pub png16: bool,
    /// Write colour-mapped depth PNGs.
    pub color: bool,
    /// Raw depth to a byte stream: per frame H·W little-endian f32 (network resolution).
    pub raw: Option<Box<dyn Write + Send>>,
}

/// Writes `path` through `write` on a temporary name in the same folder, then renames it: a
/// failed write (a full disk) leaves no partial file under the final name, and the temporary
/// one is removed.
pub(super) fn write_whole(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let name = path.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.partial.png"));
    let r = write(&tmp).and_then(|()| std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e)));
    if r.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    r
}

pub(super) fn write_outputs(out: &mut Outputs, index: u64, depth: &DepthMap) -> Result<()> {
    if let Some(dir) = &out.dir {
        if out.png16 {
            let p = dir.join("depth").join(format!("{index:06}.png"));
            write_whole(&p, |t| io::save_depth_png16(depth, 256.0, t))?;
        }
        if out.color {
            let p = dir.join("color").join(format!("{index:06}.png"));
            write_whole(&p, |t| io::save_rgb(&io::colorize_depth_auto(depth), t))?;
        }
    }
    if let Some(w) = out.raw.as_mut() {
        let mut bytes = Vec::with_capacity(depth.data.len() * 4);
        for d in &depth.data {
            bytes.extend_from_slice(&d.to_le_bytes());
        }
        w.write_all(&bytes).map_err(|e| Error::io("<raw depth output>", e))?;
        w.flush().map_err(|e| Error::io("<raw depth output>", e))?;
    }
    Ok(())
}
