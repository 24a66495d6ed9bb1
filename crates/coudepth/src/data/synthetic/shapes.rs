//! Analytic primitives and their ray intersections (planes, spheres, cylinders, boxes, rooms),
//! and scene objects: a shape, its material, a constant velocity.
//!
//! World frame of the synthetic scenes: x right, y up, z forward (the road runs along +z);
//! metres. Moving objects translate with a constant velocity (m/s).

use super::texture::Material;
use crate::geometry::pose::{add, dot, scale, sub};

/// A geometric primitive in its rest position.
#[derive(Clone, Copy, Debug)]
pub enum Shape {
    /// Infinite plane through `p` with unit normal `n`; texture axes `u`, `v` (unit, in-plane).
    Plane {
        /// A point on the plane.
        p: [f64; 3],
        /// Unit normal.
        n: [f64; 3],
        /// First texture axis.
        u: [f64; 3],
        /// Second texture axis.
        v: [f64; 3],
    },
    /// Box rotated by `yaw` (radians) about the vertical axis.
    Cuboid {
        /// Centre.
        c: [f64; 3],
        /// Half extents along the box's own x, y, z.
        h: [f64; 3],
        /// Rotation about +y.
        yaw: f64,
    },
    /// The inside of an axis-aligned box (a room seen from within).
    Room {
        /// Centre.
        c: [f64; 3],
        /// Half extents.
        h: [f64; 3],
    },
    /// Vertical cylinder standing on `base` (centre of the bottom disc).
    Cylinder {
        /// Bottom centre.
        base: [f64; 3],
        /// Radius.
        r: f64,
        /// Height.
        height: f64,
    },
    /// Sphere.
    Sphere {
        /// Centre.
        c: [f64; 3],
        /// Radius.
        r: f64,
    },
}

/// A ray hit: distance parameter, world normal, texture coordinates (metres).
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    /// Ray parameter (with the renderer's rays, this is the z-depth in metres).
    pub t: f64,
    /// Unit surface normal (world).
    pub n: [f64; 3],
    /// Texture coordinate u (metres).
    pub u: f64,
    /// Texture coordinate v (metres).
    pub v: f64,
}

const EPS: f64 = 1e-6;

fn rot_y(v: [f64; 3], yaw: f64) -> [f64; 3] {
    let (s, c) = yaw.sin_cos();
    [c * v[0] + s * v[2], v[1], -s * v[0] + c * v[2]]
}

fn box_uv(local: [f64; 3], axis: usize) -> (f64, f64) {
    match axis {
        0 => (local[2], local[1]),
        1 => (local[0], local[2]),
        _ => (local[0], local[1]),
    }
}

