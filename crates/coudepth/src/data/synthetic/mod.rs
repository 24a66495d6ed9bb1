//! The embedded multi-domain synthetic world: procedural scenes rendered by ray casting, with
//! exact depth, poses and intrinsics, so that every command runs with no downloads.
//!
//! A [`Domain`] is a scene family ([`SceneKind`]) with an appearance ([`Look`]), named
//! `kind` or `kind-look` (e.g. `city`, `highway-fog`). A [`Sequence`] is one seeded scene of a
//! domain and a continuous camera trajectory through it.

pub mod layouts;
pub mod render;
pub mod shapes;
pub mod texture;

pub use layouts::SceneKind;
pub use render::{Look, View};

pub use crate::config::{Motion, Texture};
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
            SceneKind::Residential => {
                Rig { fx_w: 0.58, fy_h: 1.92, cx_w: 0.5, cy_h: 0.5, baseline: 0.54, height: 1.65, speed: 6.0, fps: 10.0 }
            }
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
    layout: layouts::Layout,
    phases: [f64; 8],
    shake: f64,
    texture: Texture,
    motion: Motion,
    rectified: bool,
}

/// The image's downward direction (world, y up) of a camera with heading `yaw` rolled by `roll`
/// (radians) about its optical axis; [`Pose::looking`] orthogonalises it against the forward
/// direction. `roll` 0 gives straight down.
fn rolled_down(yaw: f64, roll: f64) -> [f64; 3] {
    [roll.sin() * yaw.cos(), -roll.cos(), -roll.sin() * yaw.sin()]
}

impl Sequence {
    /// Builds the scene for `domain` from `seed`, long enough for `frames` frames.
    pub fn new(domain: Domain, seed: u64, frames: usize) -> Sequence {
        let rig = domain.rig();
        let mut rng = SeededRng::derive(seed, domain.kind as u64 + 1);
        let length = rig.speed * frames as f64 / rig.fps + 10.0;
        let layout = layouts::layout(domain.kind, &mut rng, length);
        let mut phases = [0.0; 8];
        for p in phases.iter_mut() {
            *p = rng.range(0.0, std::f64::consts::TAU);
        }
        Sequence { domain, seed, frames, rig, layout, phases, shake: 0.0, texture: Texture::Rich, motion: Motion::Steady, rectified: false }
    }

    /// The same scene with the camera moving as `motion` says (default [`Motion::Steady`]); the
    /// layout, and so every surface, does not change.
    pub fn with_motion(mut self, motion: Motion) -> Self {
        self.motion = motion;
        self
    }

    /// The same scene with an extra pitch, yaw and roll oscillation of amplitude `radians` about
    /// the camera's own axes (1.9, 1.3 and 2.3 rad/s): a shaky camera, whose rotation makes the
    /// intrinsics observable from motion.
    pub fn with_shake(mut self, radians: f64) -> Self {
        self.shake = radians;
        self
    }

    /// The same scene with its surfaces textured in `texture`'s style (default
    /// [`Texture::Rich`]); geometry, poses and depth do not change.
    pub fn with_texture(mut self, texture: Texture) -> Self {
        self.texture = texture;
        self
    }

    /// The same scene with its video pairs weakly rectified when `on` (`data.indoor_pairs =
    /// "rectified"`): [`Sequence::video_pair`] renders the second frame with the first frame's
    /// orientation, so the pair differs by a translation only.
    pub fn with_rectified_pairs(mut self, on: bool) -> Self {
        self.rectified = on;
        self
    }

    /// Scene time of frame `i`, seconds.
    pub fn time(&self, i: usize) -> f64 {
        i as f64 / self.rig.fps
    }

    /// `world_from_left`: the pose of the left (reference) camera at frame `i`.
    pub fn world_from_left(&self, i: usize) -> Pose {
        let base = self.steady_world_from_left(i);
        if self.shake == 0.0 {
            return base;
        }
        let (t, p, a) = (self.time(i), &self.phases, self.shake);
        let angles = [a * (1.9 * t + p[6]).sin(), a * (1.3 * t + p[7]).sin(), a * (2.3 * t + p[6] + p[7]).sin()];
        base.compose(&Pose::from_euler(angles, [0.0; 3]))
    }

