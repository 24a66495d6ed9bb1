//! The embedded multi-domain synthetic world: procedural scenes rendered by ray casting, with
//! exact depth, poses and intrinsics, so that every command runs with no downloads.
//!
//! A [`Domain`] is a scene family ([`SceneKind`]) with an appearance ([`Look`]), named
//! `kind` or `kind-look` (e.g. `city`, `highway-fog`). A [`Sequence`] is one seeded scene of a
//! domain and a continuous camera trajectory through it.

pub mod render;
pub mod scene;
pub mod texture;

pub use render::{Look, View};
pub use scene::SceneKind;

use crate::data::sample::{StereoSample, VideoSample};
use crate::error::{Error, Result};
use crate::geometry::{Intrinsics, Pose};
use crate::rng::SeededRng;

/// A scene family with an appearance.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Domain {
    /// Scene family.
    pub kind: SceneKind,
    /// Appearance.
    pub look: Look,
}

impl Domain {
    /// `kind` for a clear look, `kind-look` otherwise.
    pub fn name(&self) -> String {
        if self.look == Look::Clear { self.kind.name().to_string() } else { format!("{}-{}", self.kind.name(), self.look.name()) }
    }
    /// Parses `kind` or `kind-look`.
    pub fn parse(name: &str) -> Result<Domain> {
        let (k, l) = match name.split_once('-') {
            Some((k, l)) => (k, l),
            None => (name, "clear"),
        };
        let kind = SceneKind::ALL.iter().copied().find(|s| s.name() == k);
        let look = Look::ALL.iter().copied().find(|s| s.name() == l);
        match (kind, look) {
            (Some(kind), Some(look)) => Ok(Domain { kind, look }),
            _ => Err(Error::Unknown { what: "domain", name: name.to_string(), known: all_domain_names().join(", ") }),
        }
    }
    /// The camera rig of this domain.
    pub fn rig(&self) -> Rig {
        Rig::for_kind(self.kind)
    }
}

/// Every domain name, one per scene family and look.
pub fn all_domain_names() -> Vec<String> {
    let mut v = Vec::new();
    for k in SceneKind::ALL {
        for l in Look::ALL {
            v.push(Domain { kind: k, look: l }.name());
        }
    }
    v
}

/// A camera rig: normalised intrinsics, stereo baseline, mounting height, speed and frame rate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rig {
    /// fx as a fraction of the image width.
    pub fx_w: f64,
    /// fy as a fraction of the image height.
    pub fy_h: f64,
    /// Principal point, fraction of width (0.5 = centre).
    pub cx_w: f64,
    /// Principal point, fraction of height.
    pub cy_h: f64,
    /// Stereo baseline, metres.
    pub baseline: f64,
    /// Camera height above the ground, metres.
    pub height: f64,
    /// Mean speed, m/s.
    pub speed: f64,
    /// Frame rate, frames per second.
    pub fps: f64,
}

impl Rig {
    /// KITTI-like wide lens for city/residential, a second outdoor camera for highway/campus, an
    /// NYU-like lens for rooms/corridors, and a fourth indoor camera for offices/kitchens.
    pub fn for_kind(kind: SceneKind) -> Rig {
        match kind {
            SceneKind::City => Rig { fx_w: 0.58, fy_h: 1.92, cx_w: 0.5, cy_h: 0.5, baseline: 0.54, height: 1.65, speed: 7.0, fps: 10.0 },
            SceneKind::Residential => Rig { fx_w: 0.58, fy_h: 1.92, cx_w: 0.5, cy_h: 0.5, baseline: 0.54, height: 1.65, speed: 6.0, fps: 10.0 },
            SceneKind::Highway => Rig { fx_w: 0.5, fy_h: 1.6, cx_w: 0.51, cy_h: 0.47, baseline: 0.4, height: 1.5, speed: 20.0, fps: 15.0 },
            SceneKind::Campus => Rig { fx_w: 0.5, fy_h: 1.6, cx_w: 0.51, cy_h: 0.47, baseline: 0.4, height: 1.5, speed: 2.5, fps: 5.0 },
            SceneKind::Rooms | SceneKind::Corridor => {
                Rig { fx_w: 0.81, fy_h: 1.08, cx_w: 0.5, cy_h: 0.5, baseline: 0.12, height: 1.45, speed: 0.5, fps: 5.0 }
            }
            SceneKind::Office | SceneKind::Kitchen => {
                Rig { fx_w: 0.72, fy_h: 0.96, cx_w: 0.49, cy_h: 0.52, baseline: 0.1, height: 1.35, speed: 0.45, fps: 5.0 }
            }
        }
    }
    /// Intrinsics at `width` × `height`.
    pub fn intrinsics(&self, width: u32, height: u32) -> Intrinsics {
        Intrinsics::from_normalized(self.fx_w, self.fy_h, self.cx_w, self.cy_h, width, height)
    }
}

