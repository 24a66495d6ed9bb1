//! Frames, depth maps and the samples the learners consume.

use crate::geometry::{Intrinsics, Pose};

/// An 8-bit RGB image, row-major H×W×3 (u8, sRGB-like).
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// H·W·3 bytes, row-major, channel-last.
    pub data: Vec<u8>,
}

impl Frame {
    /// A black frame.
    pub fn new(width: u32, height: u32) -> Self {
        Frame { width, height, data: vec![0; width as usize * height as usize * 3] }
    }
    /// The RGB value at pixel (u, v).
    pub fn get(&self, u: u32, v: u32) -> [u8; 3] {
        let i = (v as usize * self.width as usize + u as usize) * 3;
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }
    /// The image mirrored left–right (column `u` becomes column `W − 1 − u`).
    pub fn mirrored(&self) -> Frame {
        let w = self.width as usize;
        let mut data = Vec::with_capacity(self.data.len());
        for row in self.data.chunks_exact(w * 3) {
            for px in row.chunks_exact(3).rev() {
                data.extend_from_slice(px);
            }
        }
        Frame { width: self.width, height: self.height, data }
    }
    /// Bilinear resize to `width` × `height` under the pixel-centre convention of
    /// [`Intrinsics::resized`] (continuous coordinates scale, centres at integers).
    pub fn resized(&self, width: u32, height: u32) -> Frame {
        if width == self.width && height == self.height {
            return self.clone();
        }
        let img = image::RgbImage::from_raw(self.width, self.height, self.data.clone());
        match img {
            Some(img) => {
                let out = image::imageops::resize(&img, width, height, image::imageops::FilterType::Triangle);
                Frame { width, height, data: out.into_raw() }
            }
            None => Frame::new(width, height),
        }
    }
}

/// A z-depth map in metres, row-major H×W (f32); 0 or non-finite marks an invalid pixel.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthMap {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// H·W depths in metres.
    pub data: Vec<f32>,
}

/// A predicted frame whose [`DepthMap::log_spread`] is under this is nearly one depth. Where
/// there is no ground truth to compare with (pre-training's check after every epoch, a
/// deployed stream), a network whose frames are all under it has collapsed; a real frame that
/// is all one depth would be a camera pressed against a flat wall. On the demo's world the SfM
/// network that collapsed indoors (README, "Three initialisations of each pose setting") is at
/// 0.0001, the working SfM networks at 0.16–0.19 indoors and 0.45–0.48 outdoors, the truth at
/// 0.32 and 0.70 (`eval`'s spreads on the test sets).
pub const NEARLY_ONE_DEPTH: f64 = 0.02;

impl DepthMap {
    /// An all-invalid map.
    pub fn new(width: u32, height: u32) -> Self {
        DepthMap { width, height, data: vec![0.0; width as usize * height as usize] }
    }
    /// Depth at pixel (u, v), metres.
    pub fn get(&self, u: u32, v: u32) -> f32 {
        self.data[v as usize * self.width as usize + u as usize]
    }
    /// Whether a depth value is valid (finite and > 0).
    pub fn valid(d: f32) -> bool {
        d.is_finite() && d > 0.0
    }
    /// [`crate::stats::log_std`] of the map's valid pixels (0 when none is; their ln gathered in
    /// one pass, one copy of the map instead of two): how much one
    /// frame's depth varies, dimensionless and unchanged by a global scale, with no ground
    /// truth needed. A predicted frame under [`NEARLY_ONE_DEPTH`] is nearly one depth.
    pub fn log_spread(&self) -> f64 {
        let ln: Vec<f64> = self.data.iter().filter(|d| DepthMap::valid(**d)).map(|&d| f64::from(d).ln()).collect();
        crate::stats::mean_var(&ln).map_or(0.0, |(_, var)| var.sqrt())
    }
    /// The map mirrored left–right (column `u` becomes column `W − 1 − u`).
    pub fn mirrored(&self) -> DepthMap {
        let w = self.width as usize;
        let data = self.data.chunks_exact(w.max(1)).flat_map(|row| row.iter().rev().copied()).collect();
        DepthMap { width: self.width, height: self.height, data }
    }
}