    /// The camera path without shake.
    fn steady_world_from_left(&self, i: usize) -> Pose {
        let t = self.time(i);
        let p = &self.phases;
        let rich = self.motion == Motion::Rich;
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
                let (x, dxdz, y, pitch, roll) = if rich {
                    // Lane changes: a lateral swing of amplitude `a` (metres) at 0.6 rad/s across
                    // the band no car or pedestrian enters (`Layout::clear`); the heading follows
                    // the path (dx/dz ≤ a·0.6/s ≤ 0.3 rad). Pitching ground: two bumps, the body
                    // heaving with the slower one; body roll with the lane change.
                    let [lo, hi] = self.layout.clear;
                    let a = 1.75f64.min(0.5 * (hi - lo).max(0.0)).min(0.5 * s);
                    (
                        0.5 * (lo + hi) + a * (0.6 * t + p[1]).sin(),
                        a * 0.6 * (0.6 * t + p[1]).cos() / s.max(0.1),
                        self.rig.height + 0.04 * (1.7 * t + p[3] + 0.5).sin(),
                        0.02 * (1.7 * t + p[3]).sin() + 0.01 * (3.1 * t + p[5]).sin(),
                        0.012 * (0.6 * t + p[1] + 0.3).sin(),
                    )
                } else {
                    (
                        lane + 0.25 * (0.3 * t + p[1]).sin(),
                        0.25 * 0.3 * (0.3 * t + p[1]).cos() / s.max(0.1),
                        self.rig.height + 0.02 * (2.1 * t + p[4]).sin(),
                        0.012 * (1.3 * t + p[3]).sin(),
                        0.0,
                    )
                };
                let yaw = dxdz.atan() + 0.03 * (0.7 * t + p[2]).sin();
                let fwd = [yaw.sin() * pitch.cos(), pitch.sin(), yaw.cos() * pitch.cos()];
                Pose::looking([x, y, z], fwd, rolled_down(yaw, roll))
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
                let mut yaw = yaw0 + 0.45 * (0.35 * t + p[2]).sin();
                let mut pitch = -0.28 + 0.1 * (0.5 * t + p[3]).sin();
                if rich {
                    // A hand-held camera: a faster pan and tilt on top of the slow look-around,
                    // and more roll.
                    yaw += 0.1 * (1.2 * t + p[6]).sin();
                    pitch += 0.06 * (1.1 * t + p[7]).sin();
                }
                let roll = if rich { 0.08 } else { 0.03 } * (0.8 * t + p[5]).sin();
                let fwd = [yaw.sin() * pitch.cos(), pitch.sin(), yaw.cos() * pitch.cos()];
                let y = self.rig.height + 0.05 * (0.9 * t + p[4]).sin();
                Pose::looking([x, y, z], fwd, rolled_down(yaw, roll))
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
        let pose = if cam == 0 { self.world_from_left(i) } else { self.world_from_right(i) };
        self.render_from(i, cam, &pose, width, height)
    }

    /// Renders frame `i`'s scene (its time, moving objects and camera `cam`'s noise) seen from
    /// `world_from_camera`.
    fn render_from(&self, i: usize, cam: u8, world_from_camera: &Pose, width: u32, height: u32) -> View {
        let k = self.rig.intrinsics(width, height);
        render::render(
            &self.layout,
            self.domain.look,
            self.domain.kind.indoor(),
            self.time(i),
            world_from_camera,
            &k,
            self.noise_seed(i, cam as u64),
            self.texture,
        )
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
        self.video_pair(i, i + 1, width, height)
    }

