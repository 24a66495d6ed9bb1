//! Parsers of user-supplied files survive hostile input: random bytes, and random mutations
//! (byte flips, truncations, insertions) of valid files, never panic, and headers that claim huge
//! sizes are refused before anything of that size is allocated. Bounded runs with a fixed seed.

use coudepth::data::{io, kitti, stream, vkitti};
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::Path;

const CAM: &str = "calib_time: 09-Jan-2012 13:57:47
S_rect_02: 1.242000e+03 3.750000e+02
R_rect_00: 9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 7.402527e-03 4.351614e-03 9.999631e-01
P_rect_02: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03
P_rect_03: 7.215377e+02 0.000000e+00 6.095593e+02 -3.395242e+02 0.000000e+00 7.215377e+02 1.728540e+02 2.199936e+00 0.000000e+00 0.000000e+00 1.000000e+00 2.729905e-03
";
const VELO: &str =
    "R: 7.533745e-03 -9.999714e-01 -6.166020e-04 1.480249e-02 7.280733e-04 -9.998902e-01 9.998621e-01 7.523790e-03 1.480755e-02
T: -4.069766e-03 -7.631618e-02 -2.717806e-01
";

fn mutate(rng: &mut ChaCha8Rng, valid: &[u8]) -> Vec<u8> {
    let mut v = valid.to_vec();
    for _ in 0..rng.random_range(1..8) {
        match rng.random_range(0..5) {
            0 if !v.is_empty() => {
                let i = rng.random_range(0..v.len());
                v[i] = rng.random();
            }
            1 if !v.is_empty() => {
                let n = rng.random_range(0..v.len());
                v.truncate(n);
            }
            2 => {
                let i = rng.random_range(0..=v.len());
                let b: u8 = *b" :-.e0123456789\n\tnaNinf#,;x".get(rng.random_range(0..27)).unwrap_or(&b'0');
                v.insert(i, b);
            }
            3 if !v.is_empty() => {
                let i = rng.random_range(0..v.len());
                v.remove(i);
            }
            _ => {
                let i = rng.random_range(0..=v.len());
                let s = v[..i].to_vec();
                v.splice(i..i, s.into_iter().take(64));
            }
        }
    }
    v
}

fn random_bytes(rng: &mut ChaCha8Rng) -> Vec<u8> {
    let mut v = vec![0u8; rng.random_range(0..512)];
    rng.fill_bytes(&mut v);
    v
}

fn cases(seed: u64, valid: &[u8], mut f: impl FnMut(&[u8])) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    f(valid);
    for _ in 0..1500 {
        let b = mutate(&mut rng, valid);
        f(&b);
        let r = random_bytes(&mut rng);
        f(&r);
    }
}

#[test]
fn calibration_parsers() {
    let p = Path::new("calib_cam_to_cam.txt");
    cases(1, CAM.as_bytes(), |b| {
        let t = String::from_utf8_lossy(b);
        if let Ok(c) = kitti::parse_calib(&t, p) {
            let v = kitti::parse_calib(VELO, Path::new("v.txt")).unwrap();
            if let Ok(k) = kitti::KittiCalib::from_files(&c, &v) {
                // Whatever was accepted projects without panicking.
                let _ = kitti::project_velodyne(&[[5.0, 0.0, 0.0, 1.0], [f32::NAN, 1.0, 1.0, 1.0]], &k, &k.p_rect_02, 64, 32);
                let _ = k.baseline();
            }
        }
    });
    cases(2, VELO.as_bytes(), |b| {
        let _ = kitti::parse_calib(&String::from_utf8_lossy(b), p);
    });
}