impl Shape {
    /// Nearest intersection with `t > t_min` of the ray `o + t·d` (d need not be unit).
    pub fn intersect(&self, o: [f64; 3], d: [f64; 3], t_min: f64) -> Option<Hit> {
        match *self {
            Shape::Plane { p, n, u, v } => {
                let den = dot(n, d);
                if den.abs() < EPS {
                    return None;
                }
                let t = dot(sub(p, o), n) / den;
                if t <= t_min {
                    return None;
                }
                let x = sub(add(o, scale(d, t)), p);
                Some(Hit { t, n, u: dot(x, u), v: dot(x, v) })
            }
            Shape::Cuboid { c, h, yaw } => {
                let lo = rot_y(sub(o, c), -yaw);
                let ld = rot_y(d, -yaw);
                let (mut tn, mut tf) = (f64::NEG_INFINITY, f64::INFINITY);
                let mut axis_n = 0;
                let mut axis_f = 0;
                for a in 0..3 {
                    if ld[a].abs() < EPS {
                        if lo[a].abs() > h[a] {
                            return None;
                        }
                        continue;
                    }
                    let t1 = (-h[a] - lo[a]) / ld[a];
                    let t2 = (h[a] - lo[a]) / ld[a];
                    let (a1, a2) = if t1 < t2 { (t1, t2) } else { (t2, t1) };
                    if a1 > tn {
                        tn = a1;
                        axis_n = a;
                    }
                    if a2 < tf {
                        tf = a2;
                        axis_f = a;
                    }
                }
                if tn > tf {
                    return None;
                }
                let (t, axis) = if tn > t_min {
                    (tn, axis_n)
                } else if tf > t_min {
                    (tf, axis_f)
                } else {
                    return None;
                };
                let lp = add(lo, scale(ld, t));
                let mut ln = [0.0; 3];
                ln[axis] = lp[axis].signum();
                let (u, v) = box_uv(add(lp, h), axis);
                Some(Hit { t, n: rot_y(ln, yaw), u, v })
            }
            Shape::Room { c, h } => {
                let lo = sub(o, c);
                let mut tf = f64::INFINITY;
                let mut axis = 0;
                for a in 0..3 {
                    if d[a].abs() < EPS {
                        continue;
                    }
                    let t = ((if d[a] > 0.0 { h[a] } else { -h[a] }) - lo[a]) / d[a];
                    if t < tf {
                        tf = t;
                        axis = a;
                    }
                }
                if !tf.is_finite() || tf <= t_min {
                    return None;
                }
                let lp = add(lo, scale(d, tf));
                let mut n = [0.0; 3];
                n[axis] = -lp[axis].signum();
                let (u, v) = box_uv(add(lp, h), axis);
                Some(Hit { t: tf, n, u, v })
            }
            Shape::Cylinder { base, r, height } => {
                let ox = o[0] - base[0];
                let oz = o[2] - base[2];
                let a = d[0] * d[0] + d[2] * d[2];
                let mut best: Option<Hit> = None;
                if a > EPS * EPS {
                    let b = 2.0 * (ox * d[0] + oz * d[2]);
                    let cc = ox * ox + oz * oz - r * r;
                    let disc = b * b - 4.0 * a * cc;
                    if disc >= 0.0 {
                        let sq = disc.sqrt();
                        for t in [(-b - sq) / (2.0 * a), (-b + sq) / (2.0 * a)] {
                            if t > t_min {
                                let y = o[1] + t * d[1] - base[1];
                                if (0.0..=height).contains(&y) {
                                    let px = ox + t * d[0];
                                    let pz = oz + t * d[2];
                                    let n = [px / r, 0.0, pz / r];
                                    best = Some(Hit { t, n, u: pz.atan2(px) * r, v: y });
                                    break;
                                }
                            }
                        }
                    }
                }
                // Top cap.
                if d[1].abs() > EPS {
                    let t = (base[1] + height - o[1]) / d[1];
                    if t > t_min && best.is_none_or(|b| t < b.t) {
                        let px = ox + t * d[0];
                        let pz = oz + t * d[2];
                        if px * px + pz * pz <= r * r {
                            best = Some(Hit { t, n: [0.0, 1.0, 0.0], u: px, v: pz });
                        }
                    }
                }
                best
            }
            Shape::Sphere { c, r } => {
                let oc = sub(o, c);
                let a = dot(d, d);
                let b = 2.0 * dot(oc, d);
                let cc = dot(oc, oc) - r * r;
                let disc = b * b - 4.0 * a * cc;
                if disc < 0.0 {
                    return None;
                }
                let sq = disc.sqrt();
                let t1 = (-b - sq) / (2.0 * a);
                let t2 = (-b + sq) / (2.0 * a);
                let t = if t1 > t_min {
                    t1
                } else if t2 > t_min {
                    t2
                } else {
                    return None;
                };
                let p = add(oc, scale(d, t));
                let n = scale(p, 1.0 / r);
                Some(Hit { t, n, u: n[2].atan2(n[0]) * r, v: n[1].clamp(-1.0, 1.0).asin() * r })
            }
        }
    }

