//! A deterministic 640x480 test frame for the benches: overlapping discs and boxes with sensor
//! noise, textured like an indoor scene (the real KITTI/ICL-NUIM comparison is
//! `scripts/features_vs_opencv.py`).
#![allow(dead_code)]

use features::GrayImage;

pub fn test_frame(width: usize, height: usize) -> GrayImage {
    let mut state = 0x5EED_u64;
    let mut next = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 33) as u32
    };
    let mut img = vec![128u8; width * height];
    for _ in 0..400 {
        let (cx, cy) = ((next() as usize) % width, (next() as usize) % height);
        let r = 4 + (next() as usize) % 40;
        let v = (next() % 256) as u8;
        let square = next() % 2 == 0;
        for y in cy.saturating_sub(r)..(cy + r).min(height) {
            for x in cx.saturating_sub(r)..(cx + r).min(width) {
                let (dx, dy) = (x as i64 - cx as i64, y as i64 - cy as i64);
                if square || dx * dx + dy * dy <= (r * r) as i64 {
                    img[y * width + x] = v;
                }
            }
        }
    }
    for p in img.iter_mut() {
        *p = p.saturating_add((next() % 5) as u8);
    }
    GrayImage::from_vec(img, width, height).expect("sizes match")
}

pub fn random_descriptors(n: usize, seed: u64) -> Vec<[u8; 32]> {
    let mut s = seed;
    (0..n)
        .map(|_| {
            std::array::from_fn(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (s >> 56) as u8
            })
        })
        .collect()
}