    /// The monocular pair (i, j) of the left camera; `t_from_t1` maps frame j's points into frame i.
    /// With rectified pairs ([`Sequence::with_rectified_pairs`]) frame j is seen from its own
    /// camera centre with frame i's orientation (scene time, objects and noise of frame j), and
    /// `t_from_t1` is a pure translation.
    pub fn video_pair(&self, i: usize, j: usize, width: u32, height: u32) -> VideoSample {
        let a = self.render(i, 0, width, height);
        let world_from_t = self.world_from_left(i);
        let mut world_from_t1 = self.world_from_left(j);
        if self.rectified {
            // world_from_camera = [R | c]: keep frame j's centre c, take frame i's R.
            world_from_t1 = Pose { r: world_from_t.r, t: world_from_t1.t };
        }
        let b = self.render_from(j, 0, &world_from_t1, width, height);
        VideoSample {
            t: a.rgb,
            t1: b.rgb,
            depth_t: Some(a.depth),
            depth_t1: Some(b.depth),
            k: Some(self.rig.intrinsics(width, height)),
            t_from_t1: Some(world_from_t.inverse().compose(&world_from_t1)),
            domain: self.domain.name(),
            id: format!("{}/{}/{}", self.domain.name(), self.seed, i),
        }
    }

    /// Number of moving objects in the scene.
    pub fn moving_objects(&self) -> usize {
        self.layout.objects.iter().filter(|o| o.is_moving()).count()
    }
}

#[cfg(test)]
mod tests {
    use super::layouts::Layout;
    use super::shapes::{Object, Shape};
    use super::texture::{Material, Pattern};
    use super::*;
    use crate::data::tensor::frame_tensor;
    use crate::geometry::warp::{k_tensor, pose_tensor, project_to_reference, sample_at_pixels};
    use tch::{Device, Kind, Tensor};

    fn grey() -> Material {
        Material { pattern: Pattern::Checker(0.3), a: [0.2; 3], b: [0.8; 3], detail: 0.2, seed: 1 }
    }

    #[test]
    fn same_seed_same_bytes_other_seed_other_scene() {
        let d = Domain::parse("city-rain").unwrap();
        let a = Sequence::new(d, 5, 10).stereo(3, 64, 48);
        let b = Sequence::new(d, 5, 10).stereo(3, 64, 48);
        assert_eq!(a.left.data, b.left.data);
        assert_eq!(a.right.data, b.right.data);
        assert_eq!(a.depth_left, b.depth_left);
        let c = Sequence::new(d, 6, 10).stereo(3, 64, 48);
        assert_ne!(a.left.data, c.left.data);
    }

