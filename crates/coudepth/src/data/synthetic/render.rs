//! The ray caster: one ray per pixel through the pinhole, nearest hit, Lambertian shading with
//! domain lighting, fog, rain streaks and sensor noise. Depth is the exact z of the nearest hit.

use super::layouts::Layout;
use super::shapes::Object;
use crate::config::Texture;
use crate::data::sample::{DepthMap, Frame};
use crate::geometry::pose::{add, dot, normalize, scale, sub};
use crate::geometry::{Intrinsics, Pose};
use crate::rng::SeededRng;

/// Appearance variants applied on top of a scene (as virtual KITTI's variations).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Look {
    /// Sunny, clear sky.
    Clear,
    /// Diffuse light, grey sky.
    Overcast,
    /// Dense fog.
    Fog,
    /// Low warm sun.
    Dusk,
    /// Dark, lit by a camera-mounted lamp.
    Night,
    /// Overcast with rain streaks.
    Rain,
}

impl Look {
    /// All looks.
    pub const ALL: [Look; 6] = [Look::Clear, Look::Overcast, Look::Fog, Look::Dusk, Look::Night, Look::Rain];
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Look::Clear => "clear",
            Look::Overcast => "overcast",
            Look::Fog => "fog",
            Look::Dusk => "dusk",
            Look::Night => "night",
            Look::Rain => "rain",
        }
    }
}

struct Light {
    sun_dir: [f64; 3],
    sun: [f64; 3],
    ambient: [f64; 3],
    horizon: [f64; 3],
    zenith: [f64; 3],
    fog_density: f64,
    fog: [f64; 3],
    lamp: f64,
    noise: f64,
}

fn light_for(look: Look, indoor: bool) -> Light {
    let sun_dir = normalize([0.4, 0.8, 0.3]);
    let mut l = Light {
        sun_dir,
        sun: [1.0, 0.97, 0.9],
        ambient: [0.35, 0.38, 0.45],
        horizon: [0.75, 0.82, 0.92],
        zenith: [0.3, 0.5, 0.85],
        fog_density: 0.002,
        fog: [0.75, 0.8, 0.88],
        lamp: 0.0,
        noise: 1.5,
    };
    match look {
        Look::Clear => {}
        Look::Overcast | Look::Rain => {
            l.sun = [0.25, 0.25, 0.27];
            l.ambient = [0.65, 0.66, 0.7];
            l.horizon = [0.7, 0.7, 0.72];
            l.zenith = [0.55, 0.56, 0.6];
            l.fog = [0.65, 0.66, 0.7];
            l.fog_density = 0.006;
            l.noise = 2.0;
        }
        Look::Fog => {
            l.sun = [0.2, 0.2, 0.2];
            l.ambient = [0.6, 0.6, 0.62];
            l.horizon = [0.78, 0.78, 0.8];
            l.zenith = [0.75, 0.75, 0.78];
            l.fog = [0.78, 0.78, 0.8];
            l.fog_density = if indoor { 0.08 } else { 0.045 };
        }
        Look::Dusk => {
            l.sun_dir = normalize([-0.8, 0.15, 0.5]);
            l.sun = [1.0, 0.55, 0.25];
            l.ambient = [0.2, 0.17, 0.22];
            l.horizon = [0.95, 0.55, 0.3];
            l.zenith = [0.2, 0.2, 0.4];
            l.fog = [0.6, 0.4, 0.3];
            l.noise = 2.5;
        }
        Look::Night => {
            l.sun = [0.0; 3];
            l.ambient = [0.05, 0.05, 0.08];
            l.horizon = [0.05, 0.05, 0.1];
            l.zenith = [0.01, 0.01, 0.03];
            l.fog = [0.02, 0.02, 0.04];
            l.lamp = if indoor { 4.0 } else { 40.0 };
            l.noise = 4.0;
        }
    }
    if indoor && look != Look::Night {
        // Indoors: no sun, room lamp handled as a ceiling point light via `lamp`.
        l.sun = scale(l.sun, 0.3);
        l.lamp = 3.0;
    }
    l
}

/// One rendered view: image and exact z-depth (metres, 0 = sky).
#[derive(Clone, Debug)]
pub struct View {
    /// The image.
    pub rgb: Frame,
    /// The depth map.
    pub depth: DepthMap,
}

const TILE: u32 = 16;