/// One seeded scene of a domain and a continuous trajectory of `frames` frames through it.
#[derive(Clone, Debug)]
pub struct Sequence {
    /// The domain.
    pub domain: Domain,
    /// The scene seed.
    pub seed: u64,
    /// Number of frames.
    pub frames: usize,
    /// The camera rig.
    pub rig: Rig,
    layout: scene::Layout,
    phases: [f64; 8],
}

impl Sequence {
    /// Builds the scene for `domain` from `seed`, long enough for `frames` frames.
    pub fn new(domain: Domain, seed: u64, frames: usize) -> Sequence {
        let rig = domain.rig();
        let mut rng = SeededRng::derive(seed, domain.kind as u64 + 1);
        let length = rig.speed * frames as f64 / rig.fps + 10.0;
        let layout = scene::layout(domain.kind, &mut rng, length);
        let mut phases = [0.0; 8];
        for p in phases.iter_mut() {
            *p = rng.range(0.0, std::f64::consts::TAU);
        }
        Sequence { domain, seed, frames, rig, layout, phases }
    }

    /// Scene time of frame `i`, seconds.
    pub fn time(&self, i: usize) -> f64 {
        i as f64 / self.rig.fps
    }

    /// `world_from_left`: the pose of the left (reference) camera at frame `i`.
    pub fn world_from_left(&self, i: usize) -> Pose {
        let t = self.time(i);
        let p = &self.phases;
        let down = [0.0, -1.0, 0.0];
        match self.layout.room {
            None => {
                let road = self.layout.road_half;
                let lane = match self.domain.kind {
                    SceneKind::City => 0.35 * road,
                    SceneKind::Residential => 0.15 * road,
                    SceneKind::Highway => 0.5 * road + 0.5,
                    _ => 0.0,
                };
                // Speed varies smoothly (stop-and-go in the city); lateral sway within the lane.
                let s = self.rig.speed;
                let z = s * t + 0.15 * s / 0.4 * (0.4 * t + p[0]).sin() - 0.15 * s / 0.4 * p[0].sin();
                let x = lane + 0.25 * (0.3 * t + p[1]).sin();
                let dxdz = 0.25 * 0.3 * (0.3 * t + p[1]).cos() / s.max(0.1);
                let yaw = dxdz.atan() + 0.03 * (0.7 * t + p[2]).sin();
                let pitch = 0.012 * (1.3 * t + p[3]).sin();
                let fwd = [yaw.sin() * pitch.cos(), pitch.sin(), yaw.cos() * pitch.cos()];
                let y = self.rig.height + 0.02 * (2.1 * t + p[4]).sin();
                Pose::looking([x, y, z], fwd, down)
            }
            Some(room) => {
                let free_x = (room[0] - 1.3).max(0.25);
                let free_z = (room[2] - 1.3).max(0.25);
                let w = self.rig.speed / free_x.max(free_z).max(0.5);
                let (x, z, yaw0) = if self.domain.kind == SceneKind::Corridor {
                    // Walk along the corridor, back and forth.
                    let zz = free_z * (w * 0.5 * t + p[0]).sin();
                    let dir = (w * 0.5 * t + p[0]).cos().signum();
                    (0.3 * free_x * (0.7 * t + p[1]).sin(), zz, if dir >= 0.0 { 0.0 } else { std::f64::consts::PI })
                } else {
                    let a = w * t + p[0];
                    // Look roughly along the direction of travel on an ellipse.
                    let x = 0.8 * free_x * a.cos();
                    let z = 0.8 * free_z * a.sin();
                    let dx = -free_x * a.sin();
                    let dz = free_z * a.cos();
                    (x, z, dx.atan2(dz))
                };
                let yaw = yaw0 + 0.45 * (0.35 * t + p[2]).sin();
                let pitch = -0.28 + 0.1 * (0.5 * t + p[3]).sin();
                let fwd = [yaw.sin() * pitch.cos(), pitch.sin(), yaw.cos() * pitch.cos()];
                let roll = 0.03 * (0.8 * t + p[5]).sin();
                let d = [roll.sin() * yaw.cos(), -roll.cos(), -roll.sin() * yaw.sin()];
                let y = self.rig.height + 0.05 * (0.9 * t + p[4]).sin();
                Pose::looking([x, y, z], fwd, d)
            }
        }
    }

