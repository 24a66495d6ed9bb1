//! Procedural textures evaluated in surface coordinates (metres), filtered by the pixel footprint
//! so that far surfaces do not alias.

use crate::config::Texture;

/// Integer hash to [0, 1).
fn hash3(x: i64, y: i64, s: u64) -> f64 {
    let mut h = (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ s.wrapping_mul(0x1656_67B1_9E37_79F9);
    h ^= h >> 31;
    h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h ^= h >> 29;
    h = h.wrapping_mul(0x94D0_49BB_1331_11EB);
    h ^= h >> 32;
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// Smooth value noise in [0, 1) at (x, y), lattice spacing 1.
pub fn value_noise(x: f64, y: f64, seed: u64) -> f64 {
    let (xf, yf) = (x.floor(), y.floor());
    let (ix, iy) = (xf as i64, yf as i64);
    let (fx, fy) = (x - xf, y - yf);
    let sx = fx * fx * (3.0 - 2.0 * fx);
    let sy = fy * fy * (3.0 - 2.0 * fy);
    let a = hash3(ix, iy, seed);
    let b = hash3(ix + 1, iy, seed);
    let c = hash3(ix, iy + 1, seed);
    let d = hash3(ix + 1, iy + 1, seed);
    let top = a + (b - a) * sx;
    let bot = c + (d - c) * sx;
    top + (bot - top) * sy
}

/// Fractal noise in [0, 1): octaves of value noise from wavelength `base` (metres) down to the
/// pixel footprint `footprint` (metres per pixel); octaves finer than two pixels are replaced by
/// their mean, which is what an area-averaging camera would see.
pub fn fbm(x: f64, y: f64, base: f64, footprint: f64, seed: u64, max_octaves: u32) -> f64 {
    let mut sum = 0.0;
    let mut norm = 0.0;
    let mut amp = 1.0;
    let mut wl = base;
    for o in 0..max_octaves {
        // Fade an octave out as its wavelength approaches two pixels.
        let w = ((wl / (2.0 * footprint.max(1e-9)) - 1.0) / 1.0).clamp(0.0, 1.0);
        if w == 0.0 {
            // This and every finer octave is below the pixel footprint: each contributes its
            // mean 0.5; add the remaining geometric series in closed form.
            let rem = amp * (1.0 - 0.55f64.powi((max_octaves - o) as i32)) / (1.0 - 0.55);
            sum += 0.5 * rem;
            norm += rem;
            break;
        }
        let n = value_noise(x / wl, y / wl, seed.wrapping_add(o as u64 * 7919));
        sum += amp * (w * n + (1.0 - w) * 0.5);
        norm += amp;
        amp *= 0.55;
        wl *= 0.5;
    }
    sum / norm
}

/// Smoothed square wave in [0, 1] with `period` (metres) and duty 0.5, filtered over `footprint`.
fn square(x: f64, period: f64, footprint: f64) -> f64 {
    let f = (x / period).rem_euclid(1.0);
    let w = (footprint / period).min(0.5);
    if w >= 0.25 {
        return 0.5;
    }
    // Distance to the nearest edge (edges at 0 and 0.5), in period units.
    let e = f.min((f - 0.5).abs()).min(1.0 - f);
    let soft = (e / w.max(1e-9)).min(1.0);
    let v = if f < 0.5 { 1.0 } else { 0.0 };
    0.5 + (v - 0.5) * soft
}

/// The kinds of procedural pattern a surface can carry.
#[derive(Clone, Copy, Debug)]
pub enum Pattern {
    /// Fractal noise with the given base wavelength (metres).
    Noise(f64),
    /// Stripes along u with the given period (metres).
    Stripes(f64),
    /// Checker with the given cell size (metres).
    Checker(f64),
    /// Running-bond bricks of the given size (metres) with mortar lines.
    Bricks(f64, f64),
    /// A grid of windows (cell size u, v, metres) on a facade.
    Windows(f64, f64),
    /// Asphalt road of half-width (metres) with lane markings, grass/pavement outside.
    Road(f64),
    /// Wood-like rings.
    Wood(f64),
}

/// A surface material: a pattern mixing two albedos, plus fine detail noise.
#[derive(Clone, Copy, Debug)]
pub struct Material {
    /// The pattern.
    pub pattern: Pattern,
    /// Albedo where the pattern is 0 (linear RGB, 0..1).
    pub a: [f64; 3],
    /// Albedo where the pattern is 1.
    pub b: [f64; 3],
    /// Strength of multiplicative fine detail (0..1).
    pub detail: f64,
    /// Seed of this material's noise.
    pub seed: u64,
}

fn mix(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
    [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t, a[2] + (b[2] - a[2]) * t]
}

impl Material {
    /// Albedo at surface coordinates (u, v) in metres, for a pixel footprint in metres, in the
    /// world's `texture` style (see [`Texture`]).
    pub fn albedo(&self, u: f64, v: f64, footprint: f64, texture: Texture) -> [f64; 3] {
        let fp = footprint;
        let s = self.seed;
        let t = match self.pattern {
            Pattern::Noise(base) => fbm(u, v, base, fp, s, 6),
            Pattern::Stripes(p) => 0.8 * square(u, p, fp) + 0.2 * fbm(u, v, p, fp, s, 3),
            Pattern::Checker(c) => {
                let a = square(u, 2.0 * c, fp);
                let b = square(v, 2.0 * c, fp);
                let x = a + b - 2.0 * a * b;
                0.85 * x + 0.15 * fbm(u, v, c, fp, s, 3)
            }
            Pattern::Bricks(bw, bh) => {
                let row = (v / bh).floor();
                let off = if (row as i64).rem_euclid(2) == 1 { 0.5 * bw } else { 0.0 };
                let uu = u + off;
                let fu = (uu / bw).rem_euclid(1.0) * bw;
                let fv = (v / bh).rem_euclid(1.0) * bh;
                let mortar = 0.012_f64.max(0.5 * fp);
                let edge = fu.min(bw - fu).min(fv).min(bh - fv);
                let m = if fp > 0.25 * bh {
                    0.3
                } else if edge < mortar {
                    0.0
                } else {
                    1.0
                };
                let brick_tone = hash3((uu / bw).floor() as i64, row as i64, s);
                m * (0.55 + 0.45 * brick_tone) * (0.8 + 0.2 * fbm(u, v, 0.05, fp, s, 2))
            }
            Pattern::Windows(cw, ch) => {
                let fu = (u / cw).rem_euclid(1.0);
                let fv = (v / ch).rem_euclid(1.0);
                let inside = fu > 0.2 && fu < 0.8 && fv > 0.25 && fv < 0.8;
                let id = hash3((u / cw).floor() as i64, (v / ch).floor() as i64, s);
                let win = if fp > 0.3 * cw {
                    0.35
                } else if inside {
                    0.1 + 0.3 * id
                } else {
                    1.0
                };
                win * (0.75 + 0.25 * fbm(u, v, 0.5, fp, s, 4))
            }
            Pattern::Road(half) => {
                // u = lateral position (metres), v = along the road.
                let lateral = u.abs();
                if lateral < half {
                    let asphalt = 0.3 + 0.2 * fbm(u, v, 0.4, fp, s, 6) + 0.3 * fbm(u, v, 4.0, fp, s ^ 0x77, 3);
                    // Centre line dashes and edge lines.
                    let dash = square(v, 6.0, fp);
                    let centre = if lateral < 0.08_f64.max(fp * 0.5) { dash } else { 0.0 };
                    let edge = if (lateral - (half - 0.3)).abs() < 0.08_f64.max(fp * 0.5) { 1.0 } else { 0.0 };
                    let line = centre.max(edge);
                    // Marked lanes are bright: encode as > 1 and let `b` be the lane colour.
                    let c = mix(mix(self.a, [0.05, 0.05, 0.05], 1.0 - asphalt), [0.9, 0.9, 0.85], line);
                    if texture == Texture::Rich {
                        // Patches, repairs and wear: asphalt is far from uniform at metre scale.
                        let st = (1.0 + 2.5 * (fbm(u, v, 1.5, fp, s ^ 0x5757, 7) - 0.5)).clamp(0.3, 1.7);
                        return [c[0] * st, c[1] * st, c[2] * st];
                    }
                    return c;
                }
                0.2 + 0.8 * fbm(u, v, 2.5, fp, s.wrapping_add(3), 7)
            }
            Pattern::Wood(p) => {
                let r = ((u * u + 0.3 * v * v).sqrt() / p + 2.0 * fbm(u, v, p * 4.0, fp, s, 3)).rem_euclid(1.0);
                0.5 + 0.5 * (std::f64::consts::TAU * r).sin()
            }
        };
        let base = mix(self.a, self.b, t.clamp(0.0, 1.0));
        let d = 1.0 - self.detail + self.detail * 2.0 * fbm(u * 1.7, v * 1.7, 0.08, fp, s ^ 0xA5A5, 4);
        // Large-scale stains and weathering (wavelengths of metres), so that surfaces keep
        // texture when seen from far away, as real ones do.
        let (stain, grain) = match texture {
            // Rich: strong stains, and a grain at decimetres (0.35 m down to 4 cm) — what a wall
            // or a car body shows from a few metres, where the stains are too coarse and
            // `detail` too fine to match on.
            Texture::Rich => (
                (1.0 + 3.5 * (fbm(u, v, 2.0, fp, s ^ 0x5757, 7) - 0.5)).clamp(0.15, 2.0),
                1.0 + 1.2 * (fbm(u, v, 0.35, fp, s ^ 0x3C3C, 4) - 0.5),
            ),
            Texture::Flat => (0.7 + 0.6 * fbm(u, v, 3.0, fp, s ^ 0x5757, 4), 1.0),
        };
        let k = d * stain * grain;
        [base[0] * k, base[1] * k, base[2] * k]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_deterministic_and_in_range() {
        for i in 0..200 {
            let x = i as f64 * 0.37;
            let n = value_noise(x, -x * 0.5, 9);
            assert!((0.0..1.0).contains(&n));
            assert_eq!(n, value_noise(x, -x * 0.5, 9));
        }
    }

    #[test]
    fn far_textures_are_filtered_towards_the_mean() {
        // With a footprint much larger than the pattern, a checker becomes uniform grey.
        let m = Material { pattern: Pattern::Checker(0.1), a: [0.0; 3], b: [1.0; 3], detail: 0.0, seed: 1 };
        let v1 = m.albedo(0.03, 0.03, 10.0, Texture::Flat)[0];
        let v2 = m.albedo(0.13, 0.03, 10.0, Texture::Flat)[0];
        assert!((v1 - v2).abs() < 0.1, "{v1} vs {v2}");
        // Close up the two cells differ strongly.
        let c1 = m.albedo(0.05, 0.05, 0.001, Texture::Flat)[0];
        let c2 = m.albedo(0.15, 0.05, 0.001, Texture::Flat)[0];
        assert!((c1 - c2).abs() > 0.5, "{c1} vs {c2}");
    }

    #[test]
    fn rich_texture_keeps_metre_scale_contrast_where_flat_is_near_uniform() {
        // A uniform material (a = b, no fine detail), seen from ~20 m at 96 px width (footprint
        // 0.3 m): only the large-scale stain varies. Flat stains stay within 0.7–1.3 of the
        // base (max/min ≤ 1.3/0.7 ≈ 1.86 by construction); rich ones (stains clamped to 0.15–2.0
        // times a decimetre grain of 0.4–1.6) must exceed ×3 over a 40 m patch. Asphalt, which under `flat` has no stain
        // at all, must vary at least 1.5× as much under `rich`.
        let spread = |m: &Material, t: Texture| {
            let vals: Vec<f64> = (0..400).map(|i| m.albedo((i % 20) as f64 * 2.0, (i / 20) as f64 * 2.0, 0.3, t)[1]).collect();
            let (lo, hi) = vals.iter().fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
            hi / lo
        };
        let wall = Material { pattern: Pattern::Noise(1.0), a: [0.5; 3], b: [0.5; 3], detail: 0.0, seed: 4 };
        assert!(spread(&wall, Texture::Flat) <= 1.3 / 0.7 + 1e-9, "flat wall {}", spread(&wall, Texture::Flat));
        assert!(spread(&wall, Texture::Rich) > 3.0, "rich wall {}", spread(&wall, Texture::Rich));
        // The road: u is lateral, keep inside the asphalt (half-width 40 m here).
        let road = Material { pattern: Pattern::Road(40.0), a: [0.3; 3], b: [0.3; 3], detail: 0.0, seed: 4 };
        let asphalt = |t: Texture| {
            let vals: Vec<f64> =
                (0..400).map(|i| road.albedo(1.0 + (i % 20) as f64 * 1.9, (i / 20) as f64 * 2.0 + 1.0, 0.3, t)[1]).collect();
            let (lo, hi) = vals.iter().fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
            hi / lo
        };
        assert!(asphalt(Texture::Rich) > 1.5 * asphalt(Texture::Flat), "rich {} flat {}", asphalt(Texture::Rich), asphalt(Texture::Flat));
    }
}