fn tile_lists(objects: &[Object], time: f64, cam_from_world: &Pose, k: &Intrinsics) -> (u32, u32, Vec<Vec<u32>>) {
    let (w, h) = (k.width, k.height);
    let tx = w.div_ceil(TILE);
    let ty = h.div_ceil(TILE);
    let mut lists = vec![Vec::new(); (tx * ty) as usize];
    for (i, o) in objects.iter().enumerate() {
        let Some((lo, hi)) = o.shape.bounds() else {
            continue;
        };
        let off = scale(o.velocity, time);
        let (lo, hi) = (add(lo, off), add(hi, off));
        let mut umin = f64::INFINITY;
        let mut umax = f64::NEG_INFINITY;
        let mut vmin = f64::INFINITY;
        let mut vmax = f64::NEG_INFINITY;
        let mut behind = 0;
        let mut straddle = false;
        for c in 0..8 {
            let p =
                [if c & 1 == 0 { lo[0] } else { hi[0] }, if c & 2 == 0 { lo[1] } else { hi[1] }, if c & 4 == 0 { lo[2] } else { hi[2] }];
            let q = cam_from_world.apply(p);
            if q[2] < 0.05 {
                behind += 1;
                straddle = true;
                continue;
            }
            let u = k.fx * q[0] / q[2] + k.cx;
            let v = k.fy * q[1] / q[2] + k.cy;
            umin = umin.min(u);
            umax = umax.max(u);
            vmin = vmin.min(v);
            vmax = vmax.max(v);
        }
        if behind == 8 {
            continue;
        }
        let (x0, x1, y0, y1) = if straddle {
            (0, tx - 1, 0, ty - 1)
        } else {
            if umax < -1.0 || vmax < -1.0 || umin > w as f64 || vmin > h as f64 {
                continue;
            }
            let cl = |x: f64, n: u32| ((x.max(0.0) as u32) / TILE).min(n - 1);
            (cl(umin - 1.0, tx), cl(umax + 1.0, tx), cl(vmin - 1.0, ty), cl(vmax + 1.0, ty))
        };
        for yy in y0..=y1 {
            for xx in x0..=x1 {
                lists[(yy * tx + xx) as usize].push(i as u32);
            }
        }
    }
    (tx, ty, lists)
}