    /// World-space axis-aligned bounds (min, max); infinite for planes and rooms.
    pub fn bounds(&self) -> Option<([f64; 3], [f64; 3])> {
        match *self {
            Shape::Plane { .. } | Shape::Room { .. } => None,
            Shape::Cuboid { c, h, yaw } => {
                let (s, co) = yaw.sin_cos();
                let ex = co.abs() * h[0] + s.abs() * h[2];
                let ez = s.abs() * h[0] + co.abs() * h[2];
                Some(([c[0] - ex, c[1] - h[1], c[2] - ez], [c[0] + ex, c[1] + h[1], c[2] + ez]))
            }
            Shape::Cylinder { base, r, height } => {
                Some(([base[0] - r, base[1], base[2] - r], [base[0] + r, base[1] + height, base[2] + r]))
            }
            Shape::Sphere { c, r } => Some(([c[0] - r, c[1] - r, c[2] - r], [c[0] + r, c[1] + r, c[2] + r])),
        }
    }
}

/// A scene object: a shape, its material, and a constant velocity (m/s; zero for static ones).
#[derive(Clone, Copy, Debug)]
pub struct Object {
    /// Geometry at time 0.
    pub shape: Shape,
    /// Surface material.
    pub material: Material,
    /// Velocity in world coordinates, m/s.
    pub velocity: [f64; 3],
}

impl Object {
    /// A static object.
    pub(super) fn fixed(shape: Shape, material: Material) -> Self {
        Object { shape, material, velocity: [0.0; 3] }
    }
    /// Whether the object moves.
    pub fn is_moving(&self) -> bool {
        self.velocity != [0.0; 3]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plane_hit_distance_is_exact() {
        // Ray straight down from y = 2 onto the ground plane y = 0.
        let p = Shape::Plane { p: [0.0; 3], n: [0.0, 1.0, 0.0], u: [1.0, 0.0, 0.0], v: [0.0, 0.0, 1.0] };
        let h = p.intersect([0.0, 2.0, 0.0], [0.0, -0.5, 0.0], 0.0).unwrap();
        assert!((h.t - 4.0).abs() < 1e-12);
    }

    #[test]
    fn sphere_cylinder_box_room_hits() {
        let s = Shape::Sphere { c: [0.0, 0.0, 5.0], r: 1.0 };
        assert!((s.intersect([0.0; 3], [0.0, 0.0, 1.0], 0.0).unwrap().t - 4.0).abs() < 1e-12);
        let c = Shape::Cylinder { base: [0.0, -1.0, 5.0], r: 0.5, height: 2.0 };
        assert!((c.intersect([0.0; 3], [0.0, 0.0, 1.0], 0.0).unwrap().t - 4.5).abs() < 1e-12);
        let b = Shape::Cuboid { c: [0.0, 0.0, 5.0], h: [1.0, 1.0, 1.0], yaw: 0.0 };
        let hb = b.intersect([0.0; 3], [0.0, 0.0, 1.0], 0.0).unwrap();
        assert!((hb.t - 4.0).abs() < 1e-12 && (hb.n[2] + 1.0).abs() < 1e-12);
        // A 45°-rotated unit cube presents its edge at distance 5 - sqrt(2).
        let r = Shape::Cuboid { c: [0.0, 0.0, 5.0], h: [1.0, 1.0, 1.0], yaw: std::f64::consts::FRAC_PI_4 };
        assert!((r.intersect([0.0; 3], [0.0, 0.0, 1.0], 0.0).unwrap().t - (5.0 - 2f64.sqrt())).abs() < 1e-9);
        let room = Shape::Room { c: [0.0; 3], h: [2.0, 2.0, 3.0] };
        let hr = room.intersect([0.0; 3], [0.0, 0.0, 1.0], 0.0).unwrap();
        assert!((hr.t - 3.0).abs() < 1e-12 && (hr.n[2] + 1.0).abs() < 1e-12);
    }
}
