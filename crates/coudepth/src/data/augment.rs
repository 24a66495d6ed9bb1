//! Colour augmentation of the networks' input (monodepth2's): brightness, contrast, saturation
//! and hue jitter of a normalised image batch, one draw per sample, the same for every image of
//! that sample (both views of a stereo pair, both frames of a video pair). The loss still
//! compares the un-jittered images: only what the networks see changes.

use super::tensor::{MEAN, STD};
use crate::error::{Error, Result};
use crate::rng::SeededRng;
use tch::{Kind, Tensor};

/// ITU-R BT.601 luma weights of R, G, B: the grey level contrast and saturation pull towards
/// (torchvision's `rgb_to_grayscale`).
const LUMA: [f64; 3] = [0.299, 0.587, 0.114];

/// One sample's colour jitter. Factors multiply (1 = unchanged); `hue` is a shift of the HSV
/// hue in turns (0 = unchanged, ±0.5 = the opposite colour). Applied in the order brightness,
/// contrast, saturation, hue (torchvision draws a random order; a fixed one keeps a draw a
/// plain value), each clamped to [0, 1] as torchvision does.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ColourJitter {
    /// Brightness factor: `x·b`.
    pub brightness: f64,
    /// Contrast factor: `c·x + (1 − c)·m`, m the image's mean grey level.
    pub contrast: f64,
    /// Saturation factor: `s·x + (1 − s)·g`, g the pixel's grey level.
    pub saturation: f64,
    /// Hue shift, turns.
    pub hue: f64,
}

impl ColourJitter {
    /// No change.
    pub const IDENTITY: ColourJitter = ColourJitter { brightness: 1.0, contrast: 1.0, saturation: 1.0, hue: 0.0 };

    /// monodepth2's draw: brightness, contrast and saturation factors uniform in [0.8, 1.2),
    /// hue shift uniform in [−0.1, 0.1) turns (four draws from `rng`, in that order).
    pub fn draw(rng: &mut SeededRng) -> ColourJitter {
        ColourJitter {
            brightness: rng.range(0.8, 1.2),
            contrast: rng.range(0.8, 1.2),
            saturation: rng.range(0.8, 1.2),
            hue: rng.range(-0.1, 0.1),
        }
    }

    /// This jitter on `rgb`, an N×3×H×W float batch of colours in [0, 1] (every image of the
    /// batch jittered alike); N×3×H×W in [0, 1].
    fn apply_unit(&self, rgb: &Tensor) -> Tensor {
        let grey = |x: &Tensor| (x.narrow(1, 0, 1) * LUMA[0] + x.narrow(1, 1, 1) * LUMA[1] + x.narrow(1, 2, 1) * LUMA[2]).clamp(0.0, 1.0);
        let x = (rgb * self.brightness).clamp(0.0, 1.0);
        // Contrast: towards the mean grey level of each image.
        let m = grey(&x).mean_dim(&[1i64, 2, 3][..], true, Kind::Float);
        let x = (&x * self.contrast + m * (1.0 - self.contrast)).clamp(0.0, 1.0);
        let g = grey(&x);
        let x = (&x * self.saturation + g * (1.0 - self.saturation)).clamp(0.0, 1.0);
        if self.hue == 0.0 { x } else { hue_shifted(&x, self.hue) }
    }
}

/// `rgb` (N×3×H×W in [0, 1]) with its HSV hue shifted by `turns`, value and saturation kept:
/// RGB → HSV (hexcone), `h + turns` modulo 1, back by `f(n) = V − V·S·max(0, min(k, 4 − k, 1))`,
/// `k = (n + 6h) mod 6`, R = f(5), G = f(3), B = f(1).
fn hue_shifted(rgb: &Tensor, turns: f64) -> Tensor {
    let (r, g, b) = (rgb.narrow(1, 0, 1), rgb.narrow(1, 1, 1), rgb.narrow(1, 2, 1));
    let v = rgb.amax(&[1i64][..], true);
    let min = rgb.amin(&[1i64][..], true);
    let delta = &v - &min;
    let safe = delta.clamp_min(1e-12);
    // Hue in sixths of a turn, by which channel is the largest (R first, as torchvision).
    let hr = ((&g - &b) / &safe).remainder(6.0);
    let hg = (&b - &r) / &safe + 2.0;
    let hb = (&r - &g) / &safe + 4.0;
    let h6 = hr.where_self(&r.eq_tensor(&v), &hg.where_self(&g.eq_tensor(&v), &hb));
    let h6 = h6.where_self(&delta.gt(0.0), &h6.zeros_like());
    let s = (&delta / v.clamp_min(1e-12)).where_self(&v.gt(0.0), &v.zeros_like());
    let h6 = (h6 + 6.0 * turns).remainder(6.0);
    let channel = |n: f64| {
        let k = (&h6 + n).remainder(6.0);
        let w = k.minimum(&(4.0 - &k)).clamp(0.0, 1.0);
        &v - &v * &s * w
    };
    Tensor::cat(&[channel(5.0), channel(3.0), channel(1.0)], 1)
}

