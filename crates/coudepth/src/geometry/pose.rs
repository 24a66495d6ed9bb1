//! Rigid transforms `target_from_source` (rotation + translation, metres) and Euler angles.

use serde::{Deserialize, Serialize};

/// A rigid transform mapping points of a source frame into a target frame:
/// `p_target = r · p_source + t` (metres). Name variables holding one `target_from_source`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Row-major rotation matrix.
    pub r: [[f64; 3]; 3],
    /// Translation, metres.
    pub t: [f64; 3],
}

fn matmul3(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut c = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            c[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    c
}

impl Pose {
    /// The identity transform.
    pub fn identity() -> Self {
        Pose { r: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], t: [0.0; 3] }
    }

    /// Pure translation.
    pub fn translation(t: [f64; 3]) -> Self {
        Pose { t, ..Pose::identity() }
    }

    /// Rotation from Euler angles (radians) as `R = Rx(a0)·Ry(a1)·Rz(a2)`, plus translation.
    pub fn from_euler(angles: [f64; 3], t: [f64; 3]) -> Self {
        let (sa, ca) = angles[0].sin_cos();
        let (sb, cb) = angles[1].sin_cos();
        let (sc, cc) = angles[2].sin_cos();
        let rx = [[1.0, 0.0, 0.0], [0.0, ca, -sa], [0.0, sa, ca]];
        let ry = [[cb, 0.0, sb], [0.0, 1.0, 0.0], [-sb, 0.0, cb]];
        let rz = [[cc, -sc, 0.0], [sc, cc, 0.0], [0.0, 0.0, 1.0]];
        Pose { r: matmul3(&matmul3(&rx, &ry), &rz), t }
    }

    /// Euler angles (radians) with `R = Rx(a0)·Ry(a1)·Rz(a2)`; a1 in [-π/2, π/2].
    pub fn euler(&self) -> [f64; 3] {
        // For R = Rx·Ry·Rz: R[0][2] = sin(b), R[1][2] = -sin(a)cos(b), R[2][2] = cos(a)cos(b),
        // R[0][1] = -cos(b)sin(c), R[0][0] = cos(b)cos(c).
        let r = &self.r;
        let b = r[0][2].clamp(-1.0, 1.0).asin();
        let a = (-r[1][2]).atan2(r[2][2]);
        let c = (-r[0][1]).atan2(r[0][0]);
        [a, b, c]
    }

    /// Camera-to-world pose of a camera at `eye` looking along `forward`, with `down` giving the
    /// image's downward direction (approximately; it is orthogonalised). World coordinates are
    /// arbitrary; the result is `world_from_camera` for an OpenCV camera.
    pub fn looking(eye: [f64; 3], forward: [f64; 3], down: [f64; 3]) -> Self {
        let z = normalize(forward);
        let d = sub(down, scale(z, dot(down, z)));
        let y = normalize(d);
        let x = cross(y, z);
        Pose { r: [[x[0], y[0], z[0]], [x[1], y[1], z[1]], [x[2], y[2], z[2]]], t: eye }
    }

    /// Applies the transform to a point: `r·p + t`.
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let r = &self.r;
        [
            r[0][0] * p[0] + r[0][1] * p[1] + r[0][2] * p[2] + self.t[0],
            r[1][0] * p[0] + r[1][1] * p[1] + r[1][2] * p[2] + self.t[1],
            r[2][0] * p[0] + r[2][1] * p[1] + r[2][2] * p[2] + self.t[2],
        ]
    }

    /// Rotates a direction (no translation).
    pub fn rotate(&self, v: [f64; 3]) -> [f64; 3] {
        let r = &self.r;
        [
            r[0][0] * v[0] + r[0][1] * v[1] + r[0][2] * v[2],
            r[1][0] * v[0] + r[1][1] * v[1] + r[1][2] * v[2],
            r[2][0] * v[0] + r[2][1] * v[1] + r[2][2] * v[2],
        ]
    }

    /// Composition: `(a_from_b).then(b_from_c)` is `a_from_c`; i.e. `self · other`.
    pub fn compose(&self, other: &Pose) -> Pose {
        let r = matmul3(&self.r, &other.r);
        let t = self.apply(other.t);
        Pose { r, t }
    }

    /// The inverse transform (`source_from_target`).
    pub fn inverse(&self) -> Pose {
        let rt = [
            [self.r[0][0], self.r[1][0], self.r[2][0]],
            [self.r[0][1], self.r[1][1], self.r[2][1]],
            [self.r[0][2], self.r[1][2], self.r[2][2]],
        ];
        let p = Pose { r: rt, t: [0.0; 3] };
        let t = p.rotate(self.t);
        Pose { r: rt, t: [-t[0], -t[1], -t[2]] }
    }

    /// The same motion in the left–right mirrored world: with `S = diag(−1, 1, 1)` (x → −x in
    /// both frames, which is what mirroring the images does to camera coordinates), `S·R·S` and
    /// `S·t`. A point `p` mapped by `self` to `q` is, mirrored, mapped to `q` mirrored.
    pub fn mirrored(&self) -> Pose {
        let r = &self.r;
        Pose {
            r: [[r[0][0], -r[0][1], -r[0][2]], [-r[1][0], r[1][1], r[1][2]], [-r[2][0], r[2][1], r[2][2]]],
            t: [-self.t[0], self.t[1], self.t[2]],
        }
    }

    /// Row-major 4×4 matrix.
    pub fn matrix4(&self) -> [[f64; 4]; 4] {
        let r = &self.r;
        [
            [r[0][0], r[0][1], r[0][2], self.t[0]],
            [r[1][0], r[1][1], r[1][2], self.t[1]],
            [r[2][0], r[2][1], r[2][2], self.t[2]],
            [0.0, 0.0, 0.0, 1.0],
        ]
    }

    /// From the top 3×4 rows of a row-major matrix (12 numbers, KITTI odometry order).
    pub fn from_3x4(m: &[f64; 12]) -> Self {
        Pose { r: [[m[0], m[1], m[2]], [m[4], m[5], m[6]], [m[8], m[9], m[10]]], t: [m[3], m[7], m[11]] }
    }

    /// The top 3×4 rows as 12 numbers, row-major.
    pub fn to_3x4(&self) -> [f64; 12] {
        let r = &self.r;
        let t = &self.t;
        [r[0][0], r[0][1], r[0][2], t[0], r[1][0], r[1][1], r[1][2], t[1], r[2][0], r[2][1], r[2][2], t[2]]
    }

    /// From a translation and a unit quaternion (qx, qy, qz, qw).
    pub fn from_quaternion(t: [f64; 3], q: [f64; 4]) -> Self {
        let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt().max(1e-12);
        let (x, y, z, w) = (q[0] / n, q[1] / n, q[2] / n, q[3] / n);
        let r = [
            [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
            [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
            [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)],
        ];
        Pose { r, t }
    }

    /// Rotation angle (radians) of this transform.
    pub fn rotation_angle(&self) -> f64 {
        let tr = self.r[0][0] + self.r[1][1] + self.r[2][2];
        ((tr - 1.0) / 2.0).clamp(-1.0, 1.0).acos()
    }
}