#[test]
fn intrinsics_cam_txt_and_tables() {
    cases(3, b"241.67 0 204.17\n0 246.28 59.0\n0 0 1\n", |b| {
        let _ = stream::parse_intrinsics(&String::from_utf8_lossy(b), 416, 128, Path::new("cam.txt"));
    });
    cases(4, b"frame cameraID K[0,0] K[1,1] K[0,2] K[1,2]\n0 0 725.0087 725.0087 620.5 187\n", |b| {
        let _ = vkitti::parse_table(&String::from_utf8_lossy(b), 6, Path::new("intrinsic.txt"));
    });
    cases(5, b"2011_09_26/2011_09_26_drive_0002_sync 0000000069 l\n", |b| {
        let _ = kitti::parse_split_file(&String::from_utf8_lossy(b), Path::new("test_files.txt"));
    });
    cases(6, kitti::CATEGORIES.as_bytes(), |b| {
        let _ = kitti::parse_categories(&String::from_utf8_lossy(b), Path::new("cats.txt"));
    });
}

#[test]
fn velodyne_scans() {
    let mut valid = Vec::new();
    for x in [10.0f32, 1.0, -1.0, 0.3, 20.0, -2.0, 0.5, 0.9] {
        valid.extend(x.to_le_bytes());
    }
    cases(7, &valid, |b| {
        if let Ok(p) = kitti::parse_velodyne(b, Path::new("0.bin")) {
            assert_eq!(p.len() * 16, b.len());
        }
    });
}

fn png_chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
    // CRC-32 (PNG's polynomial), computed here to craft headers.
    let mut crc: u32 = 0xFFFF_FFFF;
    for &b in kind.iter().chain(data) {
        crc ^= b as u32;
        for _ in 0..8 {
            crc = if crc & 1 != 0 { (crc >> 1) ^ 0xEDB8_8320 } else { crc >> 1 };
        }
    }
    out.extend((data.len() as u32).to_be_bytes());
    out.extend(kind);
    out.extend(data);
    out.extend((!crc).to_be_bytes());
}

#[test]
fn depth_png16_and_npy_and_frames() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("d.png");
    let depth = coudepth::data::DepthMap { width: 8, height: 4, data: (0..32).map(|i| i as f32 * 0.5).collect() };
    io::save_depth_png16(&depth, 256.0, &p).unwrap();
    let valid = std::fs::read(&p).unwrap();
    let q = d.path().join("x.png");
    cases(8, &valid, |b| {
        std::fs::write(&q, b).unwrap();
        let _ = io::load_depth_png16(&q, 256.0);
        let _ = stream::decode_frame(b, &q);
    });
    // A header claiming 60000×60000 16-bit pixels (7.2 GB) is refused, not allocated.
    let mut huge = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut ihdr = Vec::new();
    ihdr.extend(60000u32.to_be_bytes());
    ihdr.extend(60000u32.to_be_bytes());
    ihdr.extend([16, 0, 0, 0, 0]);
    png_chunk(&mut huge, b"IHDR", &ihdr);
    png_chunk(&mut huge, b"IDAT", &[0x78, 0x9c, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01]);
    png_chunk(&mut huge, b"IEND", &[]);
    std::fs::write(&q, &huge).unwrap();
    assert!(io::load_depth_png16(&q, 256.0).is_err());
    assert!(stream::decode_frame(&huge, &q).is_err());
    // .npy: a header claiming a large shape with no data behind it is refused.
    let n = d.path().join("d.npy");
    io::save_depth_npy(&depth, &n).unwrap();
    let valid = std::fs::read(&n).unwrap();
    let m = d.path().join("m.npy");
    cases(9, &valid, |b| {
        std::fs::write(&m, b).unwrap();
        let _ = io::load_depth_npy(&m);
    });
    // Same header length: the shape grows by 8 characters, the padding shrinks by 8.
    let from = b"(4, 8, ), }        ";
    let to = b"(30000, 30000, ), }";
    let at = valid.windows(from.len()).position(|w| w == from).expect("npy header layout");
    let mut big = valid.clone();
    big[at..at + from.len()].copy_from_slice(to);
    std::fs::write(&m, &big).unwrap();
    let e = io::load_depth_npy(&m).unwrap_err().to_string();
    assert!(e.contains("needs"), "{e}");
}
