//! ROS 2 messages from CDR without any feature: round trips of every message type, a big-endian
//! message, every truncation of every message (a typed error, never a panic), and the image
//! checks that run before anything is allocated. (A bag written by the independent `rosbags`
//! library is decoded in tests/bag.rs.)

use tinynav::navigator::Pose2;
use tinynav::robot::cdr::{Reader, Writer};
use tinynav::robot::msgs::{CameraInfo, CompressedImage, Header, Image, Odometry, Time};

fn header() -> Header {
    Header {
        stamp: Time {
            sec: 1_700_000_123,
            nanosec: 456_789,
        },
        frame_id: "camera_color_optical_frame".into(),
    }
}

fn image(encoding: &str, w: u32, h: u32, bpp: u32, pad: u32) -> Image {
    let step = w * bpp + pad;
    Image {
        header: header(),
        height: h,
        width: w,
        encoding: encoding.into(),
        is_bigendian: 0,
        step,
        data: (0..step * h).map(|i| (i * 7 % 251) as u8).collect(),
    }
}

#[test]
fn messages_round_trip() {
    let img = image("bgra8", 5, 3, 4, 3);
    assert_eq!(Image::decode(&img.encode()).unwrap(), img);
    let c = CompressedImage {
        header: header(),
        format: "jpeg".into(),
        data: vec![1, 2, 3],
    };
    assert_eq!(CompressedImage::decode(&c.encode()).unwrap(), c);
    let ci = CameraInfo {
        header: header(),
        height: 360,
        width: 640,
        distortion_model: "plumb_bob".into(),
        d: vec![0.1, -0.2, 0.0, 0.0, 0.01],
        k: [500.0, 0.0, 320.5, 0.0, 501.0, 180.25, 0.0, 0.0, 1.0],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [
            500.0, 0.0, 320.5, 0.0, 0.0, 501.0, 180.25, 0.0, 0.0, 0.0, 1.0, 0.0,
        ],
        binning_x: 2,
        binning_y: 2,
        roi: [1, 2, 3, 4],
        roi_do_rectify: true,
    };
    assert_eq!(CameraInfo::decode(&ci.encode()).unwrap(), ci);
    let i = ci.intrinsics().unwrap();
    assert_eq!((i.width, i.height, i.fx, i.cx), (320, 180, 250.0, 160.25));
    assert!(ci.is_distorted());
    let o = Odometry::planar(
        header().stamp,
        Pose2 {
            x: 1.5,
            y: -2.0,
            yaw: 2.5,
        },
        [0.4, -0.3],
    );
    let back = Odometry::decode(&o.encode()).unwrap();
    assert_eq!(back, o);
    let p = back.pose2();
    assert!((p.x - 1.5).abs() < 1e-6 && (p.y + 2.0).abs() < 1e-6 && (p.yaw - 2.5).abs() < 1e-6);
    assert_eq!(back.velocity(), [0.4, -0.3]);
}

#[test]
fn pixels_convert_with_steps_and_byte_orders() {
    // rgb8 with padded rows, bgr8 and rgba8 give the same RGB.
    let rgb: Vec<u8> = (0..4 * 2 * 3).map(|i| i as u8 * 9).collect();
    let mk = |enc: &str, bpp: usize, f: &dyn Fn(&[u8]) -> Vec<u8>, pad: usize| {
        let mut data = Vec::new();
        for row in rgb.chunks_exact(4 * 3) {
            for px in row.chunks_exact(3) {
                data.extend(f(px));
            }
            data.extend(std::iter::repeat_n(0xEE, pad));
        }
        Image {
            header: header(),
            height: 2,
            width: 4,
            encoding: enc.into(),
            is_bigendian: 0,
            step: (4 * bpp + pad) as u32,
            data,
        }
    };
    for img in [
        mk("rgb8", 3, &|p| p.to_vec(), 5),
        mk("bgr8", 3, &|p| vec![p[2], p[1], p[0]], 0),
        mk("rgba8", 4, &|p| vec![p[0], p[1], p[2], 255], 2),
        mk("bgra8", 4, &|p| vec![p[2], p[1], p[0], 255], 0),
    ] {
        assert_eq!(img.to_rgb().unwrap(), rgb, "{}", img.encoding);
    }
    // 16UC1 in both byte orders and 32FC1.
    let mm = [0u16, 1, 1000, 65535];
    for big in [0u8, 1] {
        let data = mm
            .iter()
            .flat_map(|v| {
                if big == 1 {
                    v.to_be_bytes()
                } else {
                    v.to_le_bytes()
                }
            })
            .collect();
        let d = Image {
            header: header(),
            height: 1,
            width: 4,
            encoding: "16UC1".into(),
            is_bigendian: big,
            step: 8,
            data,
        };
        assert_eq!(d.to_depth_m().unwrap(), vec![0.0, 0.001, 1.0, 65.535]);
    }
    let m = [0.5f32, f32::NAN, 3.25, 0.0];
    let d = Image {
        header: header(),
        height: 2,
        width: 2,
        encoding: "32FC1".into(),
        is_bigendian: 1,
        step: 8,
        data: m.iter().flat_map(|v| v.to_be_bytes()).collect(),
    };
    let got = d.to_depth_m().unwrap();
    assert_eq!((got[0], got[2], got[3]), (0.5, 3.25, 0.0));
    assert!(got[1].is_nan());
}