    /// `world_from_right`: the right camera, at +baseline along the left camera's x axis.
    pub fn world_from_right(&self, i: usize) -> Pose {
        self.world_from_left(i).compose(&Pose::translation([self.rig.baseline, 0.0, 0.0]))
    }

    fn noise_seed(&self, i: usize, cam: u64) -> u64 {
        self.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ ((i as u64) << 8) ^ cam ^ ((self.domain.look as u64) << 40)
    }

    /// Renders camera `cam` (0 = left, 1 = right) at frame `i` and resolution `width` × `height`.
    pub fn render(&self, i: usize, cam: u8, width: u32, height: u32) -> View {
        let k = self.rig.intrinsics(width, height);
        let pose = if cam == 0 { self.world_from_left(i) } else { self.world_from_right(i) };
        render::render(&self.layout, self.domain.look, self.domain.kind.indoor(), self.time(i), &pose, &k, self.noise_seed(i, cam as u64))
    }

    /// The stereo pair at frame `i`, with ground-truth depth for both cameras.
    pub fn stereo(&self, i: usize, width: u32, height: u32) -> StereoSample {
        let l = self.render(i, 0, width, height);
        let r = self.render(i, 1, width, height);
        StereoSample {
            left: l.rgb,
            right: r.rgb,
            depth_left: Some(l.depth),
            depth_right: Some(r.depth),
            k: self.rig.intrinsics(width, height),
            baseline: self.rig.baseline,
            domain: self.domain.name(),
            id: format!("{}/{}/{}", self.domain.name(), self.seed, i),
        }
    }

    /// `t_from_t1` for frames (i, i+1) of the left camera.
    pub fn t_from_t1(&self, i: usize) -> Pose {
        self.world_from_left(i).inverse().compose(&self.world_from_left(i + 1))
    }

    /// The monocular pair (i, i+1) of the left camera, with depth, intrinsics and pose.
    pub fn video(&self, i: usize, width: u32, height: u32) -> VideoSample {
        let a = self.render(i, 0, width, height);
        let b = self.render(i + 1, 0, width, height);
        VideoSample {
            t: a.rgb,
            t1: b.rgb,
            depth_t: Some(a.depth),
            depth_t1: Some(b.depth),
            k: Some(self.rig.intrinsics(width, height)),
            t_from_t1: Some(self.t_from_t1(i)),
            domain: self.domain.name(),
            id: format!("{}/{}/{}", self.domain.name(), self.seed, i),
        }
    }

    /// Number of moving objects in the scene.
    pub fn moving_objects(&self) -> usize {
        self.layout.objects.iter().filter(|o| o.is_moving()).count()
    }
}
