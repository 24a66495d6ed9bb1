//! Procedural scene layouts per scene family: roads with cars, people, trees and buildings
//! outdoors; rooms and corridors with furniture indoors (same world frame as [`super::shapes`]).

use super::shapes::{Object, Shape};
use super::texture::{Material, Pattern};
use crate::rng::SeededRng;

/// The families of scenes, as different as the paper's datasets.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SceneKind {
    /// Dense city street: tall facades, parked and moving cars, pedestrians.
    City,
    /// Residential road: houses with gaps, trees, lawns, parked cars.
    Residential,
    /// Open road: wide asphalt, guard rails, hills, fast traffic.
    Highway,
    /// Campus / park: paths, many trees, set-back buildings, people.
    Campus,
    /// Indoor living rooms with furniture.
    Rooms,
    /// Indoor corridors with doors.
    Corridor,
    /// Indoor offices: desks, monitors, shelves.
    Office,
    /// Indoor kitchens: counters, cabinets, a table.
    Kitchen,
}

impl SceneKind {
    /// All kinds, outdoor first.
    pub const ALL: [SceneKind; 8] = [
        SceneKind::City,
        SceneKind::Residential,
        SceneKind::Highway,
        SceneKind::Campus,
        SceneKind::Rooms,
        SceneKind::Corridor,
        SceneKind::Office,
        SceneKind::Kitchen,
    ];
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            SceneKind::City => "city",
            SceneKind::Residential => "residential",
            SceneKind::Highway => "highway",
            SceneKind::Campus => "campus",
            SceneKind::Rooms => "rooms",
            SceneKind::Corridor => "corridor",
            SceneKind::Office => "office",
            SceneKind::Kitchen => "kitchen",
        }
    }
    /// Whether the scene is indoor (depth within ~10 m, NYU-like camera).
    pub fn indoor(self) -> bool {
        matches!(self, SceneKind::Rooms | SceneKind::Corridor | SceneKind::Office | SceneKind::Kitchen)
    }
}

fn mat(seed: u64, pattern: Pattern, a: [f64; 3], b: [f64; 3], detail: f64) -> Material {
    Material { pattern, a, b, detail, seed }
}

fn jitter(rng: &mut SeededRng, c: [f64; 3], amount: f64) -> [f64; 3] {
    let f = |x: f64, r: &mut SeededRng| (x * (1.0 + amount * (r.uniform() * 2.0 - 1.0))).clamp(0.0, 1.0);
    [f(c[0], rng), f(c[1], rng), f(c[2], rng)]
}

fn random_colour(rng: &mut SeededRng) -> [f64; 3] {
    [rng.range(0.1, 0.9), rng.range(0.1, 0.9), rng.range(0.1, 0.9)]
}

fn random_pattern(rng: &mut SeededRng, scale_m: f64) -> Pattern {
    match rng.below(5) {
        0 => Pattern::Noise(scale_m),
        1 => Pattern::Stripes(scale_m * 0.3),
        2 => Pattern::Checker(scale_m * 0.25),
        3 => Pattern::Bricks(scale_m * 0.25, scale_m * 0.08),
        _ => Pattern::Wood(scale_m * 0.1),
    }
}

/// Static geometry plus moving objects of one scene.
#[derive(Clone, Debug)]
pub struct Layout {
    /// Objects with finite bounds (culled per tile).
    pub objects: Vec<Object>,
    /// Unbounded objects (ground plane, room shell), tested for every pixel.
    pub unbounded: Vec<Object>,
    /// Whether the sky is visible (outdoor).
    pub sky: bool,
    /// Road half-width (outdoor) in metres.
    pub road_half: f64,
    /// Outdoor: the lateral band `[lo, hi]` (x, metres) that no parked or moving car and no
    /// pedestrian of the layout reaches, less a margin for the ego car's body (1 m from cars,
    /// 0.5 m from people): where [`super::Motion::Rich`]'s lane changes may take the camera.
    /// Indoor: `[0, 0]`.
    pub clear: [f64; 2],
    /// Room half extents (indoor); the floor is at y = 0, the room centred on x = z = 0.
    pub room: Option<[f64; 3]>,
}

/// The widest car body `car` draws (metres).
const CAR_MAX_WIDTH: f64 = 1.9;
/// A person's body radius (metres).
const PERSON_RADIUS: f64 = 0.22;