/// A rectified stereo pair. The right camera sits at +baseline along x of the left one.
#[derive(Clone, Debug)]
pub struct StereoSample {
    /// Left image.
    pub left: Frame,
    /// Right image.
    pub right: Frame,
    /// Ground-truth z-depth of the left camera (metres), if known.
    pub depth_left: Option<DepthMap>,
    /// Ground-truth z-depth of the right camera (metres), if known.
    pub depth_right: Option<DepthMap>,
    /// Intrinsics of both cameras at this resolution.
    pub k: Intrinsics,
    /// Baseline, metres.
    pub baseline: f64,
    /// Domain / scene label.
    pub domain: String,
    /// Identifier of the frame (for error messages and reports).
    pub id: String,
}

impl StereoSample {
    /// The pair of the mirrored world: `flip(right)` is its left view and `flip(left)` its right
    /// one (mirroring turns the camera at +baseline along x into the one at −baseline, so the
    /// views swap roles and the pair stays rectified with the same baseline), with the depth maps
    /// swapped and mirrored likewise and the principal point mirrored (`cx → W − 1 − cx` under
    /// the integer-pixel-centre convention). Stereo training augmentation (monodepth's flip).
    pub fn mirrored(&self) -> StereoSample {
        StereoSample {
            left: self.right.mirrored(),
            right: self.left.mirrored(),
            depth_left: self.depth_right.as_ref().map(DepthMap::mirrored),
            depth_right: self.depth_left.as_ref().map(DepthMap::mirrored),
            k: self.k.mirrored(),
            baseline: self.baseline,
            domain: self.domain.clone(),
            id: format!("{} (mirrored)", self.id),
        }
    }
}

/// Two consecutive frames of one moving camera.
#[derive(Clone, Debug)]
pub struct VideoSample {
    /// Frame t.
    pub t: Frame,
    /// Frame t+1.
    pub t1: Frame,
    /// Ground-truth z-depth of frame t (metres), if known.
    pub depth_t: Option<DepthMap>,
    /// Ground-truth z-depth of frame t+1 (metres), if known.
    pub depth_t1: Option<DepthMap>,
    /// Intrinsics at this resolution, if known.
    pub k: Option<Intrinsics>,
    /// Ground-truth `t_from_t1` (frame t+1 points into frame t), if known.
    pub t_from_t1: Option<Pose>,
    /// Domain / scene label.
    pub domain: String,
    /// Identifier of the frame (for error messages and reports).
    pub id: String,
}

impl VideoSample {
    /// The pair of the left–right mirrored world: both frames and depth maps mirrored, the
    /// principal point mirrored (`cx → W − 1 − cx`, integer pixel centres) and the motion
    /// mirrored ([`Pose::mirrored`]); the frame order stays. SfM training augmentation
    /// (monodepth2 flips its monocular training frames).
    pub fn mirrored(&self) -> VideoSample {
        VideoSample {
            t: self.t.mirrored(),
            t1: self.t1.mirrored(),
            depth_t: self.depth_t.as_ref().map(DepthMap::mirrored),
            depth_t1: self.depth_t1.as_ref().map(DepthMap::mirrored),
            k: self.k.as_ref().map(Intrinsics::mirrored),
            t_from_t1: self.t_from_t1.as_ref().map(Pose::mirrored),
            domain: self.domain.clone(),
            id: format!("{} (mirrored)", self.id),
        }
    }
}

/// A training or test sample of either mode.
#[derive(Clone, Debug)]
pub enum Sample {
    /// A stereo pair.
    Stereo(StereoSample),
    /// A monocular pair (t, t+1).
    Video(VideoSample),
}