#[test]
fn a_big_endian_message_decodes() {
    // CDR_BE: header 00 00, then big-endian fields (sec, nanosec, frame_id "a").
    let mut b = vec![0u8, 0, 0, 0];
    b.extend(7i32.to_be_bytes());
    b.extend(9u32.to_be_bytes());
    b.extend(2u32.to_be_bytes());
    b.extend(b"a\0");
    let mut r = Reader::new(&b).unwrap();
    assert_eq!((r.i32().unwrap(), r.u32().unwrap()), (7, 9));
    assert_eq!(r.string().unwrap(), "a");
    assert!(
        Reader::new(&[0, 2, 0, 0]).is_err(),
        "PL_CDR is not plain CDR"
    );
    // Alignment is relative to the end of the header.
    let mut w = Writer::new();
    w.u8(1).f64(2.0);
    let bytes = w.finish();
    assert_eq!(bytes.len(), 4 + 8 + 8);
}

#[test]
fn every_truncation_is_a_typed_error() {
    let msgs: Vec<(&str, Vec<u8>)> = vec![
        ("image", image("rgb8", 3, 2, 3, 0).encode()),
        (
            "camera_info",
            CameraInfo {
                header: header(),
                ..Default::default()
            }
            .encode(),
        ),
        (
            "odometry",
            Odometry::planar(header().stamp, Pose2::default(), [0.0; 2]).encode(),
        ),
    ];
    for (what, m) in &msgs {
        for n in 0..m.len() {
            let cut = &m[..n];
            let r = match *what {
                "image" => Image::decode(cut).map(|_| ()),
                "camera_info" => CameraInfo::decode(cut).map(|_| ()),
                _ => Odometry::decode(cut).map(|_| ()),
            };
            assert!(
                matches!(r, Err(tinynav::Error::Bag { .. })),
                "{what} cut at {n}: {r:?}"
            );
        }
    }
    // A sequence length far beyond the message is refused before allocating.
    let mut w = Writer::new();
    w.i32(0).u32(0).string("x").u32(u32::MAX);
    assert!(CameraInfo::decode(&w.finish()).is_err());
}

#[test]
fn images_are_checked_before_anything_is_allocated() {
    let mut big = image("rgb8", 4, 4, 3, 0);
    big.width = 1_000_000;
    big.height = 1_000_000;
    assert!(big.to_rgb().is_err(), "larger than MAX_SIDE");
    let mut short = image("16UC1", 8, 8, 2, 0);
    short.step = 15; // < 8 × 2
    assert!(short.to_depth_m().is_err());
    let mut few = image("rgb8", 8, 8, 3, 0);
    few.data.truncate(100);
    assert!(few.to_rgb().is_err());
    let mut zero = image("rgb8", 8, 8, 3, 0);
    zero.width = 0;
    assert!(zero.to_rgb().is_err());
    for enc in ["mono8", "yuv422", "16UC1"] {
        assert!(
            image(enc, 2, 2, 3, 0).to_rgb().is_err(),
            "{enc} is not colour"
        );
    }
    assert!(image("8UC1", 2, 2, 1, 0).to_depth_m().is_err());
    let bad_k = CameraInfo {
        width: 10,
        height: 10,
        k: [0.0, 0.0, 5.0, 0.0, f64::NAN, 5.0, 0.0, 0.0, 1.0],
        ..Default::default()
    };
    assert!(bad_k.intrinsics().is_err());
}