fn car(x: f64, z: f64, yaw: f64, vel: [f64; 3], out: &mut Vec<Object>, rng: &mut SeededRng) {
    let body = random_colour(rng);
    let len = rng.range(3.8, 4.8);
    let wid = rng.range(1.6, CAR_MAX_WIDTH);
    let m_body = mat(rng.next_u64(), Pattern::Noise(0.6), body, jitter(rng, body, 0.3), 0.15);
    let m_cabin = mat(rng.next_u64(), Pattern::Stripes(0.4), [0.1, 0.12, 0.15], jitter(rng, body, 0.2), 0.2);
    let (s, c) = yaw.sin_cos();
    let off = |dz: f64| [x + s * dz, 0.0, z + c * dz];
    let b = off(0.0);
    out.push(Object {
        shape: Shape::Cuboid { c: [b[0], 0.75, b[2]], h: [wid / 2.0, 0.45, len / 2.0], yaw },
        material: m_body,
        velocity: vel,
    });
    let cb = off(-0.2);
    out.push(Object {
        shape: Shape::Cuboid { c: [cb[0], 1.4, cb[2]], h: [wid / 2.0 - 0.1, 0.25, len / 4.0], yaw },
        material: m_cabin,
        velocity: vel,
    });
}

fn person(x: f64, z: f64, vel: [f64; 3], out: &mut Vec<Object>, rng: &mut SeededRng) {
    let shirt = random_colour(rng);
    let m = mat(rng.next_u64(), Pattern::Stripes(0.12), shirt, jitter(rng, shirt, 0.5), 0.2);
    let skin = mat(rng.next_u64(), Pattern::Noise(0.05), [0.8, 0.6, 0.45], [0.6, 0.42, 0.3], 0.1);
    let h = rng.range(1.5, 1.85);
    out.push(Object { shape: Shape::Cylinder { base: [x, 0.0, z], r: PERSON_RADIUS, height: h - 0.25 }, material: m, velocity: vel });
    out.push(Object { shape: Shape::Sphere { c: [x, h - 0.12, z], r: 0.13 }, material: skin, velocity: vel });
}

fn tree(x: f64, z: f64, out: &mut Vec<Object>, rng: &mut SeededRng) {
    let trunk = mat(rng.next_u64(), Pattern::Stripes(0.07), [0.35, 0.25, 0.15], [0.2, 0.14, 0.08], 0.4);
    let leaf = mat(rng.next_u64(), Pattern::Noise(0.3), [0.1, rng.range(0.3, 0.5), 0.1], [0.35, 0.6, 0.2], 0.5);
    let h = rng.range(2.0, 4.0);
    out.push(Object::fixed(Shape::Cylinder { base: [x, 0.0, z], r: rng.range(0.12, 0.3), height: h }, trunk));
    out.push(Object::fixed(Shape::Sphere { c: [x, h + 1.0, z], r: rng.range(1.2, 2.5) }, leaf));
}

fn ground(rng: &mut SeededRng, road_half: f64, off_road: [f64; 3]) -> Object {
    Object::fixed(
        Shape::Plane { p: [0.0; 3], n: [0.0, 1.0, 0.0], u: [1.0, 0.0, 0.0], v: [0.0, 0.0, 1.0] },
        mat(rng.next_u64(), Pattern::Road(road_half), [0.3, 0.3, 0.32], off_road, 0.25),
    )
}