/// `x` (N×3×H×W, normalised `(c − 0.45)/0.225` as [`super::tensor::batch`] gives it) with
/// `jitter[i]` applied to image i (`None`: left as it is), normalised again; no gradient.
/// `jitter` has one entry per image.
pub fn colour_jittered(x: &Tensor, jitter: &[Option<ColourJitter>]) -> Result<Tensor> {
    let n = x.size().first().copied().unwrap_or(0);
    if x.dim() != 4 || x.size()[1] != 3 || jitter.len() as i64 != n {
        return Err(Error::Shape {
            context: "data::augment::colour_jittered",
            message: format!("{} jitters for a batch of shape {:?} (N×3×H×W)", jitter.len(), x.size()),
        });
    }
    Ok(tch::no_grad(|| {
        let images: Vec<Tensor> = jitter
            .iter()
            .enumerate()
            .map(|(i, j)| {
                let xi = x.narrow(0, i as i64, 1);
                match j {
                    Some(j) => (j.apply_unit(&(&xi * STD + MEAN)) - MEAN) / STD,
                    None => xi.shallow_clone(),
                }
            })
            .collect();
        Tensor::cat(&images, 0)
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 1×3×1×P batch of the colours `px` (each RGB in [0, 1]), normalised.
    fn normalised(px: &[[f32; 3]]) -> Tensor {
        let p = px.len() as i64;
        let flat: Vec<f32> = (0..3).flat_map(|c| px.iter().map(move |q| q[c])).collect();
        (Tensor::from_slice(&flat).view([1, 3, 1, p]) - MEAN) / STD
    }

    /// The colours of a 1×3×1×P normalised batch.
    fn colours(x: &Tensor) -> Vec<[f64; 3]> {
        let u = (x * STD + MEAN).to_kind(Kind::Double);
        let p = u.size()[3];
        (0..p).map(|i| [0, 1, 2].map(|c| u.double_value(&[0, c, 0, i]))).collect()
    }

    fn close(a: &[[f64; 3]], b: &[[f64; 3]], tol: f64) -> bool {
        a.len() == b.len() && a.iter().zip(b).all(|(p, q)| p.iter().zip(q).all(|(u, v)| (u - v).abs() < tol))
    }

    fn one(j: ColourJitter) -> [Option<ColourJitter>; 1] {
        [Some(j)]
    }

    #[test]
    fn brightness_scales_and_clamps() {
        let x = normalised(&[[0.5, 0.25, 0.9]]);
        let j = ColourJitter { brightness: 1.2, ..ColourJitter::IDENTITY };
        let y = colours(&colour_jittered(&x, &one(j)).unwrap());
        assert!(close(&y, &[[0.6, 0.3, 1.0]], 1e-6), "{y:?}");
    }

    #[test]
    fn contrast_pulls_towards_the_mean_grey_level() {
        // Two grey pixels 0.2 and 0.6: mean grey 0.4; contrast 0.5 → 0.3 and 0.5.
        let x = normalised(&[[0.2, 0.2, 0.2], [0.6, 0.6, 0.6]]);
        let j = ColourJitter { contrast: 0.5, ..ColourJitter::IDENTITY };
        let y = colours(&colour_jittered(&x, &one(j)).unwrap());
        assert!(close(&y, &[[0.3, 0.3, 0.3], [0.5, 0.5, 0.5]], 1e-6), "{y:?}");
    }

    #[test]
    fn zero_saturation_is_the_grey_level_and_one_is_the_colour() {
        // (1, 0, 0): grey 0.299; (0.2, 0.4, 0.8): 0.0598 + 0.2348 + 0.0912 = 0.3858.
        let x = normalised(&[[1.0, 0.0, 0.0], [0.2, 0.4, 0.8]]);
        let grey = colours(&colour_jittered(&x, &one(ColourJitter { saturation: 0.0, ..ColourJitter::IDENTITY })).unwrap());
        assert!(close(&grey, &[[0.299; 3], [0.3858; 3]], 1e-6), "{grey:?}");
        let same = colours(&colour_jittered(&x, &one(ColourJitter::IDENTITY)).unwrap());
        assert!(close(&same, &colours(&x), 1e-6), "{same:?}");
    }

    #[test]
    fn a_hue_shift_turns_the_colour_wheel() {
        // A third of a turn: red → green, green → blue, blue → red. Half a turn on
        // (0.2, 0.4, 0.8) (hue 220°, V 0.8, S 0.75) gives hue 40°: R = V = 0.8, B = min = 0.2,
        // G = 0.2 + 0.6·40/60 = 0.6. Greys have no hue and stay.
        let x = normalised(&[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.3, 0.3, 0.3]]);
        let third = colours(&colour_jittered(&x, &one(ColourJitter { hue: 1.0 / 3.0, ..ColourJitter::IDENTITY })).unwrap());
        assert!(close(&third, &[[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.3, 0.3, 0.3]], 1e-5), "{third:?}");
        let y = normalised(&[[0.2, 0.4, 0.8]]);
        let half = colours(&colour_jittered(&y, &one(ColourJitter { hue: 0.5, ..ColourJitter::IDENTITY })).unwrap());
        assert!(close(&half, &[[0.8, 0.6, 0.2]], 1e-5), "{half:?}");
        // A whole turn, and a shift there and back, leave every colour where it was.
        let px: Vec<[f32; 3]> = (0..50).map(|i| [(i % 7) as f32 / 6.0, (i % 5) as f32 / 4.0, (i % 3) as f32 / 2.0]).collect();
        let z = normalised(&px);
        let turn = colour_jittered(&z, &one(ColourJitter { hue: 1.0, ..ColourJitter::IDENTITY })).unwrap();
        assert!(close(&colours(&turn), &colours(&z), 1e-5));
        let there = colour_jittered(&z, &one(ColourJitter { hue: 0.1, ..ColourJitter::IDENTITY })).unwrap();
        let back = colour_jittered(&there, &one(ColourJitter { hue: -0.1, ..ColourJitter::IDENTITY })).unwrap();
        assert!(close(&colours(&back), &colours(&z), 1e-4));
    }

    #[test]
    fn each_image_gets_its_own_jitter_and_none_leaves_it() {
        let a = normalised(&[[0.5, 0.25, 0.1]]);
        let x = Tensor::cat(&[&a, &a], 0);
        let j = ColourJitter { brightness: 1.2, ..ColourJitter::IDENTITY };
        let y = colour_jittered(&x, &[None, Some(j)]).unwrap();
        assert!(close(&colours(&y.narrow(0, 0, 1)), &[[0.5, 0.25, 0.1]], 1e-6));
        assert!(close(&colours(&y.narrow(0, 1, 1)), &[[0.6, 0.3, 0.12]], 1e-6));
        assert!(colour_jittered(&x, &[None]).is_err(), "one jitter per image");
    }

    #[test]
    fn draws_stay_in_monodepth2s_ranges_and_follow_the_generator() {
        let mut rng = SeededRng::new(3);
        let draws: Vec<ColourJitter> = (0..200).map(|_| ColourJitter::draw(&mut rng)).collect();
        for d in &draws {
            for f in [d.brightness, d.contrast, d.saturation] {
                assert!((0.8..1.2).contains(&f), "{d:?}");
            }
            assert!((-0.1..0.1).contains(&d.hue), "{d:?}");
        }
        assert!(draws.iter().any(|d| d.hue < -0.05) && draws.iter().any(|d| d.hue > 0.05));
        assert_eq!(ColourJitter::draw(&mut SeededRng::new(3)), draws[0]);
    }
}
