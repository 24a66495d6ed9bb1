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

/// A training or test sample of either mode.
#[derive(Clone, Debug)]
pub enum Sample {
    /// A stereo pair.
    Stereo(StereoSample),
    /// A monocular pair (t, t+1).
    Video(VideoSample),
}

impl Sample {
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