/// Builds the layout of one scene of `kind`, covering a camera path of `length` metres along +z
/// (outdoor) or the room the camera moves in (indoor).
pub fn layout(kind: SceneKind, rng: &mut SeededRng, length: f64) -> Layout {
    let mut objects = Vec::new();
    let mut unbounded = Vec::new();
    let mut road_half = 0.0;
    let mut clear = [0.0, 0.0];
    let mut room = None;
    // How far the camera keeps from a car's centre line and a person's: half the widest body
    // plus the ego car's margin (1 m from cars, 0.5 m from people).
    let car_clear = CAR_MAX_WIDTH / 2.0 + 1.0;
    let person_clear = PERSON_RADIUS + 0.5;
    let z0 = -30.0;
    let z1 = length + 120.0;
    match kind {
        SceneKind::City => {
            let road = rng.range(5.5, 7.5);
            road_half = road;
            let (parked, traffic) = (road - 1.2, -road * 0.4);
            clear = [traffic + 0.3 + car_clear, parked - car_clear];
            unbounded.push(ground(rng, road, [0.55, 0.53, 0.5]));
            for side in [-1.0, 1.0] {
                let mut z = z0;
                while z < z1 {
                    let w = rng.range(8.0, 20.0);
                    let hgt = rng.range(9.0, 30.0);
                    let depth = rng.range(8.0, 15.0);
                    let x = side * (road + 3.0 + depth / 2.0 + rng.range(0.0, 1.0));
                    let wall = random_colour(rng);
                    let m = if rng.chance(0.5) {
                        mat(rng.next_u64(), Pattern::Windows(rng.range(1.5, 3.0), rng.range(2.8, 3.5)), [0.15, 0.18, 0.22], wall, 0.3)
                    } else {
                        mat(rng.next_u64(), Pattern::Bricks(0.25, 0.08), [0.2, 0.18, 0.16], wall, 0.3)
                    };
                    objects.push(Object::fixed(
                        Shape::Cuboid { c: [x, hgt / 2.0, z + w / 2.0], h: [depth / 2.0, hgt / 2.0, w / 2.0], yaw: 0.0 },
                        m,
                    ));
                    z += w + rng.range(0.0, 1.5);
                }
                let mut z = z0;
                while z < z1 {
                    z += rng.range(6.0, 14.0);
                    car(side * parked, z, 0.0, [0.0; 3], &mut objects, rng);
                }
                let mut z = z0;
                while z < z1 {
                    z += rng.range(10.0, 25.0);
                    let m = mat(rng.next_u64(), Pattern::Stripes(0.3), [0.3, 0.3, 0.3], [0.6, 0.6, 0.6], 0.2);
                    objects.push(Object::fixed(Shape::Cylinder { base: [side * (road + 0.6), 0.0, z], r: 0.1, height: 5.0 }, m));
                }
                let mut z = z0;
                while z < z1 {
                    z += rng.range(8.0, 20.0);
                    let vz = rng.range(-1.5, 1.5);
                    person(side * (road + rng.range(1.0, 2.5)), z, [0.0, 0.0, vz], &mut objects, rng);
                }
            }
            // Moving traffic in both directions.
            let mut z = z0;
            while z < z1 {
                z += rng.range(15.0, 40.0);
                let dir = if rng.chance(0.5) { 1.0 } else { -1.0 };
                let speed = rng.range(4.0, 10.0);
                // Traffic keeps to the left lane; the ego lane (+x) stays clear.
                car(traffic + rng.range(-0.3, 0.3), z, 0.0, [0.0, 0.0, dir * speed], &mut objects, rng);
            }
        }
        SceneKind::Residential => {
            let road = rng.range(3.5, 4.5);
            road_half = road;
            let (parked, traffic) = (road - 1.1, -road * 0.5);
            clear = [traffic + car_clear, parked - car_clear];
            unbounded.push(ground(rng, road, [0.25, 0.45, 0.2]));
            for side in [-1.0, 1.0] {
                let mut z = z0;
                while z < z1 {
                    let w = rng.range(7.0, 12.0);
                    let hgt = rng.range(4.0, 8.0);
                    let x = side * (road + rng.range(6.0, 10.0) + w / 2.0);
                    let wall = random_colour(rng);
                    let m = mat(rng.next_u64(), random_pattern(rng, 1.0), wall, jitter(rng, wall, 0.4), 0.3);
                    objects.push(Object::fixed(
                        Shape::Cuboid { c: [x, hgt / 2.0, z + w / 2.0], h: [w / 2.0, hgt / 2.0, w / 2.0], yaw: rng.range(-0.2, 0.2) },
                        m,
                    ));
                    // A roof-like darker slab.
                    let roof = mat(rng.next_u64(), Pattern::Bricks(0.3, 0.15), [0.3, 0.1, 0.08], [0.5, 0.2, 0.15], 0.2);
                    objects.push(Object::fixed(
                        Shape::Cuboid { c: [x, hgt + 0.4, z + w / 2.0], h: [w / 2.0 + 0.4, 0.4, w / 2.0 + 0.4], yaw: 0.0 },
                        roof,
                    ));
                    if rng.chance(0.7) {
                        tree(side * (road + rng.range(1.5, 4.5)), z + rng.range(0.0, w), &mut objects, rng);
                    }
                    z += w + rng.range(4.0, 12.0);
                }
                let mut z = z0;
                while z < z1 {
                    z += rng.range(10.0, 30.0);
                    car(side * parked, z, 0.0, [0.0; 3], &mut objects, rng);
                }
            }
            let mut z = z0;
            while z < z1 {
                z += rng.range(40.0, 80.0);
                car(traffic, z, 0.0, [0.0, 0.0, -rng.range(4.0, 8.0)], &mut objects, rng);
            }
        }
        SceneKind::Highway => {
            let road = rng.range(8.0, 11.0);
            road_half = road;
            // Traffic in lanes 0..2; the ego lane (3) and the kerb beyond are clear.
            let lane_x = |lane: f64| -road + 2.0 + lane * (road - 1.0) / 2.0;
            clear = [lane_x(2.0) + car_clear, road - 1.2];
            unbounded.push(ground(rng, road, [0.45, 0.42, 0.25]));
            for side in [-1.0, 1.0] {
                let m = mat(rng.next_u64(), Pattern::Stripes(2.0), [0.55, 0.55, 0.55], [0.75, 0.75, 0.75], 0.2);
                let mut z = z0;
                while z < z1 {
                    objects
                        .push(Object::fixed(Shape::Cuboid { c: [side * (road + 0.5), 0.6, z + 10.0], h: [0.1, 0.15, 10.0], yaw: 0.0 }, m));
                    let pm = mat(rng.next_u64(), Pattern::Noise(0.1), [0.4, 0.4, 0.4], [0.6, 0.6, 0.6], 0.2);
                    objects.push(Object::fixed(Shape::Cylinder { base: [side * (road + 0.5), 0.0, z], r: 0.06, height: 0.6 }, pm));
                    z += 20.0;
                }
                let mut z = z0;
                while z < z1 {
                    z += rng.range(15.0, 50.0);
                    tree(side * (road + rng.range(6.0, 25.0)), z, &mut objects, rng);
                }
                let mut z = z0;
                while z < z1 + 200.0 {
                    z += rng.range(40.0, 90.0);
                    let r = rng.range(20.0, 50.0);
                    let hill = mat(rng.next_u64(), Pattern::Noise(6.0), [0.2, 0.35, 0.15], [0.45, 0.5, 0.3], 0.3);
                    objects.push(Object::fixed(Shape::Sphere { c: [side * (road + 40.0 + r), -r * 0.6, z], r }, hill));
                }
            }
            let mut z = z0;
            while z < z1 {
                z += rng.range(20.0, 45.0);
                // Lane 3 (the rightmost) is the ego lane: traffic uses lanes 0..2.
                let lane = rng.below(3) as f64;
                let x = lane_x(lane);
                let speed = if x > 0.0 { rng.range(18.0, 30.0) } else { -rng.range(18.0, 30.0) };
                car(x, z, 0.0, [0.0, 0.0, speed], &mut objects, rng);
            }
        }
        SceneKind::Campus => {
            let road = rng.range(2.0, 3.0);
            road_half = road;
            // People walk at |x| ≥ `walk`.
            let walk = 1.2;
            clear = [-(walk - person_clear), walk - person_clear];
            unbounded.push(ground(rng, road, [0.2, 0.5, 0.18]));
            for side in [-1.0, 1.0] {
                let mut z = z0;
                while z < z1 {
                    z += rng.range(3.0, 9.0);
                    tree(side * (road + rng.range(1.5, 12.0)), z, &mut objects, rng);
                }
                let mut z = z0;
                while z < z1 {
                    let w = rng.range(20.0, 40.0);
                    let hgt = rng.range(8.0, 16.0);
                    let x = side * (road + rng.range(18.0, 30.0) + w / 2.0);
                    let wall = random_colour(rng);
                    let m = mat(rng.next_u64(), Pattern::Windows(2.5, 3.5), [0.2, 0.2, 0.25], wall, 0.3);
                    objects.push(Object::fixed(
                        Shape::Cuboid { c: [x, hgt / 2.0, z + w / 2.0], h: [w / 2.0, hgt / 2.0, w / 2.0], yaw: 0.0 },
                        m,
                    ));
                    z += w + rng.range(10.0, 30.0);
                }
                let mut z = z0;
                while z < z1 {
                    z += rng.range(6.0, 16.0);
                    let vz = rng.range(-1.5, 1.5);
                    person(side * rng.range(walk, road + 4.0), z, [rng.range(-0.2, 0.2), 0.0, vz], &mut objects, rng);
                }
                let mut z = z0;
                while z < z1 {
                    z += rng.range(15.0, 35.0);
                    let m = mat(rng.next_u64(), Pattern::Wood(0.05), [0.45, 0.3, 0.15], [0.3, 0.2, 0.1], 0.3);
                    objects.push(Object::fixed(Shape::Cuboid { c: [side * (road + 0.8), 0.45, z], h: [0.3, 0.45, 0.9], yaw: 0.0 }, m));
                }
            }
        }
        SceneKind::Rooms | SceneKind::Corridor | SceneKind::Office | SceneKind::Kitchen => {
            room = Some(indoor_layout(kind, rng, &mut objects, &mut unbounded));
        }
    }
    Layout { objects, unbounded, sky: !kind.indoor(), road_half, clear, room }
}

