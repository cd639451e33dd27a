//! The codec on one real frame of each shared clip (skipped, saying so, without the datasets).

use frame_codec::{Codec, decode_dct, encode_dct, metrics};

fn first_frame(kind: &str, name: &str, sub: &str) -> Option<image::GrayImage> {
    let dir = dataset::shared_dataset_for_test(name)?;
    let spec = format!("{kind}:{}{sub}", dir.display());
    let sequence =
        dataset::open_spec(&spec, &dataset::SpecOptions::default()).expect("the clip opens");
    Some(sequence.frame(0).expect("frame 0 decodes").image)
}

fn check(image: &image::GrayImage) {
    let raw = (image.width() * image.height()) as usize;
    let lossless = decode_dct(&encode_dct(image, 1).expect("encodes").bytes).expect("decodes");
    assert!(metrics::psnr(image, &lossless).expect("size") > 50.0);
    let mut last_ssim = 1.0;
    for q in [5u16, 25, 100] {
        let encoded = encode_dct(image, q).expect("encodes");
        assert!(
            encoded.bytes.len() < raw,
            "Q {q}: {} bytes",
            encoded.bytes.len()
        );
        let decoded = decode_dct(&encoded.bytes).expect("decodes");
        let ssim = metrics::ssim(image, &decoded).expect("size");
        assert!(ssim < last_ssim, "Q {q}: SSIM {ssim} not below {last_ssim}");
        last_ssim = ssim;
    }
    let jpeg = Codec::Jpeg { quality: 50 }.round_trip(image).expect("jpeg");
    assert_eq!(jpeg.decoded.dimensions(), image.dimensions());
}

#[test]
fn kitti_frame() {
    if let Some(image) = first_frame("kitti", "kitti-07-first160", "/sequences/07") {
        check(&image);
    }
}

#[test]
fn icl_nuim_frame() {
    if let Some(image) = first_frame("tum", "icl-nuim-livingroom-kt3-noisy-first200", "") {
        check(&image);
    }
}