    #[test]
    fn a_plane_at_known_distance_renders_its_exact_depth() {
        // A wall facing the camera at z = 5 m (camera at the origin looking along +z, y up world).
        let wall = Object {
            shape: Shape::Plane { p: [0.0, 0.0, 5.0], n: [0.0, 0.0, -1.0], u: [1.0, 0.0, 0.0], v: [0.0, 1.0, 0.0] },
            material: grey(),
            velocity: [0.0; 3],
        };
        let layout = Layout { objects: vec![], unbounded: vec![wall], sky: false, road_half: 0.0, clear: [0.0; 2], room: None };
        let k = Intrinsics::from_normalized(0.6, 0.8, 0.5, 0.5, 40, 30);
        let pose = Pose::looking([0.0; 3], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]);
        let v = render::render(&layout, Look::Clear, false, 0.0, &pose, &k, 0, Texture::Rich);
        assert!(v.depth.data.iter().all(|&d| (d - 5.0).abs() < 1e-5), "{:?}", &v.depth.data[..4]);
    }

    #[test]
    fn a_projected_point_lands_on_the_pixel_whose_depth_matches() {
        // A sphere of radius 1 at (0.7, 0.3, 6) (y up world); its front-most point faces the
        // camera. Project that point with K: the depth at that pixel must be its z.
        let c = [0.7, 0.3, 6.0];
        let sphere = Object { shape: Shape::Sphere { c, r: 1.0 }, material: grey(), velocity: [0.0; 3] };
        let layout = Layout { objects: vec![sphere], unbounded: vec![], sky: true, road_half: 0.0, clear: [0.0; 2], room: None };
        let k = Intrinsics::from_normalized(0.8, 1.0, 0.5, 0.5, 96, 64);
        let world_from_cam = Pose::looking([0.0; 3], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]);
        let v = render::render(&layout, Look::Clear, false, 0.0, &world_from_cam, &k, 0, Texture::Rich);
        let cam_from_world = world_from_cam.inverse();
        // The sphere point along the ray to the centre (nearest to the camera).
        let cn = crate::geometry::pose::normalize(c);
        let p_world = crate::geometry::pose::sub(c, cn);
        let p_cam = cam_from_world.apply(p_world);
        let uv = k.project(p_cam).unwrap();
        let (u, vv) = (uv[0].round() as u32, uv[1].round() as u32);
        let d = v.depth.get(u, vv) as f64;
        // Sub-pixel rounding moves along a sphere whose surface is locally flat: tolerance 1 cm.
        assert!((d - p_cam[2]).abs() < 0.01, "depth {d} vs z {}", p_cam[2]);
        // Every back-projected pixel lies on the sphere.
        for vv in 0..64 {
            for u in 0..96 {
                let z = v.depth.get(u, vv) as f64;
                if z > 0.0 {
                    let q = world_from_cam.apply(k.backproject(u as f64, vv as f64, z));
                    let r = crate::geometry::pose::sub(q, c);
                    let dist = crate::geometry::pose::dot(r, r).sqrt();
                    assert!((dist - 1.0).abs() < 1e-4, "pixel ({u},{vv}) at {dist}");
                }
            }
        }
    }

    fn mean_abs_masked(a: &Tensor, b: &Tensor, mask: &Tensor) -> f64 {
        let m = mask.to_kind(Kind::Float);
        ((a - b).abs().mean_dim(1, true, Kind::Float) * &m).sum(Kind::Float).double_value(&[])
            / m.sum(Kind::Float).double_value(&[]).max(1.0)
    }

    fn img(f: &crate::data::Frame) -> Tensor {
        // Back to 0..255 units for readable errors.
        (frame_tensor(f, Device::Cpu) * crate::data::tensor::STD + crate::data::tensor::MEAN).unsqueeze(0) * 255.0
    }

    #[test]
    fn warping_the_right_image_by_gt_disparity_reconstructs_the_left() {
        for name in ["residential", "office"] {
            let seq = Sequence::new(Domain::parse(name).unwrap(), 11, 10);
            let s = seq.stereo(4, 128, 96);
            let (w, h) = (128i64, 96i64);
            let depth = s.depth_left.as_ref().unwrap();
            let z = Tensor::from_slice(&depth.data).view([1, 1, h, w]);
            let valid = z.gt(0.0);
            let disp_px = (z.clamp_min(1e-3).reciprocal() * (s.k.fx * s.baseline)) * valid.to_kind(Kind::Float);
            let u = Tensor::arange(w, (Kind::Float, Device::Cpu)).view([1, 1, w]).expand([1, h, w], false);
            let v = Tensor::arange(h, (Kind::Float, Device::Cpu)).view([1, h, 1]).expand([1, h, w], false);
            let ur = &u - disp_px.squeeze_dim(1);
            let pix = Tensor::stack(&[ur.shallow_clone(), v.shallow_clone()], 3);
            let (l, r) = (img(&s.left), img(&s.right));
            let recon = sample_at_pixels(&r, &pix);
            let inside = ur.ge(0.0).unsqueeze(1).logical_and(&valid);
            let e_gt = mean_abs_masked(&recon, &l, &inside);
            let e_zero = mean_abs_masked(&r, &l, &inside);
            assert!(e_gt < 0.4 * e_zero, "{name}: GT-disparity error {e_gt:.2} vs zero-disparity {e_zero:.2}");
            // The library's right-from-left warp with the right camera's GT agrees as well.
            let zr = Tensor::from_slice(&s.depth_right.as_ref().unwrap().data).view([1, 1, h, w]);
            let vr = zr.gt(0.0);
            let dfrac = zr.clamp_min(1e-3).reciprocal() * (s.k.fx * s.baseline / w as f64) * vr.to_kind(Kind::Float);
            let rec_r = crate::geometry::warp::reconstruct_right_from_left(&l, &dfrac);
            let inside_r = (u.unsqueeze(1) + &dfrac * w as f64).lt((w - 1) as f64).logical_and(&vr);
            let e_r = mean_abs_masked(&rec_r, &r, &inside_r);
            let e_r0 = mean_abs_masked(&l, &r, &inside_r);
            assert!(e_r < 0.4 * e_r0, "{name}: right-from-left {e_r:.2} vs {e_r0:.2}");
        }
    }

    #[test]
    fn camera_shake_rotates_about_the_optical_centre_within_its_amplitude() {
        let a = 0.1;
        for name in ["city", "rooms"] {
            let steady = Sequence::new(Domain::parse(name).unwrap(), 4, 40);
            let shaken = steady.clone().with_shake(a);
            let mut largest: f64 = 0.0;
            for i in 0..40 {
                let (p, q) = (steady.world_from_left(i), shaken.world_from_left(i));
                // The same camera centre; the orientations differ by three rotations of at most
                // `a` each, so (triangle inequality on rotation angles) by at most 3·a.
                assert!((0..3).all(|k| (p.t[k] - q.t[k]).abs() < 1e-12), "{name} frame {i}: the centre moved");
                let d = p.inverse().compose(&q).rotation_angle();
                assert!(d <= 3.0 * a + 1e-9, "{name} frame {i}: {d} rad");
                largest = largest.max(d);
            }
            assert!(largest > 0.5 * a, "{name}: the shake never exceeded {largest} rad");
            assert_eq!(Sequence::new(Domain::parse(name).unwrap(), 4, 40).with_shake(0.0).world_from_left(7), steady.world_from_left(7));
        }
    }

    /// `f(i)` for every pair of consecutive frames (i, i + 1) of `seq`, sorted.
    fn sorted_per_frame(seq: &Sequence, f: impl Fn(usize) -> f64) -> Vec<f64> {
        let mut r: Vec<f64> = (0..seq.frames - 1).map(f).collect();
        r.sort_by(f64::total_cmp);
        r
    }

    /// Rotation angles (radians) between consecutive frames of `seq`, sorted.
    fn frame_to_frame_rotations(seq: &Sequence) -> Vec<f64> {
        sorted_per_frame(seq, |i| seq.t_from_t1(i).rotation_angle())
    }

    /// |change| of `angle` (radians) between consecutive frames of `seq`, sorted.
    fn per_frame_change(seq: &Sequence, angle: fn(&Pose) -> f64) -> Vec<f64> {
        sorted_per_frame(seq, |i| (angle(&seq.world_from_left(i + 1)) - angle(&seq.world_from_left(i))).abs())
    }

    /// Elevation of a camera's optical axis above the horizon (world y is up), radians.
    fn elevation(p: &Pose) -> f64 {
        p.rotate([0.0, 0.0, 1.0])[1].asin()
    }

    /// Roll of a camera: the elevation of its x axis (world y is up), radians.
    fn roll(p: &Pose) -> f64 {
        p.rotate([1.0, 0.0, 0.0])[1].asin()
    }

    #[test]
    fn rich_motion_changes_lanes_on_the_road_and_rotates_more_than_steady_motion() {
        let frames = 300;
        for kind in SceneKind::ALL.iter().copied() {
            let domain = Domain { kind, look: Look::Clear };
            let steady = Sequence::new(domain, 5, frames);
            let rich = steady.clone().with_motion(Motion::Rich);
            // Only the motion changes: the same camera rig and scene.
            assert_eq!(steady.layout.road_half, rich.layout.road_half);
            let p90 = |v: &[f64]| v[v.len() * 9 / 10];
            if kind.indoor() {
                // Indoors the steady walk already pans (0.1 rad a frame at its 90th percentile):
                // the rich motion adds tilt (the forward axis's elevation moves at up to 0.05 +
                // 0.066 rad/s instead of 0.05) and roll (0.064 rad/s instead of 0.024).
                let (ts, tr) = (per_frame_change(&steady, elevation), per_frame_change(&rich, elevation));
                assert!(p90(&tr) >= 1.5 * p90(&ts), "{kind:?}: tilt per frame p90 {} rich vs {} steady", p90(&tr), p90(&ts));
                let (ls, lr) = (per_frame_change(&steady, roll), per_frame_change(&rich, roll));
                assert!(p90(&lr) >= 2.0 * p90(&ls), "{kind:?}: roll per frame p90 {} rich vs {} steady", p90(&lr), p90(&ls));
                // The walk is the steady one: the same camera centres.
                for i in [0, 77, frames - 1] {
                    let (a, b) = (steady.world_from_left(i).t, rich.world_from_left(i).t);
                    assert!((0..3).all(|k| (a[k] - b[k]).abs() < 1e-12), "{kind:?} frame {i}: the walk changed");
                }
                continue;
            }
            // Outdoors the steady camera barely rotates; the rich one at least doubles the 90th
            // percentile of its frame-to-frame rotation.
            let (rs, rr) = (frame_to_frame_rotations(&steady), frame_to_frame_rotations(&rich));
            assert!(p90(&rr) >= 2.0 * p90(&rs), "{kind:?}: rotation per frame p90 {} rich vs {} steady", p90(&rr), p90(&rs));
            // Outdoors the camera stays on the road, 1.95 m clear of every car's centre line and
            // 0.7 m of every pedestrian's (the lanes and walks of layouts.rs), looks within
            // 0.3 + 0.03 rad of the road's direction (+z) and changes lanes where the road has
            // room: the lateral range covers 1.5× the swing's amplitude
            // min(1.75, half the clear band, 0.5·speed) metres.
            let road = rich.layout.road_half;
            let xs: Vec<f64> = (0..frames).map(|i| rich.world_from_left(i).t[0]).collect();
            assert!(xs.iter().all(|x| x.abs() <= road - 1.2 + 1e-9), "{kind:?}: off the road (half width {road})");
            let (cars, people): (&[f64], &[f64]) = match kind {
                SceneKind::City => (&[road - 1.2, -road + 1.2, -0.4 * road - 0.3, -0.4 * road + 0.3], &[]),
                SceneKind::Residential => (&[road - 1.1, -road + 1.1, -0.5 * road], &[]),
                SceneKind::Highway => (&[1.0], &[]),
                _ => (&[], &[1.2, -1.2]),
            };
            for x in &xs {
                assert!(cars.iter().all(|c| (x - c).abs() >= 1.95 - 1e-9), "{kind:?}: x {x} within 1.95 m of a car lane {cars:?}");
                assert!(people.iter().all(|c| (x - c).abs() >= 0.7 - 1e-9), "{kind:?}: x {x} within 0.7 m of a walk {people:?}");
            }
            // Highway lanes beyond x = 1 and the city's kerb side are clear of traffic.
            if kind == SceneKind::Highway {
                assert!(xs.iter().all(|x| *x >= 2.95 - 1e-9));
            }
            let span = xs.iter().copied().fold(f64::MIN, f64::max) - xs.iter().copied().fold(f64::MAX, f64::min);
            let [lo, hi] = rich.layout.clear;
            let a = 1.75f64.min(0.5 * (hi - lo)).min(0.5 * rich.rig.speed);
            assert!(span >= 1.5 * a, "{kind:?}: lateral span {span} m for a swing of {a} m");
            if matches!(kind, SceneKind::City | SceneKind::Highway) {
                assert!(a >= 1.0, "{kind:?}: a lane change needs room, swing {a} m");
            }
            for i in 0..frames {
                let z = rich.world_from_left(i).rotate([0.0, 0.0, 1.0]);
                let heading = z[0].atan2(z[2]);
                assert!(heading.abs() <= 0.33 + 1e-9, "{kind:?} frame {i}: heading {heading} rad");
            }
        }
    }

    #[test]
    fn warping_frame_t1_into_t_with_gt_depth_and_pose_reconstructs_t() {
        // Highway and campus are left out: fast lane markings without anti-aliasing, many moving
        // objects and smooth grass make their no-motion error small (ratio ~0.5–0.8 there).
        // The later passes shake the camera (data.camera_shake) or move it with the rich motion
        // (data.motion): the rendered pair and its ground-truth pose must still agree.
        // The last passes rectify the pair (data.indoor_pairs): frame t+1 rendered with frame
        // t's orientation, so its pose must be a pure translation by the camera centres' offset.
        let (steady, rich) = (Motion::Steady, Motion::Rich);
        for (name, shake, motion, rectified) in [
            ("rooms", 0.0, steady, false),
            ("office", 0.0, steady, false),
            ("residential", 0.0, steady, false),
            ("city", 0.0, steady, false),
            ("rooms", 0.1, steady, false),
            ("city", 0.1, steady, false),
            ("rooms", 0.0, rich, false),
            ("residential", 0.0, rich, false),
            ("city", 0.0, rich, false),
            ("rooms", 0.0, steady, true),
            ("office", 0.0, rich, true),
        ] {
            let seq =
                Sequence::new(Domain::parse(name).unwrap(), 3, 12).with_shake(shake).with_motion(motion).with_rectified_pairs(rectified);
            let s = seq.video(5, 128, 96);
            if rectified {
                let p = s.t_from_t1.unwrap();
                assert!(p.rotation_angle() < 1e-9, "{name}: rectified pair rotates by {}", p.rotation_angle());
                // t_from_t1's translation = R_tᵀ·(c_t1 − c_t), the centres' offset in frame t.
                let (a, b) = (seq.world_from_left(5), seq.world_from_left(6));
                let want = a.inverse().rotate(crate::geometry::pose::sub(b.t, a.t));
                for (g, w) in p.t.iter().zip(want) {
                    assert!((g - w).abs() < 1e-9, "{name}: translation {:?} vs {want:?}", p.t);
                }
                let unrectified = Sequence::new(Domain::parse(name).unwrap(), 3, 12).with_motion(motion).video(5, 128, 96);
                assert!(unrectified.t_from_t1.unwrap().rotation_angle() > 0.01, "{name}: the walk itself rotates");
            }
            let (w, h) = (128i64, 96i64);
            let z = Tensor::from_slice(&s.depth_t.as_ref().unwrap().data).view([1, 1, h, w]).to_kind(Kind::Double);
            let valid = z.gt(0.0);
            let t1_from_t = s.t_from_t1.unwrap().inverse();
            let (uv, _) =
                project_to_reference(&z.clamp_min(1e-3), &k_tensor(&s.k.unwrap(), Kind::Double), &pose_tensor(&t1_from_t, Kind::Double));
            let (a, b) = (img(&s.t), img(&s.t1));
            let recon = sample_at_pixels(&b.to_kind(Kind::Double), &uv).to_kind(Kind::Float);
            let (uu, vv) = (uv.select(3, 0), uv.select(3, 1));
            let inside = crate::geometry::warp::inside_image(&uv, w, h, 0.0).logical_and(&valid);
            // Where the image moves by at least 2 px (elsewhere both warps agree trivially).
            let gu = Tensor::arange(w, (Kind::Double, Device::Cpu)).view([1, 1, w]);
            let gv = Tensor::arange(h, (Kind::Double, Device::Cpu)).view([1, h, 1]);
            let flow = ((&uu - gu).square() + (&vv - gv).square()).sqrt();
            let inside = inside.logical_and(&flow.ge(2.0).unsqueeze(1));
            let e_gt = mean_abs_masked(&recon, &a, &inside);
            let e_static = mean_abs_masked(&b, &a, &inside);
            assert!(e_gt < 0.5 * e_static, "{name}: GT warp {e_gt:.2} vs no motion {e_static:.2}");
        }
    }

    #[test]
    fn every_domain_renders_with_valid_depth_and_texture() {
        for name in all_domain_names().iter().step_by(5) {
            let d = Domain::parse(name).unwrap();
            let v = Sequence::new(d, 1, 4).render(1, 0, 64, 32);
            let valid = v.depth.data.iter().filter(|&&x| x > 0.0).count();
            assert!(valid > 64 * 32 / 3, "{name}: only {valid} valid depth pixels");
            let mean = v.rgb.data.iter().map(|&x| x as f64).sum::<f64>() / v.rgb.data.len() as f64;
            let var = v.rgb.data.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / v.rgb.data.len() as f64;
            assert!(var.sqrt() > 3.0, "{name}: image has no contrast");
            if d.kind.indoor() {
                assert!(v.depth.data.iter().all(|&x| x > 0.0), "{name}: indoor scenes have no sky");
            }
        }
        assert!(Domain::parse("mars").is_err());
        assert!(Sequence::new(Domain::parse("city").unwrap(), 0, 10).moving_objects() > 0);
    }
}