/// Half extents (x, y, z) in metres of an indoor scene's room.
fn room_size(kind: SceneKind, rng: &mut SeededRng) -> [f64; 3] {
    match kind {
        SceneKind::Corridor => [rng.range(1.1, 1.6), rng.range(1.3, 1.5), rng.range(9.0, 14.0)],
        SceneKind::Office => [rng.range(3.0, 4.5), rng.range(1.35, 1.6), rng.range(3.0, 4.5)],
        SceneKind::Kitchen => [rng.range(2.0, 3.0), rng.range(1.3, 1.5), rng.range(2.5, 3.5)],
        _ => [rng.range(2.0, 3.5), rng.range(1.3, 1.6), rng.range(2.5, 4.5)],
    }
}

fn indoor_layout(kind: SceneKind, rng: &mut SeededRng, objects: &mut Vec<Object>, unbounded: &mut Vec<Object>) -> [f64; 3] {
    // The room: centre at floor level + half height; floor at y = 0.
    let h = room_size(kind, rng);
    let c = [0.0, h[1], 0.0];
    let wall = random_colour(rng);
    let wall_m = if rng.chance(0.5) {
        mat(rng.next_u64(), Pattern::Noise(0.8), wall, jitter(rng, wall, 0.5), 0.3)
    } else {
        mat(rng.next_u64(), Pattern::Stripes(0.25), wall, jitter(rng, wall, 0.4), 0.3)
    };
    unbounded.push(Object::fixed(Shape::Room { c, h }, wall_m));
    // A floor slab with its own texture (slightly above the room floor).
    let floor_m = if rng.chance(0.5) {
        mat(rng.next_u64(), Pattern::Checker(rng.range(0.2, 0.5)), [0.3, 0.3, 0.3], [0.75, 0.72, 0.7], 0.2)
    } else {
        mat(rng.next_u64(), Pattern::Wood(0.08), [0.45, 0.3, 0.18], [0.65, 0.45, 0.3], 0.3)
    };
    objects.push(Object::fixed(Shape::Cuboid { c: [0.0, 0.005, 0.0], h: [h[0] - 0.01, 0.005, h[2] - 0.01], yaw: 0.0 }, floor_m));
    let ceil_m = mat(rng.next_u64(), Pattern::Checker(0.6), [0.8, 0.8, 0.78], [0.9, 0.9, 0.9], 0.1);
    objects
        .push(Object::fixed(Shape::Cuboid { c: [0.0, 2.0 * h[1] - 0.005, 0.0], h: [h[0] - 0.01, 0.005, h[2] - 0.01], yaw: 0.0 }, ceil_m));
    // Furniture along the walls (within `band` of a wall), leaving the middle free for the camera.
    let n = match kind {
        SceneKind::Corridor => 16,
        SceneKind::Office => 22,
        SceneKind::Kitchen => 16,
        _ => 16,
    };
    for i in 0..n {
        let colour = random_colour(rng);
        let pattern = random_pattern(rng, 1.0);
        let m = mat(rng.next_u64(), pattern, colour, jitter(rng, colour, 0.5), 0.3);
        // Pick a wall: 0 = -x, 1 = +x, 2 = -z, 3 = +z (corridors: mostly side walls).
        let wall_i = if kind == SceneKind::Corridor { rng.below(2) } else { i % 4 };
        let (w, hh, d) = match kind {
            SceneKind::Corridor => (rng.range(0.8, 1.0), rng.range(0.9, 1.05), 0.04),
            SceneKind::Office => (rng.range(0.6, 1.6), rng.range(0.35, 1.0), rng.range(0.3, 0.45)),
            SceneKind::Kitchen => (rng.range(0.6, 1.4), rng.range(0.45, 0.5), 0.32),
            _ => (rng.range(0.5, 1.8), rng.range(0.2, 0.9), rng.range(0.25, 0.5)),
        };
        let y = hh;
        let (cx, cz, hx, hz) = match wall_i {
            0 => (-h[0] + d, rng.range(-h[2] + w, h[2] - w), d, w / 2.0),
            1 => (h[0] - d, rng.range(-h[2] + w, h[2] - w), d, w / 2.0),
            2 => (rng.range(-h[0] + w, h[0] - w), -h[2] + d, w / 2.0, d),
            _ => (rng.range(-h[0] + w, h[0] - w), h[2] - d, w / 2.0, d),
        };
        objects.push(Object::fixed(Shape::Cuboid { c: [cx, y, cz], h: [hx, hh, hz], yaw: 0.0 }, m));
        if kind == SceneKind::Kitchen && rng.chance(0.6) {
            // Upper cabinet over the counter.
            let m2 = mat(rng.next_u64(), Pattern::Wood(0.05), colour, jitter(rng, colour, 0.3), 0.2);
            objects
                .push(Object::fixed(Shape::Cuboid { c: [cx, 1.75, cz], h: [hx.min(0.2), 0.35, hz.min(0.2).max(hz * 0.6)], yaw: 0.0 }, m2));
        }
        if kind == SceneKind::Office && rng.chance(0.5) {
            // Monitor on the desk.
            let m2 = mat(rng.next_u64(), Pattern::Noise(0.05), [0.05, 0.05, 0.07], [0.2, 0.25, 0.35], 0.3);
            objects.push(Object::fixed(Shape::Cuboid { c: [cx, 2.0 * hh + 0.2, cz], h: [hx.min(0.3), 0.2, hz.min(0.3)], yaw: 0.0 }, m2));
        }
    }
    // Pictures and posters on the walls (thin boxes with their own texture).
    for _ in 0..8 {
        let colour = random_colour(rng);
        let m = mat(rng.next_u64(), random_pattern(rng, 0.6), colour, random_colour(rng), 0.3);
        let (pw, ph) = (rng.range(0.4, 1.4), rng.range(0.3, 1.0));
        let y = rng.range(1.2, (2.0 * h[1] - 0.3 - ph / 2.0).max(1.3));
        let shape = match rng.below(4) {
            0 => Shape::Cuboid { c: [-h[0] + 0.02, y, rng.range(-h[2] + pw, h[2] - pw)], h: [0.02, ph / 2.0, pw / 2.0], yaw: 0.0 },
            1 => Shape::Cuboid { c: [h[0] - 0.02, y, rng.range(-h[2] + pw, h[2] - pw)], h: [0.02, ph / 2.0, pw / 2.0], yaw: 0.0 },
            2 => Shape::Cuboid { c: [rng.range(-h[0] + pw, h[0] - pw), y, -h[2] + 0.02], h: [pw / 2.0, ph / 2.0, 0.02], yaw: 0.0 },
            _ => Shape::Cuboid { c: [rng.range(-h[0] + pw, h[0] - pw), y, h[2] - 0.02], h: [pw / 2.0, ph / 2.0, 0.02], yaw: 0.0 },
        };
        objects.push(Object::fixed(shape, m));
    }
    // A few small objects: lamps (cylinders) and balls (spheres) near walls.
    for _ in 0..4 {
        let colour = random_colour(rng);
        let m = mat(rng.next_u64(), Pattern::Stripes(0.05), colour, jitter(rng, colour, 0.6), 0.2);
        let x = if rng.chance(0.5) { -h[0] + 0.4 } else { h[0] - 0.4 };
        let z = rng.range(-h[2] + 0.4, h[2] - 0.4);
        if rng.chance(0.5) {
            objects.push(Object::fixed(Shape::Cylinder { base: [x, 0.0, z], r: rng.range(0.05, 0.2), height: rng.range(0.5, 1.6) }, m));
        } else {
            objects.push(Object::fixed(Shape::Sphere { c: [x, 0.3, z], r: 0.25 }, m));
        }
    }
    h
}