/// Dot product.
pub fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
/// Cross product.
pub fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}
/// a − b.
pub fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
/// a + b.
pub fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
/// s·a.
pub fn scale(a: [f64; 3], s: f64) -> [f64; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}
/// a / |a| (a zero vector stays zero).
pub fn normalize(a: [f64; 3]) -> [f64; 3] {
    let n = dot(a, a).sqrt();
    if n > 0.0 { scale(a, 1.0 / n) } else { a }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-9
    }

    #[test]
    fn euler_matrix_euler_round_trip() {
        for angles in [[0.1, -0.2, 0.3], [-1.0, 0.5, 2.0], [0.0, 0.0, 0.0], [0.3, 1.2, -2.5]] {
            let p = Pose::from_euler(angles, [0.0; 3]);
            let e = p.euler();
            for i in 0..3 {
                assert!(close(e[i], angles[i]), "{angles:?} -> {e:?}");
            }
        }
    }

    #[test]
    fn euler_order_is_rx_ry_rz() {
        // Rz(90°) alone maps x to y; Rx(90°) maps y to z. Rx·Rz applied to x: Rz first gives y,
        // then Rx gives z.
        let p = Pose::from_euler([std::f64::consts::FRAC_PI_2, 0.0, std::f64::consts::FRAC_PI_2], [0.0; 3]);
        let v = p.rotate([1.0, 0.0, 0.0]);
        assert!(close(v[0], 0.0) && close(v[1], 0.0) && close(v[2], 1.0), "{v:?}");
    }

    #[test]
    fn inverse_and_compose() {
        let a = Pose::from_euler([0.2, -0.1, 0.4], [1.0, 2.0, -3.0]);
        let id = a.compose(&a.inverse());
        for i in 0..3 {
            for j in 0..3 {
                assert!(close(id.r[i][j], if i == j { 1.0 } else { 0.0 }));
            }
            assert!(close(id.t[i], 0.0));
        }
        let p = [0.5, -0.25, 4.0];
        let b = Pose::from_euler([-0.3, 0.2, 0.1], [0.0, 1.0, 0.0]);
        let ab = a.compose(&b).apply(p);
        let a_b = a.apply(b.apply(p));
        for i in 0..3 {
            assert!(close(ab[i], a_b[i]));
        }
    }

    #[test]
    fn the_mirrored_pose_maps_mirrored_points() {
        // Rotation of +30° about y (a left turn seen from above) with a translation.
        let p = Pose::from_euler([0.0, 30f64.to_radians(), 0.0], [1.0, 2.0, 3.0]);
        let m = p.mirrored();
        // Hand-computed: Ry(-30°) and t = (-1, 2, 3) — the mirrored world turns the other way.
        let expect = Pose::from_euler([0.0, -30f64.to_radians(), 0.0], [-1.0, 2.0, 3.0]);
        for i in 0..3 {
            for j in 0..3 {
                assert!(close(m.r[i][j], expect.r[i][j]), "r[{i}][{j}] {} vs {}", m.r[i][j], expect.r[i][j]);
            }
            assert!(close(m.t[i], expect.t[i]));
        }
        // On a point of a general pose: mirror(p(x)) = p'(mirror(x)).
        let g = Pose::from_euler([0.2, -0.4, 0.7], [0.3, -1.1, 2.5]);
        let x = [0.5, -0.25, 4.0];
        let q = g.apply(x);
        let q2 = g.mirrored().apply([-x[0], x[1], x[2]]);
        assert!(close(q2[0], -q[0]) && close(q2[1], q[1]) && close(q2[2], q[2]), "{q:?} vs {q2:?}");
        // Mirroring twice is the identity.
        assert_eq!(g.mirrored().mirrored(), g);
    }

    #[test]
    fn quaternion_of_90_degrees_about_z() {
        let h = std::f64::consts::FRAC_PI_4;
        let p = Pose::from_quaternion([0.0; 3], [0.0, 0.0, h.sin(), h.cos()]);
        let v = p.rotate([1.0, 0.0, 0.0]);
        assert!(close(v[0], 0.0) && close(v[1], 1.0) && close(v[2], 0.0));
        assert!(close(p.rotation_angle(), std::f64::consts::FRAC_PI_2));
    }

    #[test]
    fn looking_builds_an_opencv_camera() {
        // Camera at origin looking along world +z with world +y down: identity rotation.
        let p = Pose::looking([0.0; 3], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]);
        assert!(close(p.r[0][0], 1.0) && close(p.r[1][1], 1.0) && close(p.r[2][2], 1.0));
    }
}
