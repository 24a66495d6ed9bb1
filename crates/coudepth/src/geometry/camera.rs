//! Pinhole intrinsics in pixels for a given resolution, and their rescaling.

use serde::{Deserialize, Serialize};

/// Pinhole intrinsics K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] in pixels, for an image of
/// `width` × `height` pixels, with pixel centres at integer coordinates (pixel (0, 0) covers the
/// continuous square [-0.5, 0.5]²).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels (negative for cameras whose rows grow upwards, e.g. ICL-NUIM).
    pub fy: f64,
    /// Principal point column, pixels.
    pub cx: f64,
    /// Principal point row, pixels.
    pub cy: f64,
    /// Image width in pixels this K is valid for.
    pub width: u32,
    /// Image height in pixels this K is valid for.
    pub height: u32,
}

impl Intrinsics {
    /// Builds K from normalised intrinsics: `fx = fx_w·W`, `fy = fy_h·H`, and the principal point
    /// given as a fraction of the image extent in continuous coordinates (0.5 = centre), i.e.
    /// `cx = cx_w·W − 0.5` under the integer-pixel-centre convention.
    pub fn from_normalized(fx_w: f64, fy_h: f64, cx_w: f64, cy_h: f64, width: u32, height: u32) -> Self {
        Intrinsics {
            fx: fx_w * width as f64,
            fy: fy_h * height as f64,
            cx: cx_w * width as f64 - 0.5,
            cy: cy_h * height as f64 - 0.5,
            width,
            height,
        }
    }

    /// The camera of the left–right mirrored image: `cx → W − 1 − cx` (pixel centres at
    /// integer coordinates), fx, fy, cy unchanged.
    pub fn mirrored(&self) -> Self {
        Intrinsics { cx: self.width as f64 - 1.0 - self.cx, ..*self }
    }

    /// K for the same camera after resizing the image to `width` × `height`:
    /// with `sx = W_new / W_old`, `fx' = fx·sx` and `cx' = (cx + 0.5)·sx − 0.5` (pixel centres at
    /// integer coordinates, image edges preserved); likewise along y.
    pub fn resized(&self, width: u32, height: u32) -> Self {
        let sx = width as f64 / self.width as f64;
        let sy = height as f64 / self.height as f64;
        Intrinsics { fx: self.fx * sx, fy: self.fy * sy, cx: (self.cx + 0.5) * sx - 0.5, cy: (self.cy + 0.5) * sy - 0.5, width, height }
    }

    /// Projects a point in the camera frame (metres) to pixel coordinates; `None` if z ≤ 0.
    pub fn project(&self, p_cam: [f64; 3]) -> Option<[f64; 2]> {
        if p_cam[2] <= 0.0 {
            return None;
        }
        Some([self.fx * p_cam[0] / p_cam[2] + self.cx, self.fy * p_cam[1] / p_cam[2] + self.cy])
    }

    /// Back-projects pixel (u, v) at z-depth `z` (metres) into the camera frame.
    pub fn backproject(&self, u: f64, v: f64, z: f64) -> [f64; 3] {
        [(u - self.cx) / self.fx * z, (v - self.cy) / self.fy * z, z]
    }

    /// K as a row-major 3×3 matrix.
    pub fn matrix(&self) -> [[f64; 3]; 3] {
        [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn project_backproject_round_trip() {
        let k = Intrinsics::from_normalized(0.58, 1.92, 0.5, 0.5, 320, 256);
        let p = k.backproject(12.25, 200.5, 7.5);
        let uv = k.project(p).unwrap();
        assert!((uv[0] - 12.25).abs() < 1e-9 && (uv[1] - 200.5).abs() < 1e-9);
        assert!(k.project([0.0, 0.0, -1.0]).is_none());
    }

    #[test]
    fn resizing_keeps_image_edges_and_centre() {
        // Hand computation: a 640-wide camera with cx at the exact centre (319.5) halved to 320
        // wide must have cx = 159.5 and fx halved; the left edge (u = -0.5) stays the left edge.
        let k = Intrinsics { fx: 500.0, fy: 400.0, cx: 319.5, cy: 239.5, width: 640, height: 480 };
        let h = k.resized(320, 240);
        assert_eq!(h.fx, 250.0);
        assert_eq!(h.fy, 200.0);
        assert_eq!(h.cx, 159.5);
        assert_eq!(h.cy, 119.5);
        // The ray through the left image edge is the same before and after.
        let ray_a = (-0.5 - k.cx) / k.fx;
        let ray_b = (-0.5 - h.cx) / h.fx;
        assert!((ray_a - ray_b).abs() < 1e-12);
        // Normalised construction: centre at 0.5 means cx = W/2 - 0.5.
        let n = Intrinsics::from_normalized(1.0, 1.0, 0.5, 0.5, 100, 50);
        assert_eq!(n.cx, 49.5);
        assert_eq!(n.cy, 24.5);
    }
}
