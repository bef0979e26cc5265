//! tinynav's hand-written CDR against the `cdr` crate (serde derives), decoding the messages a
//! replay reads per frame: a 640×480 `rgb8` Image (921,600 bytes), a 640×480 `16UC1` depth
//! Image, a CameraInfo and an Odometry. `cargo bench --bench cdr`.

#[path = "../tests/common/cdr_twins.rs"]
mod twins;

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use tinynav::robot::msgs::{CameraInfo, Header, Image, Odometry, Time};

fn header() -> Header {
    Header {
        stamp: Time {
            sec: 1_700_000_001,
            nanosec: 5,
        },
        frame_id: "camera_color_optical_frame".into(),
    }
}

fn image(encoding: &str, bpp: u32) -> Image {
    let (w, h) = (640u32, 480u32);
    Image {
        header: header(),
        height: h,
        width: w,
        encoding: encoding.into(),
        is_bigendian: 0,
        step: w * bpp,
        data: (0..w * h * bpp).map(|i| (i * 7 % 251) as u8).collect(),
    }
}

fn bench(c: &mut Criterion) {
    let rgb = image("rgb8", 3).encode();
    let depth = image("16UC1", 2).encode();
    let info = CameraInfo {
        header: header(),
        height: 480,
        width: 640,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: [600.0, 0.0, 320.0, 0.0, 600.0, 240.0, 0.0, 0.0, 1.0],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [
            600.0, 0.0, 320.0, 0.0, 0.0, 600.0, 240.0, 0.0, 0.0, 0.0, 1.0, 0.0,
        ],
        ..Default::default()
    }
    .encode();
    let odom = Odometry {
        header: header(),
        child_frame_id: "base_link".into(),
        orientation: [0.0, 0.0, 0.0, 1.0],
        ..Default::default()
    }
    .encode();
    let mut g = c.benchmark_group("cdr_decode");
    g.sample_size(30);
    g.bench_function("image_rgb8_640x480/tinynav", |b| {
        b.iter(|| Image::decode(black_box(&rgb)).unwrap())
    });
    g.bench_function("image_rgb8_640x480/cdr_crate", |b| {
        b.iter(|| cdr::deserialize::<twins::Image>(black_box(&rgb)).unwrap())
    });
    g.bench_function("image_16uc1_640x480/tinynav", |b| {
        b.iter(|| Image::decode(black_box(&depth)).unwrap())
    });
    g.bench_function("image_16uc1_640x480/cdr_crate", |b| {
        b.iter(|| cdr::deserialize::<twins::Image>(black_box(&depth)).unwrap())
    });
    g.bench_function("camera_info/tinynav", |b| {
        b.iter(|| CameraInfo::decode(black_box(&info)).unwrap())
    });
    g.bench_function("camera_info/cdr_crate", |b| {
        b.iter(|| cdr::deserialize::<twins::CameraInfo>(black_box(&info)).unwrap())
    });
    g.bench_function("odometry/tinynav", |b| {
        b.iter(|| Odometry::decode(black_box(&odom)).unwrap())
    });
    g.bench_function("odometry/cdr_crate", |b| {
        b.iter(|| cdr::deserialize::<twins::Odometry>(black_box(&odom)).unwrap())
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