/// Renders `layout` at scene time `time` (seconds) from a camera with pose `world_from_cam`
/// and intrinsics `k` (pixels, for k.width × k.height). `noise_seed` selects this view's sensor
/// noise and rain streaks; `texture` the surfaces' style. Returns the image and the exact z-depth
/// (metres; 0 where the ray sees sky).
#[allow(clippy::too_many_arguments)]
pub fn render(
    layout: &Layout,
    look: Look,
    indoor: bool,
    time: f64,
    world_from_cam: &Pose,
    k: &Intrinsics,
    noise_seed: u64,
    texture: Texture,
) -> View {
    let (w, h) = (k.width, k.height);
    let cam_from_world = world_from_cam.inverse();
    let (tx, _ty, lists) = tile_lists(&layout.objects, time, &cam_from_world, k);
    let light = light_for(look, indoor);
    let eye = world_from_cam.t;
    let lamp_pos = match layout.room {
        Some(r) => [0.0, 2.0 * r[1] - 0.2, 0.0],
        None => eye,
    };
    let mut rgb = vec![0f64; (w * h * 3) as usize];
    let mut depth = vec![0f32; (w * h) as usize];
    let fxa = k.fx.abs();
    for v in 0..h {
        for u in 0..w {
            let dc = [(u as f64 - k.cx) / k.fx, (v as f64 - k.cy) / k.fy, 1.0];
            let d = world_from_cam.rotate(dc);
            let mut best_t = f64::INFINITY;
            let mut best: Option<(super::shapes::Hit, usize, bool)> = None;
            for (i, o) in layout.unbounded.iter().enumerate() {
                if let Some(hit) = o.shape.intersect(eye, d, 1e-4)
                    && hit.t < best_t
                {
                    best_t = hit.t;
                    best = Some((hit, i, true));
                }
            }
            let tile = (v / TILE) * tx + u / TILE;
            for &oi in &lists[tile as usize] {
                let o = &layout.objects[oi as usize];
                let origin = if o.is_moving() { sub(eye, scale(o.velocity, time)) } else { eye };
                if let Some(hit) = o.shape.intersect(origin, d, 1e-4)
                    && hit.t < best_t
                {
                    best_t = hit.t;
                    best = Some((hit, oi as usize, false));
                }
            }
            let dn = normalize(d);
            let dist_scale = dot(d, d).sqrt();
            let pix = ((v * w + u) * 3) as usize;
            let colour = match best {
                None => {
                    // Sky (or void): gradient and clouds; invalid depth.
                    let e = dn[1].max(0.0);
                    let mut c = [0.0; 3];
                    for ch in 0..3 {
                        c[ch] = light.horizon[ch] + (light.zenith[ch] - light.horizon[ch]) * e.sqrt();
                    }
                    if e > 0.02 {
                        let cl = super::texture::fbm(dn[0] / e, dn[2] / e, 1.5, 0.01, 77, 5);
                        let a = ((cl - 0.5) * 2.5).clamp(0.0, 1.0) * 0.6;
                        for ch in 0..3 {
                            c[ch] = c[ch] * (1.0 - a) + (light.horizon[ch] * 0.5 + 0.5) * a;
                        }
                    }
                    c
                }
                Some((hit, oi, unb)) => {
                    let o = if unb { &layout.unbounded[oi] } else { &layout.objects[oi] };
                    depth[(v * w + u) as usize] = hit.t as f32;
                    let mut n = hit.n;
                    if dot(n, dn) > 0.0 {
                        n = scale(n, -1.0);
                    }
                    let cos = dot(n, dn).abs().max(0.15);
                    // The pixel's footprint on the surface (metres): `rich` shrinks the
                    // grazing-angle stretch so that roads and walls seen obliquely keep texture.
                    let footprint = match texture {
                        Texture::Rich => hit.t / fxa / cos.sqrt(),
                        Texture::Flat => hit.t / fxa / cos,
                    };
                    let albedo = o.material.albedo(hit.u, hit.v, footprint, texture);
                    let p = add(eye, scale(d, hit.t));
                    let ndl = dot(n, light.sun_dir).max(0.0);
                    let mut lamp = 0.0;
                    if light.lamp > 0.0 {
                        let to = sub(lamp_pos, p);
                        let r2 = dot(to, to).max(0.01);
                        let ln = scale(to, 1.0 / r2.sqrt());
                        lamp = light.lamp * dot(n, ln).max(0.0) / (1.0 + r2);
                    }
                    let mut c = [0.0; 3];
                    for ch in 0..3 {
                        c[ch] = albedo[ch] * (light.ambient[ch] + light.sun[ch] * ndl + lamp * [1.0, 0.95, 0.85][ch]);
                    }
                    let dist = hit.t * dist_scale;
                    let f = (-light.fog_density * dist).exp();
                    for ch in 0..3 {
                        c[ch] = c[ch] * f + light.fog[ch] * (1.0 - f);
                    }
                    c
                }
            };
            rgb[pix] = colour[0];
            rgb[pix + 1] = colour[1];
            rgb[pix + 2] = colour[2];
        }
    }
    let mut rng = SeededRng::derive(noise_seed, 0x5E45);
    if look == Look::Rain {
        let n = (w * h / 300).max(4);
        let len = (h as f64 / 256.0 * 14.0).max(2.0);
        for _ in 0..n {
            let x0 = rng.range(0.0, w as f64);
            let y0 = rng.range(0.0, h as f64);
            let l = len * rng.range(0.5, 1.5);
            let steps = l.ceil() as usize;
            for s in 0..steps {
                let x = (x0 + s as f64 * 0.25) as u32;
                let y = (y0 + s as f64) as u32;
                if x < w && y < h {
                    let i = ((y * w + x) * 3) as usize;
                    for ch in 0..3 {
                        rgb[i + ch] = rgb[i + ch] * 0.6 + 0.85 * 0.4;
                    }
                }
            }
        }
    }
    let sigma = light.noise / 255.0;
    let mut data = Vec::with_capacity(rgb.len());
    for c in rgb {
        // Noise is added in display space.
        let s = c.clamp(0.0, 1.0).powf(1.0 / 2.2) + sigma * rng.normal();
        data.push((s.clamp(0.0, 1.0) * 255.0 + 0.5) as u8);
    }
    View { rgb: Frame { width: w, height: h, data }, depth: DepthMap { width: w, height: h, data: depth } }
}