impl Sample {
    /// The sample of the left–right mirrored world ([`StereoSample::mirrored`],
    /// [`VideoSample::mirrored`]): pre-training's flip augmentation.
    pub fn mirrored(&self) -> Sample {
        match self {
            Sample::Stereo(x) => Sample::Stereo(x.mirrored()),
            Sample::Video(x) => Sample::Video(x.mirrored()),
        }
    }
    /// Domain / scene label.
    pub fn domain(&self) -> &str {
        match self {
            Sample::Stereo(s) => &s.domain,
            Sample::Video(v) => &v.domain,
        }
    }
    /// Identifier for messages.
    pub fn id(&self) -> &str {
        match self {
            Sample::Stereo(s) => &s.id,
            Sample::Video(v) => &v.id,
        }
    }
    /// The image a prediction is compared on (for reports): the right view (stereo) or frame t.
    pub fn image(&self, stereo_left: bool) -> &Frame {
        match self {
            Sample::Stereo(s) => {
                if stereo_left {
                    &s.left
                } else {
                    &s.right
                }
            }
            Sample::Video(v) => &v.t,
        }
    }
    /// The ground truth a prediction is compared with: the right (or left) camera's depth for
    /// stereo, frame t's for video.
    pub fn gt(&self, stereo_left: bool) -> Option<&DepthMap> {
        match self {
            Sample::Stereo(s) => {
                if stereo_left {
                    s.depth_left.as_ref()
                } else {
                    s.depth_right.as_ref()
                }
            }
            Sample::Video(v) => v.depth_t.as_ref(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_depth_maps_log_spread_is_the_std_of_ln_depth_over_its_valid_pixels() {
        // ln of (1, e, e²) is (0, 1, 2): population std √(2/3); NaN, 0 and −1 are not depths.
        let e = std::f32::consts::E;
        let d = DepthMap { width: 3, height: 2, data: vec![1.0, e, e * e, f32::NAN, 0.0, -1.0] };
        assert!((d.log_spread() - (2.0f64 / 3.0).sqrt()).abs() < 1e-6, "{}", d.log_spread());
        // One depth everywhere, at any scale: 0; no valid pixel: 0.
        assert!(DepthMap { width: 2, height: 2, data: vec![7.5; 4] }.log_spread().abs() < 1e-12);
        assert_eq!(DepthMap { width: 1, height: 1, data: vec![f32::NAN] }.log_spread(), 0.0);
    }

    #[test]
    fn mirroring_reverses_each_row_by_hand() {
        // 3×2 image, pixel value = 10·row + column in every channel.
        let data = (0..2u8).flat_map(|r| (0..3u8).flat_map(move |c| [10 * r + c; 3])).collect();
        let f = Frame { width: 3, height: 2, data };
        let m = f.mirrored();
        assert_eq!(m.get(0, 0), [2; 3]);
        assert_eq!(m.get(2, 0), [0; 3]);
        assert_eq!(m.get(0, 1), [12; 3]);
        assert_eq!(m.get(1, 1), [11; 3]);
        assert_eq!(m.mirrored(), f);
        let d = DepthMap { width: 3, height: 2, data: vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0] };
        assert_eq!(d.mirrored().data, vec![3.0, 2.0, 1.0, 6.0, 5.0, 4.0]);
    }

    #[test]
    fn a_mirrored_pair_is_a_rectified_pair_with_the_views_swapped() {
        // Rectified with the right camera at +B: the right pixel u sees the left pixel
        // u + fx·B/Z_right(u). That must hold for the mirrored pair with its own right depth,
        // photometrically (nearest-pixel lookup on a synthetic city pair), and the relation
        // must fail for the merely mirrored (unswapped) pair — so the test tells them apart.
        let seq = crate::data::synthetic::Sequence::new(crate::data::synthetic::Domain::parse("city").unwrap(), 3, 4);
        let s = seq.stereo(1, 192, 128);
        let err = |left: &Frame, right: &Frame, depth_right: &DepthMap| {
            let (mut sum, mut n) = (0.0, 0usize);
            for v in 0..right.height {
                for u in 0..right.width {
                    let z = depth_right.get(u, v);
                    if !DepthMap::valid(z) {
                        continue;
                    }
                    let ul = (u as f64 + s.k.fx * s.baseline / z as f64).round();
                    if ul >= right.width as f64 {
                        continue;
                    }
                    let (a, b) = (left.get(ul as u32, v), right.get(u, v));
                    sum += (0..3).map(|c| (a[c] as f64 - b[c] as f64).abs()).sum::<f64>() / 3.0;
                    n += 1;
                }
            }
            sum / n as f64
        };
        let m = s.mirrored();
        let original = err(&s.left, &s.right, s.depth_right.as_ref().unwrap());
        let swapped = err(&m.left, &m.right, m.depth_right.as_ref().unwrap());
        let unswapped = err(&s.left.mirrored(), &s.right.mirrored(), &s.depth_right.as_ref().unwrap().mirrored());
        assert!(swapped < 1.5 * original + 1.0, "mirrored pair: {swapped} vs original {original}");
        assert!(unswapped > 2.0 * swapped, "the unswapped mirror must not match: {unswapped} vs {swapped}");
        assert_eq!(m.k.cx, 191.0 - s.k.cx);
        assert_eq!(m.mirrored().left, s.left);
    }

    #[test]
    fn a_mirrored_video_pair_warps_with_the_mirrored_motion() {
        // Warp frame t into frame t+1 pixel by pixel (nearest lookup) with the pair's own depth,
        // K and motion: the mirrored pair must match as well as the original does with its
        // mirrored K and motion, and must not with the unmirrored motion — so a wrong sign in
        // any of the mirrored x terms shows. A shaken camera over 4 frames, so the motion has
        // sideways and yaw parts to get wrong.
        let seq = crate::data::synthetic::Sequence::new(crate::data::synthetic::Domain::parse("city").unwrap(), 3, 8).with_shake(0.05);
        let v = seq.video_pair(1, 5, 96, 64);
        let err = |p: &VideoSample, t1_from_t: Pose| {
            let (k, depth) = (p.k.unwrap(), p.depth_t.as_ref().unwrap());
            let (mut sum, mut n) = (0.0, 0usize);
            for y in 0..p.t.height {
                for x in 0..p.t.width {
                    let z = depth.get(x, y);
                    if !DepthMap::valid(z) {
                        continue;
                    }
                    let q = t1_from_t.apply(k.backproject(x as f64, y as f64, z as f64));
                    let Some([u, w]) = k.project(q) else { continue };
                    let (u, w) = (u.round(), w.round());
                    if u < 0.0 || w < 0.0 || u >= p.t.width as f64 || w >= p.t.height as f64 {
                        continue;
                    }
                    let (a, b) = (p.t.get(x, y), p.t1.get(u as u32, w as u32));
                    sum += (0..3).map(|c| (a[c] as f64 - b[c] as f64).abs()).sum::<f64>() / 3.0;
                    n += 1;
                }
            }
            sum / n as f64
        };
        let m = v.mirrored();
        let pose = v.t_from_t1.unwrap();
        let original = err(&v, pose.inverse());
        let mirrored = err(&m, m.t_from_t1.unwrap().inverse());
        let unmirrored_motion = err(&m, pose.inverse());
        assert!(mirrored < 1.2 * original + 0.5, "mirrored pair: {mirrored} vs original {original}");
        assert!(unmirrored_motion > 1.5 * mirrored, "the unmirrored motion must not match: {unmirrored_motion} vs {mirrored}");
        assert_eq!(m.k.unwrap().cx, 95.0 - v.k.unwrap().cx);
        assert_eq!(m.mirrored().t, v.t);
        assert_eq!(m.mirrored().t_from_t1, v.t_from_t1);
    }
}
